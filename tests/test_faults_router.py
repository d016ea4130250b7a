"""Network faults on loopback, through the site's router (mutual TLS, access control): the
router killed with -9 and restarted mid-stream loses no estimate with the advanced subscriber
(and does without it); the service starts before its router and stops cleanly while waiting;
a publisher that outruns the service is slowed, not dropped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml
from monitor_support import query_state, running
from site_support import ROOT, Router, client, make_certs, site_config, wait_until

from shm.monitor.store import open_store
from shm.simulate.estimates import Scenario, Simulator, publish
from shm.site.service import Service

OUTAGE = 2.0  # s the router is down


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("certs") / "certs")


def _stream_through_outage(tmp, certs, count: int, recovery: bool, cache: int = 10_000,
                           settle: float = 30.0) -> dict:
    """Publish ``count`` estimates at 100/s; kill -9 the router after 100 are processed,
    restart it OUTAGE s later; wait for the service to settle."""
    router = Router(tmp, certs).start()
    service = Service(site_config(tmp, router, recovery={"enabled": recovery}))
    publisher = None
    stop, sent = threading.Event(), threading.Event()
    result: dict = {}
    try:
        service.start()
        publisher = client(router, "publisher-paper-beam")
        sender = threading.Thread(target=publish, args=(publisher, Scenario(count=count,
                                                                             seed=31)),
                                  kwargs={"rate": 100, "stop": stop, "linger": 60,
                                          "cache": cache,
                                          "on_sent": lambda k, *_: k == count - 1 and
                                          sent.set()})
        sender.start()
        assert wait_until(lambda: service.processed >= 100, 30)
        router.kill()
        before = service.processed
        time.sleep(OUTAGE)
        router.start()
        up = time.monotonic()
        assert wait_until(lambda: service.processed > before, 30), "never reconnected"
        result["reconnect"] = time.monotonic() - up
        assert sent.wait(30)
        settled = wait_until(lambda: service.pipeline.counters["paper-beam"]["accepted"]
                             >= count, settle)
        result["settled"] = settled
        result["missed"] = service.misses.count
        result["dropped"] = service.queue.dropped
        stop.set()
        sender.join(10)
    finally:
        stop.set()
        if publisher is not None:
            publisher.close()
        service.stop()
        router.stop()
    result["stored"] = [s for s, _t in open_store(tmp / "store.sqlite", readonly=True)
                        .keys("paper-beam")]
    return result


def test_router_killed_and_restarted_mid_stream_loses_nothing(tmp_path, certs):
    n = 600
    r = _stream_through_outage(tmp_path, certs, n, recovery=True)
    assert r["settled"]
    assert sorted(r["stored"]) == list(range(n))  # every estimate, each once
    assert r["missed"] == 0 and r["dropped"] == 0
    assert r["reconnect"] < 5.0


def test_without_the_advanced_subscriber_the_outage_loses_estimates(tmp_path, certs):
    n = 500
    r = _stream_through_outage(tmp_path, certs, n, recovery=False, settle=2)
    lost = n - len(set(r["stored"]))
    assert lost >= 50  # ~OUTAGE × 100/s: the test above is not trivially true


def test_an_outage_longer_than_the_publishers_cache_is_counted_as_missed(tmp_path, certs):
    n = 500
    r = _stream_through_outage(tmp_path, certs, n, recovery=True, cache=50, settle=3)
    lost = n - len(set(r["stored"]))
    # the loss depends on how fast a loaded machine publishes through the outage (once only
    # 46): the claim is that it is real and counted, every one
    assert lost >= 20 and r["missed"] == lost  # not one silently


def test_service_started_before_the_router_connects_when_it_comes_up(tmp_path, certs):
    router = Router(tmp_path, certs)
    service = Service(site_config(tmp_path, router))
    starting = threading.Thread(target=service.start)
    publisher = None
    try:
        starting.start()
        time.sleep(1.5)
        assert starting.is_alive()  # still waiting for the router
        router.start()
        starting.join(30)
        assert service.started
        publisher = client(router, "publisher-paper-beam")
        publish(publisher, Scenario(count=30, seed=2), rate=200)
        assert wait_until(lambda: service.pipeline.counters["paper-beam"]["accepted"] == 30,
                          30)
    finally:
        if publisher is not None:
            publisher.close()
        starting.join(30)
        service.stop()
        router.stop()


def test_shm_run_waiting_for_its_router_stops_on_sigterm(tmp_path, certs):
    router = Router(tmp_path, certs)  # never started
    cfg = site_config(tmp_path, router)
    path = tmp_path / "monitor.yaml"
    path.write_text(yaml.safe_dump({
        "zenoh": {"mode": "client", "connect": [router.endpoint],
                  "tls": {"root_ca": cfg.zenoh.tls.root_ca,
                          "certificate": cfg.zenoh.tls.certificate,
                          "private_key": cfg.zenoh.tls.private_key, "mtls": True}},
        "structures": {"paper-beam": {"model": "paper-beam"}},
        "store": {"path": str(tmp_path / "store.sqlite")}, "rerun": {"file": None}}))
    proc = subprocess.Popen([sys.executable, "-m", "shm.cli", "run", "--config", str(path)],
                            env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3)
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
        err = proc.stderr.read()
        assert "router not reachable" in err and "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def flood(session, cfg, n: int) -> None:
    """``n`` estimates of the paper beam put as fast as zenoh takes them (BLOCK congestion
    control: a full link slows the put, never drops)."""
    import zenoh

    sim = Simulator(Scenario(count=n, seed=4))
    payloads = [sim.estimate(k).to_json().encode() for k in range(n)]
    pub = session.declare_publisher(cfg.key("paper-beam", "modal"),
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    for p in payloads:
        pub.put(p)


def test_a_publisher_outrunning_the_service_is_slowed_not_dropped(tmp_path):
    n = 300
    with running(tmp_path, queue={"size": 8, "policy": "block"}) as (service, client_, cfg):
        flood(client_, cfg, n)
        assert service.wait_idle(60)
        state = query_state(client_, cfg.key("paper-beam", "state"))
    assert state["queue"]["policy"] == "block"
    assert state["dropped"] == 0 and state["queue"]["blocked"] > 0
    assert state["counters"]["accepted"] == n


def test_a_publisher_outrunning_the_service_spills_to_the_spool_and_is_not_held_up(tmp_path):
    """The shipped policy: a queue of 8 overflows to the spool; the publisher is never blocked
    and every estimate is processed once, in order."""
    n = 300
    with running(tmp_path, queue={"size": 8, "policy": "spool"}) as (service, client_, cfg):
        flood(client_, cfg, n)
        most = 0
        deadline = time.monotonic() + 60
        while service.processed < n and time.monotonic() < deadline:
            most = max(most, service.queue.spooled)
            time.sleep(0.01)
        assert service.wait_idle(60)
        state = query_state(client_, cfg.key("paper-beam", "state"))
        sequences = [r["sequence"] for r in service.store.records("paper-beam")]
    assert state["queue"]["policy"] == "spool" and most > 0
    assert state["dropped"] == 0 and state["queue"]["blocked"] == 0
    assert state["queue"]["spooled"] == 0 and state["counters"]["accepted"] == n
    assert sequences == list(range(n))
