"""Fixtures for the firmware emulator tests: build once, one emulator per test."""

from __future__ import annotations

import pytest
from fw_emu import Emulator, build, missing_tools


@pytest.fixture(scope="session")
def firmware_built():
    reason = missing_tools()
    if reason:
        pytest.skip(f"firmware emulator tests need the AVR toolchain and simavr: {reason}")
    build()


@pytest.fixture
def robot(firmware_built):
    """A freshly reset robot; default simulated hardware (no sonar echo, 12 V)."""
    emu = Emulator()
    try:
        emu.reboot()
        yield emu
    finally:
        emu.close()
