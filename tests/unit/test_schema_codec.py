import pytest

from bus import codec
from bus.envelope import Event
from bus.errors import FleetError
from bus.schema import Field, in_range, validate

SCHEMA = {"name": Field(str, max_len=5), "n": Field(int, check=in_range(0, 10)), "x": Field(float, required=False,
                                                                                          default=1.0)}


def test_every_malformed_field_is_named():
    with pytest.raises(FleetError) as e:
        validate(SCHEMA, {"name": "toolong", "n": True, "extra": 1}, "thing")
    assert set(e.value.fields) == {"name", "n", "extra"}
    assert "boolean" in e.value.fields["n"] or "integer" in e.value.fields["n"]


def test_defaults_and_int_as_float():
    assert validate(SCHEMA, {"name": "ab", "n": 3}, "t") == {"name": "ab", "n": 3, "x": 1.0}
    assert validate(SCHEMA, {"name": "ab", "n": 3, "x": 2}, "t")["x"] == 2.0
    with pytest.raises(FleetError) as e:
        validate(SCHEMA, {"name": "ab", "n": 11}, "t")
    assert e.value.fields == {"n": "must be in [0, 10]"}


@pytest.mark.parametrize("data", [b"\xc1", codec.pack(1) + b"x", b""])
def test_undecodable(data):
    with pytest.raises(FleetError) as e:
        codec.unpack(data)
    assert e.value.code == "undecodable"


def test_oversize():
    with pytest.raises(FleetError) as e:
        codec.unpack(codec.pack("x" * 100), max_bytes=50)
    assert e.value.code == "too_large"


def test_envelope_round_trip_and_checks():
    e = Event("gateway", 1, "user.added", 5, "gateway", "c1", {"name": "a"})
    assert Event.from_dict(codec.unpack(codec.pack(e.to_dict()))) == e
    with pytest.raises(FleetError) as err:
        Event.from_dict({**e.to_dict(), "seq": 0, "v": 9})
    assert set(err.value.fields) == {"seq", "v"}
