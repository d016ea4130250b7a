"""Everything the service publishes, replies or stores is strict JSON (RFC 8259: no NaN, no
±Infinity), which strict clients need to read it at all.

Two runs over real zenoh sessions on 127.0.0.1: a short healthy one with a damage (alerts), an
operator's rebaseline (an advisory and its reply) and a bad request (an error reply); and a
hostile one — every bad message kind, messages at the size limit, misfit checks that fail (their
ratio, once NaN, reaches the state reply). Every payload on ``alerts``, ``advisories``,
``rejected`` and ``updates``, every state and control reply and every JSON text in the store
is parsed with a strict parser, and no payload needed its NaN replaced at the edge.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from pathlib import Path

import pytest
import zenoh
from monitor_support import running

import shm.monitor.checks as checks_module
import shm.monitor.pipeline as pipeline_module
from shm.monitor.jsonsafe import dumps, strict_loads
from shm.simulate.estimates import BAD_KINDS, Damage, Scenario, Simulator, publish
from shm.site.control import REBASELINE, request

LEAVES = ("alerts", "advisories", "rejected", "updates")


class Raw:
    """Every payload published on ``<prefix>/*/<leaf>`` for each leaf, as bytes."""

    def __init__(self, session, cfg):
        self.items: dict[str, list[bytes]] = {leaf: [] for leaf in LEAVES}
        self._lock = threading.Lock()
        self.subs = [session.declare_subscriber(cfg.key("*", leaf), self._on(leaf))
                     for leaf in LEAVES]

    def _on(self, leaf: str):
        def on(sample) -> None:
            with self._lock:
                self.items[leaf].append(sample.payload.to_bytes())
        return on

    def wait(self, leaf: str, n: int, timeout: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and len(self.items[leaf]) < n:
            time.sleep(0.02)
        return len(self.items[leaf]) >= n


def strict_reply(session, key: str, payload: bytes | None = None) -> tuple[bool, object]:
    """(ok, the reply's body parsed strictly) of the one reply to a query on ``key``."""
    (reply,) = list(session.get(key, payload=payload, timeout=10))
    sample = reply.ok if reply.ok is not None else reply.err
    return reply.ok is not None, strict_loads(sample.payload.to_bytes())


def stored_texts(path: Path) -> dict[str, list[str]]:
    """Every JSON text the store holds, by table.column."""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return {f"{table}.{column}": [r[0] for r in db.execute(
                    f"SELECT {column} FROM {table} WHERE {column} IS NOT NULL")]
                for table, column in (("estimates", "record"), ("alerts", "alert"),
                                      ("advisories", "advisory"), ("state", "detector"),
                                      ("state", "counters"))}
    finally:
        db.close()


def no_repairs(caplog) -> list[str]:
    """Payloads the edge had to repair (a NaN or ±∞ reached it): should be none."""
    return [r.getMessage() for r in caplog.records if r.name == "shm.monitor.jsonsafe"]


def test_the_edge_writes_null_for_a_non_finite_number_and_says_so(caplog):
    with caplog.at_level(logging.DEBUG, logger="shm.monitor.jsonsafe"):
        text = dumps({"ratio": float("nan"), "x": [1.0, float("inf")]}, "a test payload")
        again = dumps({"ratio": float("-inf")}, "a test payload")
    assert strict_loads(text) == {"ratio": None, "x": [1.0, None]}
    assert strict_loads(again) == {"ratio": None}
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "a test payload held a non-finite number" in \
        errors[0].getMessage()  # once per kind of payload, then quietly
    for word in ("NaN", "Infinity", "-Infinity"):
        with pytest.raises(ValueError, match=word):
            strict_loads(f'{{"ratio": {word}}}')
    assert json.loads(dumps({"a": 1.5}, "x")) == {"a": 1.5}


def test_a_healthy_run_publishes_replies_and_stores_strict_json(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="shm.monitor.jsonsafe")
    scenario = Scenario(count=70, seed=5, damage=(Damage(3.0, "e4", -0.3, 0.2),))
    with running(tmp_path, detection={"baseline_estimates": 20}) as (service, client, cfg):
        raw = Raw(client, cfg)
        publish(client, scenario, cfg.key_prefix, rate=0)
        assert service.wait_idle(60)
        assert raw.wait("updates", scenario.count) and raw.wait("alerts", 1)
        ok, state = strict_reply(client, cfg.key("paper-beam", "state"))
        assert ok and state["counters"]["accepted"] == scenario.count
        key = cfg.key("paper-beam", REBASELINE)
        ok, reply = strict_reply(client, key, request("e4 repaired", "test"))
        assert ok and reply["kind"] == "rebaseline"
        ok, error = strict_reply(client, key, b"{not json")
        assert not ok and "error" in error
        assert raw.wait("advisories", 1)
        ok, state = strict_reply(client, cfg.key("paper-beam", "state"))
        assert ok and state["counters"]["rebaselines"] == 1
    for leaf in ("alerts", "advisories", "updates"):
        assert raw.items[leaf], leaf
        for payload in raw.items[leaf]:
            strict_loads(payload)
    texts = stored_texts(Path(cfg.store))
    assert len(texts["estimates.record"]) == scenario.count and texts["alerts.alert"]
    assert texts["advisories.advisory"] and texts["state.counters"]
    for _column, values in texts.items():
        for text in values:
            strict_loads(text)
    assert no_repairs(caplog) == []


def test_a_hostile_run_with_failing_checks_publishes_strict_json(tmp_path, caplog,
                                                                  monkeypatch):
    caplog.set_level(logging.INFO, logger="shm.monitor.jsonsafe")

    def broken(self, estimate):  # the misfit check cannot run: its ratio is not known
        raise FloatingPointError("a check that fails")

    monkeypatch.setattr(checks_module.MisfitCheck, "run", broken)
    entry = pipeline_module.Entry  # without the update's own fit test, so the check runs
    monkeypatch.setattr(pipeline_module, "Entry", lambda *args: entry(*args[:4]))
    sim = Simulator(Scenario(count=40, seed=6, oversized_bytes=1_100_000))
    with running(tmp_path) as (service, client, cfg):
        raw = Raw(client, cfg)
        pubs: dict[str, object] = {}

        def put(name: str, payload: bytes) -> None:
            key = cfg.key(name, "modal")
            pubs.setdefault(key, client.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK))
            pubs[key].put(payload)

        bad = 0
        for k in range(12):
            put("paper-beam", sim.estimate(k).to_json().encode())
            kind = BAD_KINDS[k % len(BAD_KINDS)]
            put(*sim.malformed(kind, k))
            bad += 1
        unstable = sim.estimate(3).to_dict()
        unstable["sequence"] = 500
        unstable["modes"][0]["eigenvalue"][0] *= -1
        put("paper-beam", json.dumps(unstable).encode())
        put("paper-beam", json.dumps(unstable).replace('"shape"', '"shape": NaN, "s"', 1)
            .encode())
        assert service.wait_idle(60)
        assert raw.wait("rejected", bad + 2) and raw.wait("updates", 12)
        for k in range(12, 40):  # the checks run when the worker is idle; one more estimate
            ok, state = strict_reply(client, cfg.key("paper-beam", "state"))  # applies them
            if state["advisories"]["counters"].get("checks", 0):
                break
            put("paper-beam", sim.estimate(k).to_json().encode())
            assert service.wait_idle(30)
    assert ok and state["advisories"]["counters"]["checks"] >= 1
    assert state["advisories"]["misfit"]["ratio"] is None  # not NaN
    reasons = [strict_loads(p)["reason"] for p in raw.items["rejected"]]
    assert any("negative damping" in r for r in reasons) and any("NaN" in r for r in reasons)
    for leaf in LEAVES:
        for payload in raw.items[leaf]:
            strict_loads(payload)
    for _column, values in stored_texts(Path(cfg.store)).items():
        for text in values:
            strict_loads(text)
    assert no_repairs(caplog) == []
