"""The pose estimator: an EKF over a unicycle that fuses wheel odometry, the gyro and the visual pose.

State [x, y, theta, v, omega] in the visual tracker's floor frame. Wheel odometry and the gyro
measure (v, omega) directly, so they are linear updates and the filter weighs them by their noise:
on a skid-steered OpenBot the wheels slip in turns, so the gyro carries the heading and the wheels
the speed. The visual pose (ARCore or another VIO) corrects the drift when it is there; a pose whose
Mahalanobis distance exceeds the chi-square gate is an outlier and is dropped. While the visual pose
is missing the filter dead-reckons and its covariance grows; past `std_bound_m` the estimate is no
longer good enough to record, and the app ends the episode as tracking lost.

The simulated robots run the same estimator on the simulator's noisy tracking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from contracts.policy.geometry import OPENBOT, Body

_H_WHEELS = np.array([[0, 0, 0, 1, 0], [0, 0, 0, 0, 1]], dtype=float)
_H_GYRO = np.array([[0, 0, 0, 0, 1]], dtype=float)
_H_POSE = np.hstack([np.eye(3), np.zeros((3, 2))])


class _UnicycleFilter(ExtendedKalmanFilter):
    """filterpy's EKF with the exact unicycle motion (its default predict_x is linear, F x + B u)."""

    dt = 0.0

    def predict_x(self, u: object = 0) -> None:
        x, y, th, v, w = self.x
        self.x = np.array([x + v * math.cos(th) * self.dt, y + v * math.sin(th) * self.dt,
                           wrap(th + w * self.dt), v, w])


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _pose_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    r = z - hx
    r[2] = wrap(float(r[2]))
    return r


@dataclass(frozen=True)
class EkfNoise:
    """Standard deviations. The defaults fit an OpenBot with a phone: TT motors on 40-tick encoders,
    a phone gyro, ARCore poses (a few cm)."""

    accel: float = 1.0  # m/s^2: how fast v may change between steps
    angular_accel: float = 3.0  # rad/s^2
    slip: float = 0.1  # position noise per metre driven, per step (wheel slip and scale errors)
    wheel_v: float = 0.03  # m/s, the wheels' forward speed (tick quantisation included)
    wheel_omega: float = 0.3  # rad/s: skid-steering makes the wheels' turn rate poor
    gyro: float = 0.02  # rad/s
    pose_xy: float = 0.03  # m, the visual pose
    pose_theta: float = 0.03  # rad
    initial_xy: float = 0.05  # m, when started without a visual pose


@dataclass(frozen=True)
class Estimate:
    x: float
    y: float
    theta: float
    v: float
    omega: float
    position_std: float  # m: sqrt of the largest eigenvalue of the xy covariance
    covariance: tuple[float, ...]  # 3x3 of (x, y, theta), row-major
    source: str  # "visual" (a pose was fused in the last `visual_fresh_s`) or "ekf" (dead-reckoning)
    tracking_lost: bool


