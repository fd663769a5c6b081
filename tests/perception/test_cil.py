"""CIL-PilotNet: the goal joins the MLP's second layer; demonstrations from the fleet's own teleop
recordings (the sim robots' code); a short training run fits them better than the start."""

import numpy as np
import torch

from fleet.studies.cil import CILConfig, CILPilotNet, demos_from_recording, loss_on, teleop_recordings, train


def test_pilotnet_shapes_and_the_goal_at_the_second_layer():
    torch.manual_seed(0)
    m = CILPilotNet().eval()
    torch.set_grad_enabled(False)
    y = m(torch.rand(4, 3, 90, 160), torch.tensor([[3.0, 0.5]] * 4))
    assert y.shape == (4, 2) and float(y.abs().max()) <= 1
    assert m.fc2[0].in_features == 100 + 3  # first layer's 100 + goal (distance, sin, cos)
    # The goal changes the output (it is not ignored).
    a = m(torch.rand(1, 3, 90, 160).expand(2, -1, -1, -1), torch.tensor([[3.0, 1.5], [3.0, -1.5]]))
    assert not torch.allclose(a[0], a[1])
    torch.set_grad_enabled(True)


def test_demonstrations_from_teleop_recordings_and_training():
    torch.set_num_threads(1)
    recs = teleop_recordings(2, seed=0, max_duration_s=20)
    assert len(recs) == 2
    demos = [demos_from_recording(r, i) for i, r in enumerate(recs)]
    d0 = demos[0]
    assert len(d0) > 20 and d0.rgb.shape[1:] == (90, 160, 3)
    assert 2.0 <= d0.goal[0, 0] <= 5.0 and np.all(np.abs(d0.goal[:, 1]) <= np.pi)
    assert not np.any((d0.wheels == 0).all(axis=1))  # no-command steps are dropped
    assert d0.goal[-1, 0] < d0.goal[0, 0]  # the worker drove toward the goal
    from fleet.studies.cil import Demos

    d = Demos(*(np.concatenate([getattr(x, k) for x in demos]) for k in ("rgb", "goal", "wheels", "episode")))
    d = d.take(np.arange(len(d)) % 3 == 0)  # a third of the frames: enough to fit, and fast
    torch.manual_seed(0)
    before = loss_on(CILPilotNet(), d)
    model, info = train(d, CILConfig(epochs=2, batch=32, lr=1e-3, val_fraction=0.5), log=lambda line: None)
    assert info["train_frames"] + info["val_frames"] == len(d)
    assert loss_on(model, d) < before
