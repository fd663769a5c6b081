"""`fleet demo` end to end, small: the site, the learner and sim robots as processes, then its outputs."""

from __future__ import annotations

import json
import subprocess
import sys

from fleet.testing import free_port


def test_fleet_demo_runs_the_loop_and_leaves_its_figures(tmp_path):
    data = tmp_path / "demo-data"
    argv = [sys.executable, "-m", "fleet.cli", "demo", "--data", str(data), "--port", str(free_port()),
            "--robots", "2", "--processes", "1", "--episodes", "6", "--speed", "0", "--minutes", "4",
            "--no-waypoints"]  # the held-out and test evaluations 3 times faster; tests/robots and learner cover them
    done = subprocess.run(argv, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    out = data / "demo"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fleet_episodes"] >= 6
    first = summary["versions"][0]
    assert first["episodes"] == 0 and first["promoted"]  # the shipped policy, published by the learner
    assert first["change"] == "shipped" and summary["earlier_episodes"] == 0 and 0 < summary["wall_s"] < 400
    assert "the dashboard at http://127.0.0.1:" in done.stdout and "fleet demo: done in" in done.stdout
    test = summary["test"]["zero-shot"]
    assert test["version"] == first["version"] and test["worlds"] == 100 and 0 <= test["success_rate"] <= 1
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| control-v1 |" in (out / "summary.md").read_text()
    assert {p.name for p in (out / "journals").iterdir()} == {"gateway.mcap", "registry.mcap", "learner.mcap"}
    # every process was stopped: nothing of the demo is left listening
    assert "died" not in done.stdout + done.stderr
