"""Small OpenBot app recordings in the app's own layout, for the importer's tests.

The headers and columns are SensorService.java's (android/robot/src/main/java/org/openbot/logging/),
the first app's vehicleLog.txt is android/app/src/main/java/org/openbot/SensorService.java's at the
repository's first commit, and the frame names are LoggerFragment.processFrame's; times are the
phone's boot clock in ns, as the app writes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

BOOT_NS = 5_000_000_000_000  # the phone has been up 5000 s when logging starts
S = 1_000_000_000
WHEEL_RADIUS = 0.033  # sim/robot/openbot's, as the importer's EKF reads it
V1_TICKS_PER_REV = 20

# The phone on the robot: the device axes (x, y, z) as columns in the robot's frame (x forward, y left,
# z up). Landscape with the phone's x up; or turned over (x down), as a phone may sit in the mount.
LANDSCAPE = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
LANDSCAPE_TURNED = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Truth:
    """What a sample drove: the control it logged, its speed and turn rate, the frames it listed."""

    folder: Path
    frame_times: list[int]  # boot ns of the frames in rgbFrames.txt (the first one precedes the first control)
    ctrl: tuple[int, int]
    speed: float  # m/s
    turn: float  # rad/s
    drive_from_ns: int
    logging_from_ns: int  # the first line of any log: the time the folder's name says

    def pose_at(self, t_ns: int) -> tuple[float, float, float]:
        """The robot's pose at a time, in the frame it had at `drive_from_ns`."""
        dt = max(0.0, (t_ns - self.drive_from_ns) / S)
        if abs(self.turn) < 1e-9:
            return self.speed * dt, 0.0, 0.0
        r, th = self.speed / self.turn, self.turn * dt
        return r * math.sin(th), r * (1 - math.cos(th)), th


def _log(path: Path, header: str, rows: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([header, *rows]) + "\n")


