"""tests/robots: the firmware emulator's wrapper (tests/firmware/fw_emu.py) and the synthetic drives."""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
for p in (HERE, HERE.parent / "firmware"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))
