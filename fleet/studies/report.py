"""The paper's perception tables, in simulation, from measured runs: Markdown and PNG.

Table 1 (the backbone ablation, paper Table II): for each backbone run folder (services.perception.train
output: meta.json, backbone.onnx) its training worlds and frames, held-out mIoU and boundary MAE, and
the full stack's success rate, goal distance and collision rate with that backbone (camera ->
backbone -> boundary -> the shipped control policy) on the same eval-split worlds.

Table 2 (the comparison, paper Table I, in simulation): CIL-PilotNet (fleet.studies.cil run
folder), DepthRays (the learner's shipped rays policy, services/learner/pretrained/depthrays), ours
zero-shot (the shipped policy with the shipped backbone on the camera), the ground-truth boundary
policy it was trained with, and ours after fleet fine-tuning where a fine-tuned policy is given
(`--finetuned`: an ONNX file, or the `<data>/demo` folder of a `fleet demo` run, whose summary.json names
the last promoted version and the fleet episodes it learned from, and which holds its `<version>.onnx`).
The fine-tuned policy learned on the fleet's robots (contracts.policy.worlds: a weak left motor, actuation delay,
noisy tracking), so it is measured twice, as zero-shot is beside it: in the eval worlds of the other rows,
and in the same worlds driven by the fleet's robots (the distribution it was fine-tuned for), there with the
camera and the backbone and with the simulator's (noisy) boundary that the fleet's episodes gave it.

Every figure is read from a run's own files or measured here (stack figures are measured on demand
and kept in each run folder as stack-<episodes>.json, so a second report reuses them). Nothing is
typed in by hand; a row whose run is missing says so.
"""

from __future__ import annotations

import hashlib
import json
import os
import textwrap
from pathlib import Path
from typing import Any

from bus.progress import bar as progress_bar

ROOT = Path(__file__).resolve().parents[2]
LEARNER = ROOT / "services" / "learner" / "pretrained"
PERCEPTION = ROOT / "services" / "perception" / "pretrained"
NAV = ("success_rate", "goal_distance_m", "collision_rate")


def _json(p: Path) -> dict[str, Any] | None:
    try:
        return json.loads(p.read_text())
    except (FileNotFoundError, ValueError):
        return None


def _shown(p: Path) -> str:
    """A path as the report names it: relative to the repository where it is in it."""
    return str(p.resolve().relative_to(ROOT)) if p.resolve().is_relative_to(ROOT) else str(p)


def stack_figures(backbone: Path | None, episodes: int, cache: Path, policy: Path = LEARNER / "policy.onnx",
                  say=print, fleet_robots: bool = False, progress: bool = False) -> dict[str, Any]:
    """The navigation figures of `policy` on eval-split worlds, features from `backbone` on the
    camera (None: the simulator's boundary), driven by ideal robots or by the fleet's
    (`fleet_robots`: contracts.policy.worlds.WorldPlan's rooms and gaps); kept in `cache`, and reused
    only for the same policy and backbone files (by hash: a newly shipped policy is measured again);
    `progress`: a bar over the episodes on stderr while it measures."""
    models = {"policy_sha": hashlib.sha256(policy.read_bytes()).hexdigest(),
              "backbone_sha": hashlib.sha256(backbone.read_bytes()).hexdigest() if backbone else None}
    got = _json(cache)
    if got is not None and got.get("episodes") == episodes and all(got.get(k) == v for k, v in models.items()):
        return got
    os.environ.setdefault("MUJOCO_GL", "egl")
    from fleet.studies import stack  # lazy: mujoco reads MUJOCO_GL, set above
    from services.learner.export import OnnxPolicy  # lazy: mujoco reads MUJOCO_GL, set above

    say(f"measuring {policy.name} with {backbone or 'the ground-truth boundary'} on {episodes} eval worlds"
        f"{' (the fleet robots)' if fleet_robots else ''} ...")
    feats = stack.backbone_features(backbone) if backbone else stack.gt_features
    where: dict[str, Any] = {}
    if fleet_robots:
        from contracts.policy.worlds import WorldPlan  # lazy: mujoco reads MUJOCO_GL, set above

        plan = WorldPlan()
        where = {"ranges": plan.ranges, "gaps": plan.gaps}
    with progress_bar(total=episodes, unit="ep", desc=policy.stem, leave=False, disable=not progress) as bar:
        res = stack.evaluate_driver(stack.PolicyDriver(OnnxPolicy(policy), feats), stack.eval_seeds(episodes),
                                    on_episode=lambda _: bar.update(), **where)
    res.update(models)
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(res, indent=2))
    return res


