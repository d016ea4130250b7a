"""``shm run`` as a real process: kill -9 mid-stream, restart, replay — nothing accepted is
lost, nothing is stored or charted twice; SIGTERM shuts down cleanly with store and .rrd
flushed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml
from monitor_support import Collector, column, query_state, rrd_entities, wait_token

from shm.monitor.store import open_store
from shm.simulate.estimates import Scenario, Simulator
from shm.site.transport import free_port, loopback, open_session

ROOT = Path(__file__).resolve().parents[1]
N = 600


def _config(tmp: Path, port: int) -> Path:
    cfg = {"zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"],
                     "multicast_scouting": False},
           "structures": {"paper-beam": {"model": "paper-beam"}},
           "detection": {"baseline_estimates": 50},
           "store": {"path": "store.sqlite", "synchronous": "full"},
           "queue": {"size": 4096},
           "rerun": {"file": "run-{run}.rrd", "history": True}}
    path = tmp / "monitor.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def _start(cfg: Path, log: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with log.open("ab") as out:  # the child keeps its own descriptor
        return subprocess.Popen([sys.executable, "-m", "shm.cli", "run", "--config",
                                 str(cfg)], stdout=out, stderr=subprocess.STDOUT, env=env,
                                cwd=str(cfg.parent))


def _publish(session, payloads: list[bytes], rate: float, stop: threading.Event | None = None
             ) -> None:
    import zenoh

    pub = session.declare_publisher("shm/paper-beam/modal",
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    t0 = time.perf_counter()
    for k, p in enumerate(payloads):
        if stop is not None and stop.is_set():
            break
        delay = t0 + k / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        pub.put(p)
    pub.undeclare()


def test_kill_9_then_restart_loses_and_duplicates_nothing(tmp_path):
    port = free_port()
    cfg = _config(tmp_path, port)
    sim = Simulator(Scenario(count=N, seed=21))
    payloads = [sim.estimate(k).to_json().encode() for k in range(N)]
    log = tmp_path / "service.log"
    first = _start(cfg, log)
    client = open_session(loopback(port, listen=False))
    second = None
    try:
        wait_token(client, "shm/paper-beam/service", timeout=60)
        updates = Collector(client, "shm/paper-beam/updates")
        sender = threading.Thread(target=_publish, args=(client, payloads, 250.0))
        sender.start()
        assert updates.wait(150, timeout=30), log.read_text()
        first.send_signal(signal.SIGKILL)  # mid-stream
        first.wait(10)
        sender.join()
        acked = {u["sequence"] for u in updates.items}
        assert 150 <= len(acked) < N

        second = _start(cfg, log)
        wait_token(client, "shm/paper-beam/service", timeout=60)
        _publish(client, payloads, 500.0)  # the source replays everything
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            state = query_state(client, "shm/paper-beam/state")
            c = state["counters"]
            if c.get("accepted", 0) == N:
                break
            time.sleep(0.2)
        second.send_signal(signal.SIGTERM)
        assert second.wait(30) == 0, log.read_text()
    finally:
        client.close()
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
    store = open_store(tmp_path / "store.sqlite", readonly=True)
    keys = store.keys("paper-beam")
    sequences = [s for s, _t in keys]
    assert len(sequences) == len(set(sequences)) == N  # nothing lost, nothing twice
    assert acked <= set(sequences)  # everything acknowledged before the kill was stored
    detector, counters = store.state("paper-beam")
    charted = sum(r["detection"]["charted"] for r in store.records("paper-beam"))
    assert detector["used"] == charted  # the charts took every estimate exactly once
    assert counters["accepted"] == N and counters["duplicates"] >= len(acked)
    assert "Traceback" not in log.read_text()


def test_sigterm_flushes_store_and_recording(tmp_path):
    port = free_port()
    cfg = _config(tmp_path, port)
    log = tmp_path / "service.log"
    proc = _start(cfg, log)
    client = open_session(loopback(port, listen=False))
    try:
        wait_token(client, "shm/paper-beam/service", timeout=60)
        updates = Collector(client, "shm/paper-beam/updates")
        sim = Simulator(Scenario(count=40, seed=5))
        _publish(client, [sim.estimate(k).to_json().encode() for k in range(40)], 400.0)
        assert updates.wait(40, timeout=30)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0, log.read_text()
    finally:
        client.close()
        if proc.poll() is None:
            proc.kill()
    assert open_store(tmp_path / "store.sqlite", readonly=True).count() == 40
    assert not (tmp_path / "store.sqlite-wal").exists() or \
        (tmp_path / "store.sqlite-wal").stat().st_size == 0  # checkpointed on close
    rrd = next(tmp_path.glob("run-*.rrd"))
    _rows, batches = rrd_entities(rrd)
    assert len(column(batches["/paper-beam/elements/e4/alpha"], "Scalars:scalars")) == 40
    assert json.loads(json.dumps(updates.items[-1]))["status"] == "updated"
