"""Labelling a recording: frames and depth out of the MCAP, label blobs in and out, no depth refused."""

import numpy as np
import pytest

from contracts.labels import LabelSet, NoDepth, decode_depth, depth_msg, frames_of, label_recording
from fleet.camera_data import camera_recording, rendered_frames
from services.perception.dataset import world_seeds
from services.perception.metrics import confusion, miou


@pytest.fixture(scope="module")
def rendered():
    return rendered_frames(world_seeds("eval", 3), 2, seed=5)


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_depth_message_round_trip(encoding):
    d = np.array([[0.5, 2.25], [np.inf, 7.125]], np.float32)
    back = decode_depth(depth_msg(0, d, encoding))
    want = np.array([[0.5, 2.25], [0.0 if encoding == "16UC1" else np.inf, 7.125]], np.float32)
    np.testing.assert_allclose(back, want, atol=1e-3)


def test_label_recording_matches_the_simulators_floor(rendered):
    fs, depth = rendered
    rec = camera_recording("alice", "c1", "q1", fs.rgb, depth)
    f = frames_of(rec)
    assert len(f.rgb) == len(fs) and all(d is not None for d in f.depth)
    labels = label_recording(rec, sha="ab" * 32)
    assert labels.mask.shape == fs.floor.shape and labels.meta["depth"] == "recorded"
    # JPEG changes the colours a little and 16-bit depth rounds to mm; the labels still match.
    assert miou(confusion(labels.mask, fs.gt)) > 0.97
    assert list(labels.t_ns) == list(f.t_ns)
    assert len(label_recording(rec, stride=2)) == (len(fs) + 1) // 2


def test_label_blob_round_trip(rendered):
    fs, depth = rendered
    labels = label_recording(camera_recording("alice", "c1", "q1", fs.rgb[:3], depth[:3]), sha="cd" * 32)
    back = LabelSet.from_bytes(labels.to_bytes())
    np.testing.assert_array_equal(back.mask, labels.mask)
    np.testing.assert_array_equal(back.boundary, labels.boundary)
    np.testing.assert_array_equal(back.t_ns, labels.t_ns)
    assert back.meta == labels.meta and back.meta["recording"] == "cd" * 32


def test_no_depth_and_no_model_is_refused_with_a_reason(rendered):
    fs, _ = rendered
    rec = camera_recording("alice", "c1", "q1", fs.rgb[:2], None)
    with pytest.raises(NoDepth, match="no recorded depth"):
        label_recording(rec)
    # A monocular model (here a stand-in that returns the true inverse depth) labels it instead.
    _, depth = rendered
    inv = {fs.rgb[i].tobytes(): 1.0 / depth[i] for i in range(2)}
    labels = label_recording(rec, monocular=lambda rgb: _nearest(inv, rgb))
    assert labels.meta["depth"] == "monocular" and len(labels) == 2
    assert miou(confusion(labels.mask, fs.gt[:2])) > 0.95


def _nearest(table: dict, rgb: np.ndarray) -> np.ndarray:
    # The frame went through JPEG: pick the stored frame it is closest to.
    keys = list(table)
    errs = [np.abs(np.frombuffer(k, np.uint8).astype(int) - rgb.reshape(-1)).mean() for k in keys]
    return table[keys[int(np.argmin(errs))]]


def test_a_recording_without_frames_is_an_error():
    from fleet.testing import synthetic_recording

    with pytest.raises(ValueError, match="not a decodable image"):
        label_recording(synthetic_recording("alice", "c1", "q1"))  # its frames are random bytes
