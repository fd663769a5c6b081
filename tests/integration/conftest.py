from collections.abc import Iterator

import pytest

from fleet.testing import LocalSite


@pytest.fixture
def site(tmp_path) -> Iterator[LocalSite]:
    with LocalSite(tmp_path / "site") as s:
        yield s
