"""The monitor options a site needs (zenoh reconnection, recovery, queue policy, fleet) are
validated with one error naming the file and the field; the site's example config loads."""

from __future__ import annotations

import pytest
from site_support import DEPLOY

from shm.errors import ShmError
from shm.monitor.config import config_from_dict, load_config

BASE = {"structures": {"b": {"model": "paper-beam"}}}


def _cfg(**top):
    return config_from_dict({**BASE, **top}, "site.yaml")


@pytest.mark.parametrize("top, field, words", [
    ({"queue": {"policy": "wait"}}, "queue.policy", "spool, block, drop-oldest"),
    ({"recovery": {"history": -1}}, "recovery.history", "≥ 0"),
    ({"recovery": {"enabled": "yes"}}, "recovery.enabled", "true or false"),
    ({"recovery": {"max_age": 0}}, "recovery.max_age", "> 0"),
    ({"recovery": {"cache": 5}}, "recovery.cache", "unknown field"),
    ({"fleet": {"member": "a/b"}}, "fleet.member", "key chunk"),
    ({"fleet": {"settle": -1}}, "fleet.settle", "≥ 0"),
    ({"zenoh": {"retry": {"initial_ms": 5}}}, "zenoh.retry.initial_ms", "≥ 10"),
    ({"zenoh": {"retry": {"initial_ms": 500, "max_ms": 100}}}, "zenoh.retry.max_ms", "≥ 500"),
    ({"zenoh": {"mode": "client"}}, "zenoh.connect", "router's endpoint"),
    ({"zenoh": {"wait_for_router": 1}}, "zenoh.wait_for_router", "true or false"),
])
def test_bad_site_options_name_file_and_field(top, field, words):
    with pytest.raises(ShmError) as err:
        _cfg(**top)
    assert str(err.value).startswith(f"site.yaml: {field}: ") and words in str(err.value)


def test_site_options_and_defaults():
    c = _cfg()
    assert c.recovery.enabled and c.recovery.history == 10_000 and c.queue_policy == "block"
    assert c.fleet.member is None and c.zenoh.wait_for_router
    c = _cfg(queue={"policy": "drop-oldest"}, recovery={"enabled": False, "max_age": None},
             fleet={"member": "edge-1"}, zenoh={"mode": "client", "connect": ["tcp/r:7447"],
                                                "retry": {"initial_ms": 50, "max_ms": 800}})
    assert c.queue_policy == "drop-oldest" and not c.recovery.enabled and c.recovery.max_age is None
    assert c.fleet.member == "edge-1"
    assert (c.zenoh.retry_initial_ms, c.zenoh.retry_max_ms) == (50, 800)


def test_the_site_config_loads_and_checks_its_certificate_files():
    cfg = load_config(DEPLOY / "monitor.yaml", check_files=False)
    assert cfg.zenoh.mode == "client" and cfg.zenoh.tls.mtls
    assert set(cfg.structures) == {"paper-beam", "lab"} and cfg.queue_policy == "block"
    with pytest.raises(ShmError, match="zenoh.tls.root_ca: no such file"):
        load_config(DEPLOY / "monitor.yaml")


def test_zenoh_settings_reach_the_session_config():
    import json

    from shm.site.transport import zenoh_config

    c = _cfg(zenoh={"mode": "client", "connect": ["tcp/127.0.0.1:7447"],
                    "retry": {"initial_ms": 50, "max_ms": 800}})
    z = zenoh_config(c.zenoh)
    retry = json.loads(z.get_json("connect/retry"))
    assert retry["period_init_ms"] == 50 and retry["period_max_ms"] == 800
    assert json.loads(z.get_json("connect/timeout_ms")) == 1000
    # a BLOCK put waits a minute before taking the link down (zenoh's 5 s lost 6,031 of 20,964
    # estimates of a publisher flat out in benchmarks/bench_soak.py; 60 s: none)
    block = json.loads(z.get_json("transport/link/tx/queue/congestion_control/block"))
    assert block["wait_before_close"] == 60_000_000
    assert json.loads(z.get_json("transport/link/tx/lease")) == 10_000  # zenoh's own default


def test_a_fleet_member_announces_a_zenoh_lease_no_longer_than_its_store_lease():
    """Cut off, a member is dropped by its router (its owner tokens with it) once its lease in
    the store has run out, not zenoh's 10 s later; ``zenoh.lease_ms`` overrides."""
    import json

    from shm.site.service import member_zenoh
    from shm.site.transport import zenoh_config

    def lease(**top) -> int:
        return json.loads(zenoh_config(member_zenoh(_cfg(**top))).get_json(
            "transport/link/tx/lease"))

    assert lease(fleet={"member": "a", "lease_s": 3.0}) == 3000
    assert lease(fleet={"member": "a"}) == 10_000  # lease_s 10: zenoh's default stays
    assert lease(fleet={"lease_s": 3.0}) == 10_000  # not a member
    assert lease(fleet={"member": "a", "lease_s": 3.0}, zenoh={"lease_ms": 5000}) == 5000
    with pytest.raises(ShmError, match="lease_ms"):
        _cfg(zenoh={"lease_ms": 10})

