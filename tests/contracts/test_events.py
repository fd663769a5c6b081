"""The event contracts: every type round-trips through its body, and a body that is not one is refused
with a FleetError("invalid") that names the stream, the seq and the field."""

import types
import typing
from dataclasses import MISSING, fields

import pytest

from bus.domain import Draft
from bus.envelope import Event
from bus.errors import FleetError
from contracts.event import Fact, Stream
from contracts.gateway import GATEWAY, RequestCancelled, UserAdded
from contracts.labeler import LABELER
from contracts.learner import LEARNER, VersionTrained, change_of
from contracts.registry import REGISTRY, VersionRolledBack

STREAMS = (GATEWAY, REGISTRY, LEARNER, LABELER)
EXAMPLES = {str: "x", int: 3, float: 2.5, bool: True}


def example(hint: typing.Any) -> typing.Any:
    """A value of the declared type (the first one of a union)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return example(typing.get_args(hint)[0])
    if origin is list:
        return [example(typing.get_args(hint)[0])] * 2
    if origin is dict:
        key, value = typing.get_args(hint)
        return {example(key): example(value) if value is not typing.Any else [1, "a"]}
    return EXAMPLES[hint]


def instance(cls: type[Fact]) -> Fact:
    hints = typing.get_type_hints(cls)
    return cls(**{f.name: example(hints[f.name]) for f in fields(cls)})


def event(stream: Stream, type_: str, body: typing.Any, seq: int = 7) -> Event:
    return Event(stream.name, seq, type_, 0, stream.writer, "c", body)


ALL = [(s, cls) for s in STREAMS for cls in s.facts]


@pytest.mark.parametrize(("stream", "cls"), ALL, ids=[c.TYPE for _, c in ALL])
def test_every_event_type_round_trips_through_its_body(stream, cls):
    fact = instance(cls)
    draft = Draft.of(fact)
    assert draft.type == cls.TYPE and stream.types[cls.TYPE] is cls
    assert stream.decode(event(stream, draft.type, draft.body)) == fact
    assert set(draft.body) == {cls.WIRE.get(f.name, f.name) for f in fields(cls)}


@pytest.mark.parametrize(("stream", "cls"), ALL, ids=[c.TYPE for _, c in ALL])
def test_a_missing_or_ill_typed_field_is_refused_naming_stream_seq_and_field(stream, cls):
    body = instance(cls).to_body()
    required = [cls.WIRE.get(f.name, f.name) for f in fields(cls)
                if f.default is MISSING and f.default_factory is MISSING]
    for key in required:
        with pytest.raises(FleetError) as e:
            stream.decode(event(stream, cls.TYPE, {k: v for k, v in body.items() if k != key}, seq=41))
        assert e.value.code == "invalid" and e.value.fields == {key: "missing"}
        assert f"{stream.name} event 41" in e.value.message
    for key, value in body.items():
        wrong = 1 if isinstance(value, str) else "nine"
        with pytest.raises(FleetError) as e:
            stream.decode(event(stream, cls.TYPE, {**body, key: wrong}, seq=42))
        assert e.value.code == "invalid" and set(e.value.fields) == {key}
        assert f"{stream.name} event 42 ({cls.TYPE})" in e.value.message


@pytest.mark.parametrize("stream", STREAMS, ids=[s.name for s in STREAMS])
def test_an_unknown_type_or_a_body_that_is_no_map_is_refused(stream):
    with pytest.raises(FleetError) as e:
        stream.decode(event(stream, "something.new", {}, seq=5))
    assert e.value.fields == {"type": "unknown"} and f"{stream.name} event 5" in e.value.message
    with pytest.raises(ValueError):  # what the folds raised before: callers catching it still do
        stream.decode(event(stream, "something.new", {}))
    with pytest.raises(FleetError) as e:
        stream.decode(event(stream, stream.facts[0].TYPE, [1, 2], seq=6))
    assert set(e.value.fields) == {"body"} and f"{stream.name} event 6" in e.value.message


def test_a_bool_is_no_integer_and_an_integer_is_a_number():
    body = {"version": "v", "parent": "", "episodes": True, "transitions": 0, "updates": 0, "figures": {},
            "promoted": False}
    with pytest.raises(FleetError) as e:
        LEARNER.decode(event(LEARNER, "version.trained", body))
    assert set(e.value.fields) == {"episodes"}
    v = LEARNER.decode(event(LEARNER, "version.trained", {**body, "episodes": 2, "figures": {"spl": 1}}))
    assert isinstance(v, VersionTrained) and v.figures == {"spl": 1.0}


def test_fields_older_events_lack_keep_their_defaults():
    v = LEARNER.decode(event(LEARNER, "version.trained", {
        "version": "control-v2", "parent": "control-v1", "episodes": 2, "transitions": 9, "updates": 4,
        "figures": {}, "promoted": True}))
    assert isinstance(v, VersionTrained)
    assert (v.change, v.wheel_scale, v.scale, v.made) == ("trained", None, (1.0, 1.0), "trained")
    assert change_of(v.to_body()) == "trained" and change_of({**v.to_body(), "parent": ""}) == "shipped"
    cancelled = GATEWAY.decode(event(GATEWAY, "request.cancelled", {"request_id": "r1"}))
    assert cancelled == RequestCancelled("r1", drain=False)
    # published without its secret fields (bus.service.redact_fields)
    assert GATEWAY.decode(event(GATEWAY, "user.added", {"name": "alice"})) == UserAdded("alice")


def test_the_wire_keeps_its_spelling():
    assert RequestCancelled("r1").to_body() == {"request_id": "r1"}  # drain only when set, as always
    assert RequestCancelled("r1", drain=True).to_body() == {"request_id": "r1", "drain": True}
    back = VersionRolledBack("control", "control-v1", previous="control-v2")
    assert back.to_body() == {"kind": "control", "version": "control-v1", "from": "control-v2"}
    assert REGISTRY.decode(event(REGISTRY, back.TYPE, back.to_body())) == back
    with pytest.raises(FleetError) as e:
        REGISTRY.decode(event(REGISTRY, back.TYPE, {"kind": "control", "version": "control-v1"}))
    assert e.value.fields == {"from": "missing"}


def test_read_picks_the_types_asked_for():
    ev = event(GATEWAY, "request.cancelled", {"request_id": "r1", "drain": True})
    assert GATEWAY.read(ev, UserAdded) is None
    assert GATEWAY.read(ev, UserAdded, RequestCancelled) == RequestCancelled("r1", True)
    assert GATEWAY.decode_as(ev, RequestCancelled).drain
    with pytest.raises(FleetError):
        GATEWAY.decode_as(ev, UserAdded)
