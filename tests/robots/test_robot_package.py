"""The robot package (docs/robots.md, "Installing on a robot computer"): `pip install openbot-fleet`
without `[site]`, built from this checkout, in a fresh venv of Python 3.12 and of 3.13 (pyenv's, or
`python3.X` on PATH; skipped where there is none): torch, MuJoCo and gymnasium are not installed, the
robot's modules import, its serial link drives the firmware in the emulator, and its adapter
(`python -m robots.real`) drives a policy episode that a site run from the checkout accepts.

The venvs are made once per session (each pip install is ~40 s with pip's cache, ~60 s without);
`robot_package.py` is what runs inside them."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from cable import CabledRobot
from models import tiny_policy
from test_adapter_emulator import PASSWORD, finish, the_recording

from bus import client
from fleet.testing import LocalSite

REPO = Path(__file__).resolve().parents[2]
SCRIPT = Path(__file__).with_name("robot_package.py")
VERSIONS = ("3.12", "3.13")
SITE_PACKAGES = {"torch", "mujoco", "gymnasium"}
#: what the wheel is built from: pyproject's packages (setuptools.packages.find's include)
PACKAGES = ("bus", "contracts", "fleet", "services", "sim", "robots")
# A fresh machine downloads ~250 MB of wheels per Python, ~1 min; a shared machine under heavy load
# (load average 100 on 2 cores) once took more than 10 min for one install.
INSTALL_TIMEOUT_S = 1200

pytestmark = pytest.mark.timeout(INSTALL_TIMEOUT_S + 300)  # the first test of each venv waits for its install


@dataclass(frozen=True)
class Venv:
    version: str
    python: Path
    venv_s: float  # creating it
    install_s: float  # pip install of the wheel and its dependencies

    def run(self, *args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        # -I: neither the script's folder nor the working directory nor PYTHONPATH on sys.path, so
        # every project module comes from the install
        return subprocess.run([str(self.python), "-I", *args], cwd=cwd, capture_output=True, text=True,
                              timeout=timeout)


def interpreter(version: str) -> Path | None:
    """The newest pyenv Python of `version` (3.12 -> ~/.pyenv/versions/3.12.N), else python3.12 on PATH."""
    pattern = re.compile(rf"{re.escape(version)}\.(\d+)")
    found = [(int(m.group(1)), p) for p in (Path.home() / ".pyenv" / "versions").glob(f"{version}.*")
             if (m := pattern.fullmatch(p.name)) and (p / "bin" / "python").exists()]
    if found:
        return max(found)[1] / "bin" / "python"
    on_path = shutil.which(f"python{version}")
    return Path(on_path) if on_path else None


def sh(argv: list[str], timeout: float, **kw: object) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, **kw)  # type: ignore[call-overload]
    assert done.returncode == 0, f"{' '.join(argv)} failed:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="session")
def robot_wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project's wheel, built once from the checkout's files (tracked and new, not ignored) copied
    aside: an in-tree build would leave build/ in the checkout, whose stale files a later build ships."""
    root = tmp_path_factory.mktemp("robot-wheel")
    listed = sh(["git", "ls-files", "-co", "--exclude-standard", "-z", "pyproject.toml", *PACKAGES],
                timeout=60, cwd=REPO).stdout
    for name in filter(None, listed.split("\0")):
        if (REPO / name).is_file():  # tracked files deleted in the working tree are listed too
            (root / "src" / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, root / "src" / name)
    sh([sys.executable, "-m", "pip", "wheel", "-q", "--disable-pip-version-check", "--no-deps",
        "-w", str(root / "dist"), str(root / "src")], timeout=INSTALL_TIMEOUT_S)
    (wheel,) = (root / "dist").glob("openbot_fleet-*.whl")
    return wheel


