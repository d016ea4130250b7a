"""zenoh at the edge: session configuration from :class:`ZenohConfig`, opening a session that
waits for its router, and the hand-over queue between zenoh's callback threads and the worker.

zenoh runs each subscriber's and queryable's callbacks on one thread behind a 256-slot queue; a
slow callback stalls every key on the link (``../shared/notes/zenoh-and-rerun.md``). The
callbacks here only copy the payload into a :class:`HandOver` queue — bounded in memory; when
full it **blocks** the callback (policy ``block``, the default: zenoh's flow control then
slows a publisher that uses BLOCK congestion control, nothing is lost, and every other query on
the runtime waits too), **spools** the overflow to disk (policy ``spool``: the callback does not
wait until the spool is full, :mod:`shm.site.spool`) or **drops the oldest** waiting message (policy
``drop-oldest``: only the freshest kept; each drop counted in the state and the Rerun input
counts, and warned of in the log), never silently.

Reconnection: a client or peer whose router goes away retries with the ``connect/retry``
back-off (``zenoh.retry``); subscribers, queryables and liveliness tokens come back by
themselves once the link is up again.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from collections import deque
from typing import Any

from shm.errors import ShmError
from shm.monitor.config import QUEUE_POLICIES, ZenohConfig

log = logging.getLogger(__name__)
ATTEMPT_MS = 1000  # a client's open() waits this long per attempt for its router

def _clean(exc: Exception) -> str:
    """zenoh's error text without Rust source locations and wrappers."""
    text = str(exc)
    quoted = re.search(r'msg: "(.*?)"', text)
    if quoted:
        text = quoted.group(1)
    text = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", text)
    return text.strip().rstrip(".")


BLOCK_BEFORE_CLOSE_US = 60_000_000


def zenoh_config(z: ZenohConfig):
    """A ``zenoh.Config`` for a service or client session."""
    import zenoh

    c = zenoh.Config()
    entries: list[tuple[str, Any]] = [
        ("mode", z.mode),
        ("listen/endpoints", list(z.listen)),
        ("connect/endpoints", list(z.connect)),
        ("scouting/multicast/enabled", z.multicast_scouting),
    ]
    if not z.multicast_scouting:
        entries.append(("scouting/delay", 0))
    # a BLOCK put that waits longer than this takes the link down, losing what is queued on it
    # (zenoh's default: 5 s); a consumer that is slow for a while must slow us, not cut us off
    entries.append(("transport/link/tx/queue/congestion_control/block/wait_before_close",
                    BLOCK_BEFORE_CLOSE_US))
    if z.lease_ms is not None:
        entries.append(("transport/link/tx/lease", z.lease_ms))
    if z.connect:
        entries.append(("connect/retry", {"period_init_ms": z.retry_initial_ms,
                                          "period_max_ms": z.retry_max_ms,
                                          "period_increase_factor": 2}))
        if z.mode == "client" and z.wait_for_router:
            entries.append(("connect/timeout_ms", ATTEMPT_MS))
    tls = z.tls
    for key, value in (("root_ca_certificate", tls.root_ca),
                       ("listen_certificate", tls.certificate),
                       ("listen_private_key", tls.private_key),
                       ("connect_certificate", tls.certificate if tls.mtls else None),
                       ("connect_private_key", tls.private_key if tls.mtls else None)):
        if value:
            entries.append((f"transport/link/tls/{key}", value))
    if tls.mtls:
        entries.append(("transport/link/tls/enable_mtls", True))
    for key, value in entries:
        try:
            c.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh.ZError
            raise ShmError(f"zenoh rejects {key} = {value!r}: {_clean(exc)}", "zenoh") from None
    return c


