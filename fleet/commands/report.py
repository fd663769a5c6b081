"""`fleet report`: the paper's perception tables in simulation (fleet/studies/report.py), as
Markdown and PNG, from measured runs."""

from __future__ import annotations

import argparse
from pathlib import Path

from fleet.commands.common import existing_dir, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="the backbone ablation and navigation comparison tables (Markdown, PNG)")
    p.add_argument("--runs", type=Path, nargs="*", default=[],
                   help="backbone run folders (python -m services.perception.train --out DIR), e.g. 1, 6, 72 envs; "
                        "a missing one is a row that says so")
    p.add_argument("--cil", type=existing_dir, default=None, help="a CIL-PilotNet run folder (fleet.studies.cil)")
    p.add_argument("--finetuned", type=Path, default=None,
                   help="a fleet fine-tuned control policy: an ONNX file, or a fleet demo's <data>/demo folder "
                        "(its last promoted version)")
    p.add_argument("--episodes", type=positive_int, default=100,
                   help="eval-split worlds for the navigation figures (default %(default)s)")
    p.add_argument("--out", type=Path, default=Path("report"),
                   help="the folder for report.md, report.png, report.json and the measurements' cache "
                        "(default ./report)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar over the episodes on stderr")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from fleet.studies.report import finetuned_policy, write  # lazy: torch; `fleet` starts without it

    if args.finetuned is not None:
        try:  # before the first measurement: a wrong path would otherwise end the report minutes later
            finetuned_policy(args.finetuned)
        except (OSError, ValueError) as e:
            raise SystemExit(f"--finetuned {args.finetuned}: {e}") from None
    write(args.runs, args.out, args.episodes, args.cil, args.finetuned, progress=not args.no_progress)
    print((args.out / "report.md").read_text())
    print(f"wrote {args.out / 'report.md'}, {args.out / 'report.png'}, {args.out / 'report.json'}")
    return 0
