"""The serial codec (pure) and the link against the real firmware in the emulator, over a pty."""

from __future__ import annotations

import time

import pytest

from fleet.testing import wait_until
from robots.real import body as body_module
from robots.real import serial_link as sl
from robots.real.body import SerialBody

# ---- the codec ----


@pytest.mark.parametrize(("line", "reading"), [
    ("r", sl.Ready()),
    ("fRTR_TT:v:i:s:b:wf:wb:lf:lb:ls:t:u:e:m:", sl.Features("RTR_TT", (
        "v", "i", "s", "b", "wf", "wb", "lf", "lb", "ls", "t", "u", "e", "m"))),
    ("v11.98", sl.Voltage(11.98)),
    ("vlow:9.00", sl.VoltageLimit("low", 9.0)),
    ("w117.65,-58.82", sl.WheelRpm(117.65, -58.82)),
    ("t1520,-1498", sl.Ticks(1520, -1498)),
    ("s42", sl.Sonar(42.0)),
    ("s300", sl.Sonar(300.0)),
    ("blf", sl.Bump("lf")),
    ("b??", sl.Bump("??")),
    ("u1", sl.LowBattery(True)),
    ("ehb", sl.SafetyEvent("hb")),
    ("r\r", sl.Ready()),
])
def test_parse_each_report(line, reading):
    assert sl.parse_line(line) == reading


@pytest.mark.parametrize("line", ["", "x12", "w1,", "w1,2,3", "tA,B", "vx", "bzz", "u2", "rr", "s", "e"])
def test_parse_ignores_what_it_does_not_know(line):
    assert sl.parse_line(line) is None


def test_format_commands():
    assert sl.motor(300, -300) == "c255,-255\n"
    assert sl.motor(12, -7) == "c12,-7\n"
    assert sl.heartbeat(750) == "h750\n"
    assert sl.heartbeat(0) == "h1\n"
    assert sl.indicators(True, False) == "i1,0\n"
    assert sl.leds(300, 5) == "l255,5\n"
    assert sl.interval("w", 50) == "w50\n"
    assert sl.status_led("g", True) == "ng,1\n"
    assert sl.features() == "f\n"
    assert sl.brake_mode(True) == "m1\n"
    with pytest.raises(ValueError, match="use s, v, w or b"):
        sl.interval("x", 1)


# ---- against the firmware in the emulator ----


@pytest.fixture
def link(robot):
    lk = sl.SerialLink(str(robot.path)).start()
    yield lk
    lk.close()


def wait(pred, timeout=10.0, what="condition"):
    return wait_until(pred, timeout, what, interval=0.02)


def drive_for(link, left, right, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.drive(left, right)
        time.sleep(0.1)


def test_connect_reads_features_and_reports(link):
    assert link.wait_connected(10)
    st = link.state()
    assert st.features.body == "RTR_TT"
    assert {"t", "u", "e", "m"} <= set(st.features.features)
    wait(lambda: link.state().volts is not None and link.state().sonar_cm is not None, what="voltage and sonar")
    assert link.state().volts == pytest.approx(12.0, abs=0.2)
    assert link.state().sonar_cm == 300


def test_drive_turns_the_wheels_and_counts_ticks(link, robot):
    assert link.wait_connected(10)
    t0 = wait(lambda: link.state().ticks, what="tick report")
    drive_for(link, 200, 200, 1.5)
    st = link.state()
    assert st.rpm.left > 100 and st.rpm.right > 100
    assert st.ticks.left - t0.left > 20 and st.ticks.right - t0.right > 20
    assert robot.emu.state()["drive"] == "200,200"
    link.drive(0, 0)
    wait(lambda: robot.emu.state()["drive"] == "0,0", what="motors stopped")


def test_a_stalled_app_loop_lets_the_heartbeat_stop_the_motors(link, robot):
    assert link.wait_connected(10)
    drive_for(link, 150, 150, 0.5)
    assert robot.emu.state()["drive"] == "150,150"
    # No more drive() calls: the link stops beating and the firmware's heartbeat expires.
    wait(lambda: any(e.code == "hb" for e in link.state().events), timeout=5, what="ehb")
    assert robot.emu.state()["drive"] == "0,0"


def test_bump_is_reported(link, robot):
    assert link.wait_connected(10)
    drive_for(link, 150, 150, 0.3)
    robot.emu.ctl("bump lf")
    bumps = wait(link.take_bumps, what="bump report")
    assert bumps[0].code == "lf"
    robot.emu.ctl("bump none")


def test_pull_and_restore_the_cable(link, robot):
    assert link.wait_connected(10)
    n = link.state().reconnects
    drive_for(link, 150, 150, 0.3)
    robot.pull()
    wait(lambda: not link.state().connected, timeout=5, what="the link to notice the pulled cable")
    # The firmware stops on its own: nobody beats its heartbeat any more.
    wait(lambda: robot.emu.state()["drive"] == "0,0", timeout=5, what="motors stopped by the heartbeat")
    time.sleep(0.5)
    robot.plug()
    wait(lambda: link.state().connected and link.state().features is not None, timeout=10, what="reconnect")
    assert link.state().reconnects == n + 1
    drive_for(link, 120, 120, 0.5)
    assert robot.emu.state()["drive"] == "120,120"


class _QuietLink:
    """A link whose robot is connected and reports ticks only when told."""

    def __init__(self):
        self.st = sl.RobotState(connected=True, features=sl.Features("RTR_TT", ()))

    def tick(self, left: int) -> None:
        self.st.ticks, self.st.ticks_ns = sl.Ticks(left, left), time.monotonic_ns()

    def state(self) -> sl.RobotState:
        return self.st

    def take_bumps(self) -> list:
        return []


def test_the_body_says_when_the_odometry_goes_silent_and_comes_back(caplog):
    link = _QuietLink()
    body = SerialBody(link)  # type: ignore[arg-type]
    caplog.set_level("INFO", logger="robots.real.body")
    link.tick(0)
    body.read()
    link.tick(10)
    assert body.read().wheel_speeds is not None
    time.sleep(body_module.ODOMETRY_SILENCE_S + 0.1)
    assert body.read().wheel_speeds is None
    body.read()
    assert [r.message.split(" for ")[0] for r in caplog.records] == ["no wheel odometry from the robot"]
    link.tick(20)
    body.read()
    assert caplog.records[-1].message == "wheel odometry back"
