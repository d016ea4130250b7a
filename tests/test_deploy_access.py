"""The site's router (deploy/zenohd.json5, run by ``shm router`` in place of zenohd) on loopback:
mutual TLS accepts the site's certificates and refuses others; every access rule is proven both
ways — the allowed message arrives, the forbidden one does not."""

from __future__ import annotations

import time
from dataclasses import dataclass

import pytest
from site_support import DEPLOY, Received, Router, client, make_certs, wait_until

from shm.errors import ShmError
from shm.monitor.config import load_config
from shm.site.router import render, router_config


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("site")
    certs = make_certs(tmp / "certs")
    with Router(tmp, certs) as router:
        yield router


def test_the_router_config_is_generated_from_the_site_config():
    cfg = load_config(DEPLOY / "monitor.yaml", check_files=False)
    text = render(router_config(cfg.key_prefix, cfg.structures), "monitor.yaml")
    assert (DEPLOY / "zenohd.json5").read_text() == text, \
        "regenerate: shm router-config --config deploy/monitor.yaml -o deploy/zenohd.json5"
    peer = render(router_config(cfg.key_prefix, cfg.structures,
                                peers=("tls/router-a.site:7447",)), "monitor.yaml")
    assert (DEPLOY / "zenohd-b.json5").read_text() == peer, \
        ("regenerate: shm router-config --config deploy/monitor.yaml --peer "
         "tls/router-a.site:7447 -o deploy/zenohd-b.json5")


def test_mutual_tls_accepts_the_sites_certificates(site):
    for cn in ("shm-service", "publisher-paper-beam", "dashboard"):
        client(site, cn).close()


def test_mutual_tls_refuses_no_certificate_and_a_foreign_one(site, tmp_path):
    with pytest.raises(ShmError, match="Unable to connect"):
        client(site, None).close()
    foreign = make_certs(tmp_path / "foreign")  # another CA, same common names
    with pytest.raises(ShmError, match="Unable to connect"):
        client(site, "shm-service", certs=foreign).close()


@dataclass(frozen=True)
class Case:
    rule: str
    sender: str  # session doing the put
    key: str
    observer: str  # a different session subscribed to the key
    allowed: bool


PUTS = [
    Case("publisher puts its own structure's estimates", "pub_beam", "shm/paper-beam/modal",
         "service", True),
    Case("publisher puts another structure's estimates", "pub_beam", "shm/lab/modal",
         "service", False),
    Case("second publisher puts its own estimates", "pub_lab", "shm/lab/modal", "service", True),
    Case("publisher puts an alert", "pub_beam", "shm/paper-beam/alerts", "dashboard", False),
    Case("publisher puts an update", "pub_beam", "shm/paper-beam/updates", "dashboard", False),
    Case("service puts an alert", "service", "shm/paper-beam/alerts", "dashboard", True),
    Case("service puts an advisory", "service", "shm/lab/advisories", "dashboard", True),
    Case("service puts a rejection", "service", "shm/lab/rejected", "dashboard", True),
    Case("service puts an update", "service", "shm/paper-beam/updates", "dashboard", True),
    Case("dashboard puts an alert", "dashboard", "shm/paper-beam/alerts", "dashboard2", False),
    Case("dashboard puts an estimate", "dashboard", "shm/paper-beam/modal", "service", False),
    Case("operator puts an alert", "operator", "shm/paper-beam/alerts", "dashboard", False),
    Case("operator puts an estimate", "operator", "shm/paper-beam/modal", "service", False),
    Case("unknown client puts an estimate", "intruder", "shm/paper-beam/modal", "service", False),
    Case("dashboard subscribes to estimates", "pub_beam", "shm/paper-beam/modal", "dashboard",
         False),
    Case("publisher subscribes to alerts", "service", "shm/paper-beam/alerts", "pub_beam", False),
    Case("publisher hears its structure's updates", "service", "shm/paper-beam/updates",
         "pub_beam", True),
    Case("publisher hears its structure's rejections", "service", "shm/paper-beam/rejected",
         "pub_beam", True),
    Case("publisher hears another structure's updates", "service", "shm/lab/updates",
         "pub_beam", False),
]
SESSIONS = {"service": "shm-service", "pub_beam": "publisher-paper-beam",
            "pub_lab": "publisher-lab", "dashboard": "dashboard", "dashboard2": "dashboard",
            "intruder": "intruder", "operator": "operator"}
OBSERVED = {"service": ["shm/*/modal"],
            "pub_beam": ["shm/*/alerts", "shm/paper-beam/updates", "shm/paper-beam/rejected",
                         "shm/lab/updates"],
            "dashboard": ["shm/*/alerts", "shm/*/advisories", "shm/*/rejected",
                          "shm/*/updates", "shm/*/modal"],
            "dashboard2": ["shm/*/alerts"]}


