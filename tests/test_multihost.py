"""A site on five hosts — network namespaces made by the test, on a private bridge: two zenoh
routers meshed (r1, r2), PostgreSQL on r1, fleet member a behind r1 and b behind r2, the
publishers behind r1. Member b's cable is pulled (``ip link set down``; b keeps running): a
takes b's structure over once b's lease in the store has run out (b's zenoh session announces
no longer a lease, so its router drops it by then; should b's tokens outlive it, a presumes b
gone one lease later from the store alone), gets
what b missed from the publishers' caches, and when b's cable is back b's late work is refused
by the lease's fencing token. Every estimate stored once, none lost, none of b's rows inside
a's tenure."""

from __future__ import annotations

import json
import sys
import time

import pytest
import yaml
from netns_support import Site
from pg_support import start
from site_support import DEPLOY, LAB, ROOT, make_certs, site_dict

from shm.monitor.config import load_config
from shm.site.router import render, router_config
from shm.site.service import ZENOH_LEASE_S

STRUCTURES = {"paper-beam": {"model": "paper-beam"}, "lab": LAB}
N = 200
ZENOH_PORT, PG_PORT = 7447, 5432

PUBLISH = """
import sys
sys.path[:0] = [sys.argv[1] + "/tests", sys.argv[1]]
from site_support import client_zenoh
from pathlib import Path
from shm.simulate.estimates import Scenario, publish
from shm.site.transport import open_session

class At:
    endpoint, certs = sys.argv[2], Path(sys.argv[3])

structure, n = sys.argv[4], int(sys.argv[5])
session = open_session(client_zenoh(At, f"publisher-{structure}"))
sc = (Scenario(count=n, seed=41) if structure == "paper-beam" else
      Scenario(structure="lab", model="paper-4dof", family=None, count=n, seed=42))
publish(session, sc, rate=25, wait=30, linger=180)  # 8 s: the fault lands mid-stream
session.close()
"""

OBSERVE = """
import json, sys
from shm.monitor.store import open_store
store = open_store(sys.argv[1], readonly=True)
try:
    out = {"stored": {s: sorted(q for q, _ in store.keys(s)) for s in ("paper-beam", "lab")},
           "trail": {s: [m for _, m in store.members(s)] for s in ("paper-beam", "lab")},
           "leases": {s: v[:2] for s, v in store.leases().items()},
           "counters": {s: store.state(s)[1] for s in ("paper-beam", "lab")}}
except Exception as exc:
    out = {"error": str(exc)}
print(json.dumps(out))
"""


def _warnings(tmp_path, *logs: str, last: int = 15) -> dict[str, list[str]]:
    """The last warnings and errors of each process's log (a failure's message)."""
    out = {}
    for name in logs:
        lines = (tmp_path / f"{name}.log").read_text(errors="replace").splitlines()
        out[name] = [ln[:200] for ln in lines if " WARN" in ln or " ERROR" in ln][-last:]
    return out


