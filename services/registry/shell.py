"""The registry process: versions on the bus, models in its blob store, the live ones on public keys.

Public (every user may read): `<prefix>/policy/live/<kind>` is published on each promotion and
answered on query (the live version's description); `<prefix>/policy/model/<sha>` answers the
ONNX bytes of a published version.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import onnxruntime as ort
import zenoh

from bus import keys
from bus.blobs import BlobStore, sha256
from bus.domain import Command, Notice
from bus.envelope import Event
from bus.errors import FleetError, invalid
from bus.journal import Journal
from bus.runner import service_main
from bus.service import ServiceShell, reply_error, reply_ok
from bus.site import Site
from contracts.registry import LIVE_FACTS, REGISTRY, PublishVersion
from services.registry.domain import DOMAIN, RegistryState, describe

NAME = "registry"


def check_model(model: bytes, spec: dict) -> None:
    """The model must load in ONNX Runtime and have exactly the inputs and outputs its spec names."""
    try:
        session = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    except Exception as e:
        raise invalid(f"the model does not load in ONNX Runtime: {e}", {"model": "not a loadable ONNX model"}) from e
    have = {"inputs": sorted(i.name for i in session.get_inputs()),
            "outputs": sorted(o.name for o in session.get_outputs())}
    for part in ("inputs", "outputs"):
        if sorted(spec[part]) != have[part]:
            raise invalid(f"the spec's {part} {sorted(spec[part])} are not the model's {have[part]}",
                          {"spec": f"{part} must be {have[part]}"})


def notices(s: RegistryState, ev: Event) -> list[Notice]:
    f = REGISTRY.read(ev, *LIVE_FACTS)
    if f is not None:
        return [Notice(keys.public("live", f.kind), describe(s, s.versions[f.version]))]
    return []


class RegistryShell(ServiceShell):
    def __init__(self, site: Site, session: zenoh.Session):
        self.blobs = BlobStore(site.service_dir(NAME) / "blobs")
        domain = DOMAIN.prepared({"publish": self.prepare_publish})
        super().__init__(NAME, domain, session, Journal.open(site.service_dir(NAME) / "journal", domain.stream),
                         notices=notices)

    def start(self) -> None:
        super().start()
        self.serve(keys.public("live", "*"), "live", self.serve_live)
        self.serve(keys.public("model", "*"), "model", self.serve_model)
        self.serve_blobs(self.blobs)

    def prepare_publish(self, cmd: Command[PublishVersion]) -> Command[PublishVersion]:
        model = cmd.body.model
        check_model(model, cmd.body.spec)
        sha = self.blobs.put(model, sha256(model))
        return replace(cmd, body=replace(cmd.body, model=b"", sha=sha, size=len(model)))

    def serve_live(self, q: zenoh.Query, s: RegistryState) -> None:
        kind = str(q.key_expr).rsplit("/", 1)[-1]
        if kind in s.live:
            reply_ok(q, describe(s, s.versions[s.live[kind]]))
        else:
            reply_error(q, FleetError("not_found", f"no live {kind} version yet; publish and promote one"))

    def serve_model(self, q: zenoh.Query, s: RegistryState) -> None:
        sha = str(q.key_expr).rsplit("/", 1)[-1]
        if any(v.sha == sha for v in s.versions.values()):
            q.reply(q.key_expr, self.blobs.get(sha))
        else:
            reply_error(q, FleetError("not_found", f"no published model {sha}"))


def main(argv: list[str] | None = None) -> int:
    def build(site: Site, session: zenoh.Session, args: argparse.Namespace) -> ServiceShell:
        return RegistryShell(site, session)

    return service_main(NAME, build, argv=argv)


