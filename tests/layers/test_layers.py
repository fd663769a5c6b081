"""The layers hold: no import goes up a layer or sideways, no circle, no unexplained import inside a
function; and the checker itself fails on each of those, planted in a small tree."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.layers.layering import violations

ROOT = Path(__file__).resolve().parents[2]


def test_the_project_keeps_its_layers() -> None:
    assert violations(ROOT) == []


def plant(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for d in {p.parent for p in root.rglob("*.py")}:
        (d / "__init__.py").touch()
    return root


CLEAN = {"bus/keys.py": "X = 1\n", "contracts/gateway.py": "from bus import keys\n",
         "services/gateway/domain.py": "from contracts import gateway\n",
         "fleet/cli.py": "from services.gateway import domain\n"}


def test_a_clean_tree_passes(tmp_path: Path) -> None:
    assert violations(plant(tmp_path, CLEAN)) == []


@pytest.mark.parametrize(("planted", "says"), [
    ({"bus/keys.py": "from fleet import cli\n"}, "bus.keys:1 imports fleet.cli: up from layer 0 to 3"),
    ({"contracts/gateway.py": "from services.gateway.domain import X\n"}, "up from layer 1 to 2"),
    ({"services/registry/domain.py": "from services.gateway import domain\n"},
     "sideways, services.registry and services.gateway share layer 2"),
    ({"robots/app.py": "import services.gateway.domain\n"}, "sideways, robots and services.gateway"),
    ({"sim/env.py": "from bus import keys\n"}, "sideways, sim and bus share layer 0"),
    ({"services/gateway/shell.py": "def f():\n    from contracts import gateway\n"}, "inside a function"),
    ({"services/gateway/a.py": "from services.gateway import b\n",
      "services/gateway/b.py": "from services.gateway import a\n"},
     "import circle: services.gateway.a -> services.gateway.b -> services.gateway.a"),
])
def test_the_checker_fails_on_a_planted_breach(tmp_path: Path, planted: dict[str, str], says: str) -> None:
    found = violations(plant(tmp_path, {**CLEAN, **planted}))
    assert any(says in v for v in found), found


def test_an_import_inside_a_function_may_say_why(tmp_path: Path) -> None:
    lazy = {"fleet/commands.py": "def f():\n    from services.gateway import domain  # lazy: torch\n"}
    assert violations(plant(tmp_path, {**CLEAN, **lazy})) == []


def test_type_checking_imports_count_as_top(tmp_path: Path) -> None:
    typed = {"fleet/x.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from bus import keys\n"}
    assert violations(plant(tmp_path, {**CLEAN, **typed})) == []
