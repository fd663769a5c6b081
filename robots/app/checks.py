"""The checks before a recording (the paper's app): robot connected, network, controller, batteries."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

ROBOT_MIN_VOLTS = 9.5  # the firmware calls 9.0 V low (u1); start a recording with some margin above it
ROBOT_NO_BATTERY_VOLTS = 2.5  # below: USB power only (firmware vmin), the motors cannot run
PHONE_MIN_PERCENT = 20.0


@dataclass(frozen=True)
class CheckInputs:
    robot_connected: bool
    robot_volts: float | None
    robot_low_battery: bool
    network_ok: bool  # the gateway answered this user
    controller_alive: bool
    companion_battery_percent: float | None  # None: on mains power or no battery (a laptop, a desk)


@dataclass(frozen=True)
class CheckResult:
    name: str
    ok: bool
    message: str


def run_checks(c: CheckInputs) -> list[CheckResult]:
    v = c.robot_volts
    results = [
        CheckResult("robot", c.robot_connected, "robot connected" if c.robot_connected else
                    "the robot does not answer on its serial port: plug in the cable and switch it on"),
        CheckResult("network", c.network_ok, "gateway reachable" if c.network_ok else
                    "the gateway does not answer: check the network and the site address"),
        CheckResult("controller", c.controller_alive, "controller connected" if c.controller_alive else
                    "the remote control is not connected: pair it and press a button"),
    ]
    if v is None:
        results.append(CheckResult("robot_battery", False, "no battery voltage from the robot yet; wait a second"))
    elif v < ROBOT_NO_BATTERY_VOLTS:
        results.append(CheckResult("robot_battery", False, f"{v:.2f} V: the robot runs on USB power; "
                                   "insert a charged battery"))
    elif c.robot_low_battery or v < ROBOT_MIN_VOLTS:
        results.append(CheckResult("robot_battery", False, f"robot battery at {v:.2f} V; charge it "
                                   f"(at least {ROBOT_MIN_VOLTS} V)"))
    else:
        results.append(CheckResult("robot_battery", True, f"robot battery {v:.2f} V"))
    p = c.companion_battery_percent
    ok = p is None or p >= PHONE_MIN_PERCENT
    msg = "on mains power" if p is None else f"phone battery {p:.0f} %"
    results.append(CheckResult("phone_battery", ok, msg if ok else f"{msg}; charge it to {PHONE_MIN_PERCENT:.0f} %"))
    return results


def failed(results: list[CheckResult]) -> tuple[str, ...]:
    return tuple(r.name for r in results if not r.ok)


def companion_battery_percent(root: Path = Path("/sys/class/power_supply")) -> float | None:
    """This computer's battery charge (Linux sysfs), or None when it has none or is charging."""
    for supply in sorted(root.glob("*")) if root.exists() else []:
        try:
            if (supply / "type").read_text().strip() != "Battery":
                continue
            if (supply / "status").read_text().strip() in ("Charging", "Full"):
                return None
            return float((supply / "capacity").read_text())
        except (OSError, ValueError):
            continue
    return None
