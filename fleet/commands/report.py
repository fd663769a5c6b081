"""`fleet report`: the paper's perception tables in simulation (fleet/studies/report.py), as
Markdown and PNG, from measured runs."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the backbone ablation and navigation comparison tables (Markdown, PNG)")
    p.add_argument("--runs", type=Path, nargs="*", default=[],
                   help="backbone run folders (python -m services.perception.train --out DIR), e.g. 1, 6, 72 envs")
    p.add_argument("--cil", type=Path, default=None, help="a CIL-PilotNet run folder (fleet.studies.cil)")
    p.add_argument("--finetuned", type=Path, default=None,
                   help="a fleet fine-tuned control policy: an ONNX file, or a fleet demo's <data>/demo folder "
                        "(its last promoted version)")
    p.add_argument("--episodes", type=int, default=100, help="eval-split worlds for the navigation figures")
    p.add_argument("--out", type=Path, default=Path("report"))
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from fleet.studies.report import write  # lazy: torch; `fleet` starts without it

    write(args.runs, args.out, args.episodes, args.cil, args.finetuned)
    print((args.out / "report.md").read_text())
    print(f"wrote {args.out / 'report.md'}, {args.out / 'report.png'}, {args.out / 'report.json'}")
    return 0
