"""`fleet demo`: the whole loop of the paper on one machine, as separate processes on the bus.

The router, gateway, registry, dashboard and the online learner, and `robots` simulated robots
in `processes` processes, each robot an authenticated worker's. The fleet drives worlds of a
shifted distribution (layouts never seen in pretraining, noisy actuation and tracking) starting
from the shipped pretrained policy; the learner fine-tunes it online and publishes a version every
`publish_every` episodes, which the robots switch to in real time. At the end: a PNG learning
curve, a summary table (Markdown) and the journals as Foxglove MCAP, under <data>/demo/.
"""

from __future__ import annotations

import json
import secrets
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import zenoh

from bus import client, keys, policies
from bus.blobs import BlobStore
from bus.errors import FleetError
from bus.progress import bar as progress_bar
from bus.session import close_session, open_session
from bus.site import Site, write_private
from contracts.learner import VersionTrained
from fleet.export.foxglove import export_journal
from fleet.launcher import Supervisor, core_processes, python_module

WINDOW = 20  # episodes in the rolling success rate
TEST_WORLDS, TEST_FIRST = 100, 950_000_000  # the final test: apart from the learner's held-out worlds


@dataclass(frozen=True)
class DemoConfig:
    """Each field is a `fleet demo` option; HELP says what it is, LIMITS what it may be."""

    robots: int = 8
    processes: int = 2
    episodes: int = 200
    minutes: float = 14.0
    publish_every: int = 20
    speed: float = 1.0
    seed: int = 0
    waypoints: bool | None = None

    def __post_init__(self) -> None:
        for name, (lo, hi) in LIMITS.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ValueError(f"--{name.replace('_', '-')} {value:g}: give {lo:g} to {hi:g}")
        if self.processes > self.robots:
            raise ValueError(f"--processes {self.processes}: at most --robots ({self.robots})")


HELP = {
    "robots": "simulated robots, each a worker's",
    "processes": "robot processes they are shared among",
    "episodes": "policy episodes the fleet drives before the demo ends",
    "minutes": "and at the latest after this long",
    "publish_every": "the learner publishes a fine-tuned version every this many episodes",
    "speed": "sim seconds per real second, each robot: the fleet's pace against the learner's "
             "(0: as fast as the CPU allows)",
    "seed": "of the worlds, the robots and the learner",
    "waypoints": "drive toward waypoints from the robots' own maps (contracts.policy.waypoints), or straight at "
                 "the goal (--no-waypoints), the learner measuring its versions so; unset: as the policy was trained",
}
LIMITS = {"robots": (1, 1000), "processes": (1, 64), "episodes": (1, 100_000), "minutes": (0.5, 1440),
          "publish_every": (1, 100_000), "speed": (0, 100)}


def worker_names(n: int) -> list[str]:
    return [f"worker-{i:02d}" for i in range(1, n + 1)]