def run_exchange(router) -> tuple[dict[str, set[bytes]], dict[str, int], set[str]]:
    """Every case's put, once: what each observer received, state replies by asker, and the
    service tokens a dashboard sees."""
    sessions = {name: client(router, cn) for name, cn in SESSIONS.items()}
    try:
        seen = {name: [Received(sessions[name], k) for k in keys]
                for name, keys in OBSERVED.items()}
        # declared publishers, as the parties use: one sends only once it knows a subscriber
        pubs = [sessions[c.sender].declare_publisher(c.key) for c in PUTS]
        wait_until(lambda: all(p.matching_status.matching
                               for p, c in zip(pubs, PUTS, strict=True) if c.allowed), 10)
        for n, pub in enumerate(pubs):
            pub.put(f"case-{n}".encode())

        def got() -> dict[str, set[bytes]]:
            return {name: set().union(*(r.payloads() for r in rs)) for name, rs in seen.items()}

        allowed = {(c.observer, f"case-{n}".encode()) for n, c in enumerate(PUTS) if c.allowed}
        wait_until(lambda: all(p in got()[o] for o, p in allowed), 10)
        time.sleep(0.5)  # anything forbidden that were to come would be here by now
        return got(), _queries(sessions), _token_views(sessions)
    finally:
        for s in sessions.values():
            s.close()


@pytest.fixture(scope="module")
def exchange(site):
    return run_exchange(site)


ASKERS = ("dashboard", "operator", "pub_beam", "intruder")


def _queries(sessions) -> dict[str, dict[str, int]]:
    """Replies by who asks, to a state query and to a control request (the service answers
    both on shm/paper-beam)."""
    keys = {"state": "shm/paper-beam/state", "control": "shm/paper-beam/control/rebaseline"}
    qs = [sessions["service"].declare_queryable(k, lambda query, k=k: query.reply(k, b"{}"))
          for k in keys.values()]
    try:
        time.sleep(0.3)
        return {leaf: {who: sum(r.ok is not None for r in sessions[who].get(k, timeout=2))
                       for who in ASKERS} for leaf, k in keys.items()}
    finally:
        for q in qs:
            q.undeclare()


def _token_views(sessions) -> set[str]:
    """Liveliness tokens a dashboard sees: the service's and a publisher's impersonation."""
    own = sessions["service"].liveliness().declare_token("shm/paper-beam/service")
    fake = sessions["pub_lab"].liveliness().declare_token("shm/lab/service")
    try:
        time.sleep(0.3)
        return {str(r.ok.key_expr) for r in
                sessions["dashboard"].liveliness().get("shm/*/service", timeout=2)
                if r.ok is not None}
    finally:
        own.undeclare()
        fake.undeclare()


@pytest.mark.parametrize("n", range(len(PUTS)), ids=[c.rule for c in PUTS])
def test_access_rule(exchange, n):
    got, _, _ = exchange
    case = PUTS[n]
    assert (f"case-{n}".encode() in got[case.observer]) == case.allowed


def test_only_dashboards_and_operators_get_state(exchange):
    _, replies, _ = exchange
    assert replies["state"] == {"dashboard": 1, "operator": 1, "pub_beam": 0, "intruder": 0}


def test_only_an_operator_reaches_the_control_queryable(exchange):
    _, replies, _ = exchange
    assert replies["control"] == {"dashboard": 0, "operator": 1, "pub_beam": 0, "intruder": 0}


def test_only_the_service_holds_service_tokens(exchange):
    _, _, tokens = exchange
    assert tokens == {"shm/paper-beam/service"}


def test_ca_rotation_with_a_bundle_of_both_cas(tmp_path):
    """During a change of CA every party trusts both (one PEM after the other): a client with a
    certificate of the new CA and a router with one of the old still accept each other."""
    old, new = make_certs(tmp_path / "old"), make_certs(tmp_path / "new")
    bundle = (new / "ca.pem").read_text() + (old / "ca.pem").read_text()
    for d in (old, new):
        (d / "ca.pem").write_text(bundle)
    with Router(tmp_path, old) as router:
        client(router, "shm-service", certs=new).close()


def test_without_access_control_every_denied_case_gets_through(tmp_path):
    """The control: the same exchange through a router without the rules — every case the
    rules deny arrives, so the denials above are the rules' doing, not the test's."""
    cfg = load_config(DEPLOY / "monitor.yaml", check_files=False)
    open_router = router_config(cfg.key_prefix, cfg.structures)
    open_router["access_control"]["enabled"] = False
    path = tmp_path / "open.json5"
    path.write_text(render(open_router, "monitor.yaml"))
    certs = make_certs(tmp_path / "certs")
    with Router(tmp_path, certs, config=path) as router:
        got, replies, _ = run_exchange(router)
    denied = [n for n, c in enumerate(PUTS) if not c.allowed]
    assert denied and all(f"case-{n}".encode() in got[PUTS[n].observer] for n in denied)
    assert all(v == 1 for leaf in replies.values() for v in leaf.values())