def _jpeg(path: Path, i: int, size: tuple[int, int]) -> None:
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    img[h // 2:] = (60, 90, 120)  # a floor
    cv2.putText(img, str(i), (2, h // 2 - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)


def _quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """A rotation matrix -> quaternion (x, y, z, w)."""
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    return x, y, z, w


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rpm(v: float) -> float:
    return v / (2 * math.pi * WHEEL_RADIUS) * 60


def modern(folder: Path, frames: int = 12, period_s: float = 0.3, ctrl: tuple[int, int] = (192, 192),
           rpm: float = 250.0) -> Truth:
    """A recording of today's app with the Vehicle, accelerometer, gyroscope and magnetic logs on:
    the robot drives straight, the phone in landscape; `<frame>_preview.jpeg` and `_crop.jpeg` frames."""
    sd, t0 = folder / "sensor_data", BOOT_NS
    drive_ns = t0 + S * 6 // 10
    times = [t0 + S * 2 // 10] + [t0 + S * 7 // 10 + int(i * period_s * S) for i in range(frames)]
    end = times[-1] + S // 10
    _log(sd / "rgbFrames.txt", "timestamp[ns],frame", [f"{t},{i + 1}" for i, t in enumerate(times)])
    for i in range(len(times)):
        _jpeg(folder / "images" / f"{i + 1}_preview.jpeg", i + 1, (64, 48))
        _jpeg(folder / "images" / f"{i + 1}_crop.jpeg", i + 1, (32, 12))
    _log(sd / "inferenceTime.txt", "frame, inferenceTime [ns]", [])
    # The app logs the current control 500 ms after logging starts, then each change.
    _log(sd / "ctrlLog.txt", "timestamp[ns],leftCtrl,rightCtrl",
         [f"{t0 + S // 2},0,0", f"{drive_ns},{ctrl[0]},{ctrl[1]}"])
    _log(sd / "indicatorLog.txt", "timestamp[ns],signal", [f"{t0 + S // 2},0"])
    ticks = range(t0 + S // 10, end, S // 10)
    _log(sd / "wheelsLog.txt", "timestamp[ns],leftWheel,rightWheel",
         [f"{t},{rpm if t >= drive_ns else 0.0},{rpm if t >= drive_ns else 0.0}" for t in ticks])
    _log(sd / "sonarLog.txt", "timestamp[ns],distance[cm]", [f"{t},{150 - i}" for i, t in enumerate(ticks)])
    _log(sd / "voltageLog.txt", "timestamp[ns],batteryVoltage", [f"{t},11.8" for t in ticks[::5]])
    _log(sd / "bumperLog.txt", "timestamp[ns],bumper", [f"{times[min(5, frames)] - S // 20},lf"])
    imu = range(t0, end, S // 50)
    up = LANDSCAPE.T @ np.array([0.0, 0.0, 9.81])  # gravity's reaction, in the phone's frame
    _log(sd / "accelerometerLog.txt", "timestamp[ns],x[m/s^2],y[m/s^2],z[m/s^2]",
         [f"{t},{up[0]},{up[1]},{up[2]}" for t in imu])
    _log(sd / "gyroscopeLog.txt", "timestamp[ns],x[rad/s],y[rad/s],z[rad/s]", [f"{t},0.0,0.0,0.0" for t in imu])
    _log(sd / "magneticLog.txt", "timestamp[ns],x[uT],y[uT],z[uT]", [f"{t},20.0,-5.0,40.0" for t in imu[::10]])
    _log(sd / "gpsLog.txt", "timestamp[ns],latitude,longitude,altitude[m],bearing,speed[m/s]", [])
    return Truth(folder, times, ctrl, rpm / 60 * 2 * math.pi * WHEEL_RADIUS, 0.0, drive_ns, t0)


def first_app(folder: Path, frames: int = 12, period_s: float = 0.3, speed: float = 0.8, turn: float = 0.2,
              ctrl: tuple[int, int] = (180, 200)) -> Truth:
    """A recording of the first app (vehicleLog.txt: voltage, ticks since the last report, sonar),
    with the phone's 6-DoF pose (poseLog.txt) and gravity, the phone turned over in its mount, the
    robot on an arc; only `<frame>_crop.jpeg` frames (the app's training-data box alone ticked)."""
    sd, t0 = folder / "sensor_data", BOOT_NS + 100 * S
    drive_ns = t0 + S * 6 // 10
    times = [t0 + S * 2 // 10] + [t0 + S * 7 // 10 + int(i * period_s * S) for i in range(frames)]
    end = times[-1] + S // 10
    truth = Truth(folder, times, ctrl, speed, turn, drive_ns, t0)
    _log(sd / "rgbFrames.txt", "timestamp[ns],frame", [f"{t},{i + 1}" for i, t in enumerate(times)])
    for i in range(len(times)):
        _jpeg(folder / "images" / f"{i + 1}_crop.jpeg", i + 1, (32, 12))
    _log(sd / "ctrlLog.txt", "timestamp[ns],leftCtrl,rightCtrl",
         [f"{t0 + S // 2},0,0", f"{drive_ns},{ctrl[0]},{ctrl[1]}"])
    _log(sd / "indicatorLog.txt", "timestamp[ns],signal", [f"{t0 + S // 2},0"])
    v_l, v_r = speed - turn * 0.0725, speed + turn * 0.0725
    rows = []
    for t in range(t0 + S, end + S, S):  # sendVehicleData: every second, the ticks since the last
        moving = max(0.0, min(1.0, (t - drive_ns) / S))
        left = round(_rpm(v_l) / 60 * V1_TICKS_PER_REV * moving)
        right = round(_rpm(v_r) / 60 * V1_TICKS_PER_REV * moving)
        rows.append(f"{t},11.52,{left},{right},{120}")
    _log(sd / "vehicleLog.txt", "timestamp[ns],batteryVoltage,leftWheel,rightWheel,obstacle", rows)
    mount = LANDSCAPE_TURNED
    g = mount.T @ np.array([0.0, 0.0, 9.81])
    _log(sd / "gravityLog.txt", "timestamp[ns],x[m/s^2],y[m/s^2],z[m/s^2]",
         [f"{t},{g[0]},{g[1]},{g[2]}" for t in range(t0, end, S // 50)])
    # The phone's world frame is its own: turned and shifted from where the robot starts.
    world = _rz(0.7)
    pose_rows = []
    for k, t in enumerate(range(t0, end, S // 20)):
        x, y, yaw = truth.pose_at(t)
        r = world @ _rz(yaw) @ mount
        p = world @ np.array([x, y, 0.0]) + np.array([1.5, -0.3, 0.2])
        q = _quat(r)
        pose_rows.append(",".join(str(v) for v in (t, *q, *p, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, k)))
    _log(sd / "poseLog.txt", "timestamp[ns],x,y,z,w,x,y,z,dx,dy,dz,dw,dx,dy,dz,id", pose_rows)
    return truth


def dataset(root: Path) -> tuple[Path, list[Truth]]:
    """OpenBot's trainer's layout (policy/README.md): dataset/train_data/<session>/<recording>/."""
    session = root / "dataset" / "train_data" / "my_openbot_1"
    return root / "dataset", [modern(session / "20240305_141500"), first_app(session / "20240305_142010")]
