"""The command line's conventions (issue #33): ``shm --version``, ``python -m shm``,
``-v`` before or after the command, every option of every command with a help text that shows
its default, the exit statuses in ``shm --help`` and those statuses returned."""

from __future__ import annotations

import argparse
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from shm.cli import HelpFormatter, build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options():
    for name, command in _commands().items():
        for action in command._actions:
            if action.option_strings and not isinstance(action, argparse._HelpAction):
                yield pytest.param(name, action, id=f"{name} {action.option_strings[-1]}")


@pytest.mark.parametrize("name, action", list(_options()))
def test_every_option_has_help_showing_its_default(name, action):
    assert action.help and action.help is not argparse.SUPPRESS, (name, action.option_strings)
    text = HelpFormatter(name)._expand_help(action)
    meaningful = action.default not in (None, False, [], argparse.SUPPRESS) and \
        not isinstance(action, argparse._CountAction)
    if meaningful:  # the default itself, or a sentence saying what it is
        assert "default" in text, (name, action.option_strings, text)


def test_the_defaults_asked_for_in_the_issue_are_shown(capsys):
    for argv, words in ((["simulate"], ["(default: 1000)", "(default: 0)"]),
                        (["demo"], ["(default: 140; --concealed: 30)"]),
                        (["history"], ["(default: csv)"])):
        with pytest.raises(SystemExit):
            main([*argv, "--help"])
        out = capsys.readouterr().out
        assert all(w in out for w in words), (argv, out)


def test_version_and_python_dash_m(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out == f"shm {version('shm')}\n"
    done = subprocess.run([sys.executable, "-m", "shm", "--version"], capture_output=True,
                          text=True, cwd=ROOT, timeout=60)
    assert done.returncode == 0 and done.stdout == f"shm {version('shm')}\n"


def test_help_documents_the_exit_statuses(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "exit status:" in out
    for line in ("  0  done", "  1  a computed result that failed", "  2  bad input or usage"):
        assert line in out


def test_the_statuses_are_what_the_help_says(capsys, tmp_path):
    assert main(["modes", "--model", "paper-beam", "-n", "2"]) == 0
    assert main(["modes", "--model", str(tmp_path / "none.yaml")]) == 2  # bad input
    with pytest.raises(SystemExit) as exit_:  # usage
        main(["modes", "--no-such-option"])
    assert exit_.value.code == 2
    assert main([]) == 2  # no command: the help, as a usage error
    capsys.readouterr()


MODES = ["modes", "--model", "paper-beam", "-n", "1"]


@pytest.mark.parametrize("argv", [["-v", *MODES], [*MODES, "-v"], ["modes", "-vv", *MODES[1:]]])
def test_verbose_before_or_after_the_command(argv, monkeypatch, capsys):
    import logging

    seen = {}
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: seen.update(kw))
    assert main(argv) == 0
    expected = logging.DEBUG if "-vv" in argv else logging.INFO
    assert seen["level"] == expected
    capsys.readouterr()


def test_verbose_counts_add_up(monkeypatch, capsys):
    import logging

    seen = {}
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: seen.update(kw))
    assert main(["-v", *MODES, "-v"]) == 0
    assert seen["level"] == logging.DEBUG
    capsys.readouterr()
