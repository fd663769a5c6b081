"""The `fleet` command as a user meets it (issue 26, item 4): every option says what it is, choices are
real ones, and a user error (bad arguments or values, a missing file, no site running) ends in exit 2
with a one-line `fleet <command>: error: ...` on stderr, never a traceback.

The subcommands are discovered from `fleet.cli.build_parser()`, not listed here, so that a new one is
checked as soon as it is registered. The subprocesses run with no terminal (stdin /dev/null, a session
of their own) and `FLEET_DATA` pointing at an empty folder; none starts a site.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import redirect_stderr
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from fleet import cli
from fleet.commands import common, policy, users

ROOT = Path(__file__).resolve().parents[2]
BOGUS = "--no-such-option"
MALFORMED = "@malformed@"
FILE = "<FILE>"  # replaced, when a case runs, by the path of an existing JSON file ({})
DIR = "<DIR>"  # ... and of an existing folder
TIMEOUT_S = 60  # each subprocess; they take about a second, far more on a loaded 2-core machine
#: the error line: `fleet`, the command's words, `: error: ` and a message
ERROR_LINE = re.compile(r"^fleet( [\w-]+)*: error: \S")


# --- the parser tree ---------------------------------------------------------------------------------

def _groups(parser: argparse.ArgumentParser) -> list[argparse._SubParsersAction]:
    return [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]


def _parsers(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[
        tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """Every parser of the tree with the words that reach it, the root's () first."""
    yield path, parser
    for group in _groups(parser):
        for name, child in group.choices.items():
            yield from _parsers(child, (*path, name))


def _leaves(parser: argparse.ArgumentParser) -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """The subcommands that run something (no further subcommands below them)."""
    return [(path, p) for path, p in _parsers(parser) if path and not _groups(p)]


def _arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)]


def _name(action: argparse.Action) -> str:
    return "/".join(action.option_strings) or str(action.metavar or action.dest)