@pytest.fixture(scope="session", params=VERSIONS)
def robot_venv(request: pytest.FixtureRequest, robot_wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Venv:
    version: str = request.param
    base = interpreter(version)
    if base is None:
        pytest.skip(f"no Python {version} here (looked for ~/.pyenv/versions/{version}.N and python{version})")
    venv = tmp_path_factory.mktemp(f"robot-venv-{version}")
    t0 = time.monotonic()
    sh([str(base), "-m", "venv", str(venv)], timeout=120)
    t1 = time.monotonic()
    python = venv / "bin" / "python"
    sh([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check", str(robot_wheel)],
       timeout=INSTALL_TIMEOUT_S)
    return Venv(version, python, t1 - t0, time.monotonic() - t1)


def test_the_robot_package_installs_without_the_site_and_its_modules_import(robot_venv: Venv, tmp_path: Path):
    listed = robot_venv.run("-m", "pip", "list", "--format", "json", "--disable-pip-version-check", cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr
    installed = {re.sub(r"[-_.]+", "-", p["name"]).lower() for p in json.loads(listed.stdout)}
    assert "openbot-fleet" in installed
    assert not SITE_PACKAGES & installed, f"the robot install pulled {SITE_PACKAGES & installed}"

    done = robot_venv.run(str(SCRIPT), "check", cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    found = json.loads(done.stdout.splitlines()[-1])
    assert found["python"].startswith(robot_venv.version + ".")
    assert Path(found["robots"]).is_relative_to(robot_venv.python.parents[1]), found  # the install, not the checkout
    assert found["imported"] > 40, found
    print(f"Python {found['python']}: venv {robot_venv.venv_s:.1f} s, pip install {robot_venv.install_s:.1f} s, "
          f"{len(installed)} distributions, {found['imported']} robot modules imported")


def test_the_robot_packages_serial_link_drives_the_emulated_robot(robot_venv: Venv, robot: CabledRobot,
                                                                  tmp_path: Path):
    done = robot_venv.run(str(SCRIPT), "drive", str(robot.path), cwd=tmp_path, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    found = json.loads(done.stdout.splitlines()[-1])
    assert found["body"] == "RTR_TT" and min(found["ticks"]) > 20 and found["x_m"] > 0.3, found


def test_the_robot_packages_adapter_drives_an_episode_the_site_accepts(robot_venv: Venv, robot: CabledRobot,
                                                                      tmp_path: Path):
    """Policy mode (onnxruntime, the observation, the EKF, the recorder, the bus link): the dead-man held
    1.5 s, then released, as in test_adapter_emulator's policy test."""
    (tmp_path / "pw").write_text(PASSWORD)
    (tmp_path / "operator.json").write_text(json.dumps([{"t": 0, "deadman": True}, {"t": 1.5, "deadman": False}]))
    (tmp_path / "policies").mkdir()
    tiny_policy(tmp_path / "policies" / "v3.onnx")
    with LocalSite(tmp_path / "site") as site:
        alice = site.add_user("alice", PASSWORD)
        site.gateway("request.create", {"policy": "v3", "task": "auto", "users": ["alice"], "episodes": 1})
        argv = [str(robot_venv.python), "-I", "-m", "robots.real", "--port", str(robot.path), "--user", "alice",
                "--password-file", str(tmp_path / "pw"), "--site-id", site.site.site_id,
                "--endpoint", site.endpoint(), "--pose", "none", "--operator", str(tmp_path / "operator.json"),
                "--auto", "--goal", "5,0", "--episodes", "1", "--outbox", str(tmp_path / "outbox"),
                "--policy-dir", str(tmp_path / "policies"), "--log-level", "INFO"]
        out = finish(subprocess.Popen(argv, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True))
        eps = client.as_user(alice, "alice", "episodes")
        assert [(e["mode"], e["policy_version"], e["stop_reason"], e["accepted"]) for e in eps] == [
            ("policy", "v3", "operator_release", True)], out
        rec = the_recording(alice, eps[0]["sha"])
    assert rec["/policy"] and rec["/policy"][0]["version"] == "v3"
    assert rec["/odometry"][-1]["left_ticks"] > 20
    assert robot.emu.state()["drive"] == "0,0"
