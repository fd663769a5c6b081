"""Fixtures for the firmware emulator tests: build once, one emulator per test."""

from __future__ import annotations

import pytest
from fw_emu import Emulator, build_or_skip


@pytest.fixture(scope="session")
def firmware_built():
    build_or_skip()


@pytest.fixture
def make_emulator(firmware_built):
    """Start emulators with harness flags; all are torn down after the test."""
    started: list[Emulator] = []

    def start(*args: str) -> Emulator:
        emu = Emulator(*args)
        started.append(emu)
        return emu

    yield start
    for emu in started:
        emu.close()


@pytest.fixture
def robot(make_emulator):
    """A freshly reset robot; default simulated hardware (no sonar echo, 12 V)."""
    emu = make_emulator()
    emu.reboot()
    return emu
