"""The CLI's conventions hold on every command (docs/cli.md).

Every subcommand is driven with a bad option, bad values and bad files; none may print a
traceback, and each exits with the documented code: 0 success, 1 the job failed (including a
file it cannot use), 2 usage error. Most runs are in-process (``tiltd.cli.main`` under
capsys); the few that need a fresh process (logging set up by the CLI, the daemon without a
CAN bus) run as subprocesses.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tiltd.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
              ) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """Every (sub)command of the parser with its own parser, groups included."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*path, name), sub
                yield from _commands(sub, (*path, name))


COMMANDS = sorted(path for path, _ in _commands(build_parser()))
LEAVES = [path for path, p in _commands(build_parser())
          if not any(isinstance(a, argparse._SubParsersAction) for a in p._actions)
          or path == ("plan",)]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err, f"tiltd {' '.join(argv)} printed a traceback:\n{err}"
    return rc, out, err


def test_every_command_is_reached() -> None:
    names = {" ".join(p) for p in COMMANDS}
    assert {"run", "demo", "plan", "plan point", "report", "log info", "replay", "teleop",
            "robot check", "sim serve", "sim campaign", "sim campaign-daemon", "sim pick",
            "config check", "profiles check", "frame encode"} <= names


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_every_option_has_help(path: tuple[str, ...]) -> None:
    parser = dict(_commands(build_parser()))[path]
    missing = [a.option_strings or a.dest for a in parser._actions
               if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))
               and not a.help]
    assert not missing, f"tiltd {' '.join(path)}: options without help: {missing}"


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_json_means_the_same_everywhere(path: tuple[str, ...]) -> None:
    parser = dict(_commands(build_parser()))[path]
    for action in parser._actions:
        if "--json" in action.option_strings:
            assert (action.nargs, action.const, action.default) == ("?", "-", None), path