def ablation(runs: list[Path], episodes: int, say=print, progress: bool = False) -> list[dict[str, Any]]:
    rows = []
    for run in runs:
        meta = _json(run / "meta.json")
        if meta is None or not (run / "backbone.onnx").exists():
            rows.append({"run": str(run), "missing": "no meta.json / backbone.onnx (services.perception.train)"})
            continue
        nav = stack_figures(run / "backbone.onnx", episodes, run / f"stack-{episodes}.json", say=say,
                            progress=progress)
        d, f = meta["data"], meta["figures"]
        rows.append({"run": run.name, "envs": d["envs"], "train_frames": d["train_frames"], "labels": d["labels"],
                     "depth_noise": d.get("depth_noise", 0.0), "miou": f["test_miou"],
                     "boundary_mae_px": f["test_boundary_mae_px"], **{k: nav[k] for k in NAV},
                     "episodes": nav["episodes"]})
    return rows


def finetuned_policy(path: Path) -> tuple[Path, str]:
    """The fine-tuned policy file and what it is: an ONNX file as given, or a `fleet demo` run's folder
    (`<data>/demo`, or `<data>`): the version its summary.json names as last promoted."""
    if path.is_file():
        return path, path.name
    folder = path if (path / "summary.json").exists() else path / "demo"
    summary = _json(folder / "summary.json")
    if summary is None:
        raise FileNotFoundError(f"{path} is neither an ONNX file nor a fleet demo folder with summary.json; "
                                "run `fleet demo --data DIR` and give DIR/demo")
    after = summary.get("test", {}).get("last promoted")
    if after is None:
        raise ValueError(f"{folder / 'summary.json'} names no 'last promoted' version: the demo promoted none, "
                         "or an older fleet demo wrote it (run `fleet demo` again)")
    onnx = folder / f"{after['version']}.onnx"
    if not onnx.exists():
        raise FileNotFoundError(f"{onnx} is missing; fleet demo writes it at its end (run it again)")
    return onnx, f"{after['version']} ({after['change']}) after {after['episodes']} fleet episodes"


def comparison(episodes: int, cil: Path | None, finetuned: Path | None, cache: Path, say=print,
               progress: bool = False) -> list[dict]:
    rows: list[dict[str, Any]] = []
    m = _json(cil / "meta.json") if cil else None
    if m is not None and m.get("eval", {}).get("episodes") == episodes:
        rows.append({"method": "CIL-PilotNet", "source": str(cil / "meta.json"), **{k: m["eval"][k] for k in NAV}})
    else:
        rows.append({"method": "CIL-PilotNet", "missing": f"no CIL run evaluated on {episodes} worlds "
                     "(python -m fleet.studies.cil --out DIR)"})
    m = _json(LEARNER / "depthrays" / "meta.json")
    if m is not None and m.get("eval", {}).get("episodes") == episodes:
        rows.append({"method": "DepthRays (zero-shot)", "source": "services/learner/pretrained/depthrays/meta.json",
                     **{k: m["eval"][k] for k in NAV}})
    else:
        rows.append({"method": "DepthRays (zero-shot)", "missing": f"no shipped rays eval on {episodes}"})
    rgb = stack_figures(PERCEPTION / "backbone.onnx", episodes, cache / f"ours-rgb-{episodes}.json", say=say,
                        progress=progress)
    rows.append({"method": "Ours (zero-shot, RGB -> backbone)", "source": "measured", **{k: rgb[k] for k in NAV}})
    gt = stack_figures(None, episodes, cache / f"ours-gt-{episodes}.json", say=say, progress=progress)
    rows.append({"method": "Ours, ground-truth boundary", "source": "measured", **{k: gt[k] for k in NAV}})
    if finetuned is None or not finetuned.exists():
        rows.append({"method": "Ours (<= 200 fleet episodes)", "missing": "give --finetuned POLICY.onnx or a fleet "
                     "demo's <data>/demo folder (the online learner's last promoted policy)"})
        return rows
    policy, what = finetuned_policy(finetuned)
    backbone = PERCEPTION / "backbone.onnx"
    tag = hashlib.sha256(policy.read_bytes()).hexdigest()[:12]  # its measurements are kept by its content
    ft = stack_figures(backbone, episodes, cache / f"ours-finetuned-{tag}-{episodes}.json", policy=policy, say=say,
                       progress=progress)
    rows.append({"method": f"Ours (fleet fine-tuned: {what}; RGB)", "source": str(policy), **{k: ft[k] for k in NAV}})
    for features, b, key in (("RGB", backbone, "rgb"), ("simulator's boundary", None, "gt")):
        for name, p, who in (("zero-shot", LEARNER / "policy.onnx", "ours"),
                             (f"fleet fine-tuned: {what}", policy, f"ours-finetuned-{tag}")):
            f = stack_figures(b, episodes, cache / f"{who}-{key}-fleet-{episodes}.json", policy=p, say=say,
                              fleet_robots=True, progress=progress)
            rows.append({"method": f"Ours ({name}; {features}), the fleet's robots", "source": _shown(p),
                         **{k: f[k] for k in NAV}})
    return rows


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def markdown_table(rows: list[dict[str, Any]], cols: list[str]) -> str:
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        if "missing" in r:
            key = r.get("run") or r.get("method")
            out.append(f"| {key} | " + f"not measured: {r['missing']} |" + " |" * (len(cols) - 2))
        else:
            out.append("| " + " | ".join(_cell(r.get(c, "")) for c in cols) + " |")
    return "\n".join(out)


