"""The real-robot adapter's options: a bad value is a usage error, and what it opens from them (a camera,
an operator script) is opened before any thread starts, so a failure is a message and exit 2, not a
traceback and an abort."""

import subprocess
import sys
from pathlib import Path

import pytest

from robots.real.adapter import parse_args

BASE = ["--port", "/dev/null", "--user", "alice", "--password-file", "/dev/null", "--site-id", "s"]


@pytest.mark.parametrize(("option", "said"), [
    (["--hz", "0"], "give a rate from 0.5 to 100"),
    (["--controller", "udp:127.0.0.1:abc"], "give udp:HOST:PORT"),
    (["--pose", "nonee"], "give udp:HOST:PORT, bus or none"),
    (["--goal", "3"], "is not X,Y in metres"),
])
def test_a_bad_option_is_a_usage_error(option: list[str], said: str, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        parse_args([*BASE, *option])
    assert e.value.code == 2 and said in capsys.readouterr().err


def test_good_options_parse() -> None:
    args = parse_args([*BASE, "--pose", "none", "--controller", "udp:0.0.0.0:7000", "--hz", "20"])
    assert (args.pose, args.controller, args.hz) == ("none", "udp:0.0.0.0:7000", 20.0)


def test_a_camera_that_does_not_open_is_a_message_and_exit_2(tmp_path: Path) -> None:
    (tmp_path / "op.json").write_text('[{"t": 0, "left": 0, "right": 0}]')
    (tmp_path / "pw").write_text("alice-password")
    argv = [sys.executable, "-m", "robots.real", *BASE[:4], "--password-file", str(tmp_path / "pw"), "--site-id",
            "s", "--pose", "none", "--operator", str(tmp_path / "op.json"), "--camera", str(tmp_path / "none.mp4")]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "cannot open camera" in done.stderr and "Traceback" not in done.stderr