@pytest.mark.parametrize("path", LEAVES, ids=" ".join)
def test_an_unknown_option_is_a_usage_error(path: tuple[str, ...],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = run(capsys, *path, "--no-such-option")
    assert rc == 2
    assert "usage:" in err or "error" in err


def test_version_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    rc, out, _ = run(capsys, "--version")
    assert rc == 0 and out.strip() == f"tiltd {version('tiltd')}"
    rc, out, _ = run(capsys, "--help")
    assert rc == 0 and "picks large objects by tilting" in out
    assert "The ``tiltd`` command" not in out            # not the developer docstring
    for group in ("sim", "log"):
        rc, _, _ = run(capsys, group)
        assert rc == 2
    rc, _, _ = run(capsys)
    assert rc == 2


NON_POSITIVE = [
    ("run", "--duration", "-1"), ("run", "--duration", "0"), ("run", "--duration", "nan"),
    ("demo", "--timeout", "-1"), ("demo", "--timeout", "0"), ("demo", "--support-angle", "-5"),
    ("sim", "campaign", "--trials", "0"), ("sim", "campaign", "--trials", "-3"),
    ("sim", "campaign", "--seed", "-1"), ("sim", "campaign-daemon", "--trials", "0"),
    ("sim", "serve", "--duration", "0"), ("sim", "serve", "--motors", "x"),
    ("teleop", "--wait", "-1"), ("plan", "--grid", "0"), ("plan", "--workers", "0"),
    ("replay", "pyproject.toml", "--check", "--max-divergences", "0"),
    ("replay", "pyproject.toml", "--publish", "--speed", "-1"), ("run", "--wake", "nap"),
    ("run", "--spin-us", "-5"), ("frame", "encode", "--profile", "ht8108-j6-mit"),
    ("replay", "pyproject.toml", "--publish", "--listen", "bogus"),
    ("teleop", "--connect", "bogus"), ("router", "--listen", "bogus"),
    ("sim", "faults", "--trials", "0"), ("sim", "faults", "--cell", "no-such-cell"),
]


@pytest.mark.parametrize("argv", NON_POSITIVE, ids=" ".join)
def test_bad_values_are_usage_errors(argv: tuple[str, ...], capsys: pytest.CaptureFixture[str],
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    rc, _, err = run(capsys, *argv)
    assert rc == 2, err
    assert "error" in err


def test_usage_errors_found_by_handlers(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    for argv in (("plan", "--grid", "2"), ("plan", "--support-angle", "120"),
                 ("plan", "--theta1-range", "40,10")):
        rc, _, err = run(capsys, *argv)
        assert rc == 2 and "usage error" in err, argv
    log = tmp_path / "x.mcap"
    log.write_bytes(b"not a log")
    rc, _, err = run(capsys, "replay", str(log))
    assert rc == 2 and "choose one of" in err


@pytest.fixture
def bad_files(tmp_path: Path) -> dict[str, str]:
    (tmp_path / "bad.mcap").write_bytes(b"garbage, not MCAP\n")
    (tmp_path / "bad.toml").write_text("[[[\n")
    (tmp_path / "unknown.toml").write_text("[no_such_section]\nkey = 1\n")
    return {"missing": str(tmp_path / "missing.file"), "mcap": str(tmp_path / "bad.mcap"),
            "toml": str(tmp_path / "bad.toml"), "unknown": str(tmp_path / "unknown.toml"),
            "nodir": str(tmp_path / "no" / "such" / "dir" / "x.png"),
            "dir": str(tmp_path)}


BAD_FILES = [
    ("report", "{missing}"), ("report", "{mcap}"), ("report", "{mcap}", "--plot", "{nodir}"),
    ("report", "{dir}"), ("log", "info", "{missing}"), ("log", "info", "{mcap}"),
    ("log", "recover", "{mcap}", "{nodir}"), ("log", "recover", "{missing}", "x.mcap"),
    ("replay", "{missing}", "--check"), ("replay", "{mcap}", "--check"),
    ("config", "check", "{missing}"), ("config", "check", "{toml}"),
    ("config", "check", "{unknown}"), ("config", "show", "--config", "{toml}"),
    ("run", "--config", "{missing}"), ("run", "--config", "{toml}"),
    ("run", "--stats-json", "{nodir}"), ("profiles", "check", "{toml}"),
    ("profiles", "check", "{missing}"), ("profiles", "show", "no-such-profile"),
    ("frame", "decode", "--profile", "ht8108-j6-mit", "000#01"),
    ("frame", "decode", "--profile", "ht8108-j6-mit", "zz"),
    ("teleop", "--script", "missing.txt"), ("teleop", "--script", "{missing}"),
    ("teleop", "--zenoh-config", "{missing}"), ("teleop", "--password-file", "{missing}"),
    ("router", "--zenoh-config", "{missing}"),
    ("plan", "--plot", "/nonexistent/dir/x.png"), ("plan", "--json", "{nodir}"),
    ("plan", "--object", "no-such-object", "--grid", "5"),
    ("plan", "--catalogue", "{toml}", "--grid", "5"),
    ("robot", "check", "--object", "no-such-object"),
    ("robot", "check", "--object", "yoga-block", "--robot", "{toml}"),
    ("robot", "check", "--object", "yoga-block", "--json", "{nodir}"),
    ("demo", "--scenario", "nosuch"), ("demo", "--config", "{toml}"),
    ("demo", "--json", "{nodir}"), ("demo", "--object", "no-such-object"),
    ("sim", "pick", "--scenario", "nosuch"), ("sim", "pick", "--robot", "no-such-robot"),
    ("sim", "campaign", "--json", "{nodir}"),
    ("sim", "campaign", "--object", "no-such-object", "--trials", "1"),
    ("sim", "campaign-daemon", "--config", "{toml}", "--trials", "1"),
    ("run", "--set", "can.bitrate=abc"), ("config", "show", "--set", "nosection"),
    ("robot", "envelope", "--robot", "no-such-robot"),
    ("robot", "envelope", "--plot", "{nodir}"),
]


@pytest.mark.parametrize("argv", BAD_FILES, ids=" ".join)
def test_bad_files_fail_the_job_with_a_message(argv: tuple[str, ...], bad_files: dict[str, str],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = run(capsys, *(a.format(**bad_files) for a in argv))
    assert rc == 1, err
    assert "error" in err


def test_json_without_file_is_one_document_on_stdout(capsys: pytest.CaptureFixture[str],
                                                     tmp_path: Path) -> None:
    rc, out, _ = run(capsys, "robot", "check", "--object", "yoga-block", "--json")
    assert rc in (0, 1) and json.loads(out)["object"] == "yoga-block"
    target = tmp_path / "check.json"
    rc2, out, _ = run(capsys, "robot", "check", "--object", "yoga-block", "--json", str(target))
    assert rc2 == rc and json.loads(target.read_text())["object"] == "yoga-block"
    assert "yoga-block" in out                            # the text report as well
    rc, out, _ = run(capsys, "plan", "point", "--theta", "20", "--delta", "0.02")
    assert rc == 0 and json.loads(out)["closed"] in (True, False)


def _tiltd(*argv: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tiltd", *argv], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, check=False)


def test_the_daemon_without_its_can_bus_is_a_clear_error() -> None:
    # the robot's config, on a channel that exists nowhere: the bus cannot open
    res = _tiltd("run", "--config", "systemd/tiltd.toml", "--set",
                 'can.channel="tiltd-no-such-can"', "--duration", "0.5")
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    assert "cannot open CAN bus" in res.stderr and "hint:" in res.stderr


def test_entry_point_exit_codes() -> None:
    res = _tiltd("--version", timeout=60)
    assert res.returncode == 0 and res.stdout.startswith("tiltd ")
    res = _tiltd("run", "--duration", "-1", timeout=60)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    res = _tiltd("teleop", "--script", "missing.txt", timeout=60)
    assert res.returncode == 1 and "missing.txt: no such file" in res.stderr
    assert "Traceback" not in res.stderr
