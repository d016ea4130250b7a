"""``shm publish``: send estimates to the service and report, per estimate, whether it was
accepted — the publisher of ``shm identify --publish`` too (:func:`publish_target`,
:func:`send_and_report`), so that both say the same thing the same way.

Every input is read and checked as ``shm.modal/1`` before anything is sent: one bad file is bad
input (exit 2, naming the file), and nothing of the batch is half-published.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import TextIO

from shm.commands.options import in_range
from shm.commands.site import client_arguments, client_zenoh, endpoints
from shm.errors import ShmError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "publish", help="send estimates to the service and report whether each was accepted",
        description="Publishes each shm.modal/1 estimate on <prefix>/<structure>/modal and "
        "waits for the service's answer on <prefix>/<structure>/updates or /rejected. Prints "
        "one line per estimate: accepted (the update's status, charted or not), rejected (the "
        "reason), duplicate (the service already holds it) or unanswered. Exit status 0 when "
        "every estimate was accepted (or is a duplicate of an accepted one), 1 when any was "
        "rejected or unanswered, 2 for bad input (nothing is sent then).")
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="estimate JSON file ('-': stdin); a file may hold one estimate, a JSON "
                        "list of them, or one per line")
    client_arguments(p)
    p.add_argument("--prefix", help="key prefix (default: the config's, else shm)")
    p.add_argument("--wait", type=float, default=10.0,
                   help="seconds to wait for the service's subscriber")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="seconds to wait for the answers, after publishing")
    p.add_argument("--json", action="store_true", help="one JSON object per estimate")
    p.set_defaults(func=cmd_publish)


def cmd_publish(args: argparse.Namespace) -> int:
    in_range(args.wait, "--wait", lo=0)
    in_range(args.timeout, "--timeout", lo=0)
    outgoing = [o for path in args.files for o in read_inputs(path)]
    target = publish_target(args)
    return send_and_report(outgoing, target, args.wait, args.timeout,
                           json_lines=args.json, out=sys.stdout)


def read_inputs(path: str) -> list:
    """The estimates of one input (``-``: stdin): one JSON estimate, a JSON list of estimates,
    or JSON lines. Each is validated as ``shm.modal/1``; any error names the file (and the
    item or line) and is bad input. A single estimate is sent as the bytes given."""
    from pathlib import Path

    from shm.estimates import estimate_from_dict, parse_estimate
    from shm.site.submit import Outgoing

    name = "<stdin>" if path == "-" else path
    try:
        data = sys.stdin.buffer.read() if path == "-" else Path(path).read_bytes()
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", name) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ShmError(f"is not UTF-8 ({exc.reason} at byte {exc.start})", name) from None
    if not text.strip():
        raise ShmError("is empty (expected a shm.modal/1 estimate)", name)
    try:
        doc = json.loads(text)
    except ValueError:
        doc = None
        lines = [(k, line) for k, line in enumerate(text.splitlines(), 1) if line.strip()]
        if len(lines) > 1 and all(line.lstrip().startswith("{") for _, line in lines):
            return [Outgoing(f"{name}:{k}", parse_estimate(line, f"{name}: line {k}"),
                             line.encode()) for k, line in lines]
    if isinstance(doc, list):
        if not doc:
            raise ShmError("is an empty list (expected estimates)", name)
        return [Outgoing(f"{name}[{k}]", estimate_from_dict(item, f"{name}[{k}]"),
                         json.dumps(item).encode()) for k, item in enumerate(doc)]
    return [Outgoing(name, parse_estimate(data, name), data)]  # a JSON error says where


def publish_target(args: argparse.Namespace):
    """(zenoh settings, key prefix) from --connect/--config/--prefix/--mode and TLS options,
    checked before any work: the endpoints of --connect, else the config's (its connect list,
    else its listen addresses, 0.0.0.0 as 127.0.0.1)."""
    connect, prefix = endpoints(args)
    return client_zenoh(args, connect), args.prefix or prefix or "shm"


def send_and_report(outgoing: Sequence, target, wait: float, timeout: float,
                    json_lines: bool = False, out: TextIO = sys.stdout) -> int:
    """Open a session, :func:`~shm.site.submit.submit`, print one line (or JSON object) per
    estimate on ``out``; 0 when every one was accepted, else 1."""
    from shm.site.submit import submit
    from shm.site.transport import open_session

    zenoh, prefix = target
    session = open_session(zenoh)
    try:
        answers = submit(session, prefix, outgoing, wait_s=wait, answer_s=timeout,
                         where=", ".join(zenoh.connect))
    finally:
        session.close()
    for a in answers:
        print(json.dumps(a.to_dict()) if json_lines else a.line(), file=out, flush=True)
    return 0 if all(a.ok for a in answers) else 1
