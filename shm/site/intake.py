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

zenoh's own late-publisher query can race with the publisher's declarations when its session
reconnects (the liveliness token arrives before the cache's queryable is routed: the query gets
no reply, the backlog is never delivered and nothing counts it as missed — measured: 1 run in 6
of ``tests/test_monitor_outage.py``). So :class:`Rejoin` asks each (re)appearing publisher's
cache itself, a moment after its token, and holds that structure's live samples until the
answer is complete, so the backlog is processed before them, in publication order.

Publishers (``shm simulate``, and ``shm identify --publish`` should do the same) use
:func:`estimate_publisher`: BLOCK congestion control (a full link slows the publisher rather
than dropping), a cache of the last ``cache`` estimates, heartbeats and sample-miss detection.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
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
        self._listener = self._rejoin = None
        if recovery.enabled:
            import zenoh.ext as ext

            history = ext.HistoryConfig(detect_late_publishers=True,
                                        max_samples=recovery.history or None,
                                        max_age=recovery.max_age) \
                if recovery.history else None
            if recovery.history:
                self._rejoin = Rejoin(session, key, on_sample, recovery.max_age,
                                      hold_limit=recovery.history)
            live = self._rejoin.offer if self._rejoin is not None else on_sample
            self._sub = ext.declare_advanced_subscriber(
                session, key, live, history=history,
                recovery=ext.RecoveryConfig(heartbeat=True))
            self._listener = self._sub.sample_miss_listener(misses)
        else:
            self._sub = session.declare_subscriber(key, on_sample)

    @property
    def busy(self) -> bool:
        """Asking a publisher's cache for its backlog (live samples may be held meanwhile)."""
        return self._rejoin is not None and self._rejoin.busy

    def close(self) -> None:
        """Undeclare (idempotent)."""
        for entity in (self._listener, self._sub, self._rejoin):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception:  # already gone with its session
                    log.debug("undeclare of %s failed", self.key, exc_info=True)
        self._listener = self._sub = self._rejoin = None


