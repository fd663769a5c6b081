import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fleet.commands import learner as cli
from services.learner import PRETRAINED, SHIPPED


def run(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="fleet")
    cli.register(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(argv)
    return args.func(args)


def test_eval_json_of_one_policy(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["eval", "--policy", "unicycle", "--episodes", "3", "--seed", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"success_rate", "goal_distance_m", "collision_rate", "spl"} <= set(out)
    assert out["episodes"] == 3 and 0 <= out["success_rate"] <= 1
    assert (out["policy"], out["worlds"], out["robot"], out["split"], out["first_seed"], out["waypoints"]) == (
        "unicycle", "eval", "ideal", "eval", 1_000_000_005, False)


def test_eval_with_waypoints_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["eval", "--episodes", "2", "--waypoints"]) == 0
    assert "toward the robot's own waypoints" in capsys.readouterr().out


def test_eval_with_waypoints_guides_only_the_policies_that_see_the_boundary(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["eval", "--policy", "depthrays", "--policy", "ours", "--episodes", "1", "--waypoints"]) == 0
    assert "toward the robot's own waypoints: ours; straight at the goal: depthrays" in capsys.readouterr().out
    assert run(["eval", "--policy", "depthrays", "--policy", "ours", "--episodes", "1", "--waypoints", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (out["depthrays"]["waypoints"], out["ours"]["waypoints"]) == (False, True)


def test_eval_drives_each_policy_as_it_was_trained_unless_told(capsys: pytest.CaptureFixture[str]) -> None:
    def guided(*flags: str) -> tuple[bool, bool]:
        assert run(["eval", "--policy", "unicycle", "--policy", "ours", "--episodes", "1", "--json", *flags]) == 0
        out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        return out["unicycle"]["waypoints"], out["ours"]["waypoints"]

    assert guided() == (False, True)  # the shipped policy was trained toward waypoints, the unicycle is straight
    assert guided("--no-waypoints") == (False, False)
    assert guided("--waypoints") == (True, True)


def test_eval_all_prints_a_table_and_a_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "eval.png"
    assert run(["eval", "--policy", "all", "--episodes", "2", "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    for name in ("unicycle", "depthrays", "ours"):
        assert name in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_draws_the_failed_episodes_from_above(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "failures.png"
    # the unicycle alone, blind to obstacles, fails in some of these worlds
    assert run(["eval", "--policy", "unicycle", "--episodes", "6", "--failures", str(png)]) == 0
    assert f"failures of unicycle: {png}" in capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert run(["eval", "--policy", "unicycle", "--policy", "ours", "--episodes", "2", "--failures", str(png)]) == 0
    assert (tmp_path / "unicycle-failures.png").is_file() and (tmp_path / "ours-failures.png").is_file()


def test_a_trace_per_episode_says_how_it_ended() -> None:
    from contracts.policy.unicycle import UnicyclePolicy
    from services.learner import evaluate as E
    from sim.envspec import split_seeds

    traces: list[E.Trace] = []
    eps = E.episodes(UnicyclePolicy(), UnicyclePolicy().spec, split_seeds("eval", 4), traces=traces)
    assert [t.reason == "goal" for t in traces] == [bool(e["success"]) for e in eps]
    assert all(len(t.trajectory) == e["steps"] + 1 for t, e in zip(traces, eps, strict=True))


def test_eval_refuses_bad_input_with_what_to_give(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fleet.testing import tiny_policy_onnx

    with pytest.raises(SystemExit):
        run(["eval", "--episodes", "0"])
    assert "give at least 1" in capsys.readouterr().err
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    (tmp_path / "foreign.onnx").write_bytes(tiny_policy_onnx()[0])  # valid ONNX, not a policy of ours
    for name, what in (("junk.onnx", "an exported policy"), ("junk.pt", "a pretraining checkpoint"),
                       ("foreign.onnx", "an exported policy")):
        with pytest.raises(SystemExit, match=f"cannot load it as {what}.*fleet learner ship"):
            run(["eval", "--policy", str(tmp_path / name), "--episodes", "1"])


def test_default_policy_is_the_shipped_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["eval", "--episodes", "1", "--json"]) == 0
    assert "success_rate" in json.loads(capsys.readouterr().out)


def test_pretrain_command_records_init_and_gaps() -> None:
    from services.learner import pretrain

    p = cli.add_pretrain_arguments(argparse.ArgumentParser())
    with pytest.raises(SystemExit, match="no such checkpoint"):
        pretrain.config_of(p.parse_args(["--out", "r", "--init", "runs/none/best.pt"]))
    init = str(Path(pretrain.__file__).parent / "pretrained" / "sac.pt")
    cfg = pretrain.config_of(p.parse_args(["--out", "r", "--init", init, "--gaps", "randomized"]))
    assert (cfg.init, cfg.gaps) == (init, "randomized")
    again = pretrain.config_of(p.parse_args(pretrain.command_of(cfg, "r").split()[3:]))
    assert again == cfg
    assert pretrain.config_of(p.parse_args(["--out", "r"])).gaps == "none"
    tuned = pretrain.config_of(p.parse_args(["--out", "r", "--init", init, "--anneal", "--policy-lr", "1e-4",
                                             "--q-lr", "3e-4", "--learning-starts", "500", "--eval-episodes", "20",
                                             "--reverse-to-turn", "--n-step", "3", "--detour-fraction", "0.5"]))
    assert (tuned.anneal, tuned.sac.policy_lr, tuned.sac.q_lr, tuned.learning_starts, tuned.eval_episodes,
            tuned.sac.reverse_to_turn, tuned.sac.n_step, tuned.detour_fraction) == (
                True, 1e-4, 3e-4, 500, 20, True, 3, 0.5)
    assert pretrain.config_of(p.parse_args(pretrain.command_of(tuned, "r").split()[3:])) == tuned
    # --waypoints: all episodes, or a share of them; a rays policy does not see what they map
    for args, share in ((["--waypoints"], 1.0), (["--waypoints", "0.5"], 0.5), ([], 0.0)):
        cfg = pretrain.config_of(p.parse_args(["--out", "r", *args]))
        assert cfg.waypoints == share
        assert pretrain.config_of(p.parse_args(pretrain.command_of(cfg, "r").split()[3:])) == cfg
    with pytest.raises(SystemExit, match="share of episodes in"):
        pretrain.config_of(p.parse_args(["--out", "r", "--waypoints", "2"]))
    with pytest.raises(SystemExit, match="rays policy does not see"):
        pretrain.config_of(p.parse_args(["--out", "r", "--waypoints", "--obs", "rays"]))


def test_eval_compare_is_paired_on_the_selection_worlds(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from contracts.policy.unicycle import UnicyclePolicy
    from services.learner import evaluate as E
    from sim.envspec import split_seeds

    argv = ["eval", "--policy", "unicycle", "--policy", "ours", "--compare", "--worlds", "selection",
            "--episodes", "4"]
    assert run([*argv, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    test = out["ours"]["vs_first"]
    assert test["wins"] + test["losses"] <= 4 and 0 < test["p_better"] <= 1
    # the worlds are the selection's, not the eval split's
    seeds = split_seeds("train", 4, first=cli.SELECTION_FIRST)
    assert out["unicycle"]["success_rate"] == E.evaluate(UnicyclePolicy(), UnicyclePolicy().spec, seeds)["success_rate"]
    assert run(argv) == 0
    assert "ours vs unicycle: wins" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="two or more"):
        run(["eval", "--policy", "ours", "--compare"])
    with pytest.raises(SystemExit, match="no such policy"):
        run(["eval", "--policy", str(tmp_path / "none.onnx")])


def test_eval_runs_a_pretraining_checkpoint_as_its_onnx_export(capsys: pytest.CaptureFixture[str]) -> None:
    from services.learner import evaluate as E
    from services.learner.export import CheckpointPolicy, OnnxPolicy
    from sim.envspec import split_seeds

    ckpt = PRETRAINED / "sac.pt"
    torch_policy, onnx_policy = CheckpointPolicy(ckpt), OnnxPolicy(SHIPPED["ours"])
    seeds = split_seeds("eval", 2)
    torch_eps = E.episodes(torch_policy, torch_policy.spec, seeds)
    onnx_eps = E.episodes(onnx_policy, onnx_policy.spec, seeds)
    assert [e["success"] for e in torch_eps] == [e["success"] for e in onnx_eps]
    assert run(["eval", "--policy", str(ckpt), "--episodes", "1", "--json"]) == 0
    assert "success_rate" in json.loads(capsys.readouterr().out)


def test_eval_counts_the_collisions_on_the_rear_bumper(capsys: pytest.CaptureFixture[str]) -> None:
    # eq. 1 alone reverses toward a goal behind, into what the camera cannot see: 1 of its 20 collisions here
    assert run(["eval", "--policy", "unicycle", "--worlds", "selection", "--episodes", "30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0 < out["rear_collision_rate"] < out["collision_rate"]


def test_motors_refuses_bad_input_with_what_to_give(tmp_path: Path) -> None:
    from bus.errors import FleetError

    with pytest.raises(SystemExit, match="go together"):
        run(["learner", "motors", "--data", str(tmp_path), "--calibrate", str(tmp_path / "p.onnx")])
    with pytest.raises(FleetError, match="no gateway journal"):
        run(["learner", "motors", "--data", str(tmp_path)])


def test_eval_on_the_fleets_worlds_drives_the_fleets_robots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from services.learner.calibration import calibrated

    cal = tmp_path / "calibrated.onnx"
    cal.write_bytes(calibrated(SHIPPED["ours"].read_bytes(), (1.0, 0.8)))
    figures = {}
    for robot in ("field", "ideal"):
        run(["eval", "--worlds", "fleet-heldout", "--robot", robot, "--episodes", "3", "--policy", "ours",
             "--policy", str(cal), "--compare", "--json"])
        figures[robot] = json.loads(capsys.readouterr().out)
    # the weak motor and the delay change every drive; the calibrated copy drives differently from the plain one
    assert figures["field"]["ours"]["return"] != figures["ideal"]["ours"]["return"]
    calibrated_figures = figures["field"][str(cal)]
    assert calibrated_figures["return"] != figures["field"]["ours"]["return"]
    assert calibrated_figures["vs_first"]["wins"] + calibrated_figures["vs_first"]["losses"] <= 3


def test_the_online_learner_and_the_demo_take_waypoints_as_a_switch() -> None:
    from fleet.commands import demo
    from services.learner import online

    p = argparse.ArgumentParser()
    online.add_arguments(p)
    assert online.config_of(p.parse_args([])).waypoints is None  # as the policy was trained
    assert online.config_of(p.parse_args(["--waypoints"])).waypoints is True
    assert online.config_of(p.parse_args(["--waypoints", "--no-waypoints"])).waypoints is False
    # the versions it trains say how the fleet drove, where it is told
    shipped = online.load_sac(PRETRAINED / "sac.pt")[1]
    assert online.as_driven(shipped, online.OnlineConfig()) == shipped and shipped.toward == "waypoints"
    assert online.as_driven(shipped, online.OnlineConfig(waypoints=False)).toward == "goal"
    top = argparse.ArgumentParser(prog="fleet")
    demo.register(top.add_subparsers(dest="command", required=True))
    assert top.parse_args(["demo"]).waypoints is None
    assert top.parse_args(["demo", "--waypoints"]).waypoints is True
    assert top.parse_args(["demo", "--no-waypoints"]).waypoints is False



def test_fleet_demo_refuses_options_out_of_range_before_making_anything(tmp_path: Path) -> None:
    for argv, said in ((["--robots", "0"], "--robots 0: give 1 to 1000"), (["--speed", "-1"], "--speed -1: give 0"),
                       (["--robots", "2", "--processes", "3"], "--processes 3: at most --robots (2)")):
        done = subprocess.run([sys.executable, "-m", "fleet.cli", "demo", "--data", str(tmp_path / "d"), *argv],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and said in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "d").exists()
