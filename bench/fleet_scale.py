"""A simulated fleet at scale on a real site, on this machine, in one run.

    python bench/fleet_scale.py --robots N [--quick] [--out bench/results/fleet_scale.json]

Starts a real site (`fleet up`: router, gateway, registry, dashboard as processes) in a temporary folder,
adds N / --robots-per-user workers, opens one teleop request for all of them, and starts N simulated robots
(`python -m robots.sim`, --processes of them, each robot its worker's user on the bus) that claim, drive
short episodes (--max-duration sim seconds, the planner-based sim worker), review and upload. Then, over a
measurement window:
- episodes_per_s: episodes the gateway accepted in the window, per second;
- fanout_p50_s / fanout_p99_s: the registry publishes and promotes a new control version (a different model
  each round); each robot notes the wall time it has that model (by hash) loaded; the latency from the
  publish command to that time, p50 and p99 over the robots, median over --rounds rounds. Each worker's robots
  hear the promotion on their worker's session and fetch the model by hash over it; a robot process loads
  the bytes of one hash into ONNX Runtime once (--shared-models: one fetch per robot process, too);
- cpu_percent_per_robot: CPU of the robot processes over the window / N (100 = one core);
  rss_mb_per_robot: their resident memory at the end of the window / N; the site's own CPU beside it;
- lost / duplicated: after the robots finish (SIGUSR1: no new claims, finish and upload what is started),
  each robot's report (what it put in its outbox, what the gateway answered) against the gateway's accepted
  episodes by id (the recording's sha): lost = acknowledged as accepted but not accepted at the gateway, or
  gone from the outbox without an answer; duplicated = more than one accepted episode for one claim, an
  accepted episode no robot submitted, or a request counting more episodes than were accepted for it.
  --kill-gateway: the same, with the gateway SIGKILLed in the middle of the window (and restarted).
Figures are medians over the rounds; the last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import onnx

from bus import client, keys
from bus.blobs import sha256
from fleet.benchmark import emit
from fleet.testing import LocalSite

POLICY = Path(__file__).resolve().parents[1] / "services" / "learner" / "pretrained" / "policy.onnx"
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (/proc: no psutil here)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def threads_of(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/task"))
    except OSError:
        return 0


def percentile(xs: list[float], q: float) -> float:
    """Nearest-rank percentile (q in 0..100) of a non-empty list."""
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))]


def model_round(r: int) -> tuple[bytes, dict]:
    """The shipped policy with a note that makes its bytes (and hash) new each round; its spec from its graph."""
    m = onnx.load_from_string(POLICY.read_bytes())
    m.doc_string = f"fleet_scale round {r} {time.time_ns()}"

    def spec(values) -> dict:
        return {v.name: {"shape": [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim],
                         "dtype": "float32"} for v in values}

    return m.SerializeToString(), {"inputs": spec(m.graph.input), "outputs": spec(m.graph.output)}


def publish(site: LocalSite, r: int) -> tuple[str, float]:
    """Publishes and promotes a new control version; returns its model's sha and the wall time of the send."""
    model, spec = model_round(r)
    t = time.time()
    client.call(site.admin(), keys.command("registry", "publish"),
                {"kind": "control", "spec": spec, "promote": True, "note": f"fleet_scale round {r}"},
                bulk=model, retry_s=10, timeout=30)
    return sha256(model), t


def add_users(site: LocalSite, users: dict[str, str]) -> None:
    """Adds the workers at once (the gateway hashes passwords on its prepare pool; one router reload)."""
    errors: list[Exception] = []

    def add(name: str, password: str) -> None:
        # Each added user rewrites the router's users and the router reloads, dropping the gets in flight
        # (they end in Zenoh's own timeout error, not the gateway's): short timeouts, and retries of the same
        # command_id, which the gateway answers once.
        deadline = time.monotonic() + 90
        while True:
            try:
                client.gateway(site.admin(), "user.add", {"name": name, "password": password},
                               command_id=f"fleet-scale-add-{name}", timeout=5)
                return
            except Exception as e:  # reported below
                if time.monotonic() > deadline:
                    errors.append(e)
                    return
                time.sleep(0.3)

    threads = [threading.Thread(target=add, args=kv) for kv in users.items()]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    deadline = time.monotonic() + 60
    while set(site.site.user_keys()) < set(users):
        if time.monotonic() > deadline:
            raise TimeoutError("the router's user file never listed every worker")
        time.sleep(0.2)


