"""docs/bus.md's key space table is what the code renders (`fleet docs keys` writes it)."""

from fleet import keyspace
from fleet.cli import main


def test_the_key_space_table_of_docs_bus_md_is_the_codes():
    assert keyspace.block(keyspace.DOC.read_text()) == keyspace.render(), "run `fleet docs keys`"


def test_it_names_every_event_type_and_command(monkeypatch):
    monkeypatch.setenv("FLEET_PREFIX", "site2")  # the page shows the default prefix whatever this process has
    table = keyspace.render()
    assert "site2" not in table
    for stream in keyspace.STREAMS:
        assert all(f"`{t}`" in table for t in stream.types)
    assert "`upload` `{claim_id}` + recording" in table and "`request.cancelled` `{request_id, drain?}`" in table
    assert "`user.added` `{name, salt!, password_hash!, bus_key!}`" in table


def test_fleet_docs_keys_check(capsys):
    assert main(["docs", "keys", "--check"]) == 0
