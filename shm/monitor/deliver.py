"""What the advisor decided, recorded and sent (on the service's worker thread).

Alarm decisions (held alarms released or suppressed) and advisories are committed to the store
with the structure's state in one transaction; only then do alarms go out on
``<prefix>/<structure>/alerts``, advisories on ``<prefix>/<structure>/advisories`` (those marked
to publish: a new verdict or effect, a resolution, an adoption) and both into Rerun.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from shm.monitor.advisor import Advice
from shm.monitor.store import Batch, Fenced, Store
from shm.monitor.viz import advisory_text

log = logging.getLogger(__name__)


def public(body: dict[str, Any]) -> dict[str, Any]:
    """The advisory as published (without the bookkeeping flag)."""
    return {k: v for k, v in body.items() if k != "publish"}


def deliver(structure: str, advice: Advice, store: Store,
            put: Callable[[str, str, dict[str, Any]], None], viz,
            snapshot: tuple[dict, dict], fence: dict[str, tuple[str, int]] | None = None) -> bool:
    """Record, then publish and draw; False (nothing sent) when the store write failed.

    ``fence``: the leases the write must still hold (a fleet member's); :class:`Fenced` is
    raised, nothing written, when it no longer holds the structure's."""
    batch = Batch(states={structure: snapshot}, alerts=advice.publish + advice.suppressed,
                  advisories=advice.advisories)
    try:
        store.write(batch, fence)
    except Fenced:
        raise
    except Exception:
        log.exception("%s: recording an advisory failed; nothing of it is published", structure)
        return False
    for a in advice.publish:
        put(structure, "alerts", a)
    published = [public(v) for v in advice.advisories if v.get("publish")]
    for v in published:
        put(structure, "advisories", v)
        log.warning("%s: %s", structure, advisory_text(v))
    if viz is not None:
        try:
            viz.alerts(advice.publish + advice.suppressed)
            for v in published:
                viz.advisory(v)
        except Exception:
            log.exception("Rerun logging of an advisory failed")
    return True
