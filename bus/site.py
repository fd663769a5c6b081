"""One site's data folder: its config, service credentials, router files, logs and service data.

    <data>/site.json             site id, router endpoint, key prefix
    <data>/secrets/services.json the bus keys of the services and the admin (0600)
    <data>/router/users.json     users and their bus keys, written by the gateway (0600)
    <data>/certs/...             the site CA and its certificates, with `fleet up --tls` (bus/certs.py)
    <data>/logs/<process>.log
    <data>/<service>/...         each service's journal and blobs
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.certs import CertStore
from bus.errors import FleetError
from bus.keys import SERVICES
from bus.session import BusConfig, split_endpoint

DEFAULT_PORT = 7447


def default_data_dir() -> Path:
    return Path(os.environ.get("FLEET_DATA", "fleet-data")).resolve()


def write_private(path: Path, text: str) -> None:
    """Writes a secret file atomically, readable only by its owner."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


@dataclass
class Site:
    data: Path

    @property
    def config_path(self) -> Path:
        return self.data / "site.json"

    @property
    def users_path(self) -> Path:
        return self.data / "router" / "users.json"

    @property
    def pids_path(self) -> Path:
        """`fleet up`'s record of which process is which (launcher.Supervisor)."""
        return self.data / "run" / "pids.json"

    @property
    def dashboard_path(self) -> Path:
        """Where the dashboard writes the address it serves on (the port asked for may be taken)."""
        return self.data / "run" / "dashboard.json"

    def log_path(self, process: str) -> Path:
        return self.data / "logs" / f"{process}.log"

    def service_dir(self, service: str) -> Path:
        return self.data / service

    def init(self, port: int | None = None, host: str | None = None, tls: bool | None = None) -> None:
        """Creates the folder on first use; later runs keep the site id and secrets, and the router's
        endpoint, save for what they are given (a TLS site stays TLS unless told `tls=False`).

        tls: the router listens on TLS (certificates under <data>/certs/, see bus/certs.py) instead of TCP."""
        self.data.mkdir(parents=True, exist_ok=True)
        cfg = self.config() if self.config_path.exists() else {"site_id": secrets.token_hex(8)}
        was_proto, was_host, was_port = split_endpoint(cfg.get("endpoint", f"tcp/127.0.0.1:{DEFAULT_PORT}"))
        tls = was_proto == "tls" if tls is None else tls
        cfg["endpoint"] = f"{'tls' if tls else 'tcp'}/{host or was_host}:{port or int(was_port)}"
        cfg.setdefault("prefix", "fleet")
        self.config_path.write_text(json.dumps(cfg, indent=2))
        secrets_path = self.data / "secrets" / "services.json"
        creds = json.loads(secrets_path.read_text()) if secrets_path.exists() else {}
        missing = [s for s in SERVICES if s not in creds]
        if missing:
            creds.update({s: secrets.token_hex(16) for s in missing})
            write_private(secrets_path, json.dumps(creds, indent=2))
        if not self.users_path.exists():
            write_private(self.users_path, "{}")

    def config(self) -> dict[str, Any]:
        try:
            return json.loads(self.config_path.read_text())
        except FileNotFoundError:
            raise FleetError(
                "no_site", f"{self.data} is not a fleet data folder; run `fleet up --data {self.data}` first"
            ) from None

    @property
    def site_id(self) -> str:
        return str(self.config()["site_id"])

    def service_keys(self) -> dict[str, str]:
        self.config()  # a clear error where there is no site
        return json.loads((self.data / "secrets" / "services.json").read_text())

    def user_keys(self) -> dict[str, str]:
        """Enabled users and their bus keys, as the gateway last wrote them."""
        try:
            return json.loads(self.users_path.read_text())
        except (FileNotFoundError, ValueError):
            return {}

    def bus(self, service: str) -> BusConfig:
        """The bus config of one of this site's services (or `admin`, the operator's command line)."""
        key = self.service_keys().get(service)
        if key is None:
            raise FleetError("unknown_service", f"{service!r} has no credentials at {self.data}")
        endpoint = self.config()["endpoint"]
        tls = CertStore(self.data).client_tls("service", service) if endpoint.startswith("tls/") else None
        return BusConfig(endpoints=[endpoint], user=service, password=key, tls=tls)
