"""The real firmware binary, running in simavr, driven over its serial port.

Timing is judged on the firmware's own clock (the harness reports simulated
milliseconds), so a slow or loaded machine makes the tests slower, not flaky.
"""

from __future__ import annotations

import statistics
import time

import pytest
from fw_emu import Emulator, pair, wheel

FEATURES = "fRTR_TT:v:i:s:b:wf:wb:lf:lb:ls:t:u:e:m:"


def drive(state: dict[str, str]) -> tuple[float, float]:
    return pair(state["drive"])


def test_ready_at_power_on(make_emulator):
    # The host opens the port first, then the MCU powers up: "r" is the
    # first thing it says, and the motors come up stopped.
    emu = make_emulator("--halted")
    emu.ctl("run")
    assert emu.wait_line(lambda s: s != "") == "r"
    state = emu.state()
    assert drive(state) == (0, 0)
    assert state["brake"] == "0,0"


def test_ready_after_reset(robot: Emulator):
    # The fixture already saw "r" after a reset; every reset says it again.
    robot.send("c100,100\n")
    robot.wait_state(lambda s: drive(s) == (100, 100))
    robot.reboot()
    assert drive(robot.state()) == (0, 0)


def test_features(robot: Emulator):
    robot.send("f\n")
    assert robot.wait_line("f") == FEATURES


def test_control_moves_pwm_duty(robot: Emulator):
    robot.send("c120,-80\n")
    state = robot.wait_state(lambda s: drive(s) == (120, -80))
    # Forward: pin 2 carries the duty; backward: pin 1 (stock wiring).
    assert state["pwm"] == "0,120,80,0"
    robot.send("c-255,255\n")
    assert robot.wait_state(lambda s: s["pwm"] == "255,0,0,255")
    robot.send("c0,0\n")
    assert robot.wait_state(lambda s: s["pwm"] == "0,0,0,0")  # coast (stock default)
    robot.send("m1\nc0,0\n")
    assert robot.wait_state(lambda s: s["brake"] == "1,1")


def test_silence_past_heartbeat_stops_motors(robot: Emulator):
    robot.send("h300\nc100,100\n")
    robot.wait_state(lambda s: drive(s) == (100, 100))
    # Fed every 100 ms for a while: keeps driving.
    for _ in range(8):
        robot.send("h300\n")
        time.sleep(0.1)
    assert drive(robot.state()) == (100, 100)

    robot.clear_lines()
    before = robot.sim_ms()
    robot.send("h300\n")
    after = robot.sim_ms()
    running_at, stopped_at = before, None
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        st = robot.state()
        if drive(st) == (0, 0):
            stopped_at = float(st["ms"])
            break
        running_at = float(st["ms"])
        time.sleep(0.005)
    assert stopped_at is not None, "motors never stopped after the heartbeat lapsed"
    # The last heartbeat arrived no earlier than `before` (and, give or take
    # the pty's delivery delay, by `after`); the firmware must stop 300 ms
    # after it: never earlier, and not much later.
    assert stopped_at >= before + 300 - 3
    assert running_at <= after + 300 + 25
    assert robot.wait_line("ehb") == "ehb"
    # Refused until the next heartbeat...
    robot.send("c100,100\n")
    time.sleep(0.2)
    assert drive(robot.state()) == (0, 0)
    # ...then accepted again.
    robot.send("h300\nc90,90\n")
    robot.wait_state(lambda s: drive(s) == (90, 90))


def test_bump_is_reported_and_blocks_forward(robot: Emulator):
    robot.send("b400\nc150,150\n")
    robot.wait_state(lambda s: drive(s) == (150, 150))
    robot.clear_lines()
    robot.ctl("bump lf")
    assert robot.wait_line("b") == "blf"
    robot.wait_state(lambda s: s["brake"] == "1,1")
    robot.ctl("bump none")
    # Toward the obstacle: refused, the robot keeps braking.
    t_refused = robot.sim_ms()
    robot.send("c100,100\n")
    time.sleep(0.1)
    state = robot.state()
    if float(state["ms"]) - t_refused < 350:  # still inside the reset time
        assert state["brake"] == "1,1"
    # Away from it: allowed.
    robot.send("c-100,-100\n")
    robot.wait_state(lambda s: drive(s) == (-100, -100))
    # Once the reset time has passed, forward works again.
    assert robot.wait_line("ebr") == "ebr"
    robot.send("c100,100\n")
    robot.wait_state(lambda s: drive(s) == (100, 100))