def plot(abl: list[dict], comp: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = [r for r in comp if "missing" not in r]
    fig, ax = plt.subplots(1, 3, figsize=(16, max(3.6, 0.5 * len(c))), gridspec_kw={"width_ratios": [1, 1, 1.6]})
    a = [r for r in abl if "missing" not in r]
    names = [f"{r['envs']} env\n{r['train_frames']} fr" for r in a]
    ax[0].bar(names, [100 * r["miou"] for r in a], color="#4c72b0")
    ax[0].set_ylim(min([100 * r["miou"] for r in a] + [90]) - 2, 100)
    ax[0].set_title("backbone mIoU [%] (held-out worlds)")
    ax[1].bar(names, [r["boundary_mae_px"] for r in a], color="#dd8452")
    ax[1].set_title("boundary MAE [px]")
    ax[2].barh([textwrap.fill(r["method"], 44) for r in c], [100 * r["success_rate"] for r in c], color="#55a868")
    ax[2].tick_params(axis="y", labelsize=7)
    ax[2].set_xlim(0, 100)
    ax[2].set_title("success rate [%] (eval worlds)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def write(runs: list[Path], out: Path, episodes: int = 100, cil: Path | None = None,
          finetuned: Path | None = None, say=print, progress: bool = False) -> dict[str, Any]:
    """The report in `out`; `progress`: a bar over each measurement's episodes on stderr."""
    out.mkdir(parents=True, exist_ok=True)
    abl = ablation(runs, episodes, say, progress)
    comp = comparison(episodes, cil, finetuned, out / "cache", say, progress)
    md = [
        "# Perception report (ProceduralSim)", "",
        f"Navigation figures: one episode in each of the first {episodes} eval-split worlds, the shipped "
        "control policy (services/learner/pretrained/policy.onnx) unless the row says otherwise. Rows of "
        "\"the fleet's robots\": the same world seeds driven by the robots fleet demo fine-tunes on "
        "(contracts.policy.worlds.WorldPlan: its rooms, a weak left motor, actuation delay, noisy tracking).", "",
        "## Backbone ablation: training worlds", "",
        markdown_table(abl, ["run", "envs", "train_frames", "labels", "depth_noise", "miou", "boundary_mae_px",
                             *NAV]), "",
        "## Navigation: baselines and ours", "",
        markdown_table(comp, ["method", *NAV, "source"]), "",
        "![figures](report.png)", "",
    ]
    (out / "report.md").write_text("\n".join(md))
    plot(abl, comp, out / "report.png")
    data = {"ablation": abl, "comparison": comp, "episodes": episodes}
    (out / "report.json").write_text(json.dumps(data, indent=2))
    return data
