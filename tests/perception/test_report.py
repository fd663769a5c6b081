"""`fleet report`: the tables come from the runs' own files and from measurements, never typed in."""

import json
from pathlib import Path

from fleet.cli import build_parser
from services.perception.report import write

PRETRAINED = Path(__file__).resolve().parents[2] / "services" / "perception" / "pretrained"


def test_report_reads_runs_and_measures(tmp_path):
    run = tmp_path / "p72"
    run.mkdir()
    for f in ("meta.json", "backbone.onnx"):
        (run / f).write_bytes((PRETRAINED / f).read_bytes())
    meta = json.loads((run / "meta.json").read_text())
    said = []
    data = write([run, tmp_path / "absent"], tmp_path / "out", episodes=2, say=said.append)
    row, missing = data["ablation"]
    assert row["miou"] == meta["figures"]["test_miou"] and row["envs"] == meta["data"]["envs"]
    assert "missing" in missing
    assert (run / "stack-2.json").exists()  # measured, and kept for the next report
    methods = {r["method"]: r for r in data["comparison"]}
    assert "missing" in methods["CIL-PilotNet"]  # no run given: said so, no number
    rgb, gt = methods["Ours (zero-shot, RGB -> backbone)"], methods["Ours, ground-truth boundary"]
    assert rgb["success_rate"] == row["success_rate"]  # the same backbone file, the same worlds
    assert 0 <= gt["success_rate"] <= 1
    md = (tmp_path / "out" / "report.md").read_text()
    assert f"{meta['figures']['test_miou']:.4g}" in md and "not measured" in md
    assert (tmp_path / "out" / "report.png").stat().st_size > 1000
    # A second report measures nothing again.
    said.clear()
    write([run], tmp_path / "out", episodes=2, say=said.append)
    assert not said


def test_fleet_report_is_a_command():
    args = build_parser().parse_args(["report", "--runs", "a", "b", "--episodes", "3"])
    assert args.episodes == 3 and [str(r) for r in args.runs] == ["a", "b"]
