"""The event journal of one stream: MCAP segments of msgpack events, durable before acknowledged.

Layout: `<dir>/<n:08d>.mcap`, one segment per writer start (and per `segment_bytes`). Events are
written unchunked, so each `append` is a run of complete MCAP Message records followed by
flush + fsync. After a crash the newest segment lacks its footer and may end in a torn record;
`Journal.open` keeps every complete record, rewrites the segment as a finished MCAP file and
starts a new one. Only events whose `append` had not returned can be lost, and those were never
acknowledged.
"""

from __future__ import annotations

import itertools
import os
import struct
from collections.abc import Iterator
from pathlib import Path

from mcap.writer import CompressionType, Writer

from bus import codec
from bus.envelope import Event

MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_MESSAGE = 0x02, 0x05
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
SCHEMA_NAME = "fleet.Event"
ENCODING = "msgpack"


class JournalCorrupt(Exception):
    pass


def scan(data: bytes | memoryview) -> tuple[list[bytes], bool]:
    """Message payloads of one MCAP segment, and whether it ended with a footer (was finished).

    Stops at the first incomplete record, which only a crash can leave.
    """
    if bytes(data[:8]) != MAGIC:
        return [], False
    out: list[bytes] = []
    pos, n = 8, len(data)
    while pos + 9 <= n:
        op = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        end = pos + 9 + length
        if op == 0 or end > n:
            break
        if op == OP_MESSAGE:
            out.append(bytes(data[pos + 9 + _MSG_HEAD.size : end]))
        elif op == OP_FOOTER:
            return out, True
        pos = end
    return out, False


def _decode(raw: bytes) -> Event:
    # Journal records were validated when written; only their envelope shape is trusted here.
    return Event(**codec.unpack(raw, max_bytes=1 << 30))


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class _Segment:
    def __init__(self, path: Path, stream: str):
        self.path = path
        self.file = open(path, "wb")  # noqa: SIM115 - the segment owns the file until close()
        self.writer = Writer(self.file, use_chunking=False, compression=CompressionType.NONE)
        self.writer.start(profile="", library="openbot-fleet")
        schema = self.writer.register_schema(SCHEMA_NAME, "msgpack", b"")
        self.channel = self.writer.register_channel(f"/{stream}", ENCODING, schema)
        self.sync()
        _fsync_dir(path.parent)

    def write(self, ev: Event, raw: bytes) -> None:
        self.writer.add_message(self.channel, ev.time_ns, raw, ev.time_ns, ev.seq & 0xFFFFFFFF)

    def sync(self) -> None:
        self.file.flush()
        os.fsync(self.file.fileno())

    def size(self) -> int:
        return self.file.tell()

    def close(self) -> None:
        self.writer.finish()
        self.sync()
        self.file.close()


class Journal:
    """Append-only, gapless journal of one stream; the one writer owns it."""

    def __init__(self, directory: Path, stream: str, segment_bytes: int = 256 << 20):
        self.dir = Path(directory)
        self.stream = stream
        self.segment_bytes = segment_bytes
        self.last_seq = 0
        self.repaired: list[str] = []
        self._segment: _Segment | None = None

    @classmethod
    def open(cls, directory: Path | str, stream: str, segment_bytes: int = 256 << 20) -> Journal:
        j = cls(Path(directory), stream, segment_bytes)
        j.dir.mkdir(parents=True, exist_ok=True)
        for path in j.segments():
            payloads, finished = scan(path.read_bytes())
            if finished:
                # Written and closed by a clean writer: check its ends follow on, skip the middle.
                if payloads:
                    first, last = _decode(payloads[0]), _decode(payloads[-1])
                    if first.seq != j.last_seq + 1 or last.seq != first.seq + len(payloads) - 1:
                        raise JournalCorrupt(
                            f"{path}: holds seq {first.seq}..{last.seq} after {j.last_seq}; "
                            "restore the journal from a backup"
                        )
                    j.last_seq = last.seq
                continue
            events = j._recover(path, payloads)
            j._rewrite_finished(path, events)
            if events:
                j.last_seq = events[-1][0].seq
        return j

    def segments(self) -> list[Path]:
        return sorted(self.dir.glob("*.mcap"))

    def _recover(self, path: Path, payloads: list[bytes]) -> list[tuple[Event, bytes]]:
        """The complete events of a segment that a crash left unfinished."""
        out: list[tuple[Event, bytes]] = []
        for raw in payloads:
            try:
                ev = Event.from_dict(codec.unpack(raw, max_bytes=1 << 30))
            except Exception:
                break  # a torn record at the tail: never acknowledged
            expected = (out[-1][0].seq if out else self.last_seq) + 1
            if ev.seq != expected:
                raise JournalCorrupt(
                    f"{path}: seq {ev.seq} where {expected} was expected; restore the journal from a backup"
                )
            out.append((ev, raw))
        return out

    def _rewrite_finished(self, path: Path, events: list[tuple[Event, bytes]]) -> None:
        tmp = path.with_suffix(".repair")
        seg = _Segment(tmp, self.stream)
        for ev, raw in events:
            seg.write(ev, raw)
        seg.close()
        os.replace(tmp, path)
        _fsync_dir(self.dir)
        self.repaired.append(path.name)

    def read(self, after_seq: int = 0) -> Iterator[Event]:
        """Events with seq > after_seq, in order (works while the writer is appending)."""
        for path in self.segments():
            payloads, _ = scan(path.read_bytes())
            if not payloads:
                continue
            if _decode(payloads[-1]).seq <= after_seq:
                continue
            for raw in payloads:
                ev = _decode(raw)
                if ev.seq > after_seq:
                    yield ev

    def append(self, events: list[Event]) -> None:
        """Writes the events and makes them durable; returns only once they are on disk."""
        if not events:
            return
        for ev in events:
            if ev.stream != self.stream or ev.seq != self.last_seq + 1:
                raise ValueError(f"event {ev.stream}#{ev.seq} does not follow {self.stream}#{self.last_seq}")
            self.last_seq = ev.seq
        if self._segment is None or self._segment.size() > self.segment_bytes:
            self._roll()
        assert self._segment is not None
        for ev in events:
            self._segment.write(ev, codec.pack(ev.to_dict()))
        self._segment.sync()

    def _roll(self) -> None:
        if self._segment is not None:
            self._segment.close()
        existing = self.segments()
        n = int(existing[-1].stem) + 1 if existing else 1
        self._segment = _Segment(self.dir / f"{n:08d}.mcap", self.stream)

    def close(self) -> None:
        if self._segment is not None:
            self._segment.close()
            self._segment = None


def read_events(journal_dir: Path, until_seq: int | None = None) -> Iterator[Event]:
    """The events of a journal folder, read only: a live writer's files are left as they are."""
    events = Journal(Path(journal_dir), Path(journal_dir).name).read()
    return events if until_seq is None else itertools.takewhile(lambda ev: ev.seq <= until_seq, events)
