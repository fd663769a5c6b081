"""Commands as typed bodies (bus.schema.CommandBody): every command of the four services round-trips
through its wire body, is refused exactly as the hand-written schemas refused it, and reaches its
handler, through the shell, as its frozen dataclass."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import zenoh

from bus import codec, keys
from bus.domain import Command, CommandSpec, ServiceDomain
from bus.errors import FleetError
from bus.journal import Journal
from bus.recording import EpisodeMeta
from bus.schema import CommandBody, Field, in_range, one_of, validate
from bus.service import Inbound, ServiceShell, _LocalQuery
from contracts.gateway import CreateRequest, ListRequests, UploadRecording, name_check
from contracts.labeler import RecordLabels, sha_check
from contracts.learner import RecordTrained
from contracts.registry import KINDS, PublishVersion
from services.fleet_gateway.domain import DOMAIN as GATEWAY
from services.labeler.domain import DOMAIN as LABELER
from services.learner.domain import DOMAIN as LEARNER
from services.registry.domain import DOMAIN as REGISTRY

SHA = "ab" * 32
SPEC = {"inputs": {"obs": {}}, "outputs": {"wheels": {}}}
EPISODE = {"sha": SHA, "user": "alice", "robot": "alice-r0", "request_id": "q1", "gateway_seq": 7}
# one well-formed wire body per command, by "<service>[ (workers)] <command>"
SAMPLES: dict[str, dict[str, Any]] = {
    "gateway user.add": {"name": "alice", "password": "alice-password"},
    "gateway user.password": {"name": "alice", "password": "another-password"},
    "gateway user.disable": {"name": "alice"},
    "gateway user.enable": {"name": "alice"},
    "gateway user.list": {},
    "gateway request.create": {"policy": "teleop", "task": "drive to the goal", "users": ["*"], "episodes": 3},
    "gateway request.cancel": {"request_id": "q1", "drain": True},
    "gateway request.list": {"status": "open"},
    "gateway stats": {"user": "alice"},
    "gateway status": {},
    "gateway episodes": {},
    "gateway (workers) requests": {},
    "gateway (workers) claim": {"request_id": "q1", "robot": "alice-r0"},
    "gateway (workers) renew": {"claim_id": "alice/c1"},
    "gateway (workers) release": {"claim_id": "alice/c1"},
    "gateway (workers) upload": {"claim_id": "alice/c1", "recording": b"\x89MCAP"},
    "gateway (workers) episodes": {},
    "gateway (workers) stats": {},
    "registry publish": {"kind": "control", "model": b"onnx", "spec": SPEC, "figures": {"success_rate": 0.9}},
    "registry promote": {"version": "control-v1"},
    "registry rollback": {"kind": "control"},
    "registry list": {"kind": ""},
    "registry show": {"version": "control-v1"},
    "registry live": {},
    "labeler label.record": {**EPISODE, "labels": "cd" * 32, "frames": 10, "depth": "recorded",
                             "floor_fraction": 0.5, "boundary_mean": 40},
    "labeler label.skip": {**EPISODE, "reason": "no depth"},
    "labeler dataset.create": {"users": ["alice"], "note": "the first"},
    "labeler datasets": {},
    "labeler dataset.show": {"name": "all"},
    "labeler episodes": {"user": "alice"},
    "labeler status": {},
    "learner learn": {"sha": SHA, "gateway_seq": 7, "user": "alice", "robot": "alice-r0",
                      "policy_version": "control-v1", "stop_reason": "goal_reached", "steps": 51, "transitions": 50,
                      "wheel_ratio": 0.9},
    "learner trained": {"version": "control-v2", "parent": "control-v1", "episodes": 10, "transitions": 500,
                        "updates": 100, "figures": {"success_rate": 0.5}, "promoted": True},
    "learner opened": {"request_id": "learner-control-v2", "policy_version": "control-v2"},
    "learner status": {},
}
META = EpisodeMeta("q1", "alice/c1", "alice", "alice-r0", "teleop", "", "drive", "goal_reached", 2.0, False, 51,
                   0, 10**9)
DOMAINS = {"gateway": GATEWAY, "registry": REGISTRY, "labeler": LABELER, "learner": LEARNER}


def every_spec() -> dict[str, CommandSpec]:
    out = {}
    for service, d in DOMAINS.items():
        out.update({f"{service} {n}": s for n, s in d.service_commands.items()})
        out.update({f"{service} (workers) {n}": s for n, s in d.user_commands.items()})
    return out


SPECS = every_spec()


def test_every_command_has_a_sample() -> None:
    assert sorted(SPECS) == sorted(SAMPLES)


@pytest.mark.parametrize("which", sorted(SPECS))
def test_every_command_round_trips_as_a_frozen_slotted_dataclass(which: str) -> None:
    spec = SPECS[which]
    cls = spec.body
    assert which.endswith(f" {cls.NAME}") and spec.name == cls.NAME
    typed = cls.parse(SAMPLES[which], which)
    assert type(typed) is cls and dataclasses.is_dataclass(typed) and not hasattr(typed, "__dict__")
    assert cls.parse(typed.to_body(), which) == typed
    assert list(typed.to_body()) == list(spec.schema)  # the wire fields, in the schema's order
    assert typed.to_body() == validate(spec.schema, SAMPLES[which], which)
    for f in dataclasses.fields(typed)[:1]:
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(typed, f.name, None)


# The hand-written schemas as they were before the commands were typed (their checks are the very
# functions the contracts now hold, or written out again where they were lambdas).
OLD = {
    CreateRequest: {
        "request_id": Field(str, required=False, default="", check=lambda v: name_check(v) if v else None),
        "policy": Field(str, max_len=128),
        "task": Field(str, max_len=1024),
        "users": Field(list, check=CreateRequest.schema()["users"].check),
        "episodes": Field(int, check=in_range(1, 100_000)),
        "expires_s": Field(float, required=False, default=24 * 3600.0, check=in_range(1, 365 * 24 * 3600)),
        "lease_s": Field(float, required=False, default=120.0, check=in_range(0.1, 24 * 3600)),
    },
    ListRequests: {"status": Field(str, required=False, default="",
                                   check=one_of("", "open", "closed", "cancelled", "expired"))},
    UploadRecording: {"claim_id": Field(str, max_len=160), "recording": Field(bytes)},
    PublishVersion: {
        "kind": Field(str, check=one_of(*KINDS)), "model": Field(bytes),
        "spec": Field(dict, check=PublishVersion.schema()["spec"].check),
        "parent": Field(str, required=False, default="", max_len=64),
        "episodes": Field(int, required=False, default=0, check=in_range(0, 10**9)),
        "steps": Field(int, required=False, default=0, check=in_range(0, 10**12)),
        "figures": Field(dict, required=False, default={}, check=PublishVersion.schema()["figures"].check),
        "note": Field(str, required=False, default="", max_len=2000),
        "promote": Field(bool, required=False, default=False),
    },
    RecordLabels: {
        "sha": Field(str, check=sha_check), "user": Field(str, max_len=64), "robot": Field(str, max_len=64),
        "request_id": Field(str, max_len=64), "gateway_seq": Field(int, check=in_range(1, 2**62)),
        "labels": Field(str, check=sha_check), "frames": Field(int, check=in_range(1, 10**7)),
        "depth": Field(str, max_len=32), "floor_fraction": Field(float), "boundary_mean": Field(float),
    },
    RecordTrained: {
        "version": Field(str, max_len=128), "parent": Field(str, max_len=128, required=False, default=""),
        "episodes": Field(int, check=in_range(0, 10**12)), "transitions": Field(int, check=in_range(0, 10**12)),
        "updates": Field(int, check=in_range(0, 10**12)),
        "figures": Field(dict, check=RecordTrained.schema()["figures"].check), "promoted": Field(bool),
        "change": Field(str, required=False, default="trained", check=RecordTrained.schema()["change"].check),
        "wheel_scale": Field(list, required=False, default=[1.0, 1.0],
                             check=RecordTrained.schema()["wheel_scale"].check),
    },
}
GOOD = {CreateRequest: SAMPLES["gateway request.create"], ListRequests: {},
        UploadRecording: SAMPLES["gateway (workers) upload"], PublishVersion: SAMPLES["registry publish"],
        RecordLabels: SAMPLES["labeler label.record"], RecordTrained: SAMPLES["learner trained"]}
# what is wrong with each body, on top of the good one: (changes, fields left out)
WRONG: list[tuple[type[CommandBody], dict[str, Any], tuple[str, ...]]] = [
    (CreateRequest, {}, ("episodes",)),  # missing
    (CreateRequest, {"episodes": "3", "lease_s": True, "users": []}, ()),  # ill-typed; no user
    (CreateRequest, {"episodes": 0, "expires_s": 0.5, "request_id": "Bad Name"}, ()),  # out of range; malformed
    (CreateRequest, {"colour": "red", "episodes": None}, ()),  # unknown; None is missing
    (CreateRequest, {"task": "x" * 1025, "policy": 7}, ("users",)),
    (ListRequests, {"status": "lost"}, ()),
    (ListRequests, {"status": None}, ()),  # None: the default
    (UploadRecording, {"recording": "not bytes"}, ("claim_id",)),
    (PublishVersion, {"kind": "steering", "figures": {"x": True}, "spec": {"inputs": {}}}, ()),
    (PublishVersion, {"episodes": -1, "steps": 10**13, "promote": 1}, ("model",)),
    (RecordLabels, {"sha": "A" * 64, "frames": 0, "floor_fraction": "half", "boundary_mean": 40}, ()),
    (RecordLabels, {"gateway_seq": 0, "depth": "d" * 33}, ("labels",)),
    (RecordTrained, {"change": "renamed", "wheel_scale": [1.2, 1.0], "figures": {"a": "b"}}, ()),
    (RecordTrained, {"updates": 1.5, "promoted": "yes"}, ("version",)),
]


@pytest.mark.parametrize(("cls", "changes", "left_out"), WRONG)
def test_a_malformed_body_is_refused_as_the_hand_written_schema_refused_it(
        cls: type[CommandBody], changes: dict[str, Any], left_out: tuple[str, ...]) -> None:
    body = {k: v for k, v in {**GOOD[cls], **changes}.items() if k not in left_out}
    what = f"{cls.NAME} body"
    try:
        expected: Any = validate(OLD[cls], body, what)
    except FleetError as e:
        expected = e
    if isinstance(expected, FleetError):
        with pytest.raises(FleetError) as got:
            cls.parse(body, what)
        assert (got.value.code, got.value.message, got.value.fields) == (
            expected.code, expected.message, expected.fields)
        assert list(got.value.fields) == list(expected.fields)  # in the same order, as the CLI shows them
    else:
        assert cls.parse(body, what).to_body() == expected


def test_the_derived_schemas_are_the_hand_written_ones_but_for_their_check_functions() -> None:
    def plain(schema: dict[str, Field]) -> list[tuple[Any, ...]]:
        return [(n, f.type, f.required, f.default, f.max_len, f.check is None) for n, f in schema.items()]

    for cls, old in OLD.items():
        assert plain(dict(cls.schema())) == plain(old), cls.NAME


def test_prepared_fields_are_no_part_of_the_wire() -> None:
    assert "sha" not in UploadRecording.schema() and "salt" not in SPECS["gateway user.add"].schema
    with pytest.raises(FleetError) as e:
        UploadRecording.parse({**GOOD[UploadRecording], "sha": SHA}, "upload body")
    assert e.value.fields == {"sha": "unknown field"}
    stored = dataclasses.replace(UploadRecording.parse(GOOD[UploadRecording], "upload body"), recording=b"", sha=SHA)
    assert stored.to_body() == {"claim_id": "alice/c1", "recording": b""} and stored.sha == SHA


# ---- through the shell -------------------------------------------------------------------------

def shell_of(tmp_path: Path, domain: ServiceDomain[Any], seen: list[Command[Any]]) -> ServiceShell:
    def decide(state: Any, c: Command[Any]) -> Any:
        seen.append(c)
        return domain.decide(state, c)

    # no events are written (queries, refusals), so the shell needs no session
    spy = dataclasses.replace(domain, decide=decide)
    return ServiceShell(domain.stream, spy, None, Journal.open(tmp_path, domain.stream))  # type: ignore[arg-type]


def ask(shell: ServiceShell, kind: str, key: str, body: dict[str, Any], bulk: bytes | None = None) -> Any:
    q = _LocalQuery(key, codec.pack({"command_id": "c1", "body": body}))
    if bulk is not None:  # the bulk field as the payload, the envelope as the attachment (bus.client.call)
        q.attachment, q.payload = q.payload, zenoh.ZBytes(bulk)
    shell.process([Inbound(kind, q)])  # type: ignore[arg-type]
    return q.answer.result(timeout=5)


def test_a_handler_gets_the_typed_body_from_the_wire(tmp_path: Path) -> None:
    seen: list[Command[Any]] = []
    shell = shell_of(tmp_path, REGISTRY, seen)
    try:
        assert ask(shell, "service", keys.command("registry", "list"), {}) == []
        assert seen[-1].body == SPECS["registry list"].body(kind="")
        with pytest.raises(FleetError) as e:
            ask(shell, "service", keys.command("registry", "list"), {"kind": "steering", "extra": 1})
        assert e.value.fields == {"kind": "must be one of , control, perception", "extra": "unknown field"}
        assert len(seen) == 1  # refused before decide
    finally:
        shell.close()


def test_the_bulk_field_and_prepare_reach_decide_typed(tmp_path: Path) -> None:
    seen: list[Command[Any]] = []
    recording = b"\x89MCAP" * 1000
    got: list[UploadRecording] = []

    def prepare(c: Command[UploadRecording]) -> Command[UploadRecording]:
        got.append(c.body)
        return dataclasses.replace(c, body=dataclasses.replace(c.body, recording=b"", sha=SHA, size=len(recording),
                                                               meta=META))

    shell = shell_of(tmp_path, GATEWAY.prepared({"upload": prepare}), seen)
    try:
        with pytest.raises(FleetError) as e:  # the prepared body reached decide: alice is no user yet
            ask(shell, "user", keys.user_command("alice", "upload"), {"claim_id": "alice/c1"}, bulk=recording)
        assert e.value.code == "forbidden"
        assert got == [UploadRecording(claim_id="alice/c1", recording=recording)]
        assert seen[-1].body == UploadRecording(claim_id="alice/c1", recording=b"", sha=SHA, size=len(recording),
                                                meta=META)
        assert seen[-1].user == "alice"
    finally:
        shell.close()
