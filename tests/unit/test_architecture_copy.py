"""docs/ARCHITECTURE.md is the project's shared contract document, copied so that a clone has it:
where the shared folder sits beside the checkout, the copy must be the same text."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "ARCHITECTURE.md"


@pytest.mark.skipif(not SHARED.is_file(), reason="no shared folder beside this checkout")
def test_the_architecture_copy_is_the_shared_one() -> None:
    assert (ROOT / "docs" / "ARCHITECTURE.md").read_text() == SHARED.read_text(), (
        f"docs/ARCHITECTURE.md differs from {SHARED}: copy the shared one over it")
