"""Two service processes sharing a fleet of structures behind the site's router (mutual TLS,
access control) and one shared store: they split the structures, the liveliness view says who
owns what, and when one stops — cleanly or by kill -9 — the other takes its structures over
from the shared store and the publishers' caches without losing or repeating an estimate."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

import pytest
import yaml
from site_support import LAB, ROOT, Router, client, make_certs, site_config, site_dict, wait_until

from shm.monitor.store import open_store
from shm.simulate.estimates import Scenario, publish
from shm.site.fleet import assign, owners_view, presumed_gone
from shm.site.service import Service

STRUCTURES = {"paper-beam": {"model": "paper-beam"}, "lab": LAB}
SCENARIOS = {"paper-beam": Scenario(count=300, seed=41),
             "lab": Scenario(structure="lab", model="paper-4dof", family=None, count=300,
                             seed=42)}
N = 300


def test_assign_is_balanced_and_moves_only_what_it_must():
    names = [f"s{k}" for k in range(7)]
    three = assign(["a", "b", "c"], names)
    assert sorted(len(v) for v in three.values()) == [2, 2, 3]
    assert sorted(s for v in three.values() for s in v) == names
    two = assign(["a", "c"], names)  # b left: only b's structures move
    assert three["a"] <= two["a"] or three["c"] <= two["c"]
    moved = {s for m in ("a", "c") for s in three[m] if s not in two[m]}
    assert len(moved) <= 1
    assert assign(["b", "a"], names) == assign(["a", "b"], names)  # order-free
    assert assign(["a", "b"], ["paper-beam", "lab"]) == {"a": {"lab"}, "b": {"paper-beam"}}


def test_a_member_is_presumed_gone_only_when_every_lease_it_holds_ran_out_a_lease_ago():
    leases = {"s1": ("b", 3, -12.0), "s2": ("b", 1, -4.0), "s3": ("c", 2, -12.0),
              "s4": ("d", 5, 2.0), "other": ("e", 1, -99.0), "s5": ("a", 4, -50.0)}
    structures = ["s1", "s2", "s3", "s4", "s5"]
    # b: s2 ran out only 4 s ago (within one lease: a hand-over, a slow renewal); c: long gone;
    # d: its lease runs; e: holds only a structure not configured here; a: this member
    assert presumed_gone(leases, structures, 10.0, "a") == {"c"}
    assert presumed_gone(leases, structures, 3.0, "a") == {"b", "c"}
    assert presumed_gone({}, structures, 10.0, "a") == set()


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("certs") / "certs")


def _member(tmp, router, name: str) -> Service:
    return Service(site_config(tmp, router, STRUCTURES, fleet={"member": name, "settle": 0.5}))


class Publishers:
    """One publisher per structure (its own certificate), 100 estimates/s each."""

    def __init__(self, router: Router):
        self.sessions = {s: client(router, f"publisher-{s}") for s in SCENARIOS}
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=publish, args=(self.sessions[s], sc),
                                         kwargs={"rate": 100, "stop": self.stop,
                                                 "linger": 60, "wait": 10})
                        for s, sc in SCENARIOS.items()]

    def start(self) -> Publishers:
        for t in self.threads:
            t.start()
        return self

    def close(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(20)
        for s in self.sessions.values():
            s.close()


def _stored(tmp, location: str | None = None) -> dict[str, list[int]]:
    store = open_store(location or tmp / "store.sqlite", readonly=True)
    try:
        return {s: sorted(q for q, _t in store.keys(s)) for s in STRUCTURES}
    finally:
        store.close()


def _run_member(path, log, name: str) -> subprocess.Popen:
    """``shm run --member name`` on the config file ``path`` as a child process."""
    with log.open("wb") as out:
        return subprocess.Popen([sys.executable, "-m", "shm.cli", "run", "--config", str(path),
                                 "--member", name], stdout=out, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONPATH=str(ROOT)))


def _split_and_stream(router, a: Service, log, tmp, loc: str, opened: dict) -> None:
    """Start a beside b (a child process), wait for the split (b: paper-beam), then stream both
    structures until b has stored 80; ``opened`` keeps the dashboard and the publishers."""
    a.start()
    dash = opened["dash"] = client(router, "dashboard")
    assert wait_until(lambda: owners_view(dash, "shm", 0.5) ==
                      {"lab": ["a"], "paper-beam": ["b"]}, 40), log.read_text()
    opened["pubs"] = Publishers(router).start()
    assert wait_until(lambda: len(_stored(tmp, loc)["paper-beam"]) >= 80, 30)


def _close(opened: dict) -> None:
    if opened.get("pubs") is not None:
        opened["pubs"].close()
    if opened.get("dash") is not None:
        opened["dash"].close()


def _missing(tmp, *services: Service) -> str:
    """What is not stored (for a failure's message)."""
    missing = {s: sorted(set(range(N)) - set(q)) for s, q in _stored(tmp).items()}
    return f"missing {missing}; missed {[x.misses.count for x in services]}"


def _settled_state(service: Service, structure: str) -> dict:
    """The service's state of ``structure`` once it counts every estimate as processed: the
    state is prepared just after each batch's commit, so right after the store holds all, it
    may still lack the last batch (CI, 2026-12-20: accepted 256 of 300, the store's 300)."""
    wait_until(lambda: service.state(structure)["counters"].get("accepted", 0) >= N, 10)
    return service.state(structure)


def _accepted(tmp, location: str | None = None) -> int:
    store = open_store(location or tmp / "store.sqlite", readonly=True)
    try:
        return store.count()
    finally:
        store.close()


def test_two_members_split_the_structures_and_one_takes_over_when_the_other_stops(
        tmp_path, certs):
    router = Router(tmp_path, certs).start()
    a, b = _member(tmp_path, router, "a"), _member(tmp_path, router, "b")
    dash = pubs = None
    try:
        a.start()
        b.start()
        dash = client(router, "dashboard")
        split = {"lab": ["a"], "paper-beam": ["b"]}
        assert wait_until(lambda: owners_view(dash, "shm", 0.5) == split, 20), \
            owners_view(dash, "shm", 0.5)
        pubs = Publishers(router).start()
        assert wait_until(lambda: a.processed >= 60 and b.processed >= 60, 30)
        b.stop()  # a takes paper-beam over
        assert wait_until(lambda: owners_view(dash, "shm", 0.5) ==
                          {"lab": ["a"], "paper-beam": ["a"]}, 20)
        assert wait_until(lambda: _accepted(tmp_path) >= 2 * N, 60), _missing(tmp_path, a)
        state = _settled_state(a, "paper-beam")
    finally:
        if pubs is not None:
            pubs.close()
        if dash is not None:
            dash.close()
        a.stop()
        b.stop()
        router.stop()
    assert _stored(tmp_path) == {s: list(range(N)) for s in STRUCTURES}
    assert b.pipeline.counters["lab"]["accepted"] == 0  # b never touched a's structure
    assert state["counters"]["accepted"] == N  # a continued b's counters and charts
    fleet = state["fleet"]
    assert (fleet["member"], fleet["owned"], fleet["fenced"]) == ("a", ["lab", "paper-beam"], 0)
    assert fleet["leases"]["paper-beam"] == 2  # b held it first: a's lease is the next token


def test_a_member_the_store_shows_gone_is_taken_over_though_zenoh_still_shows_it(
        tmp_path, certs):
    """zenoh may keep a member's tokens after the member is gone (CI, 2026-12-20: a cut-off
    member's tokens outlived its pulled cable by 90 s and more). A ghost: its member and owner
    tokens held by an open session, its lease of paper-beam in the store run out. a takes
    paper-beam over once that lease has been out for one lease more — the old code never did."""
    import time

    from shm.site.fleet import member_key, owner_key

    db = open_store(tmp_path / "store.sqlite")
    db.acquire("paper-beam", "ghost", 0.2)
    db.close()
    router = Router(tmp_path, certs).start()
    ghost = client(router, "shm-service")
    tokens = [ghost.liveliness().declare_token(member_key("shm", "ghost")),
              ghost.liveliness().declare_token(owner_key("shm", "paper-beam", "ghost"))]
    a = Service(site_config(tmp_path, router, STRUCTURES,
                            fleet={"member": "a", "settle": 0.5, "lease_s": 1.0}))
    dash = None
    try:
        t0 = time.monotonic()
        a.start()
        dash = client(router, "dashboard")
        assert wait_until(lambda: "paper-beam" in a.leases, 20), (a.leases, a._gone)
        taken = time.monotonic() - t0
        view = owners_view(dash, "shm", 0.5)
    finally:
        if dash is not None:
            dash.close()
        a.stop()
        for t in tokens:
            t.undeclare()
        ghost.close()
        router.stop()
    assert view["paper-beam"] == ["a", "ghost"]  # zenoh still showed the ghost as its owner
    assert a._gone == {"ghost"}
    print(f"ghost's structure taken over {taken:.1f} s after a started (lease 1 s)")


@pytest.fixture(scope="module")
def postgres():
    from pg_support import start

    server = start()
    yield server
    server.stop()


def test_a_member_killed_mid_stream_is_taken_over_without_loss(tmp_path, certs):
    """The take-over reads the killed member's detector state from the shared store: an SQLite
    file on one machine (a PostgreSQL database across hosts: tests/test_multihost.py)."""
    loc = str(tmp_path / "store.sqlite")
    store = {"path": loc, "synchronous": "normal"}
    router = Router(tmp_path, certs).start()
    path = tmp_path / "monitor.yaml"
    path.write_text(yaml.safe_dump(site_dict(tmp_path, router, STRUCTURES,
                                             fleet={"settle": 0.5}, store=store)))
    log = tmp_path / "b.log"
    a = Service(site_config(tmp_path, router, STRUCTURES, fleet={"member": "a", "settle": 0.5},
                            store=store))
    b, opened = None, {}
    try:
        b = _run_member(path, log, "b")
        _split_and_stream(router, a, log, tmp_path, loc, opened)
        b.send_signal(signal.SIGKILL)
        b.wait(10)
        assert wait_until(lambda: _accepted(tmp_path, loc) >= 2 * N, 60), \
            _stored(tmp_path, loc)
        state = _settled_state(a, "paper-beam")
    finally:
        _close(opened)
        a.stop()
        if b is not None and b.poll() is None:
            b.kill()
            b.wait()
        router.stop()
    assert _stored(tmp_path, loc) == {s: list(range(N)) for s in STRUCTURES}
    assert a.misses.count == 0
    assert state["counters"]["accepted"] == N, state["counters"]  # b's, from the store


def test_a_member_cut_off_is_taken_over_after_its_lease_and_fenced_when_it_returns(
        tmp_path, certs, postgres):
    """Member b is frozen (SIGSTOP: cut off, not stopped — its sockets stay open). Its zenoh
    session and its 2 s lease run out; a takes paper-beam over with the next fencing token and
    gets what b missed from the publishers' caches. When b resumes, it learns it lost the lease
    (its renewal or its late write is refused) and stores nothing of a's tenure: every estimate
    once, 0 lost, and the store's audit trail shows no b row inside a's."""
    import time

    loc = postgres.database("cut")
    store = {"url": loc}
    fleet = {"settle": 0.5, "lease_s": 2.0}
    router = Router(tmp_path, certs).start()
    path = tmp_path / "monitor.yaml"
    path.write_text(yaml.safe_dump(site_dict(tmp_path, router, STRUCTURES, fleet=fleet,
                                             store=store)))
    log = tmp_path / "b.log"
    a = Service(site_config(tmp_path, router, STRUCTURES, fleet={**fleet, "member": "a"},
                            store=store))
    b, opened = None, {}
    db = open_store(loc, readonly=True)
    try:
        b = _run_member(path, log, "b")
        _split_and_stream(router, a, log, tmp_path, loc, opened)
        b.send_signal(signal.SIGSTOP)
        cut = time.monotonic()
        assert wait_until(lambda: db.leases().get("paper-beam", ("",))[0] == "a", 40), \
            db.leases()
        taken = time.monotonic() - cut
        assert wait_until(lambda: _accepted(tmp_path, loc) >= 2 * N, 60), \
            _missing(tmp_path, a)
        b.send_signal(signal.SIGCONT)
        assert wait_until(lambda: "lost paper-beam" in log.read_text(), 30), log.read_text()
        trail = [m for _q, m in db.members("paper-beam")]
    finally:
        _close(opened)
        a.stop()
        if b is not None and b.poll() is None:
            b.send_signal(signal.SIGCONT)
            b.terminate()
            b.wait(20)
        db.close()
        router.stop()
    assert _stored(tmp_path, loc) == {s: list(range(N)) for s in STRUCTURES}
    first, last = trail.index("a"), len(trail) - 1 - trail[::-1].index("a")
    assert "b" not in trail[first:last + 1], trail  # no write of b during a's lease
    assert trail[0] == "b" and taken < 2.0 + 5, taken  # b's lease (its zenoh session's no longer)
    assert a.misses.count == 0
    print(f"take-over {taken:.1f} s after the cut; b stored {trail.count('b')}, "
          f"a {trail.count('a')}")