def _required(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    # a REMAINDER positional (`fleet service NAME ...`) is "required" to argparse but is happy empty
    return [a for a in _arguments(parser) if a.required and a.nargs != argparse.REMAINDER]


def _typed(action: argparse.Action) -> bool:
    """An argument whose value argparse checks: choices, or a type other than text or a path."""
    if action.nargs == 0:  # a flag
        return False
    return bool(action.choices) or action.type not in (None, str, Path)


def _value(action: argparse.Action) -> str:
    """A value the argument takes (FILE and DIR stand for real ones, made when the case runs)."""
    if action.choices:
        return str(next(iter(action.choices)))
    if action.type in (None, str):
        return "x"
    for candidate, real in (("1", "1"), ("{}", "{}"), (FILE, str(ROOT / "pyproject.toml")), (DIR, str(ROOT))):
        try:
            action.type(real)  # type: ignore[misc]
        except (argparse.ArgumentTypeError, TypeError, ValueError):
            continue
        return candidate
    raise AssertionError(f"{_name(action)}: no value found that its type {action.type} takes; teach _value one")


def _given(actions: list[argparse.Action], replace: argparse.Action | None = None) -> list[str]:
    """The arguments for `actions`, optionals first; `replace`'s value is MALFORMED."""
    options, positionals = [], []
    for a in actions:
        value = MALFORMED if a is replace else _value(a)
        if a.option_strings:
            options += [a.option_strings[-1], value]
        else:
            positionals.append(value)
    return options + positionals


# --- (a) help and choices ----------------------------------------------------------------------------

def test_every_option_has_help_and_only_real_choices() -> None:
    problems = []
    for path, parser in _parsers(cli.build_parser()):
        where = " ".join(("fleet", *path))
        for a in _arguments(parser):
            if not (a.help and a.help.strip()) or a.help == argparse.SUPPRESS:
                problems.append(f"{where} {_name(a)}: no help text")
            if a.choices is not None and any(not str(c).strip() for c in a.choices):
                problems.append(f"{where} {_name(a)}: an empty choice in {list(a.choices)}; leave the choice out "
                                "and say in its help what the empty default means")
        for group in _groups(parser):
            said = {c.dest: c.help for c in group._choices_actions}
            problems += [f"{where} {name}: no help text" for name in group.choices if not said.get(name)]
    assert not problems, "\n".join(problems)


def test_each_command_loads_only_its_own_module_and_the_map_is_whole() -> None:
    """`fleet CMD` builds only CMD's module's parsers (fleet.cli.MODULE_OF): the map must name every
    command, with the module that registers it, or `fleet CMD` loads them all (slower, still right)."""
    full = {name for group in _groups(cli.build_parser()) for name in group.choices}
    missing = sorted(full - set(cli.MODULE_OF))
    assert not missing, f"add {missing} to fleet.cli.MODULE_OF with the module that registers each"
    for name in full:
        module = cli.MODULE_OF[name]
        assert name in _groups(cli.build_parser([module]))[0].choices, f"MODULE_OF: {module} does not register {name}"


def test_every_malformed_typed_value_is_refused_by_argparse() -> None:
    """In process, each typed argument of each subcommand in turn (the subprocesses below try one each)."""
    parser = cli.build_parser()
    refused = []
    for path, leaf in _leaves(parser):
        for a in filter(_typed, _arguments(leaf)):
            argv = [*path, *_given(_required(leaf) + ([] if a in _required(leaf) else [a]), replace=a)]
            err = io.StringIO()
            try:
                with redirect_stderr(err):
                    parser.parse_args([x.replace(FILE, __file__).replace(DIR, str(ROOT)) for x in argv])
            except SystemExit as e:
                if e.code == 2 and "error: argument " in err.getvalue():
                    continue
            refused.append(f"fleet {' '.join(argv)}: taken, or refused without argparse's message")
    assert not refused, "\n".join(refused)


# --- (b) every subcommand, as a user runs it -----------------------------------------------------------

@dataclass(frozen=True)
class Case:
    kind: str  # unknown-option | malformed-value | missing-required | no-site
    path: tuple[str, ...]  # the subcommand's words
    argv: tuple[str, ...]
    said: str  # a piece of the error message
    prog: str  # the error line's start: `fleet users add: error:`, or `fleet:` for the top parser's errors

    @property
    def id(self) -> str:
        return f"{self.kind}: fleet {' '.join(self.argv)}"


def _cases() -> list[Case]:
    cases = []
    for path, leaf in _leaves(cli.build_parser()):
        prog = leaf.prog
        required = _required(leaf)
        given = _given(required)
        # argparse reports arguments it does not know from the top parser, as `fleet: error:`
        cases.append(Case("unknown-option", path, (*path, BOGUS, *given), f"unrecognized arguments: {BOGUS}", "fleet"))
        typed = next(filter(_typed, _arguments(leaf)), None)
        if typed is not None:
            actions = required + ([] if typed in required else [typed])
            cases.append(Case("malformed-value", path, (*path, *_given(actions, replace=typed)),
                              f"argument {_name(typed)}", prog))
        if required:
            cases.append(Case("missing-required", path, path, "the following arguments are required", prog))
        extra = leaf.get_default("_needs_site")
        if extra is not None:
            # no site in FLEET_DATA: what to do, at once
            cases.append(Case("no-site", path, (*path, *given, *extra), "fleet up --data", prog))
    return cases


CASES = _cases()


def _env(data: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("FLEET_DATA", "COLUMNS")}
    return {**env, "FLEET_DATA": str(data), "MUJOCO_GL": "egl", "PYTHONPATH": os.pathsep.join(
        filter(None, [str(ROOT), env.get("PYTHONPATH")]))}


def fleet(argv: list[str], cwd: Path, data: Path, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    """`fleet argv` in a session of its own (no controlling terminal: getpass cannot reach one)."""
    return subprocess.run([sys.executable, "-m", "fleet.cli", *argv], cwd=cwd, env=_env(data), text=True,
                          capture_output=True, timeout=TIMEOUT_S, start_new_session=True,
                          **({"input": stdin} if stdin is not None else {"stdin": subprocess.DEVNULL}))


@pytest.fixture(scope="module")
def ran(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[subprocess.CompletedProcess[str], float]]:
    """Every case run once, a few at a time (each is mostly Python starting up)."""
    work = tmp_path_factory.mktemp("cli")
    data = work / "empty-data"
    data.mkdir()
    (work / "file.json").write_text("{}")

    def run(case: Case) -> tuple[subprocess.CompletedProcess[str], float]:
        argv = [x.replace(FILE, str(work / "file.json")).replace(DIR, str(work)) for x in case.argv]
        t = time.monotonic()
        try:
            done = fleet(argv, work, data)
        except subprocess.TimeoutExpired as e:  # this case fails, saying so; the others still run
            done = subprocess.CompletedProcess(argv, -9, str(e.stdout or ""), f"timed out after {TIMEOUT_S} s")
        return done, time.monotonic() - t

    with ThreadPoolExecutor(max_workers=min(4, (os.cpu_count() or 2) + 1)) as pool:
        return dict(zip([c.id for c in CASES], pool.map(run, CASES), strict=True))


def _one_error_line(err: str, prog: str) -> str:
    lines = [line for line in err.splitlines() if ": error: " in line]
    assert len(lines) == 1, err
    assert ERROR_LINE.match(lines[0]) and lines[0].startswith(f"{prog}: error: "), err
    return lines[0]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_a_user_error_exits_2_with_one_line_and_no_traceback(
        case: Case, ran: dict[str, tuple[subprocess.CompletedProcess[str], float]]) -> None:
    done, took = ran[case.id]
    assert "Traceback" not in done.stdout + done.stderr, done.stderr
    assert done.returncode == 2, (done.returncode, done.stderr)
    line = _one_error_line(done.stderr, case.prog)
    assert case.said in line, done.stderr
    if case.kind == "no-site":
        assert "empty-data" in line and took < TIMEOUT_S / 2, (took, line)  # at once: no wait for a router


def test_every_kind_of_subcommand_was_tried() -> None:
    """The discovery found the tree: commands of each kind, and each kind of case."""
    kinds = {c.kind for c in CASES}
    assert kinds == {"unknown-option", "malformed-value", "missing-required", "no-site"}
    tried = {c.path for c in CASES if c.kind == "no-site"}
    assert {("status",), ("users", "add"), ("policy", "publish"), ("export", "recordings"), ("record",)} <= tried
    assert len({c.path[0] for c in CASES}) >= 15


# --- (c) the defects the user found ------------------------------------------------------------------

def test_users_add_without_a_terminal_says_where_the_password_comes_from(tmp_path: Path) -> None:
    done = fleet(["users", "add", "bob"], tmp_path, tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    line = _one_error_line(done.stderr, "fleet users add")
    assert "must come from a terminal" in line and "--password-stdin" in line


def test_password_stdin_refuses_an_empty_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    with pytest.raises(SystemExit, match="gave no password"):
        users._read_password(argparse.Namespace(password_stdin=True, name="bob", action="add"))


def test_policy_publish_takes_inline_json_or_a_json_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    model, spec_file = tmp_path / "m.onnx", tmp_path / "spec.json"
    model.write_bytes(b"onnx bytes")
    spec = {"inputs": {"obs": {"shape": [1, 4]}}, "outputs": {"wheels": {"shape": [1, 2]}}}
    spec_file.write_text(json.dumps(spec))
    sent: list[tuple[str, dict[str, Any], bytes]] = []

    class Session:
        def __enter__(self) -> object:
            return object()

        def __exit__(self, *exc: object) -> None:
            return None

    def registry(_s: object, command: str, body: dict[str, Any], bulk: bytes) -> dict[str, Any]:
        sent.append((command, body, bulk))
        return {"version": "control-v1", "live": False}

    monkeypatch.setattr(policy, "admin_session", lambda _args: Session())
    monkeypatch.setattr(policy, "registry", registry)
    for given in (json.dumps(spec), str(spec_file)):
        assert cli.main(["policy", "publish", str(model), "--spec", given, "--figures", '{"spl": 0.5}']) == 0
        command, body, bulk = sent.pop()
        assert (command, body["spec"], body["figures"], bulk) == ("publish", spec, {"spl": 0.5}, b"onnx bytes")


def test_policy_publish_says_what_is_wrong_with_the_spec(tmp_path: Path) -> None:
    model = tmp_path / "m.onnx"
    model.write_bytes(b"onnx bytes")
    for given, said in (("missing.json", "neither inline JSON"), ('{"inputs": ', "inline JSON is not valid JSON"),
                        ("[1, 2]", "JSON but not an object"), ('{"inputs": {}', "not valid JSON")):
        done = fleet(["policy", "publish", str(model), "--spec", given], tmp_path, tmp_path)
        assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
        line = _one_error_line(done.stderr, "fleet policy publish")
        assert "argument --spec" in line and said in line, line
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(argparse.ArgumentTypeError, match="not an object"):
        common.json_object(str(tmp_path / "list.json"))


def test_learner_motors_and_offline_default_to_fleet_data(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = tmp_path / "site-data"
    data.mkdir()
    done = fleet(["learner", "motors"], tmp_path, data)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert str(data) in _one_error_line(done.stderr, "fleet learner motors")  # it looked in $FLEET_DATA
    monkeypatch.setenv("FLEET_DATA", str(data))
    parser = cli.build_parser()
    for argv in (["learner", "motors"], ["learner", "offline", "--out", "o"], ["status"], ["export", "journal",
                                                                                       "gateway", "--out", "x"]):
        assert parser.parse_args(argv).data == data, argv


def test_fleet_service_without_a_site_says_so(tmp_path: Path) -> None:
    done = fleet(["service", "gateway"], tmp_path, tmp_path)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert "not a fleet data folder" in done.stderr and "fleet up --data" in done.stderr


def test_eval_shows_a_progress_bar_on_stderr_and_none_with_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["eval", "--policy", "unicycle", "--episodes", "2"]) == 0
    out = capsys.readouterr()
    assert "2/2" in out.err and "unicycle" in out.err and "2/2" not in out.out
    assert cli.main(["eval", "--policy", "unicycle", "--episodes", "2", "--json"]) == 0
    out = capsys.readouterr()
    assert out.err == "" and json.loads(out.out)["episodes"] == 2


def test_a_command_error_names_the_command_once(capsys: pytest.CaptureFixture[str]) -> None:
    """The learner's messages keep their `eval:`-style head for `python -m`; the line says it once."""
    said = cli._said("fleet learner pretrain", "pretrain: --init x: no such checkpoint")
    assert said == "--init x: no such checkpoint"
    assert cli.main(["eval", "--compare", "--policy", "unicycle"]) == 2
    assert capsys.readouterr().err.strip() == ("fleet eval: error: --compare needs two or more --policy; "
                                               "the first is the baseline")