def robots_online(site: LocalSite) -> int:
    try:
        return len(list(site.admin().liveliness().get(keys.live("robot", "**"), timeout=2)))
    except Exception:  # the router reloads when the users change
        return 0


def measure(args: argparse.Namespace) -> dict:
    n, k = args.robots, min(args.robots_per_user, args.robots)
    users = {f"w{i:04d}": f"pw-{i}-fleet-scale" for i in range(math.ceil(n / k))}
    names = sorted(users)
    procs_n = max(1, min(args.processes, len(names)))
    timings: dict[str, float] = {}
    with (tempfile.TemporaryDirectory(dir=args.workdir) as tmp,
          LocalSite(Path(tmp) / "site", restart=args.kill_gateway) as site):
        workers = Path(tmp) / "workers.json"
        workers.write_text(json.dumps(users))
        # Workers split over the processes; the last user may have fewer robots (N not a multiple of K).
        procs, reports, logs = [], [], []
        per = math.ceil(len(names) / procs_n)
        # The robot processes start first (imports, the bus keys) while the gateway hashes the new users'
        # passwords; until the router knows a worker, their session retries.
        t = time.perf_counter()
        for p in range(procs_n):
            mine = names[p * per:(p + 1) * per]
            if not mine:
                continue
            last = mine[-1] == names[-1] and n % k
            groups = [(mine[:-1], k), (mine[-1:], n % k)] if last else [(mine, k)]
            for g, (group, per_user) in enumerate(groups):
                if not group or not per_user:
                    continue
                report = Path(tmp) / f"report-{p}-{g}.json"
                log = Path(tmp) / f"robots-{p}-{g}.log"
                argv = [sys.executable, "-m", "robots.sim", "--data", str(site.data), "--workers", str(workers),
                        "--only", ",".join(group), "--robots-per-user", str(per_user), "--seed", str(p * 7 + g),
                        "--max-duration", str(args.max_duration), "--max-driving", str(args.max_driving),
                        "--report", str(report)] + ([] if args.shared_models else ["--models-per-worker"])
                with open(log, "w") as f:
                    procs.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=f))
                reports.append(report)
                logs.append(log)
        t_add = time.perf_counter()
        add_users(site, users)
        timings["add_users_s"] = time.perf_counter() - t_add
        deadline = time.monotonic() + args.start_timeout
        while (online := robots_online(site)) < n:
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                raise RuntimeError(f"only {online} of {n} robots came online; see {logs[0]}:\n"
                                   + logs[0].read_text()[-3000:])
            time.sleep(0.5)
        timings["robots_online_s"] = time.perf_counter() - t
        # Idle: every robot on the bus, no request open (each looks at the requests every ~3 s, and listens).
        site_pids = [pid for name, pid in site.pids().items() if name != "supervisor"]
        idle_cpu0 = {pid: cpu_s(pid) for pid in [p.pid for p in procs] + site_pids}
        t = time.perf_counter()
        time.sleep(args.idle)
        idle_s = time.perf_counter() - t
        idle_cpu = {pid: (cpu_s(pid) - c0) / idle_s * 100 for pid, c0 in idle_cpu0.items()}
        names_of = {pid: name for name, pid in site.pids().items()}
        idle_robots_pct = sum(idle_cpu[p.pid] for p in procs)
        idle_site_pct = {names_of[pid]: round(idle_cpu[pid], 1) for pid in site_pids}
        rid = site.gateway("request.create", {"policy": "teleop", "task": "fleet_scale", "users": ["*"],
                                              "episodes": 100_000, "lease_s": 120.0})["request_id"]
        time.sleep(args.warmup)  # every robot has claimed and driven a little: the steady state

        t0_wall, t0 = time.time(), time.perf_counter()
        cpu0 = {p.pid: cpu_s(p.pid) for p in procs}
        site_cpu0 = {pid: cpu_s(pid) for pid in site_pids}
        rounds = []
        gap = args.window / args.rounds
        killer = None
        if args.kill_gateway:  # SIGKILL mid-window; `fleet up --restart` starts it again
            killer = threading.Timer(args.window / 2, lambda: site.kill("gateway"))
            killer.start()
        for r in range(args.rounds):
            time.sleep(max(0.0, t0 + r * gap + gap / 4 - time.perf_counter()))
            rounds.append(publish(site, r))
        if killer is not None:
            killer.join()
        time.sleep(max(0.0, t0 + args.window - time.perf_counter()))
        window = time.perf_counter() - t0
        t1_wall = time.time()
        cpu = sum(cpu_s(p.pid) - cpu0[p.pid] for p in procs)
        site_cpu = {name: cpu_s(pid) - site_cpu0[pid] for name, pid in site.pids().items() if pid in site_cpu0}
        rss = sum(rss_mb(p.pid) for p in procs)
        threads = sum(threads_of(p.pid) for p in procs)

        # Finish: no new claims; what is being driven is finished and uploaded; each process writes its report.
        t = time.perf_counter()
        for p in procs:
            p.send_signal(signal.SIGUSR1)
        for p in procs:
            try:
                p.wait(args.finish_timeout)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGTERM)
                p.wait(30)
        timings["finish_s"] = time.perf_counter() - t
        loaded = [json.loads(rep.read_text()) for rep in reports if rep.exists()]
        robots = [r for rep in loaded for r in rep["robots"]]
        process_reports = [rep["process"] for rep in loaded]
        if args.keep:
            import shutil

            for f in [*logs, *reports]:
                shutil.copy(f, args.keep / f.name) if f.exists() else None
        episodes = site.gateway("episodes", {}, timeout=30)
        request = next(q for q in site.gateway("request.list", {}) if q["request_id"] == rid)

    # ---- figures ----
    in_window = [e for e in episodes if e["accepted"] and t0_wall * 1e9 <= e["time_ns"] <= t1_wall * 1e9]
    fan_p50, fan_p99, fan_max, missing = [], [], [], 0
    for sha, t_pub in rounds:
        lat = []
        for rb in robots:
            if sha in rb["models_loaded"]:
                lat.append(rb["models_loaded"][sha] - t_pub)
            else:
                missing += 1
                lat.append(t1_wall - t_pub)  # a lower bound: it had not the model when the window closed
        lat += [t1_wall - t_pub] * (n - len(robots))  # a robot whose process wrote no report
        fan_p50.append(percentile(lat, 50))
        fan_p99.append(percentile(lat, 99))
        fan_max.append(max(lat))

    accepted = {e["sha"]: e for e in episodes if e["accepted"]}
    submitted = collections.Counter(sha for rb in robots for sha in rb["submitted"])
    acked = {sha for rb in robots for sha, a in rb["results"].items() if a.get("accepted")}
    pending = {sha for rb in robots for sha in rb["pending"]}
    answered = {sha for rb in robots for sha in rb["results"]}
    lost_acked = sorted(acked - set(accepted))
    vanished = sorted(set(submitted) - answered - pending)
    per_claim = collections.Counter(e["claim_id"] for e in accepted.values())
    twice_claim = sum(c - 1 for c in per_claim.values() if c > 1)
    unknown = sorted(set(accepted) - set(submitted))
    twice_submitted = sum(c - 1 for c in submitted.values() if c > 1)
    over_counted = max(0, request["done"] - sum(e["request_id"] == rid for e in accepted.values()))
    rejected = collections.Counter(e["reason"].split(":")[0][:60] for e in episodes if not e["accepted"])
    med = statistics.median
    return {
        "robots": n,
        "episodes_per_s": round(len(in_window) / window, 2),
        "fanout_p50_s": round(med(fan_p50), 3),
        "fanout_p99_s": round(med(fan_p99), 3),
        "cpu_percent_per_robot": round(cpu / window / n * 100, 4),
        "rss_mb_per_robot": round(rss / n, 2),
        "lost": len(lost_acked) + len(vanished),
        "duplicated": twice_claim + len(unknown) + twice_submitted + over_counted,
        "fanout_max_s": round(max(fan_max), 3),
        "fanout_missing": missing,
        "episodes_in_window": len(in_window),
        "episodes_accepted": len(accepted),
        "episodes_rejected": dict(rejected),
        "still_in_outboxes": len(pending),
        "idle_cpu_percent_per_robot": round(idle_robots_pct / n, 4),
        "idle_site_cpu_percent": idle_site_pct,
        "robot_processes_cpu_percent": round(cpu / window * 100, 1),
        "site_cpu_percent": {k: round(v / window * 100, 1) for k, v in site_cpu.items()},
        "robot_processes_rss_mb": round(rss),
        "robot_processes_threads": threads,
        "lost_detail": {"acknowledged_not_accepted": lost_acked[:10], "gone_without_answer": vanished[:10]},
        "duplicated_detail": {"claims_accepted_twice": twice_claim, "accepted_not_submitted": unknown[:10],
                              "submitted_twice": twice_submitted, "request_over_counted": over_counted},
        "spread": {"fanout_p50_s": [round(x, 3) for x in fan_p50], "fanout_p99_s": [round(x, 3) for x in fan_p99]},
        "timings_s": {k: round(v, 1) for k, v in timings.items()},
        "robot_processes": [{k: round(v, 1) if isinstance(v, float) else v for k, v in pr.items()}
                            for pr in process_reports],
        "config": {"quick": args.quick, "robots_per_user": k, "users": len(users), "processes": len(procs),
                   "max_driving_per_process": args.max_driving, "max_duration_s": args.max_duration,
                   "window_s": round(window, 1), "idle_s": round(idle_s, 1), "warmup_s": args.warmup,
                   "rounds": args.rounds, "models": "per process" if args.shared_models else "per worker",
                   "kill_gateway": args.kill_gateway,
                   "reports": len(robots)},
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, default=1000)
    p.add_argument("--quick", action="store_true", help="a shorter run (under 60 s)")
    p.add_argument("--robots-per-user", type=int, default=20, help="robots of one worker (they share a session)")
    p.add_argument("--processes", type=int, default=2, help="robot processes (the workers are split over them)")
    p.add_argument("--max-driving", type=int, default=16, help="robots of one process driving at once")
    p.add_argument("--max-duration", type=float, default=3.0, help="an episode's timeout, sim seconds")
    p.add_argument("--window", type=float, help="measurement window, s (default 60, --quick 15)")
    p.add_argument("--rounds", type=int, help="policy fan-out rounds in the window (default 5, --quick 3)")
    p.add_argument("--idle", type=float,
                   help="s with every robot online and no request, measured (default 5, --quick 2)")
    p.add_argument("--warmup", type=float, default=2.0, help="s between all robots online and the window")
    p.add_argument("--start-timeout", type=float, default=120.0)
    p.add_argument("--finish-timeout", type=float, default=60.0)
    p.add_argument("--shared-models", action="store_true",
                   help="a model is fetched once per robot process for all its robots (default: once per worker, "
                        "over the worker's session, as each worker's phone would)")
    p.add_argument("--kill-gateway", action="store_true",
                   help="SIGKILL the gateway mid-window (it is restarted): lost/duplicated under a crash")
    p.add_argument("--workdir", type=Path, help="where the temporary site goes (default: the system's temp)")
    p.add_argument("--keep", type=Path, help="copy the robot processes' logs and reports to this folder")
    p.add_argument("--out", type=Path, default=Path("bench/results/fleet_scale.json"))
    args = p.parse_args()
    args.window = args.window or (15.0 if args.quick else 60.0)
    args.rounds = args.rounds or (3 if args.quick else 5)
    args.idle = args.idle if args.idle is not None else (2.0 if args.quick else 5.0)
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    result = measure(args)
    result["wall_s"] = round(time.perf_counter() - started, 1)
    print(f"{'robots':<28} {result['robots']:>10,}   ({result['config']['users']} workers, "
          f"{result['config']['processes']} processes)")
    print(f"{'episodes_per_s':<28} {result['episodes_per_s']:>10}   ({result['episodes_in_window']} accepted "
          f"in {result['config']['window_s']} s)")
    for k, target in (("fanout_p50_s", None), ("fanout_p99_s", 2.0)):
        verdict = "" if target is None else f"   target < {target}  {'ok' if result[k] < target else 'MISSED'}"
        print(f"{k:<28} {result[k]:>10}{verdict}")
    print(f"{'cpu_percent_per_robot':<28} {result['cpu_percent_per_robot']:>10}   (robot processes "
          f"{result['robot_processes_cpu_percent']} %, site {result['site_cpu_percent']})")
    print(f"{'rss_mb_per_robot':<28} {result['rss_mb_per_robot']:>10}   ({result['robot_processes_rss_mb']} MB, "
          f"{result['robot_processes_threads']} threads)")
    print(f"{'idle_cpu_percent_per_robot':<28} {result['idle_cpu_percent_per_robot']:>10}   (no request open; "
          f"site {result['idle_site_cpu_percent']})")
    for k in ("lost", "duplicated"):
        print(f"{k:<28} {result[k]:>10}   target 0  {'ok' if result[k] == 0 else 'MISSED'}")
    return emit(result, args.out)


if __name__ == "__main__":
    sys.exit(main())
