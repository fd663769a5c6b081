"""The journal survives a crash at any byte: complete events stay, the torn tail goes, appends go on."""

import os

import pytest
from mcap.reader import make_reader

from bus.envelope import Event
from bus.journal import Journal, JournalCorrupt


def ev(seq: int, stream: str = "s") -> Event:
    return Event(stream, seq, "thing.happened", 1_000 + seq, "test", f"c{seq}", {"n": seq, "text": "x" * (seq % 7)},
                 id=f"id-{seq}")


def write(tmp_path, n: int, batch: int = 3) -> Journal:
    j = Journal.open(tmp_path, "s")
    for start in range(1, n + 1, batch):
        j.append([ev(i) for i in range(start, min(n, start + batch - 1) + 1)])
    return j


def test_append_read_and_reopen(tmp_path):
    j = write(tmp_path, 10)
    j.close()
    j = Journal.open(tmp_path, "s")
    assert j.last_seq == 10
    assert [e.seq for e in j.read()] == list(range(1, 11))
    assert [e.seq for e in j.read(after_seq=7)] == [8, 9, 10]
    j.append([ev(11)])
    assert [e.seq for e in j.read(after_seq=9)] == [10, 11]
    assert list(j.read())[3] == ev(4)


def test_segments_are_mcap_that_standard_readers_open(tmp_path):
    write(tmp_path, 5).close()
    (seg,) = Journal(tmp_path, "s").segments()
    with open(seg, "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    assert [m.sequence for _, _, m in msgs] == [1, 2, 3, 4, 5]
    assert msgs[0][1].message_encoding == "msgpack"


def test_gap_or_foreign_stream_refused(tmp_path):
    j = Journal.open(tmp_path, "s")
    with pytest.raises(ValueError):
        j.append([ev(2)])
    with pytest.raises(ValueError):
        j.append([ev(1, stream="other")])
    assert j.last_seq == 0


def test_crash_at_every_byte_of_the_tail_keeps_the_complete_events(tmp_path):
    """Simulates SIGKILL: the unfinished segment cut at every offset within its last records."""
    src = tmp_path / "src"
    j = write(src, 12)
    j._segment.sync()  # as after the last acknowledged append; never closed (no footer)
    (seg,) = j.segments()
    data = seg.read_bytes()
    durable_sizes = []  # file size after each complete event record
    for n in range(1, 13):
        crash = tmp_path / f"probe{n}"
        write(crash, n)._segment.sync()
        durable_sizes.append(next(crash.glob("*.mcap")).stat().st_size)
    for cut in range(durable_sizes[8] - 3, len(data) + 1):
        d = tmp_path / f"cut{cut}"
        d.mkdir()
        (d / seg.name).write_bytes(data[:cut])
        k = Journal.open(d, "s")
        expected = sum(1 for size in durable_sizes if size <= cut)
        assert k.last_seq == expected, cut
        assert [e.seq for e in k.read()] == list(range(1, expected + 1))
        k.append([ev(expected + 1)])  # and it goes on
        k.close()
        assert [e.seq for e in Journal.open(d, "s").read()][-1] == expected + 1


def test_zero_filled_tail_is_a_torn_write(tmp_path):
    j = write(tmp_path, 4)
    j._segment.sync()
    (seg,) = j.segments()
    with open(seg, "ab") as f:
        f.write(b"\x00" * 4096)
    assert Journal.open(tmp_path, "s").last_seq == 4


def test_damage_inside_a_finished_segment_is_reported(tmp_path):
    write(tmp_path, 6).close()
    j = Journal.open(tmp_path, "s")
    j.append([ev(7), ev(8)])  # a second segment
    j.close()
    first = Journal(tmp_path, "s").segments()[0]
    os.rename(first, first.with_name("00000009.mcap"))  # now the seqs don't follow on
    with pytest.raises(JournalCorrupt):
        Journal.open(tmp_path, "s")
