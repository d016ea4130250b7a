"""Strict JSON out: what the service publishes, replies or stores has no NaN or ±Infinity.

``json.dumps`` writes a non-finite float as the bare word ``NaN``/``Infinity``, which is not
JSON (RFC 8259): strict clients (browsers' ``JSON.parse``, Go, Rust's serde, PostgreSQL's
``jsonb``) refuse the whole message. A value that is not known is ``null``. :func:`dumps` writes
with ``allow_nan=False``, so a non-finite number that reaches an edge is a bug found there: it is
logged as an error (once per kind of payload) and written as ``null`` — the alarm or reply still
goes out, valid. :func:`strict_loads` is the parser strict clients use, for tests.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from typing import Any

log = logging.getLogger(__name__)

_reported: set[str] = set()
_lock = threading.Lock()


def nulled(obj: Any) -> Any:
    """``obj`` with every non-finite float (numpy's too) replaced by None, recursively."""
    if isinstance(obj, float):  # numpy's float64 is one
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: nulled(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [nulled(v) for v in obj]
    if hasattr(obj, "dtype") and hasattr(obj, "item") and getattr(obj, "ndim", 1) == 0:
        return nulled(obj.item())  # a numpy scalar json would otherwise refuse
    return obj


def dumps(obj: Any, what: str, **kwargs: Any) -> str:
    """Strict JSON of ``obj`` (``what`` names the payload in the log if it held NaN/±∞)."""
    try:
        return json.dumps(obj, allow_nan=False, **kwargs)
    except ValueError as exc:
        if "not JSON compliant" not in str(exc):
            raise
        with _lock:
            first = what not in _reported
            _reported.add(what)
        (log.error if first else log.debug)(
            "%s held a non-finite number (NaN or ±Infinity), written as null: a bug, every "
            "value should be finite or null%s", what, "" if first else " (again)")
        return json.dumps(nulled(obj), allow_nan=False, **kwargs)


def _refuse(name: str) -> Any:
    raise ValueError(f"{name} is not JSON (RFC 8259)")


def strict_loads(text: str | bytes) -> Any:
    """``json.loads`` as a strict client parses: NaN, Infinity and -Infinity refused."""
    return json.loads(text, parse_constant=_refuse)
