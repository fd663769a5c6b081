"""The fleet's motors from its recordings: the gain ratio of a simulated robot's wheels, the wheel scale
that evens them out, and that scale as the last stage of the policy's ONNX graph."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from contracts import motors as M
from contracts.policy.worlds import WorldPlan
from robots.app.policy import PolicyRunner
from robots.sim.drive import SimDrive
from services.learner import calibration as C
from services.learner.export import OnnxPolicy
from sim.gaps import Gaps

POLICY = Path(__file__).resolve().parents[2] / "services" / "learner" / "pretrained" / "policy.onnx"


def motor(controls: np.ndarray, gain: tuple[float, float], taps: tuple[float, ...], seed: int = 0) -> np.ndarray:
    """Wheel readings of motors of `gain` whose response to a command is spread over the next steps (`taps`,
    summing to 1: the delay and lag), with some noise."""
    rpm = np.zeros_like(controls)
    for lag, w in enumerate(taps, start=1):
        rpm[lag:] += w * controls[:-lag] * np.asarray(gain) * 200.0
    return rpm + np.random.default_rng(seed).normal(0, 1.0, rpm.shape)


def test_the_gain_ratio_is_the_motors_whatever_the_delay() -> None:
    rng = np.random.default_rng(0)
    controls = np.clip(0.6 + 0.3 * rng.standard_normal((120, 2)).cumsum(0) / 10, -1, 1)
    for taps in ((1.0,), (0.5, 0.5), (0.2, 0.6, 0.2)):
        assert C.ratio_of(controls, motor(controls, (0.8, 1.0), taps)) == pytest.approx(0.8, abs=0.01)
    assert C.ratio_of(controls, motor(controls, (1.0, 0.9), (0.5, 0.5))) == pytest.approx(1 / 0.9, abs=0.01)


def test_an_episode_that_says_nothing_gives_no_ratio() -> None:
    rng = np.random.default_rng(1)
    controls = np.clip(0.6 + 0.1 * rng.standard_normal((120, 2)), -1, 1)
    assert C.ratio_of(controls[:15], motor(controls[:15], (0.8, 1.0), (1.0,))) is None  # too short
    assert C.ratio_of(controls, np.zeros_like(controls)) is None  # stalled: the wheels never turned
    assert C.ratio_of(controls, rng.normal(0, 100, controls.shape)) is None  # readings unlike a motor's
    idle = np.full_like(controls, np.nan)  # steps that drove nothing are not pairs
    idle[:10] = controls[:10]
    assert C.ratio_of(idle, motor(np.nan_to_num(idle), (0.8, 1.0), (1.0,))) is None


def test_a_simulated_robots_recordings_measure_its_weak_left_motor() -> None:
    # FIELD_GAPS without its noise: a weak left motor (80%) and 150 ms of actuation delay
    plan = WorldPlan(gaps=Gaps(wheel_gain=(0.8, 1.0), delay_s=0.15, dead_band=0.04))
    d = SimDrive("alice", "alice-r0", 0, seed=2, max_duration_s=60, plan=plan)
    runner = PolicyRunner(POLICY)
    ratios = []
    for i in range(4):
        assert d.begin("req", f"alice/c{i}", "control-v1", "drive to the goal", lambda: True, runner) == []
        while d.step():
            pass
        ratios.append(C.recording_ratio(d.review()))
    measured = [r for r in ratios if r is not None]
    assert len(measured) >= 3, ratios
    assert np.median(measured) == pytest.approx(0.8, abs=0.03)


def test_the_fleet_ratio_waits_for_enough_episodes_and_the_scale_never_boosts() -> None:
    assert M.fleet_ratio([]) is None and M.fleet_ratio([0.8] * 9, at_least=10) is None
    assert M.fleet_ratio([0.8] * 9 + [5.0, 0.1, 0.79], at_least=10) == pytest.approx(0.8)  # robust to outliers
    assert C.wheel_scale(0.8) == (1.0, 0.8)
    assert C.wheel_scale(1.25) == pytest.approx((0.8, 1.0))
    with pytest.raises(ValueError, match="positive"):
        C.wheel_scale(0.0)


def test_a_calibrated_model_scales_its_wheels_and_recalibrating_replaces_the_scale(tmp_path: Path) -> None:
    model = POLICY.read_bytes()
    assert C.scale_of(model) == (1.0, 1.0)
    obs = np.random.default_rng(2).uniform(0, 1, (32, OnnxPolicy(POLICY).spec.dim)).astype(np.float32)
    plain = OnnxPolicy(POLICY)(obs)
    once = C.calibrated(model, (1.0, 0.8))
    twice = C.calibrated(once, (0.9, 1.0))
    for data, scale in ((once, (1.0, 0.8)), (twice, (0.9, 1.0))):
        path = tmp_path / "p.onnx"
        path.write_bytes(data)
        np.testing.assert_allclose(OnnxPolicy(path)(obs), plain * np.asarray(scale, np.float32), atol=1e-6)
        assert C.scale_of(data) == pytest.approx(scale)
        assert OnnxPolicy(path).spec == OnnxPolicy(POLICY).spec  # the rest of the metadata is kept


def test_a_robot_off_the_fleets_ratio_is_told_to_check_its_motors_once_it_measured_enough():
    n = M.MIN_ROBOT_EPISODES
    assert M.against_fleet(0.8, n, 0.8) == (0.0, False)
    off, check = M.against_fleet(0.6, n, 0.8)
    assert off == pytest.approx(-0.25) and check
    assert M.against_fleet(0.6, n - 1, 0.8)[1] is False  # too few episodes to blame the robot
    assert M.against_fleet(0.8 * (1 + M.OFF_FLEET) - 1e-6, n, 0.8)[1] is False  # within the build's spread
    assert M.against_fleet(None, n, 0.8) == (None, False) and M.against_fleet(0.6, n, None) == (None, False)
