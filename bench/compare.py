"""Benchmarks of two trees side by side in one run: this checkout and another revision.

    python bench/compare.py --base REV [--bench gateway --bench replay --bench fleet_scale] [--rounds 2]

A refactor that should change no figure is held to this: each benchmark runs with `--quick` in the
revision's tree (a git worktree in a temporary folder) and in this one, alternately, `--rounds`
times each, so that the machine's load falls on both alike. Every number the benchmarks print
in their last line (their JSON) is shown as the median over rounds, base beside this tree, with
their ratio; that table is the JSON written to `--out` and printed last, each run's own figures in
`<out>.runs.json`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fleet.benchmark import emit

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BENCHES = ("gateway", "replay", "fleet_scale")


def figures(result: Any, path: str = "") -> Iterator[tuple[str, float]]:
    """Every number of a benchmark's JSON, by its dotted path (lists by index)."""
    if isinstance(result, bool):
        return
    if isinstance(result, int | float):
        yield path, float(result)
    elif isinstance(result, dict):
        for k, v in result.items():
            yield from figures(v, f"{path}.{k}" if path else str(k))
    elif isinstance(result, list):
        for i, v in enumerate(result):
            yield from figures(v, f"{path}[{i}]")


def run_bench(tree: Path, name: str, timeout_s: float) -> dict[str, Any]:
    """One --quick run of bench/<name>.py in `tree`, importing that tree's code; its last JSON line."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = Path(tempfile.mkdtemp(prefix=f"compare-{name}-")) / "result.json"
    proc = subprocess.run([sys.executable, str(tree / "bench" / f"{name}.py"), "--quick", "--out", str(out)],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise SystemExit(f"compare: bench/{name}.py failed in {tree} (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def table(runs: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per figure: the base's and this tree's medians, and this / base."""
    medians = {}
    for side, results in runs.items():
        by_path: dict[str, list[float]] = {}
        for r in results:
            for path, v in figures(r):
                by_path.setdefault(path, []).append(v)
        medians[side] = {p: statistics.median(vs) for p, vs in by_path.items()}
    rows = []
    for path in medians["base"]:
        if path in medians["this"]:
            b, t = medians["base"][path], medians["this"][path]
            rows.append({"figure": path, "base": b, "this": t, "ratio": t / b if b else None})
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="the revision to compare with (a commit, tag or branch)")
    p.add_argument("--bench", action="append", choices=(*DEFAULT_BENCHES, "sim", "labeler", "waypoints"),
                   help=f"a benchmark under bench/ (repeatable; default: {', '.join(DEFAULT_BENCHES)})")
    p.add_argument("--rounds", type=int, default=2, help="runs of each benchmark in each tree (default 2)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds one benchmark run may take")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "compare.json")
    args = p.parse_args()
    if args.rounds < 1:
        p.error("--rounds must be at least 1")
    benches = args.bench or list(DEFAULT_BENCHES)
    with tempfile.TemporaryDirectory(prefix="compare-base-") as tmp:
        base = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), args.base],
                       check=True, capture_output=True)
        try:
            result: dict[str, Any] = {"base": args.base, "rounds": args.rounds, "benches": {}}
            every_run: dict[str, Any] = {}
            for name in benches:
                runs: dict[str, list[dict[str, Any]]] = {"base": [], "this": []}
                for i in range(args.rounds):
                    for side, tree in (("base", base), ("this", ROOT)):
                        print(f"compare: {name} round {i + 1}/{args.rounds} in {side}", file=sys.stderr)
                        runs[side].append(run_bench(tree, name, args.timeout))
                rows = table(runs)
                result["benches"][name] = {r["figure"]: [r["base"], r["this"], r["ratio"]] for r in rows}
                every_run[name] = runs
                print(f"\n{name}: median of {args.rounds} runs each ({args.base} | this tree | this / base)")
                for r in rows:
                    ratio = "" if r["ratio"] is None else f"{r['ratio']:.2f}"
                    print(f"  {r['figure']:<60} {r['base']:>14.6g} {r['this']:>14.6g} {ratio:>6}")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], capture_output=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".runs.json").write_text(json.dumps(every_run, indent=2))
    return emit(result, args.out)


if __name__ == "__main__":
    sys.exit(main())
