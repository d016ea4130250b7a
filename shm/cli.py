"""The ``shm`` command line: one sub-command per job; errors are one line and exit status 2.

Each command module exposes ``register(subparsers)`` which adds its parser and sets
``func=<callable(args) -> int>``. Adding a command means adding its module to ``COMMANDS``.

Conventions every command follows (checked by ``tests/test_cli_conventions.py``): every option
has a help text showing its default (:class:`HelpFormatter` appends it unless the text already
says it); ``-v/--verbose`` is accepted before or after the sub-command; exit statuses are
``EXIT_STATUSES`` (0 ok, 1 a computed result that failed, 2 bad input or usage).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from shm.errors import ShmError

COMMANDS = [
    "shm.commands.engine",  # paper, update, modes
    "shm.commands.identification",  # simulate-recordings, identify
    "shm.commands.service",  # run, simulate, demo, history
    "shm.commands.site",  # watch, state, rebaseline, owners, backup, router-config, router
    "shm.commands.diagnosis",  # diagnose
    "shm.commands.publish",  # publish
    "shm.commands.config",  # check-config
]

EXIT_STATUSES = """\
exit status:
  0  done: the result is what was asked for (an update that succeeded, a diagnosis that
     explains the mismatch or finds none, every published estimate accepted)
  1  a computed result that failed: an update whose fit fails its test or stopped early, a
     mismatch left unexplained, an estimate the service rejected or did not answer, shm watch
     timing out
  2  bad input or usage: a file, field or option that is wrong (one line naming it)
  130  interrupted (Ctrl-C)
"""


class HelpFormatter(argparse.HelpFormatter):
    """Shows each option's default after its help text — unless the text already says it
    (``"(default 600)"``, ``"default: the config's"``) or there is none to show (no default,
    a flag, an empty list): so ``--help`` states what an option left out means."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("default" in text or default is None or default is argparse.SUPPRESS
                or isinstance(default, bool) or default == [] or not action.option_strings
                or isinstance(action, argparse._CountAction)):
            return text
        return f"{text} (default: %(default)s)"


class TopFormatter(HelpFormatter, argparse.RawDescriptionHelpFormatter):
    """The top-level help: its epilog (the exit statuses) keeps its lines."""


def version() -> str:
    """The installed package's version (importlib.metadata: what pip installed is what
    runs); a source tree run without being installed says so rather than guess."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("shm")
    except PackageNotFoundError:
        return "(version unknown: not installed; pip install -e .)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shm",
        description="Structural health monitoring with cross-model cross-mode model updating.",
        epilog=EXIT_STATUSES, formatter_class=TopFormatter,
    )
    parser.add_argument("--version", action="version", version=f"shm {version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-vv: debug); also after the command")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # command family not built yet
                continue
            raise
        module.register(sub)
    for command in sub.choices.values():
        command.formatter_class = HelpFormatter
        # its own dest: a sub-parser's namespace would overwrite the top-level count
        command.add_argument("-v", "--verbose", action="count", dest="verbose_after",
                             default=argparse.SUPPRESS, help="more log output (-vv: debug)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.verbose += getattr(args, "verbose_after", 0)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ShmError as exc:
        print(f"shm {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