def add_workers(session: zenoh.Session, site: Site, cfg: DemoConfig) -> list[Path]:
    """The demo's crowd workers, one user per robot (passwords kept 0600 under <data>/demo/), and
    one {user: password} file per robots process."""
    path = site.data / "demo" / "workers.json"
    workers: dict[str, str] = json.loads(path.read_text()) if path.exists() else {}
    known = {u["name"] for u in client.gateway(session, "user.list", retry_s=10)}
    for name in worker_names(cfg.robots):
        workers.setdefault(name, secrets.token_urlsafe(16))
        if name not in known:
            client.gateway(session, "user.add", {"name": name, "password": workers[name]}, timeout=5, retry_s=30)
    write_private(path, json.dumps(workers, indent=2))
    names = worker_names(cfg.robots)
    per = -(-cfg.robots // cfg.processes)
    files = []
    for p in range(0, cfg.robots, per):
        part = site.data / "demo" / f"workers-{p // per + 1}.json"
        write_private(part, json.dumps({n: workers[n] for n in names[p:p + per]}))
        files.append(part)
    return files


def policy_episodes(session: zenoh.Session) -> list[dict[str, Any]]:
    eps = client.gateway(session, "episodes", retry_s=10)
    return sorted((e for e in eps if e["mode"] == "policy" and e["accepted"]), key=lambda e: e["time_ns"])


def rolling_success(eps: list[dict[str, Any]], window: int = WINDOW) -> list[float]:
    wins = [e["stop_reason"] == "goal_reached" for e in eps]
    return [sum(wins[max(0, i + 1 - window): i + 1]) / len(wins[max(0, i + 1 - window): i + 1])
            for i in range(len(wins))]


def robots_online(session: zenoh.Session) -> int:
    return sum(1 for r in session.liveliness().get(keys.live("robot", "**"), timeout=2) if r.ok)


def learner_status(session: zenoh.Session) -> dict[str, Any]:
    return client.call(session, keys.command("learner", "status"), timeout=10, retry_s=10)


def plot(eps: list[dict[str, Any]], versions: list[VersionTrained], out: Path,
         test: dict[str, dict[str, Any]] | None = None) -> Path:
    """The fleet's rolling success, each version on the held-out worlds (filled: promoted), and the
    test worlds' figures of the zero-shot and the last promoted version."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    rolling = rolling_success(eps)
    ax.plot(range(1, len(eps) + 1), rolling, color="tab:blue", label=f"fleet episodes, rolling {WINDOW}")
    xs = [v.episodes for v in versions]
    ys = [v.figures["success_rate"] for v in versions]
    ax.plot(xs, ys, "--", color="tab:orange", lw=1)
    for promoted, label in ((True, "a version on held-out worlds, promoted"), (False, "a version not promoted")):
        pick = [(x, y) for x, y, v in zip(xs, ys, versions, strict=True) if v.promoted == promoted]
        if pick:
            ax.plot(*zip(*pick, strict=True), "o", color="tab:orange", mfc="tab:orange" if promoted else "white",
                    label=label)
    span = max([1, *xs, len(eps)])
    last_x, above = -span, True
    for x, y, v in zip(xs, ys, versions, strict=True):
        above = not above if x - last_x < 0.06 * span else True  # neighbours' labels above and below
        ax.annotate(v.version.replace("control-", ""), (x, y), textcoords="offset points",
                    xytext=(0, 6 if above else -12), ha="center", fontsize=7)
        last_x = x
    for role, r in (test or {}).items():
        ax.plot([r["episodes"]], [r["success_rate"]], "s", color="tab:green", ms=10, mfc="none", mew=1.5,
                label=f"the first and last promoted on {r['worlds']} test worlds" if role == "zero-shot" else None)
    low = min([*rolling, *ys, *(r["success_rate"] for r in (test or {}).values()), 0.9])
    ax.axhline(0.9, color="grey", lw=0.5, ls=":")
    ax.annotate("0.9", (span, 0.9), textcoords="offset points", xytext=(2, -3), fontsize=7, color="grey")
    ax.set(xlabel="fleet episodes learned from", ylabel="success rate", ylim=(max(0.0, low - 0.1), 1.03),
           title="Online learning on the shifted distribution")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def summary_table(versions: list[VersionTrained], eps: list[dict[str, Any]], earlier: int = 0) -> str:
    rows = ["| version | parent | change | wheel scale | episodes | success | collisions | SPL | goal distance (m) "
            "| promoted |", "|---|---|---|---|---|---|---|---|---|---|"]
    for v in versions:
        f = v.figures
        scale = v.scale
        rows.append(f"| {v.version} | {v.parent or '-'} | {v.made} | {scale[0]:.3f}, {scale[1]:.3f} | "
                    f"{v.episodes} | {f['success_rate']:.2f} | {f['collision_rate']:.2f} | {f['spl']:.2f} | "
                    f"{f['goal_distance_m']:.2f} | {'yes' if v.promoted else 'no'} |")
    by_version: dict[str, list[bool]] = {}
    for e in eps:
        by_version.setdefault(e["policy_version"], []).append(e["stop_reason"] == "goal_reached")
    # the count can pass --episodes: robots finishing an episode while the demo stops them still upload it
    before = f" ({earlier} of them in earlier runs in this data folder)" if earlier else ""
    rows += ["", f"The fleet drove {len(eps)} policy episodes{before}:", "",
             "| version the fleet drove | episodes | fleet success |", "|---|---|---|"]
    rows += [f"| {v} | {len(w)} | {statistics.mean(w):.2f} |" for v, w in by_version.items()]
    return "\n".join(rows)


def test_figures(site: Site, versions: list[VersionTrained], shas: dict[str, str],
                 waypoints: bool | None = None) -> dict[str, dict[str, Any]]:
    """The zero-shot version and the last promoted one on test worlds of the fleet's distribution
    that neither pretraining nor the learner's promotion decisions ever saw (an unbiased figure:
    promotion picks the best version on its own held-out worlds, which flatters them)."""
    from services.learner.export import OnnxPolicy  # lazy: torch; `fleet` starts without it
    from services.learner.online import OnlineConfig, heldout  # lazy: torch; `fleet` starts without it

    promoted = [v for v in versions if v.promoted]
    if not promoted:
        return {}
    blobs = BlobStore(site.service_dir("registry") / "blobs")
    cfg = OnlineConfig(eval_episodes=TEST_WORLDS, eval_first=TEST_FIRST, waypoints=waypoints)
    out = {}
    for role, v in (("zero-shot", promoted[0]), ("last promoted", promoted[-1])):
        path = site.data / "demo" / f"{v.version}.onnx"
        path.write_bytes(blobs.get(shas[v.version]))
        policy = OnnxPolicy(path)
        figures = heldout(policy, policy.spec, cfg).figures
        out[role] = {**figures, "version": v.version, "change": v.made, "episodes": v.episodes,
                     "worlds": figures["episodes"]}
    return out


def test_table(test: dict[str, dict[str, Any]]) -> str:
    rows = [f"On {TEST_WORLDS} test worlds of the fleet's distribution (eval split from {TEST_FIRST}):", "",
            "| | version | change | fleet episodes | success | collisions | SPL |", "|---|---|---|---|---|---|---|"]
    rows += [f"| {role} | {r['version']} | {r['change']} | {r['episodes']} | {r['success_rate']:.2f} | "
             f"{r['collision_rate']:.2f} | {r['spl']:.2f} |" for role, r in test.items()]
    return "\n".join(rows)


def run(site: Site, cfg: DemoConfig, stop: threading.Event, say: Callable[[str], None] = print) -> int:
    out = site.data / "demo"
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    sup = Supervisor(site, core_processes(site), say=say)
    try:
        sup.start()
        session = open_session(site.bus("admin"))
        try:
            files = add_workers(session, site, cfg)
            guided = {None: [], True: ["--waypoints"], False: ["--no-waypoints"]}[cfg.waypoints]
            sup.launch(python_module("learner", "services.learner.online", site,
                                     "--publish-every", str(cfg.publish_every), "--seed", str(cfg.seed), *guided))
            for p, workers in enumerate(files, 1):
                sup.launch(python_module(f"robots-{p}", "robots.sim", site, "--workers", str(workers),
                                         "--speed", str(cfg.speed), "--seed", str(cfg.seed * 1000 + p), *guided))
            where = sup.dashboard_url() or f"(see {site.log_path('dashboard')})"
            processes = f"{cfg.processes} process" + ("es" if cfg.processes > 1 else "")
            say(f"fleet demo: {cfg.robots} robots in {processes}; the dashboard at {where}, "
                f"logs in {site.data / 'logs'}")
            earlier = len(policy_episodes(session))
            if earlier:
                say(f"fleet demo: {site.data} holds {earlier} policy episodes of an earlier run; this one carries "
                    "on from them (the learner's versions and the journals too), and its summary counts them; "
                    "give a new --data for a fresh run")
            rc = _watch(session, sup, cfg, stop, already=earlier)
            eps = policy_episodes(session)
            versions = [VersionTrained.from_body(v, "a version in the learner's status")
                        for v in learner_status(session)["versions"]]
            shas = {v["version"]: v["sha"] for v in client.call(session, keys.command("registry", "list"), {})}
        finally:
            close_session(session)
    finally:
        sup.stop_all()
    say(f"fleet demo: the first and the last live version on {TEST_WORLDS} test worlds ...")
    test = test_figures(site, versions, shas, cfg.waypoints)
    png = plot(eps, versions, out / "learning_curve.png", test)
    table = summary_table(versions, eps, earlier) + "\n\n" + test_table(test)
    (out / "summary.md").write_text(table + "\n")
    wall_s = round(time.monotonic() - started)
    (out / "summary.json").write_text(json.dumps({
        "config": asdict(cfg), "versions": [{**v.to_body(), "change": v.made} for v in versions], "test": test,
        "fleet_episodes": len(eps), "earlier_episodes": earlier, "wall_s": wall_s}, indent=2))
    for service in ("gateway", "registry", "learner"):
        export_journal(site.data, service, out / "journals" / f"{service}.mcap")
    say(table)
    say(f"fleet demo: done in {wall_s / 60:.1f} min; learning curve {png}, summary {out / 'summary.md'}, "
        f"journals {out / 'journals'}")
    return rc


def _watch(session: zenoh.Session, sup: Supervisor, cfg: DemoConfig, stop: threading.Event, already: int = 0) -> int:
    """Until this run's fleet has driven cfg.episodes policy episodes (a data folder used before has `already`)."""
    deadline = time.monotonic() + cfg.minutes * 60
    with progress_bar(total=cfg.episodes, unit="ep", dynamic_ncols=True, desc="fleet episodes") as bar:
        while not stop.is_set() and time.monotonic() < deadline:
            if sup.check():
                return 1
            try:
                eps = policy_episodes(session)
                live = policies.live(session, "control", timeout=3)["version"]
                online = robots_online(session)
            except FleetError:
                stop.wait(2)
                continue
            bar.n = min(len(eps) - already, cfg.episodes)
            success = rolling_success(eps)[-1] if eps else 0.0
            bar.set_postfix(success=f"{success:.2f}", live=live, robots=online, refresh=False)
            bar.update(0)  # redraws at the bar's interval (every 30 s into a log file)
            if len(eps) - already >= cfg.episodes:
                return 0
            stop.wait(2)
    return 0
