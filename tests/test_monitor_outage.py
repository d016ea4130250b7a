"""Months unattended: an outage of the service, with the shipped ``config/monitor.yaml``, loses
nothing the publisher's cache still holds — the recovered backlog is pulled at the worker's pace
(queue policy ``block``), never dropped."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import yaml
from monitor_support import query_state, wait_token

from shm.monitor.config import config_from_dict
from shm.monitor.store import open_store
from shm.simulate.estimates import Scenario, publish
from shm.site.service import Service
from shm.site.transport import free_port, loopback, open_session

ROOT = Path(__file__).resolve().parents[1]
OUTAGE = 8.0  # s down while 200 estimates/s keep coming: a backlog above the shipped queue


def shipped_config(tmp: Path, port: int):
    """config/monitor.yaml as shipped, on a free port, storing under ``tmp``."""
    data = yaml.safe_load((ROOT / "config" / "monitor.yaml").read_text())
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    data["store"]["path"] = str(tmp / "store.sqlite")
    data["rerun"]["file"] = None
    return config_from_dict(data, "config/monitor.yaml", base=ROOT / "config")


def test_an_outage_longer_than_the_queue_loses_nothing_with_the_shipped_config(tmp_path):
    port = free_port()
    cfg = shipped_config(tmp_path, port)
    assert cfg.queue_policy == "block"  # the shipped default
    count, rate = 2400, 200.0
    backlog = OUTAGE * rate
    assert backlog > cfg.queue_size  # what drop-oldest lost
    first = Service(cfg)
    first.start()
    session = open_session(loopback(port, listen=False))
    stop = threading.Event()
    sender = threading.Thread(target=publish, args=(session, Scenario(count=count, seed=8)),
                              kwargs={"rate": rate, "stop": stop, "linger": 120,
                                      "cache": 10_000})
    second = None
    try:
        wait_token(session, cfg.key("paper-beam", "service"), timeout=30)
        sender.start()
        deadline = time.monotonic() + 30
        while first.processed < 100 and time.monotonic() < deadline:
            time.sleep(0.05)
        first.stop()  # the outage
        time.sleep(OUTAGE)
        second = Service(cfg)
        second.start()
        deadline = time.monotonic() + 150  # the store: an accepted estimate may still be
        while time.monotonic() < deadline:  # queued for its commit (CI, 2026-12-20: 825 of 1,600)
            if len(open_store(tmp_path / "store.sqlite", readonly=True).keys("paper-beam")) \
                    >= count:
                break
            time.sleep(0.2)
        state = second.state("paper-beam")
    finally:
        stop.set()
        sender.join(10)
        session.close()
        if second is not None:
            second.stop()
    store = open_store(tmp_path / "store.sqlite", readonly=True)
    stored = {s for s, _t in store.keys("paper-beam")}
    assert state["dropped"] == 0 and state["missed"] == 0
    assert stored == set(range(count))  # every estimate, once
    late = [r["sequence"] for r in store.records("paper-beam")
            if "measured before" in (r["detection"]["note"] or "")]
    assert late == []  # the backlog came before what was live meanwhile: all charted


def test_kill_9_and_an_outage_lose_nothing_the_publishers_cache_holds(tmp_path):
    """``shm run`` (the shipped config) killed with -9 mid-stream and restarted 8 s later, while
    a cached publisher keeps sending 200/s: every estimate is stored once."""
    import os
    import signal
    import subprocess
    import sys

    from monitor_support import Collector

    port = free_port()
    data = yaml.safe_load((ROOT / "config" / "monitor.yaml").read_text())
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    data["store"]["path"] = str(tmp_path / "store.sqlite")
    data["rerun"]["file"] = None
    data["structures"]["paper-beam"]["model"] = "paper-beam"
    cfg_path = tmp_path / "monitor.yaml"
    cfg_path.write_text(yaml.safe_dump(data))
    log = tmp_path / "service.log"
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def start() -> subprocess.Popen:
        with log.open("ab") as out:
            return subprocess.Popen([sys.executable, "-m", "shm.cli", "run", "--config",
                                     str(cfg_path)], stdout=out, stderr=subprocess.STDOUT,
                                    env=env)

    count = 2400
    first, second = start(), None
    session = open_session(loopback(port, listen=False))
    stop = threading.Event()
    sender = threading.Thread(target=publish, args=(session, Scenario(count=count, seed=9)),
                              kwargs={"rate": 200.0, "stop": stop, "linger": 120,
                                      "cache": 10_000})
    try:
        wait_token(session, "shm/paper-beam/service", timeout=60)
        updates = Collector(session, "shm/paper-beam/updates")
        sender.start()
        assert updates.wait(100, timeout=60), log.read_text()
        first.send_signal(signal.SIGKILL)
        first.wait(10)
        time.sleep(OUTAGE)
        second = start()
        wait_token(session, "shm/paper-beam/service", timeout=60)
        deadline = time.monotonic() + 120  # the store, not the state: while the backlog
        while time.monotonic() < deadline:  # floods in, state queries wait behind it
            stored = open_store(tmp_path / "store.sqlite", readonly=True).keys("paper-beam")
            if len(stored) >= count:
                break
            time.sleep(1.0)
        state = query_state(session, "shm/paper-beam/state")
        second.send_signal(signal.SIGTERM)
        assert second.wait(30) == 0, log.read_text()
    finally:
        stop.set()
        sender.join(10)
        session.close()
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
    keys = [s for s, _t in open_store(tmp_path / "store.sqlite", readonly=True).keys("paper-beam")]
    assert sorted(keys) == list(range(count)), log.read_text()[-2000:]  # all, once
    assert state.get("dropped") == 0
    assert "Traceback" not in log.read_text()