def test_back_bump_blocks_backward(robot: Emulator):
    robot.send("b2000\n")
    robot.ctl("bump bb")
    assert robot.wait_line("b") == "bbb"
    robot.ctl("bump none")
    robot.send("c-100,-100\n")
    time.sleep(0.1)
    assert robot.state()["brake"] == "1,1"
    robot.send("c80,80\n")
    robot.wait_state(lambda s: drive(s) == (80, 80))


def median_wheel(robot: Emulator, count: int) -> tuple[float, float]:
    reports = [wheel(robot.wait_line("w")) for _ in range(count)]
    return statistics.median(r[0] for r in reports), statistics.median(r[1] for r in reports)


def test_wheel_rpm_follows_encoder_pulses(robot: Emulator):
    # The harness spins each wheel at 300 rpm * duty / 255.
    robot.send("s0\nv0\nw250\nc255,-128\n")
    robot.wait_state(lambda s: drive(s) == (255, -128))
    robot.clear_lines()
    robot.wait_line("w")  # the window that straddled the command
    left, right = median_wheel(robot, 5)
    assert left == pytest.approx(300.0, rel=0.05)
    assert right == pytest.approx(-300.0 * 128 / 255, rel=0.05)
    # Signed tick counts (extension) move the same way.
    t1 = pair(robot.wait_line("t")[1:])
    t2 = pair(robot.wait_line("t")[1:])
    assert t2[0] > t1[0]
    assert t2[1] < t1[1]

    # With the wheels forced to a fixed speed, the reports follow the pulses.
    robot.ctl("rpm 60 -60")
    robot.send("c50,-50\n")
    robot.clear_lines()
    robot.wait_line("w")
    robot.wait_line("w")
    left, right = median_wheel(robot, 4)
    assert left == pytest.approx(60.0, rel=0.15)  # 10 ticks per window, +-1
    assert right == pytest.approx(-60.0, rel=0.15)

    robot.ctl("rpm 0 0")
    robot.clear_lines()
    robot.wait_line("w")
    assert wheel(robot.wait_line("w")) == (0.0, 0.0)


def test_sonar_distance_and_forward_refusal(robot: Emulator):
    robot.send("s100\n")
    assert robot.wait_line("s") == "s300"  # no echo
    robot.ctl("sonar 8")
    robot.wait_line(lambda s: s == "s8")
    robot.clear_lines()
    robot.send("c100,100\n")
    assert robot.wait_line("eso") == "eso"
    assert drive(robot.state()) == (0, 0)
    # Turning away is still allowed.
    robot.send("c100,-100\n")
    robot.wait_state(lambda s: drive(s) == (100, -100))
    robot.ctl("sonar 60")
    robot.wait_line(lambda s: s == "s60")
    robot.send("c100,100\n")
    robot.wait_state(lambda s: drive(s) == (100, 100))
    # An obstacle that appears while driving forward stops the robot.
    robot.ctl("sonar 5")
    robot.wait_state(lambda s: drive(s) == (0, 0))


def test_battery_voltage_and_low_battery(robot: Emulator):
    robot.send("v100\n")
    assert robot.wait_line("vmin:") == "vmin:2.50"
    volts = float(robot.wait_line(lambda s: s[:1] == "v" and s[1:2].isdigit())[1:])
    assert volts == pytest.approx(12.0, abs=0.05)
    robot.ctl("battery 8.5")
    assert robot.wait_line("u") == "u1"
    volts = float(robot.wait_line(lambda s: s[:1] == "v" and s[1:2].isdigit() and float(s[1:]) < 9)[1:])
    assert volts == pytest.approx(8.5, abs=0.05)
    robot.ctl("battery 11.5")
    assert robot.wait_line("u0") == "u0"


