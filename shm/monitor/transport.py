"""zenoh at the edge: session configuration from :class:`ZenohConfig`, and the hand-over queue
between zenoh's callback threads and the worker.

zenoh runs each subscriber's and queryable's callbacks on one thread behind a 256-slot queue; a
slow callback stalls every key on the link (``../shared/notes/zenoh-and-rerun.md``). The
callbacks here only copy the payload into a :class:`HandOver` queue — bounded, **dropping the
oldest** waiting message when full (the freshest estimates matter most to a monitor), each drop
counted and reported in the state and the Rerun input counts.
"""

from __future__ import annotations

import json
import re
import threading
from collections import deque
from typing import Any

from shm.errors import ShmError
from shm.monitor.config import ZenohConfig


def _clean(exc: Exception) -> str:
    """zenoh's error text without Rust source locations and wrappers."""
    text = str(exc)
    quoted = re.search(r'msg: "(.*?)"', text)
    if quoted:
        text = quoted.group(1)
    text = re.sub(r"\s+at /\S+?\.rs:\d+\.?", "", text)
    return text.strip().rstrip(".")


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


def open_session(z: ZenohConfig):
    """Open a zenoh session; a failure is one ShmError line (e.g. the endpoint is in use)."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(z))
    except ShmError:
        raise
    except Exception as exc:
        raise ShmError(f"cannot open a zenoh session ({_clean(exc)})", "zenoh") from None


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
    """A bounded FIFO from callbacks to the worker; when full the oldest item is dropped."""

    def __init__(self, size: int):
        self.size = size
        self._items: deque = deque()
        self._cv = threading.Condition()
        self.dropped = 0
        self.put_count = 0

    def put(self, item: Any) -> None:
        with self._cv:
            if len(self._items) >= self.size:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self.put_count += 1
            self._cv.notify()

    def take(self, most: int, timeout: float) -> list[Any]:
        """Up to ``most`` items, waiting at most ``timeout`` s for the first."""
        with self._cv:
            if not self._items:
                self._cv.wait(timeout)
            n = min(most, len(self._items))
            return [self._items.popleft() for _ in range(n)]

    def __len__(self) -> int:
        return len(self._items)
