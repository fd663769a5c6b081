import argparse
import json

import cv2

from sim import cli


def main(argv: list[str]) -> int:
    """`fleet <argv>` with only the sim commands registered (as fleet.cli does for all)."""
    parser = argparse.ArgumentParser(prog="fleet")
    cli.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_fleet_sim_render_writes_the_pngs(tmp_path, capsys):
    assert main(["sim", "render", "--seed", "3", "--out", str(tmp_path), "--scale", "2"]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {f"seed3_{k}.png" for k in ("top", "rgb", "depth", "segmentation")}
    seg = cv2.imread(str(tmp_path / "seed3_segmentation.png"), cv2.IMREAD_GRAYSCALE)
    assert seg.shape == (180, 320) and 0 < (seg > 0).mean() < 1
    top = cv2.imread(str(tmp_path / "seed3_top.png"))
    assert top is not None and top.std() > 10
    assert str(tmp_path / "seed3_top.png") in capsys.readouterr().out


def test_fleet_sim_spec_prints_json(capsys):
    assert main(["sim", "spec", "--seed", "4"]) == 0
    spec = json.loads(capsys.readouterr().out)
    assert spec["seed"] == 4 and len(spec["rooms"]) >= 1
