"""The bus config of sim workers: many sim robots of one worker share one session (a
robots.app.fleet_link.UserBus per worker per process), without Zenoh's shared-memory transport."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from bus.session import BusConfig


@dataclass
class SimBusConfig(BusConfig):
    """A sim worker's session: as a robot's, without Zenoh's shared-memory transport. Zenoh gives every session
    a 16 MiB pool in /dev/shm for messages over 3 KiB (the uploads), resident once used: 16 MiB per worker
    per process, which at 50 workers was most of the robots' memory, for no speed that 100 KB recordings
    over loopback TCP need."""

    shared_memory: bool = False

    def zenoh_config(self, persistent: bool = False) -> dict[str, Any]:
        cfg = super().zenoh_config(persistent)
        cfg.setdefault("transport", {})["shared_memory"] = {"enabled": self.shared_memory}
        return cfg
