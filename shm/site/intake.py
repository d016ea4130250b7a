"""Where estimates come in and go out over zenoh: the service's subscriber and the publishers'
side, with or without zenoh's advanced publisher/subscriber (``zenoh.ext``, 1.10).

With recovery on, the service declares an *advanced subscriber*: at declaration (start, or
taking a structure over from another fleet member) it asks every matching advanced publisher for
up to ``history`` cached samples no older than ``max_age``, finds late-joining publishers by
their liveliness tokens, and, from the publishers' heartbeats and per-publisher sequence
numbers, detects samples it missed (a router restart, a broken link) and asks the publisher's
cache for them. Samples it could not recover are reported to a miss listener and counted
(``missed`` in the state), never silently lost. Recovered and history samples may repeat what
the store already holds: the pipeline drops them as duplicates by (structure, sequence, time).

Publishers (``shm simulate``, and ``shm identify --publish`` should do the same) use
:func:`estimate_publisher`: BLOCK congestion control (a full link slows the publisher rather
than dropping), a cache of the last ``cache`` estimates, heartbeats and sample-miss detection.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from shm.monitor.config import RecoveryConfig

log = logging.getLogger(__name__)
HEARTBEAT = 0.5  # s between a publisher's heartbeats (how soon a lost last sample is noticed)
PUBLISHER_CACHE = 10_000  # estimates a publisher keeps for recovery


class Misses:
    """Samples the advanced subscriber reports it could not recover, counted (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.count = 0

    def __call__(self, miss: Any) -> None:
        with self._lock:
            self.count += miss.nb
        log.error("%d estimate(s) from publisher %s missed and not recoverable", miss.nb,
                  miss.source)


class Intake:
    """One subscriber on estimates (``key`` may be a wildcard), closed by :meth:`close`."""

    def __init__(self, session, key: str, on_sample: Callable[[Any], None],
                 recovery: RecoveryConfig, misses: Misses):
        self.key = key
        self._listener = None
        if recovery.enabled:
            import zenoh.ext as ext

            history = ext.HistoryConfig(detect_late_publishers=True,
                                        max_samples=recovery.history or None,
                                        max_age=recovery.max_age) \
                if recovery.history else None
            self._sub = ext.declare_advanced_subscriber(
                session, key, on_sample, history=history,
                recovery=ext.RecoveryConfig(heartbeat=True))
            self._listener = self._sub.sample_miss_listener(misses)
        else:
            self._sub = session.declare_subscriber(key, on_sample)

    def close(self) -> None:
        """Undeclare (idempotent)."""
        for entity in (self._listener, self._sub):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception:  # already gone with its session
                    log.debug("undeclare of %s failed", self.key, exc_info=True)
        self._listener = self._sub = None


def catch_up(session, key: str, on_sample: Callable[[Any], None], seconds: float) -> None:
    """Ask every advanced publisher on ``key`` for what it cached in the last ``seconds`` and
    hand each to ``on_sample`` (asynchronously). A fleet member taking a structure over does
    this beside its subscriber's own history query, so that what was published while nobody
    owned the structure arrives even if that query raced with the live stream; duplicates of
    stored estimates are dropped by the pipeline."""
    import zenoh

    def on_reply(reply) -> None:
        if reply.ok is not None:
            on_sample(reply.ok)

    session.get(f"{key}/@adv/pub/**?_time=[now(-{seconds:g}s)..]", on_reply,
                accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=10.0)


def estimate_publisher(session, key: str, cache: int = PUBLISHER_CACHE):
    """A publisher of estimates on ``key``: BLOCK congestion control and, with ``cache`` > 0,
    zenoh's advanced publisher keeping the last ``cache`` samples for recovery."""
    import zenoh

    block = zenoh.CongestionControl.BLOCK
    if cache <= 0:
        return session.declare_publisher(key, congestion_control=block)
    import zenoh.ext as ext

    return ext.declare_advanced_publisher(
        session, key, congestion_control=block,
        cache=ext.CacheConfig(cache, replies_config=ext.RepliesConfig(congestion_control=block)),
        sample_miss_detection=ext.MissDetectionConfig(heartbeat=HEARTBEAT),
        publisher_detection=True)


def wait_for_subscriber(session, key: str, timeout: float) -> bool:
    """Until someone subscribes to ``key`` (a put before the route exists reaches only the
    cache); False after ``timeout`` seconds."""
    probe = session.declare_publisher(key)
    try:
        deadline = time.monotonic() + timeout
        while not probe.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True
    finally:
        probe.undeclare()