def wait_for(check, timeout: float, every: float = 0.5):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(every)
    return None


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["cable pulled", "killed"])
def test_a_member_cut_off_or_killed_is_taken_over_without_loss(tmp_path, fault):
    """``cable pulled``: b keeps running behind a link that is down, then comes back;
    ``killed``: kill -9 on b's host."""
    site = Site()
    server = None
    try:
        addr = {h: site.host(h) for h in ("r1", "r2", "ma", "mb", "p")}
        certs = make_certs(tmp_path / "certs", "--host", addr["r1"], "--host", addr["r2"])
        server = start(address=addr["r1"], namespace=site.hosts["r1"][0], port=PG_PORT)
        url = server.url()  # reachable from every host over the bridge
        cfg = load_config(DEPLOY / "monitor.yaml", check_files=False)
        for r, other in (("r1", "r2"), ("r2", "r1")):  # each names the other: any start order
            peers = (f"tls/{addr[other]}:{ZENOH_PORT}",)
            path = tmp_path / f"zenohd-{r}.json5"
            path.write_text(render(router_config(cfg.key_prefix, cfg.structures,
                                                 certs=str(certs), peers=peers), "test"))
            site.run(r, [sys.executable, "-m", "shm.cli", "router", "--config", str(path),
                         "--listen", f"tls/{addr[r]}:{ZENOH_PORT}", "--certs", str(certs)],
                     tmp_path / f"{r}.log")
        members = {}
        for member, host, router in (("a", "ma", "r1"), ("b", "mb", "r2")):
            at = type("At", (), {"endpoint": f"tls/{addr[router]}:{ZENOH_PORT}",
                                 "certs": certs})
            doc = site_dict(tmp_path, at, STRUCTURES, store={"url": url},
                            fleet={"settle": 1.0, "lease_s": 3.0})
            path = tmp_path / f"{member}.yaml"
            path.write_text(yaml.safe_dump(doc))
            members[member] = site.run(host, [sys.executable, "-m", "shm.cli", "run",
                                              "--config", str(path), "--member", member],
                                       tmp_path / f"{member}.log")

        def observe() -> dict:
            return json.loads(site.python("p", OBSERVE, url))

        def split() -> dict | None:  # one structure each (a alone takes both at first)
            leases = observe().get("leases", {})
            owners = {s: v[0] for s, v in leases.items()}
            return owners if sorted(owners.values()) == ["a", "b"] else None

        owners = wait_for(split, 60)
        assert owners, (observe(), (tmp_path / "b.log").read_text()[-3000:])
        cut_structure = next(s for s, m in owners.items() if m == "b")
        for s in STRUCTURES:
            site.run("p", [sys.executable, "-c", PUBLISH, str(ROOT),
                           f"tls/{addr['r1']}:{ZENOH_PORT}", str(certs), s, str(N)],
                     tmp_path / f"publish-{s}.log")
        assert wait_for(lambda: len(observe()["stored"][cut_structure]) >= 60, 60)
        if fault == "killed":
            members["b"].kill()
        else:
            site.cut("mb")
        cut = time.monotonic()
        assert wait_for(lambda: observe()["leases"][cut_structure][0] == "a", 90), \
            (observe()["leases"], _warnings(tmp_path, "a", "b", "r1", "r2"))
        taken = time.monotonic() - cut
        done = wait_for(lambda: (o := observe())["stored"] == {s: list(range(N))
                                                               for s in STRUCTURES} and o, 120)
        assert done, {s: len(v) for s, v in observe()["stored"].items()}
        log_b = tmp_path / "b.log"
        if fault == "cable pulled":
            site.cut("mb", up=True)
            assert wait_for(lambda: f"lost {cut_structure}" in log_b.read_text(), 120), \
                log_b.read_text()[-3000:]
            # b is the structure's first choice: it takes it back from a, from the store
            assert wait_for(lambda: observe()["leases"][cut_structure][0] == "b", 60), observe()
        final = observe()
    finally:
        if server is not None:
            server.stop()
        site.close()
    assert final["stored"] == {s: list(range(N)) for s in STRUCTURES}  # 0 lost, none twice
    trail = final["trail"][cut_structure]
    # at 100/s b had stored all 200 before the kill once (CI, 2026-12-20): nothing to take over
    assert "a" in trail, f"b stored all {len(trail)} before the fault: no take-over was tested"
    first = trail.index("a")
    last = len(trail) - 1 - trail[::-1].index("a")
    assert "b" not in trail[first:last + 1]  # nothing of b's inside a's tenure
    assert set(final["trail"][next(s for s in STRUCTURES if s != cut_structure)]) == {"a"}
    # b's lease in the store (3 s) bounds it: its zenoh session announces no longer a lease
    # (zenoh's own 10 s made it 8.8–10.2 s). 2.9–4.3 s in 20 of 21 runs on 2026-12-20; one
    # cable pulled took 10.4 s — likely b cut inside a write holding the lease row's lock,
    # which PostgreSQL frees after idle_in_transaction_session_timeout (10 s) — and in one CI
    # run b's tokens outlived the cut by > 90 s, now bounded by the store's presumption (two
    # leases); so the bound is 13 s, and the time is printed
    assert taken < ZENOH_LEASE_S + 3, taken
    # the counters continued from the store through every hand-over (cable pulled: once b's
    # unfenced advisory writes overwrote a's state with b's stale one — 232 accepted for 300)
    assert final["counters"][cut_structure]["accepted"] == N, final["counters"]
    print(f"{fault}: {cut_structure} taken over by a after {taken:.1f} s; "
          f"b stored {trail.count('b')}, a {trail.count('a')}; b on return: "
          f"{[ln for ln in log_b.read_text().splitlines() if 'lost' in ln][:1]}")
