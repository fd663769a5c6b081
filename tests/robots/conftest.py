"""tests/robots: the firmware emulator's wrapper (tests/firmware/fw_emu.py), the synthetic drives, and
the robot on a serial cable: the firmware in the emulator behind a pseudo-terminal (cable.py)."""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
for p in (HERE, HERE.parent / "firmware"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import pytest  # noqa: E402  (after the paths above)
from cable import CabledRobot  # noqa: E402
from fw_emu import build_or_skip  # noqa: E402


@pytest.fixture(scope="session")
def firmware():
    build_or_skip()


@pytest.fixture
def robot(firmware, tmp_path):
    """The firmware in the emulator on a cable (no sonar echo, 12 V battery)."""
    r = CabledRobot(tmp_path / "ttyROBOT", "--sonar", "none", "--battery", "12.0")
    yield r
    r.close()
