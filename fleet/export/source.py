"""Where exports read from: the gateway's accepted episodes and the recordings they name.

Offline (`OfflineSource`): the gateway's journal folded read only, and its blob store, straight from
the data folder; works whether or not the site runs. Over the bus (`BusSource`): the operator's
`episodes` command and `fleet/blob/<sha>`, for a site whose data folder is on another machine.
Either way each recording is checked against its sha256 before it is used.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol

import zenoh

from bus import client, keys
from bus.blobs import BlobStore, sha256
from bus.errors import FleetError
from fleet.replay import rebuild


class EpisodeSource(Protocol):
    def episodes(self, user: str = "") -> list[dict[str, Any]]:
        """The accepted episodes (the gateway's episode records), oldest first."""
        ...

    def recording(self, sha: str) -> bytes: ...


def _accepted(records: list[dict[str, Any]], user: str) -> list[dict[str, Any]]:
    return sorted((r for r in records if r["accepted"] and user in ("", r["user"])),
                  key=lambda r: (r["time_ns"], r["sha"]))


class OfflineSource:
    def __init__(self, data: Path):
        self.data = Path(data)
        journal = self.data / "gateway" / "journal"
        if not journal.is_dir():
            raise FleetError("not_found", f"no gateway journal under {journal}; pass the site's data folder "
                             "(--data, $FLEET_DATA), or --bus to ask a running site")
        self.state = rebuild("gateway", journal).state
        self.blobs = BlobStore(self.data / "gateway" / "blobs")

    def episodes(self, user: str = "") -> list[dict[str, Any]]:
        return _accepted([asdict(e) for e in self.state.episodes.values()], user)

    def recording(self, sha: str) -> bytes:
        return self.blobs.get(sha)  # checks the sha256


class BusSource:
    def __init__(self, session: zenoh.Session):
        self.session = session

    def episodes(self, user: str = "") -> list[dict[str, Any]]:
        return _accepted(client.gateway(self.session, "episodes", {"user": user}, timeout=10, retry_s=10), user)

    def recording(self, sha: str) -> bytes:
        data = client.fetch(self.session, keys.blob(sha), timeout=60)
        if sha256(data) != sha:
            raise FleetError("corrupt", f"blob {sha} arrived with another hash; export again, and if it "
                             "persists restore the blob on the gateway")
        return data


def recordings(source: EpisodeSource, episodes: list[dict[str, Any]]) -> Iterator[tuple[dict[str, Any], bytes]]:
    for ep in episodes:
        yield ep, source.recording(ep["sha"])
