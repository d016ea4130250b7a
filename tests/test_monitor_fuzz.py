"""Fuzzing the running service over zenoh: random bytes and mutated valid estimates. Every
message is accounted for (accepted, rejected or duplicate), and the service keeps working."""

from __future__ import annotations

import json

import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from monitor_support import Collector, query_state, running

from shm.simulate.estimates import Scenario, Simulator

GOOD = Simulator(Scenario(count=1, seed=9, modes=3)).estimate(0).to_dict()
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                  max_size=4),
    max_leaves=12)


def _paths(doc, prefix=()):
    """Every path into a JSON document."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for k, v in enumerate(doc[:3]):
            yield from _paths(v, (*prefix, k))


PATHS = [p for p in _paths(GOOD) if p]


def _mutate(path, value, delete) -> bytes:
    doc = json.loads(json.dumps(GOOD))
    target = doc
    for k in path[:-1]:
        target = target[k]
    if delete and isinstance(target, dict):
        target.pop(path[-1], None)
    else:
        target[path[-1]] = value
    return json.dumps(doc).encode()


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    with running(tmp_path_factory.mktemp("fuzz")) as ctx:
        service, client, cfg = ctx
        pub = client.declare_publisher(cfg.key("paper-beam", "modal"),
                                       congestion_control=zenoh.CongestionControl.BLOCK)
        service.rejected_seen = Collector(client, cfg.key("*", "rejected"))
        yield service, client, cfg, pub


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(payload=st.binary(max_size=2000))
def test_random_bytes(service, payload):
    _service, _client, _cfg, pub = service
    pub.put(payload)


@settings(max_examples=250, deadline=None, suppress_health_check=list(HealthCheck))
@given(path=st.sampled_from(PATHS), value=json_values, delete=st.booleans())
def test_mutated_estimates(service, path, value, delete):
    _service, _client, _cfg, pub = service
    pub.put(_mutate(path, value, delete))


def test_the_service_survives_and_accounts_for_every_message(service):
    svc, client, cfg, pub = service
    updates = Collector(client, cfg.key("paper-beam", "updates"))
    good = Simulator(Scenario(count=1, seed=10)).estimate(0)
    good = json.loads(good.to_json())
    good["sequence"] = 77_777_777
    pub.put(json.dumps(good).encode())
    assert svc.wait_idle(30)
    assert updates.wait(1) and any(u["sequence"] == 77_777_777 for u in updates.items)
    c = query_state(client, cfg.key("paper-beam", "state"))["counters"]
    assert c["received"] == c.get("accepted", 0) + c.get("rejected", 0) + c.get("duplicates", 0)
    assert c["received"] >= 400 and c["rejected"] > 0
    assert svc.queue.dropped == 0 and svc.store_errors == 0
    reasons = [r["reason"] for r in svc.rejected_seen.items]
    assert len(reasons) == c["rejected"]
    assert not [r for r in reasons if r.startswith("internal error")]
