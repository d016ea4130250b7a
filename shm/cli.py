"""The ``shm`` command line: one sub-command per job; errors are one line and exit status 2.

Each command module exposes ``register(subparsers)`` which adds its parser and sets
``func=<callable(args) -> int>``. Adding a command means adding its module to ``COMMANDS``.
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
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shm",
        description="Structural health monitoring with cross-model cross-mode model updating.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # command family not built yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
