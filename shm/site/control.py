"""Operator requests to a running service, as zenoh queries on ``<prefix>/<structure>/control/…``.

``rebaseline``: restart a structure's charts after a repair, a retrofit or a sensor change —
active alarms are cleared, the next ``detection.baseline_estimates`` usable estimates are
learned as the new normal (:meth:`shm.monitor.pipeline.Pipeline.rebaseline`). The query's
payload is a JSON object ``{"reason": "...", "by": "..."}``; the reply is the recorded
rebaseline (also published on ``<prefix>/<structure>/advisories`` with ``kind: rebaseline``),
or an error reply ``{"error": "..."}``. Only an operator's certificate may send it
(:mod:`shm.site.router`). ``shm rebaseline`` is the client.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from shm.errors import ShmError
from shm.monitor.jsonsafe import dumps

REBASELINE = "control/rebaseline"
MAX_REQUEST_BYTES = 4096
MAX_REASON = 500


@dataclass(frozen=True)
class RebaselineRequest:
    reason: str
    by: str | None = None


def parse_rebaseline(payload: bytes | None, where: str) -> RebaselineRequest:
    """The request in a query's payload; :class:`ShmError` naming the field when it is bad."""
    if not payload:
        raise ShmError('needs a JSON payload {"reason": "..."}', where)
    if len(payload) > MAX_REQUEST_BYTES:
        raise ShmError(f"payload of {len(payload)} bytes exceeds {MAX_REQUEST_BYTES}", where)
    try:
        body = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ShmError(f"payload is not JSON ({exc})", where) from None
    if not isinstance(body, dict):
        raise ShmError("payload must be a JSON object", where)
    unknown = sorted(set(body) - {"reason", "by"})
    if unknown:
        raise ShmError(f"unknown field {unknown[0]!r} (fields: reason, by)", where)
    reason, by = body.get("reason"), body.get("by")
    if not isinstance(reason, str) or not reason.strip():
        raise ShmError("reason: must be a non-empty string (why the baseline restarts)", where)
    if len(reason) > MAX_REASON:
        raise ShmError(f"reason: longer than {MAX_REASON} characters", where)
    if by is not None and not (isinstance(by, str) and len(by) <= 100):
        raise ShmError("by: must be a string of at most 100 characters", where)
    return RebaselineRequest(reason.strip(), by)


def request(reason: str, by: str | None = None) -> bytes:
    return dumps({"reason": reason, **({"by": by} if by else {})}, "a rebaseline request").encode()