def open_session(z: ZenohConfig, stop: threading.Event | None = None, report_every: float = 30.0):
    """Open a zenoh session; a failure is one ShmError line (e.g. the endpoint is in use).

    A client with ``wait_for_router`` whose router is not up keeps trying (a warning now and
    every ``report_every`` s) until it is, or until ``stop`` is set (then ShmError)."""
    import zenoh

    waiting = z.mode == "client" and z.wait_for_router
    first, reported = time.monotonic(), None
    while True:
        try:
            session = zenoh.open(zenoh_config(z))  # a Config is consumed by open()
        except Exception as exc:
            reason = _clean(exc)
            if not (waiting and "Unable to connect" in reason):
                raise ShmError(f"cannot open a zenoh session ({reason})", "zenoh") from None
            now = time.monotonic()
            if reported is None or now - reported >= report_every:
                log.warning("router not reachable (%s); retrying", reason)
                reported = now
            if stop is not None and stop.wait(0.2):
                raise ShmError("stopped while waiting for the router", "zenoh") from None
            continue
        if reported is not None:
            log.warning("connected to the router after %.1f s", time.monotonic() - first)
        return session


def loopback(port: int, listen: bool = True) -> ZenohConfig:
    """Loopback-only peer settings (tests, demo): no multicast scouting."""
    ep = (f"tcp/127.0.0.1:{port}",)
    return ZenohConfig(mode="peer", listen=ep if listen else (),
                       connect=() if listen else ep, multicast_scouting=False)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class HandOver:
    """A bounded FIFO from callbacks to the worker. When full: ``block`` (the default) makes
    ``put`` wait for room (counted in ``blocked``) until :meth:`close` — a publisher, or the
    backlog zenoh recovers after an outage, is pulled at the worker's pace, and other queries on
    the zenoh runtime wait meanwhile; ``spool`` appends to a :class:`~shm.site.spool.Spool` on
    disk and does not wait until the spool itself is full; ``drop-oldest`` drops the oldest
    item (counted in ``dropped``, warned of once a minute). A spool full of ``limit_bytes``
    blocks as ``block`` does."""

    WARN_EVERY = 60.0  # s between warnings of drops (each with the count so far)

    def __init__(self, size: int, policy: str = "block", spool=None):
        if policy not in QUEUE_POLICIES:
            raise ValueError(f"unknown queue policy {policy!r}")
        if (policy == "spool") != (spool is not None):
            raise ValueError("the spool policy needs a spool, and only it")
        self.size, self.policy, self.spool = size, policy, spool
        self._items: deque = deque()
        self._cv = threading.Condition()
        self._closed = False
        self.dropped = 0
        self.blocked = 0  # puts that had to wait for room
        self.put_count = len(spool) if spool is not None else 0  # a spool left by a crash
        self._warned = -math.inf

    def put(self, item: Any) -> None:
        with self._cv:
            spool = self.spool
            if spool is not None and (len(spool) or len(self._items) >= self.size):
                if spool.full:  # past its bytes: wait for room, as ``block``
                    self.blocked += 1
                    while spool.full and not self._closed:
                        self._cv.wait(0.5)
                spool.append(item)  # behind what is spooled already: FIFO
            else:
                self._make_room()
                self._items.append(item)
            self.put_count += 1
            self._cv.notify_all()

    def _make_room(self) -> None:
        if len(self._items) < self.size:
            return
        if self.policy == "block":
            self.blocked += 1
            while len(self._items) >= self.size and not self._closed:
                self._cv.wait(0.5)
            return
        self._items.popleft()
        self.dropped += 1
        if time.monotonic() - self._warned >= self.WARN_EVERY:
            self._warned = time.monotonic()
            log.warning("queue full (%d): %d estimate(s) dropped so far (policy drop-oldest; "
                        "queue.policy: block keeps them)", self.size, self.dropped)

    def take(self, most: int, timeout: float) -> list[Any]:
        """Up to ``most`` items, waiting at most ``timeout`` s for the first: the memory queue's
        (the oldest), then the spool's."""
        with self._cv:
            if not len(self):
                self._cv.wait(timeout)
            n = min(most, len(self._items))
            items = [self._items.popleft() for _ in range(n)]
            if len(items) < most and self.spool is not None and len(self.spool):
                items += self.spool.take(most - len(items))
            if items and self.policy != "drop-oldest":
                self._cv.notify_all()
            return items

    def close(self) -> None:
        """Release blocked producers (their items are still queued)."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    @property
    def spooled(self) -> int:
        return 0 if self.spool is None else len(self.spool)

    def __len__(self) -> int:
        return len(self._items) + self.spooled
