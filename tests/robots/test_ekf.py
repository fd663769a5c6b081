"""The EKF on seeded synthetic drives (deterministic): dropout bridging, outlier gating, covariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic import dead_reckon, drive

from robots.app.ekf import PoseEKF


def run(d, use_gyro: bool = True, ekf: PoseEKF | None = None):
    ekf = ekf or PoseEKF(std_bound_m=10.0)
    est, std, accepted = [], [], []
    for i in range(len(d.t)):
        ok = ekf.step(d.dt, tuple(d.wheel_speeds[i]), float(d.gyro[i]) if use_gyro else None, d.visual[i]) \
            if i else ekf.update_pose(*d.visual[i])
        accepted.append(ok if d.visual[i] is not None else None)
        e = ekf.estimate()
        est.append((e.x, e.y, e.theta))
        std.append(e.position_std)
    return np.array(est), np.array(std), accepted, ekf


def loss_window(d):
    lost = [i for i, p in enumerate(d.visual) if p is None]
    return lost[0], lost[-1]


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_ten_second_loss_bridged_within_five_percent_and_better_than_odometry(seed):
    d = drive(seed)
    est, _, _, _ = run(d)
    a, b = loss_window(d)
    driven = float(np.sum(np.linalg.norm(np.diff(d.truth[a - 1:b + 1, :2], axis=0), axis=1)))
    err = float(np.linalg.norm(est[b, :2] - d.truth[b, :2]))
    # Odometry alone over the same dropout, from the same estimate at its start.
    odo = dead_reckon(tuple(est[a - 1]), d.wheel_speeds[a:b + 1], d.dt)
    odo_err = float(np.linalg.norm(odo[-1, :2] - d.truth[b, :2]))
    # Odometry alone for the whole drive (no visual pose at all).
    odo_all = dead_reckon(tuple(d.truth[0]), d.wheel_speeds[1:b + 1], d.dt)
    odo_all_err = float(np.linalg.norm(odo_all[-1, :2] - d.truth[b, :2]))
    print(f"seed {seed}: driven {driven:.2f} m in the loss, EKF error {err:.3f} m ({100 * err / driven:.1f} %), "
          f"odometry alone over the loss {odo_err:.3f} m ({100 * odo_err / driven:.1f} %), "
          f"odometry alone from the start {odo_all_err:.3f} m")
    assert driven > 2.5
    assert err <= 0.05 * driven
    assert err < odo_err
    assert err < odo_all_err


def test_outlier_jumps_are_rejected_and_good_poses_accepted():
    d = drive(0)
    est, _, accepted, _ekf = run(d)
    assert d.outliers
    assert all(accepted[i] is False for i in d.outliers)
    good = [ok for i, ok in enumerate(accepted) if ok is not None and i not in d.outliers]
    assert sum(good) / len(good) > 0.98
    # The estimate never follows a jump.
    for i in d.outliers:
        assert np.linalg.norm(est[i, :2] - d.truth[i, :2]) < 0.1


def test_outlier_would_drag_the_estimate_without_the_gate():
    d = drive(0)
    gated, _, _, _ = run(d)
    ungated = PoseEKF(std_bound_m=10.0)
    ungated.gate = math.inf
    est, _, _, _ = run(d, ekf=ungated)
    i = d.outliers[0]
    assert np.linalg.norm(est[i, :2] - d.truth[i, :2]) > 3 * np.linalg.norm(gated[i, :2] - d.truth[i, :2])


def test_covariance_grows_during_the_loss_and_shrinks_after():
    d = drive(0)
    _, std, _, _ = run(d)
    a, b = loss_window(d)
    during = std[a:b + 1]
    assert np.all(np.diff(during) > 0), "the position std grows at every step of the dropout"
    assert during[-1] > 3 * std[a - 1]
    assert std[b + 5] < 0.3 * during[-1]
    assert std[-1] < 0.05


def test_tracking_lost_past_the_bound_and_source_reported():
    d = drive(0, loss=(20.0, 60.0))
    ekf = PoseEKF(std_bound_m=0.15)
    lost_at = None
    sources = set()
    for i in range(len(d.t)):
        ekf.step(d.dt, tuple(d.wheel_speeds[i]), float(d.gyro[i]), d.visual[i])
        e = ekf.estimate()
        sources.add(e.source)
        if e.tracking_lost and lost_at is None:
            lost_at = d.t[i]
    assert sources == {"visual", "ekf"}
    assert lost_at is not None and 20.0 < lost_at < 60.0


def test_without_the_gyro_the_heading_drifts_more():
    d = drive(0)
    with_gyro, _, _, _ = run(d)
    without, _, _, _ = run(d, use_gyro=False)
    _, b = loss_window(d)
    assert np.linalg.norm(with_gyro[b, :2] - d.truth[b, :2]) < np.linalg.norm(without[b, :2] - d.truth[b, :2])


def test_relocalisation_restarts_from_the_visual_pose():
    ekf = PoseEKF()
    ekf.update_pose(0.0, 0.0, 0.0)
    for _ in range(ekf.relock_after):
        ekf.predict(0.1)
        ekf.update_pose(5.0, 5.0, 0.0)  # the tracker's frame jumped and stays there
    e = ekf.estimate()
    assert (e.x, e.y) == pytest.approx((5.0, 5.0), abs=0.01)
