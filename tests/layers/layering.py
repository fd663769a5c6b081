"""The project's layers, read from every module's imports (ast), and what breaks them.

From the bottom (a module imports only its own package, its layer's shared packages and the layers
below; tests import anything):
  0  sim, bus                 the simulator and the bus library, independent of each other
  1  contracts                each stream's events and commands, floor labels, the policy contract
  2  robots, services.<name>  the robot side and each service; none imports another service, and
                              robots and services meet only through contracts
  3  fleet                    the `fleet` command and the operator's tools
  4  bench, deploy            benchmarks and deployment scripts
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

LAYERS: dict[str, int] = {"sim": 0, "bus": 0, "contracts": 1, "robots": 2, "services": 2, "fleet": 3,
                          "bench": 4, "deploy": 4}
LAZY_MARK = "lazy:"  # an import inside a function must say why it is not at the top: `# lazy: torch`


@dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # the project module it imports
    line: int
    top: bool  # at module level (not inside a function or class body)
    lazy_reason: bool  # inside a function, with a `# lazy: ...` comment on its line


def unit(module: str) -> str:
    """The package that owns a module for the layer rules: services.<name>, else the top package."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "services" and len(parts) > 1 else parts[0]


def modules(root: Path) -> dict[str, Path]:
    out = {}
    for top in LAYERS:
        for p in sorted((root / top).rglob("*.py")) if (root / top).is_dir() else []:
            parts = p.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def imports(root: Path) -> Iterator[Import]:
    known = modules(root)
    for module, path in known.items():
        source = path.read_text()
        lines = source.splitlines()
        tree = ast.parse(source, str(path))
        top_nodes = {id(n) for n in tree.body}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
            else:
                continue
            targets = set()
            for name in names:
                while name and name not in known:
                    name = name.rpartition(".")[0]
                if name and name != module:
                    targets.add(name)
            top = id(node) in top_nodes or _in_type_checking(tree, node)
            for target in sorted(_most_specific(targets)):
                yield Import(module, target, node.lineno, top, LAZY_MARK in lines[node.lineno - 1])


def _most_specific(targets: set[str]) -> set[str]:
    """`from a.b import c` names a.b and a.b.c; keep a.b.c where it is a module, else a.b."""
    return {t for t in targets if not any(o.startswith(t + ".") for o in targets)}


def _in_type_checking(tree: ast.Module, node: ast.AST) -> bool:
    return any(isinstance(n, ast.If) and isinstance(n.test, ast.Name) and n.test.id == "TYPE_CHECKING"
               and any(c is node for c in ast.walk(n)) for n in tree.body)


def violations(root: Path) -> list[str]:
    """Every import that goes up a layer or sideways between units of one layer, every import
    circle, and every project import inside a function without its `# lazy:` reason."""
    found = []
    edges: dict[str, set[str]] = {}
    for imp in imports(root):
        edges.setdefault(imp.module, set()).add(imp.target)
        src, dst = unit(imp.module), unit(imp.target)
        where = f"{imp.module}:{imp.line} imports {imp.target}"
        if LAYERS[dst.split(".")[0]] > LAYERS[src.split(".")[0]]:
            found.append(f"{where}: up from layer {LAYERS[src.split('.')[0]]} to {LAYERS[dst.split('.')[0]]}")
        elif src != dst and LAYERS[dst.split(".")[0]] == LAYERS[src.split(".")[0]]:
            found.append(f"{where}: sideways, {src} and {dst} share layer {LAYERS[src.split('.')[0]]}")
        if not imp.top and not imp.lazy_reason:
            found.append(f"{where}: inside a function; import at the top, or say `# {LAZY_MARK} <why>`")
    found += [f"import circle: {' -> '.join([*c, c[0]])}" for c in circles(edges)]
    return found


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each as a sorted list."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out
