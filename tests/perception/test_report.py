"""`fleet report`: the tables come from the runs' own files and from measurements, never typed in."""

import json
from pathlib import Path

import pytest

from fleet.cli import build_parser
from fleet.studies.report import finetuned_policy, write

ROOT = Path(__file__).resolve().parents[2]
PRETRAINED = ROOT / "services" / "perception" / "pretrained"
POLICY = ROOT / "services" / "learner" / "pretrained" / "policy.onnx"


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
    # A second report measures nothing again...
    said.clear()
    write([run], tmp_path / "out", episodes=2, say=said.append)
    assert not said
    # ...unless a model changed: another backbone file in the run is measured again (by hash).
    import onnx

    other = onnx.load(str(run / "backbone.onnx"))
    other.doc_string += " (another file, the same net)"
    onnx.save(other, str(run / "backbone.onnx"))
    write([run], tmp_path / "out", episodes=2, say=said.append)
    assert len(said) == 1 and "p72/backbone.onnx" in said[0]


def test_fleet_report_is_a_command():
    args = build_parser().parse_args(["report", "--runs", "a", "b", "--episodes", "3"])
    assert args.episodes == 3 and [str(r) for r in args.runs] == ["a", "b"]


def test_the_finetuned_row_takes_a_fleet_demo_folder(tmp_path):
    demo = tmp_path / "data" / "demo"  # what fleet demo leaves: summary.json and the promoted versions' ONNX
    demo.mkdir(parents=True)
    last = {"version": "control-v3", "change": "trained", "episodes": 140}
    (demo / "summary.json").write_text(json.dumps({"test": {"last promoted": last}}))
    with pytest.raises(FileNotFoundError, match="fleet demo writes it"):
        finetuned_policy(demo)
    (demo / "control-v3.onnx").write_bytes(POLICY.read_bytes())  # the shipped policy stands in for a tuned one
    what = "control-v3 (trained) after 140 fleet episodes"
    assert finetuned_policy(tmp_path / "data") == (demo / "control-v3.onnx", what)
    with pytest.raises(FileNotFoundError, match="fleet demo"):
        finetuned_policy(tmp_path)
    rows = {r["method"]: r for r in write([], tmp_path / "out", episodes=2, finetuned=demo, say=lambda _: None)
            ["comparison"]}
    tuned = rows[f"Ours (fleet fine-tuned: {what}; RGB)"]
    nav = ("success_rate", "goal_distance_m", "collision_rate")
    assert [tuned[k] for k in nav] == [rows["Ours (zero-shot, RGB -> backbone)"][k] for k in nav]  # the same file
    fleet_zero = rows["Ours (zero-shot; RGB), the fleet's robots"]
    fleet_tuned = rows[f"Ours (fleet fine-tuned: {what}; RGB), the fleet's robots"]
    assert [fleet_zero[k] for k in nav] == [fleet_tuned[k] for k in nav]  # seeded: the same noise for both
    assert "success_rate" in rows["Ours (zero-shot; simulator's boundary), the fleet's robots"]
    assert "the fleet's robots" in (tmp_path / "out" / "report.md").read_text()
