import pytest

from bus.blobs import BlobStore, sha256
from bus.errors import FleetError


def test_put_get_dedup(tmp_path):
    store = BlobStore(tmp_path)
    sha = store.put(b"hello")
    assert sha == sha256(b"hello") and store.get(sha) == b"hello"
    assert store.put(b"hello") == sha
    assert not any(p.name.startswith(".tmp") for p in tmp_path.rglob("*"))


def test_integrity_checked_on_read(tmp_path):
    store = BlobStore(tmp_path)
    sha = store.put(b"payload")
    store.path(sha).write_bytes(b"tampered")
    with pytest.raises(FleetError) as e:
        store.get(sha)
    assert e.value.code == "corrupt"


@pytest.mark.parametrize("bad", ["", "xyz", "A" * 64, "../" + "a" * 61])
def test_addresses_are_checked(tmp_path, bad):
    with pytest.raises(FleetError) as e:
        BlobStore(tmp_path).get(bad)
    assert e.value.code == "invalid"


def test_missing_blob(tmp_path):
    with pytest.raises(FleetError) as e:
        BlobStore(tmp_path).get("0" * 64)
    assert e.value.code == "not_found"