class PoseEKF:
    """Unicycle EKF. Each step: `step(dt, wheel speeds, gyro, visual pose)`, or the same by hand: the
    odometry and gyro of the interval just elapsed (`update_wheels`, `update_gyro`), then `predict(dt)`
    to move over that interval with those speeds, then `update_pose` with the pose at its end. Updating
    the speeds before moving matters: moving first would lag the turn rate by one step, and in a
    10 s dropout that lag alone drifts the heading by several degrees."""

    def __init__(self, body: Body = OPENBOT, noise: EkfNoise | None = None, std_bound_m: float = 0.5,
                 gate_probability: float = 0.999, visual_fresh_s: float = 0.5, relock_after: int = 20):
        """relock_after: that many consecutive rejected poses mean the tracker re-localised (its frame
        jumped) rather than a run of outliers; the filter then restarts from the visual pose."""
        self.body = body
        self.noise = noise or EkfNoise()
        self.std_bound_m = std_bound_m
        self.gate = float(chi2.ppf(gate_probability, 3))
        self.visual_fresh_s = visual_fresh_s
        self.relock_after = relock_after
        self.kf = _UnicycleFilter(dim_x=5, dim_z=3)
        self.reset()
        self.initialized = False  # not anchored yet: the first visual pose (or the first step) places it
        self.since_visual_s = math.inf
        self.rejected_in_row = 0
        self.rejected = 0
        self.accepted = 0

    # ---- set-up ----
    def reset(self, x: float = 0.0, y: float = 0.0, theta: float = 0.0, xy_std: float | None = None,
              theta_std: float | None = None) -> None:
        n = self.noise
        self.kf.x = np.array([x, y, theta, 0.0, 0.0], dtype=float)
        sxy = n.initial_xy if xy_std is None else xy_std
        sth = n.pose_theta if theta_std is None else theta_std
        self.kf.P = np.diag([sxy**2, sxy**2, sth**2, 0.05**2, 0.05**2])
        self.initialized = True
        self.rejected_in_row = 0

    # ---- the model ----
    def predict(self, dt: float) -> None:
        if not self.initialized:
            self.reset()
        th, v = float(self.kf.x[2]), float(self.kf.x[3])
        c, s = math.cos(th), math.sin(th)
        F = np.eye(5)
        F[0, 2], F[0, 3] = -v * s * dt, c * dt
        F[1, 2], F[1, 3] = v * c * dt, s * dt
        F[2, 4] = dt
        n = self.noise
        slip = (n.slip * abs(v) * dt) ** 2
        self.kf.F = F  # the Jacobian, for the covariance; the state moves exactly (predict_x)
        self.kf.Q = np.diag([slip, slip, 0.0, (n.accel * dt) ** 2, (n.angular_accel * dt) ** 2])
        self.kf.dt = dt
        self.kf.predict()
        self.since_visual_s += dt

    def update_wheels(self, v_left: float, v_right: float) -> None:
        """Wheel surface speeds in m/s (from tick deltas or rpm)."""
        v, w = self.body.wheels_to_twist(v_left, v_right)
        n = self.noise
        self.kf.update(np.array([v, w]), lambda _x: _H_WHEELS, lambda x: _H_WHEELS @ x,
                       R=np.diag([n.wheel_v**2, n.wheel_omega**2]))

    def update_gyro(self, omega: float) -> None:
        """Yaw rate (rad/s, positive left) from the phone's or the robot's gyro."""
        self.kf.update(np.array([omega]), lambda _x: _H_GYRO, lambda x: _H_GYRO @ x,
                       R=np.array([[self.noise.gyro**2]]))

    def update_pose(self, x: float, y: float, theta: float) -> bool:
        """The visual pose; False when the gate rejects it as an outlier."""
        z = np.array([x, y, theta], dtype=float)
        n = self.noise
        R = np.diag([n.pose_xy**2, n.pose_xy**2, n.pose_theta**2])
        if not self.initialized:
            self.reset(x, y, theta, n.pose_xy, n.pose_theta)
        r = _pose_residual(z, _H_POSE @ self.kf.x)
        S = _H_POSE @ self.kf.P @ _H_POSE.T + R
        d2 = float(r @ np.linalg.solve(S, r))
        if d2 > self.gate:
            self.rejected += 1
            self.rejected_in_row += 1
            if self.rejected_in_row >= self.relock_after:
                self.reset(x, y, theta, n.pose_xy, n.pose_theta)
                self.since_visual_s = 0.0
            return False
        self.kf.update(z, lambda _x: _H_POSE, lambda s: _H_POSE @ s, R=R, residual=_pose_residual)
        self.kf.x[2] = wrap(float(self.kf.x[2]))
        self.rejected_in_row = 0
        self.accepted += 1
        self.since_visual_s = 0.0
        return True

    def step(self, dt: float, wheel_speeds: tuple[float, float] | None = None, gyro: float | None = None,
             pose: tuple[float, float, float] | None = None) -> bool | None:
        """One step; returns whether the visual pose was accepted (None: there was none)."""
        if not self.initialized and pose is not None:
            return self.update_pose(*pose)
        if wheel_speeds is not None:
            self.update_wheels(*wheel_speeds)
        if gyro is not None:
            self.update_gyro(gyro)
        self.predict(dt)
        return None if pose is None else self.update_pose(*pose)

    # ---- what the app reads ----
    @property
    def position_std(self) -> float:
        return math.sqrt(max(0.0, float(np.linalg.eigvalsh(self.kf.P[:2, :2]).max())))

    @property
    def tracking_lost(self) -> bool:
        return self.position_std > self.std_bound_m

    def estimate(self) -> Estimate:
        x, y, th, v, w = (float(a) for a in self.kf.x)
        cov = tuple(float(a) for a in self.kf.P[:3, :3].ravel())
        source = "visual" if self.since_visual_s <= self.visual_fresh_s else "ekf"
        return Estimate(x, y, th, v, w, self.position_std, cov, source, self.tracking_lost)
