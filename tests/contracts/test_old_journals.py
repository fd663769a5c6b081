"""Journals written by the code before the event contracts (commit 91a3c15) rebuild the same state.

tests/fixtures/journals/make_old_journals.py wrote them, and each stream's folded state and command
answers as that code saw them (`<stream>.state.json`).
"""

import json
from dataclasses import asdict
from pathlib import Path

import pytest

from bus.journal import read_events
from contracts.gateway import GATEWAY
from fleet.replay import DOMAINS, rebuild

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "journals"


def plain(v: object) -> object:
    return json.loads(json.dumps(v, sort_keys=True))


@pytest.mark.parametrize("stream", sorted(DOMAINS))
def test_an_old_journal_rebuilds_the_state_the_old_code_folded(stream):
    old = json.loads((FIXTURES / f"{stream}.state.json").read_text())
    folded = rebuild(stream, FIXTURES / stream)
    state = plain(asdict(folded.state))
    assert folded.seq == old["seq"] > 0
    # every field the old state had is the same (a field the state gained since, e.g. a running total, is new)
    assert {k: state[k] for k in old["state"]} == old["state"]
    assert plain(folded.answers) == old["answers"]


def test_the_fixtures_cover_every_gateway_event_type():
    types = {ev.type for ev in read_events(FIXTURES / "gateway")}
    assert types == set(GATEWAY.types)