def test_malformed_lines_are_ignored_and_robot_keeps_working(robot: Emulator):
    robot.send("s0\nv0\nw0\nc60,60\n")  # reports off: any output would be a reaction
    robot.wait_state(lambda s: drive(s) == (60, 60))
    robot.wait_line("vmax:")  # the answer to v0 (stock), the last thing expected
    robot.clear_lines()
    junk = [
        b"x100,100\n",
        b"c100\n",
        b"c100,100,100\n",
        b"c999,0\n",
        b"h0\n",
        b"i5,5\n",
        b"l1,2,3\n",
        b"c" + b"9" * 200 + b"\n",  # longer than the line buffer
        b"\x00\xff\x80garbage\n",
        b"c-200,-200",  # no newline...
    ]
    for chunk in junk:
        robot.send(chunk)
    time.sleep(0.3)  # ...and it goes stale
    assert drive(robot.state()) == (60, 60)
    assert robot.lines_for(0.2) == []
    robot.send("f\n")
    assert robot.wait_line("f") == FEATURES
    robot.send("c-40,40\n")
    robot.wait_state(lambda s: drive(s) == (-40, 40))


def test_lights_follow_commands(robot: Emulator):
    # the commands of one send are applied one after the other: wait for all of them, since a state
    # read between two of them (on a loaded machine) shows the first applied and the next not yet
    robot.send("l200,0\nny,1\nng,1\n")
    robot.wait_state(lambda s: s["front"] == "200,200" and s["status"].startswith("1,1"))
    robot.send("l0,255\nny,0\n")
    robot.wait_state(lambda s: s["rear"] == "1,1" and s["front"] == "0,0" and s["status"].startswith("0,"))


def test_fresh_start_without_reset(make_emulator):
    # The harness is usable without the reset dance too: the firmware boots
    # at once, and a host that opens the port later can talk to it.
    emu = make_emulator("--sonar", "42")
    emu.send("s100\n")
    assert emu.wait_line(lambda s: s == "s42") == "s42"


def test_serial_flood_does_not_reset_or_wedge(robot: Emulator):
    # 8 KB of random bytes (with some newlines) at full speed: the RX ring
    # overflows, lines get mangled, but nothing crashes, the watchdog does
    # not fire (no second "r") and the robot answers afterwards.
    import random

    rng = random.Random(1234)
    junk = bytes(rng.choice(b"chilsvwbnfm0123456789,-\n\r\x00\xff") for _ in range(8192))
    robot.clear_lines()
    robot.send(junk.replace(b"f", b"x"))  # keep features answers out of the junk
    robot.send("\n")
    time.sleep(1.5)  # the pty drains at 115200 baud: ~0.7 s for 8 KB
    robot.send("h60000\nc0,0\nf\n")
    seen: list[str] = []
    assert robot.wait_line(lambda s: seen.append(s) or s.startswith("fRTR_TT")) == FEATURES
    assert "r" not in seen
    robot.send("c70,-70\n")
    robot.wait_state(lambda s: drive(s) == (70, -70))


def test_the_harness_refuses_values_that_are_not_numbers(robot: Emulator):
    """`sonar abc` was 0 cm (blocking forward driving), `battery x` 0 V, without a word."""
    import subprocess

    from fw_emu import OBEMU

    for bad in ("sonar abc", "battery 12x", "rpm 10 x"):
        with pytest.raises(RuntimeError, match="give"):
            robot.ctl(bad)
    assert robot.ctl("sonar 40") == "ok sonar 40"
    done = subprocess.run([str(OBEMU), "--sonar", "abc", "firmware.elf"], capture_output=True, text=True, timeout=10)
    assert done.returncode == 2 and "--sonar abc: give 0-1000 (cm) or none" in done.stderr
