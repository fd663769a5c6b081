"""Content-addressed blob store: `<root>/<sha[:2]>/<sha>`, atomic writes, integrity checked on read."""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from pathlib import Path

from bus.errors import FleetError

SHA_RE = re.compile(r"^[0-9a-f]{64}$")
# One write of many MB runs at a tenth of the speed of 1 MB writes here (measured: 20 MB in one
# write 70-130 ms, in 1 MB writes 4-7 ms), so blobs go to disk in 1 MB pieces.
WRITE_CHUNK = 1 << 20


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def check_sha(sha: str) -> str:
    if not isinstance(sha, str) or not SHA_RE.match(sha):
        raise FleetError("invalid", f"{sha!r} is not a sha256 address: expect 64 lowercase hex digits")
    return sha


class BlobStore:
    def __init__(self, root: Path | str):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def path(self, sha: str) -> Path:
        check_sha(sha)
        return self.root / sha[:2] / sha

    def has(self, sha: str) -> bool:
        return self.path(sha).exists()

    def put(self, data: bytes, sha: str | None = None) -> str:
        """Stores data durably (fsync of file and folder) and returns its sha256 address."""
        sha = sha or sha256(data)
        dest = self.path(sha)
        if dest.exists():
            return sha
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=".tmp-")
        try:
            try:
                view = memoryview(data)
                for off in range(0, len(view), WRITE_CHUNK):
                    os.write(fd, view[off : off + WRITE_CHUNK])
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, dest)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        dfd = os.open(dest.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
        return sha

    def get(self, sha: str) -> bytes:
        p = self.path(sha)
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            raise FleetError("not_found", f"no blob {sha}; check the address") from None
        if sha256(data) != sha:
            raise FleetError("corrupt", f"blob {sha} fails its integrity check; restore it from a replica")
        return data
