"""Helpers for the monitor tests: a service and a client on 127.0.0.1, free ports, no
multicast scouting; collectors for what the service publishes; reading .rrd files back."""

from __future__ import annotations

import json
import threading
import time
from collections import Counter
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from shm.monitor.config import MonitorConfig, RerunConfig, config_from_dict
from shm.site.service import Service
from shm.site.transport import free_port, loopback, open_session


def service_config(tmp: Path, port: int, **top: Any) -> MonitorConfig:
    data: dict[str, Any] = {
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]},
        "structures": {"paper-beam": {"model": "paper-beam"}},
        "store": {"path": str(tmp / "store.sqlite"), "synchronous": "normal"},
        "rerun": {"file": str(tmp / "run.rrd"), "history": False},
    }
    data.update(top)
    return config_from_dict(data, "test-config")


class Collector:
    """Every JSON sample on a key expression, thread-safe."""

    def __init__(self, session, key: str):
        self.items: list[dict[str, Any]] = []
        self.keys: list[str] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        body = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.items.append(body)
            self.keys.append(str(sample.key_expr))

    def wait(self, n: int, timeout: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.items) >= n:
                return True
            time.sleep(0.02)
        return False


@contextmanager
def running(tmp: Path, cfg: MonitorConfig | None = None, **top: Any):
    """A started service and a connected client session; both closed afterwards."""
    port = free_port()
    cfg = cfg or service_config(tmp, port, **top)
    if cfg.zenoh.listen == ():
        raise ValueError("the service must listen")
    service = Service(cfg)
    client = None
    try:
        service.start()
        port = int(cfg.zenoh.listen[0].rsplit(":", 1)[1])
        client = open_session(loopback(port, listen=False))
        wait_token(client, cfg.key("paper-beam", "service"))
        yield service, client, cfg
    finally:
        if client is not None:
            client.close()
        service.stop()


def wait_token(session, key: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if alive(session, key):
            return
        time.sleep(0.05)
    raise AssertionError(f"no liveliness token {key}")


def alive(session, key: str) -> bool:
    return any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5))


def query_state(session, key: str) -> dict[str, Any]:
    replies = [r for r in session.get(key, timeout=5.0) if r.ok is not None]
    assert replies, f"no reply on {key}"
    return json.loads(replies[0].ok.payload.to_bytes())


def rrd_entities(path: str | Path) -> tuple[Counter, dict[str, list]]:
    """Rows per entity path, and the record batches of each entity."""
    from rerun.chunk import RrdReader

    rows: Counter = Counter()
    batches: dict[str, list] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        rows[chunk.entity_path] += batch.num_rows
        batches.setdefault(chunk.entity_path, []).append(batch)
    return rows, batches


def column(batches: list, name: str) -> list:
    out = []
    for b in batches:
        if name in b.schema.names:
            out.extend(b.column(b.schema.names.index(name)).to_pylist())
    return out


def latest(batches: list, name: str, timeline: str = "measurement_time") -> Any:
    """The value of column ``name`` at the latest ``timeline`` time (chunks are not
    necessarily stored in time order)."""
    best = None
    for b in batches:
        names = b.schema.names
        if name not in names or timeline not in names:
            continue
        times = b.column(names.index(timeline)).to_pylist()
        values = b.column(names.index(name)).to_pylist()
        for t, v in zip(times, values, strict=True):
            if t is not None and v is not None and (best is None or t >= best[0]):
                best = (t, v)
    assert best is not None, f"no {name} on {timeline}"
    return best[1]


__all__ = ["Collector", "RerunConfig", "alive", "column", "latest", "query_state",
           "rrd_entities",
           "running", "service_config", "wait_token"]