class Rejoin:
    """Asks every advanced publisher on ``key`` for its cached backlog whenever its liveliness
    token (re)appears — at start (tokens already alive), at a take-over, and when a
    publisher's session reconnects after an outage — and holds the live samples of that
    publisher's key meanwhile, so the backlog is handed over first, in publication order.

    The cache is asked ``delay`` s after the token (its queryable is routed after the token);
    an answer without any sample is asked once more after ``RETRY`` s. The answer may take as
    long as the worker needs (``on_sample`` blocks on a full queue): the query's ``TIMEOUT``
    only bounds a publisher that stops answering. At most ``hold_limit`` live samples are
    held per key; beyond, they are handed over at once (processed out of order: recorded, not
    charted — never lost). Samples held when the intake closes are dropped: they are in the
    publisher's cache, which the next owner asks. Answers already held (zenoh's own history
    query delivered them) are skipped by their source id and sequence number: the worker sees
    each once."""

    DELAY = 1.0  # s after a token before its cache is asked
    RETRY = 3.0  # s before asking again a cache that answered nothing
    TIMEOUT = 600.0  # s a cache may take to answer (it answers at the worker's pace)

    def __init__(self, session, key: str, on_sample: Callable[[Any], None],
                 max_age: float | None, hold_limit: int, delay: float = DELAY):
        self.session, self.on_sample = session, on_sample
        self.max_age, self.hold_limit, self.delay = max_age, hold_limit, delay
        self._lock = threading.Lock()
        self._holds: dict[str, _Hold] = {}  # publisher key -> its backlog being asked for
        self._closed = False
        self.asked = self.recovered = 0  # caches asked, samples they returned
        self._sub = session.liveliness().declare_subscriber(
            f"{key}/@adv/pub/**", self._on_token, history=True)

    @property
    def busy(self) -> bool:
        """A cache is being asked (live samples may be held)."""
        with self._lock:
            return bool(self._holds)

    def offer(self, sample) -> None:
        """A live sample: held while its key's backlog is being asked for, else handed on."""
        with self._lock:
            hold = self._holds.get(str(sample.key_expr))
            if hold is not None and len(hold.samples) < self.hold_limit:
                hold.samples.append(sample)
                if (sid := _identity(sample)) is not None:
                    hold.ids.add(sid)
                return
        self.on_sample(sample)

    def _on_token(self, token) -> None:
        import zenoh

        if token.kind != zenoh.SampleKind.PUT:
            return
        name = str(token.key_expr)  # <key>/@adv/pub/<zid>/<eid>/<meta>
        publisher = name.partition("/@adv/pub/")[0]
        with self._lock:
            if self._closed:
                return
            self._holds.setdefault(publisher, _Hold()).pending += 1
        self._later(self.delay, publisher, name.rsplit("/", 1)[0], retry=True)

    def _later(self, delay: float, publisher: str, cache: str, retry: bool) -> None:
        timer = threading.Timer(delay, self._ask, (publisher, cache, retry))
        timer.daemon = True
        timer.start()

    def _ask(self, publisher: str, cache: str, retry: bool) -> None:
        import zenoh
        from zenoh.handlers import Callback

        got = [0, 0]  # samples answered, of which not already held (zenoh's own history)

        def on_reply(reply) -> None:
            sample = reply.ok
            if sample is None:
                return
            got[0] += 1
            with self._lock:
                hold = self._holds.get(publisher)
                held = hold is not None and _identity(sample) in hold.ids
            if not held:
                got[1] += 1
                self.on_sample(sample)

        def on_done() -> None:
            with self._lock:
                self.recovered += got[1]
                held = len(self._holds[publisher].samples) if publisher in self._holds else 0
            if got[1]:  # what zenoh's own history query did not deliver
                log.info("%s: the cache of publisher %s answered %d estimate(s), %d not yet "
                         "received; %d live one(s) held meanwhile", publisher,
                         cache.rsplit("/", 2)[-2], got[0], got[1], held)
            if got[0] == 0 and retry:
                self._later(self.RETRY, publisher, cache, retry=False)
            else:
                self._finish(publisher)

        with self._lock:
            if self._closed:
                return
            self.asked += 1
        since = f"now(-{self.max_age:g}s)" if self.max_age else ""  # none: the whole cache
        try:
            self.session.get(f"{cache}/**?_time=[{since}..]", Callback(on_reply, on_done),
                             accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=self.TIMEOUT)
        except Exception:  # the session is closing
            log.debug("asking %s failed", cache, exc_info=True)
            self._finish(publisher)

    def _finish(self, publisher: str) -> None:
        """One ask of ``publisher`` is complete: when none is left, hand over what was held, in
        arrival order (samples arriving meanwhile are still held, then handed over too)."""
        with self._lock:
            if self._closed:
                return
            hold = self._holds[publisher]
            hold.pending -= 1
        while True:
            with self._lock:
                if self._closed or hold.pending > 0:
                    return  # the last ask to finish releases
                batch, hold.samples = hold.samples, []
                if not batch:
                    del self._holds[publisher]
                    return
            for sample in batch:
                self.on_sample(sample)

    def undeclare(self) -> None:
        with self._lock:
            self._closed = True
            dropped = sum(len(h.samples) for h in self._holds.values())
            self._holds.clear()
        if dropped:
            log.info("%d live estimate(s) held for a backlog dropped at close (in the "
                     "publisher's cache for the next owner)", dropped)
        self._sub.undeclare()


@dataclass
class _Hold:
    """A publisher whose cache is being asked: the asks not finished, the live samples held
    meanwhile and their identities (to skip the cache's copies of them)."""

    pending: int = 0
    samples: list[Any] = field(default_factory=list)
    ids: set[tuple[str, int]] = field(default_factory=set)


def _identity(sample) -> tuple[str, int] | None:
    """(publisher entity, sequence number) of an advanced publisher's sample."""
    info = sample.source_info
    return None if info is None else (str(info.source_id), info.source_sn)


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
