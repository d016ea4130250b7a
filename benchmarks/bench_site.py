"""What a site survives and holds, measured on loopback through the site's router (mutual TLS
and the access rules of deploy/zenohd.json5, run by ``shm router`` in place of zenohd), with
``shm run`` service processes:

    python benchmarks/bench_site.py [--outages 2 10 30] [--rate 50] [--estimates 1500]
                                    [--postgresql]

1. *Outage*: a publisher (advanced, cache 10 000) streams estimates at ``--rate``/s; the router
   is killed with -9, kept down for each outage length, restarted; estimates lost (not in the
   store once everything settled) with the advanced subscriber, and without it for the first
   outage (the control). *Reconnect*: from the router's restart to the first estimate the
   service stores after it.
2. *Fleets*: one ``shm run`` process, then fleets of two and three members, watching three
   structures whose publishers go as fast as zenoh takes them; estimates per second stored by
   all together — in an SQLite file and, with ``--postgresql``, in a PostgreSQL database; and
   the store's cost per estimate (a write with the lease check). *Take-over*: of two members,
   the owner of paper-beam killed (-9): when the other holds its lease (10 s, the default),
   when it stores paper-beam's next estimate, and what was lost.
3. *Access rules*: every case of tests/test_deploy_access.py, allowed put arrives / forbidden
   does not.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from site_support import LAB, Router, client, make_certs, site_dict, wait_until  # noqa: E402

from shm.monitor.store import open_store  # noqa: E402
from shm.simulate.estimates import Scenario, publish  # noqa: E402
from shm.site.router import render, router_config  # noqa: E402


def service(tmp: Path, router: Router, name: str, **top) -> subprocess.Popen:
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(site_dict(tmp, router, **top)))
    args = [sys.executable, "-m", "shm.cli", "run", "--config", str(path)]
    if "fleet" in top:
        args += ["--member", name]
    log = (tmp / f"{name}.log").open("ab")
    return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, cwd=tmp,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))


def stored(loc: str | Path, structure: str | None = None) -> int:
    """Estimates in the store (0 while it does not exist yet)."""
    return _query(loc, lambda store: store.count(structure))


def first_received_after(loc: str | Path, sequence: int) -> float | None:
    """When the service received the first estimate of sequence > ``sequence`` (time.time)."""
    text = _query(loc, lambda store: store._x(
        "SELECT MIN(received) FROM estimates WHERE sequence > ?", (sequence,)).fetchone()[0],
        None)
    return None if text is None else datetime.fromisoformat(text.replace("Z", "+00:00")
                                                           ).timestamp()


def missed(session, structure: str = "paper-beam") -> int:
    """Estimates the service counts as missed (its state)."""
    for reply in session.get(f"shm/{structure}/state", timeout=5):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())["missed"]
    return -1


def _query(loc: str | Path, ask, default: Any = 0) -> Any:
    try:
        store = open_store(loc, readonly=True)
    except Exception:
        return default
    try:
        return ask(store)
    except Exception:  # a table not created yet
        return default
    finally:
        store.close()


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(60)
    except subprocess.TimeoutExpired:
        proc.kill()


def outage(certs: Path, seconds: float, rate: float, recovery: bool
           ) -> tuple[int, int, int, float]:
    """(published, lost, counted as missed, reconnect seconds) for one outage, with the
    reconnection back-off of deploy/monitor.yaml (200 ms doubling to 2 s)."""
    tmp = Path(tempfile.mkdtemp(prefix="shm-outage-"))
    loc = tmp / "store.sqlite"
    router = Router(tmp, certs).start()
    proc = service(tmp, router, "service", recovery={"enabled": recovery},
                   retry=(200, 2000))
    count = int(rate * (seconds + 8))
    pub = client(router, "publisher-paper-beam")
    done, halt, last = threading.Event(), threading.Event(), [-1]

    def on_sent(k: int, *_: object) -> None:
        last[0] = k
        if k == count - 1:
            done.set()

    sender = threading.Thread(target=publish, args=(pub, Scenario(count=count, seed=5)),
                              kwargs={"rate": rate, "wait": 60, "linger": 600, "stop": halt,
                                      "on_sent": on_sent})
    try:
        sender.start()
        if not wait_until(lambda: stored(loc) >= 2 * rate, 60):
            raise SystemExit(f"the service stores nothing: {tmp}")
        router.kill()
        at_kill = last[0]
        time.sleep(seconds)
        router.start()
        # back in business: the first estimate published after the kill reaches the service
        wait_until(lambda: first_received_after(loc, at_kill) is not None, 60)
        reconnect = max(0.0, first_received_after(loc, at_kill) - router.up_at)
        done.wait(seconds + 60)
        wait_until(lambda: stored(loc) >= count, 60 if recovery else 3)
        lost = count - stored(loc)
        dash = client(router, "dashboard")
        counted = missed(dash)
        dash.close()
    finally:
        halt.set()
        sender.join(30)
        pub.close()
        stop(proc)
        router.stop()
    return count, lost, counted, reconnect


FLEET = {"paper-beam": ({"model": "paper-beam"}, Scenario(count=1, seed=7)),
         "lab": (LAB, Scenario(structure="lab", model="paper-4dof", family=None, count=1,
                               seed=8)),
         "tower": ({"model": "paper-beam"}, Scenario(structure="tower", count=1, seed=9))}


def fleet_site(certs: Path, members: tuple[str, ...], url: str | None, prefix: str,
               fleet: dict[str, Any] | None, **top: Any):
    """A router with access rules for the structures of :data:`FLEET`, and ``members``
    (``fleet``: their fleet settings; None: one process without a fleet) on an SQLite file or
    the PostgreSQL database at ``url``: (store location, router, {member: process})."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    config = tmp / "zenohd.json5"
    config.write_text(render(router_config("shm", list(FLEET), certs=str(certs)), "bench"))
    router = Router(tmp, certs, config=config).start()
    extra: dict[str, Any] = dict(top, **({"fleet": fleet} if fleet else {}))
    if url:
        extra["store"] = {"url": url}
    structures = {s: cfg for s, (cfg, _) in FLEET.items()}
    procs = {m: service(tmp, router, m, structures=structures, **extra) for m in members}
    return url or tmp / "store.sqlite", router, procs


def fleet_rate(certs: Path, n: int, members: tuple[str, ...], url: str | None = None
               ) -> tuple[float, dict[str, int]]:
    """Estimates per second stored by ``members`` (one process without a fleet when a single
    name is given) watching the three structures of :data:`FLEET`, their publishers as fast as
    zenoh takes them; in an SQLite file, or the PostgreSQL database at ``url``. The router's
    access rules are generated for the three (``shm router-config``'s code)."""
    loc, router, running = fleet_site(certs, members, url, "shm-fleet-",
                                      {"settle": 1.0} if len(members) > 1 else None,
                                      queue={"size": 16384, "policy": "block"})
    procs = list(running.values())
    scenarios = [sc.with_(count=n) for _, sc in FLEET.values()]
    sessions = [client(router, f"publisher-{sc.structure}") for sc in scenarios]
    threads: list[threading.Thread] = []
    try:
        dash = client(router, "dashboard")
        from shm.site.fleet import owners_view

        want = len(members) if len(members) > 1 else 0
        wait_until(lambda: len({m for o in owners_view(dash, "shm", 0.5).values() for m in o})
             == want, 60)
        dash.close()
        threads = [threading.Thread(target=publish, args=(s, sc),
                                    kwargs={"rate": 0, "wait": 30, "linger": 300})
                   for s, sc in zip(sessions, scenarios, strict=True)]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        wait_until(lambda: stored(loc) >= len(FLEET) * n, 900, 0.02)
        seconds = time.monotonic() - t0
        per = {s: stored(loc, s) for s in FLEET}
    finally:
        for p in procs:
            stop(p)
        for t in threads:
            t.join(1)
        for s in sessions:
            s.close()
        router.stop()
    return sum(per.values()) / seconds, per


def takeover(certs: Path, url: str | None, lease: float = 10.0) -> tuple[float, float, int]:
    """Two members share the three structures, estimates at 20/s each; the owner of
    paper-beam is killed (-9): seconds until the other holds its lease, seconds until it stores
    paper-beam's next estimate, and estimates of paper-beam lost (published, never stored)."""
    loc, router, procs = fleet_site(certs, ("a", "b"), url, "shm-takeover-",
                                    {"settle": 1.0, "lease_s": lease})
    n = 2000
    scenarios = [sc.with_(count=n) for _, sc in FLEET.values()]
    sessions = [client(router, f"publisher-{sc.structure}") for sc in scenarios]
    threads = [threading.Thread(target=publish, args=(s, sc),
                                kwargs={"rate": 20, "wait": 30, "linger": 300}, daemon=True)
               for s, sc in zip(sessions, scenarios, strict=True)]
    try:
        def owner() -> str | None:
            return _query(loc, lambda st: st.leases().get("paper-beam", (None,))[0], None)

        def newest() -> int:  # paper-beam's highest stored sequence
            return _query(loc, lambda st: max(q for q, _ in st.keys("paper-beam")), -1)

        def split() -> bool:
            leases = _query(loc, lambda st: st.leases(), {})
            return len(leases) == len(FLEET) and {v[0] for v in leases.values()} == {"a", "b"}

        wait_until(split, 60)
        for t in threads:
            t.start()
        wait_until(lambda: stored(loc, "paper-beam") >= 100, 120, 0.05)
        victim = owner()
        procs[victim].kill()
        killed = time.monotonic()
        last = newest()
        wait_until(lambda: owner() not in (None, victim), 120, 0.05)
        leased = time.monotonic() - killed
        wait_until(lambda: newest() > last + 1, 120, 0.05)
        stores = time.monotonic() - killed
        wait_until(lambda: stored(loc, "paper-beam") >= n, 300, 0.2)
        lost = n - stored(loc, "paper-beam")
    finally:
        for p in procs.values():
            stop(p)
        for s in sessions:
            s.close()
        router.stop()
    return leased, stores, lost


def write_cost(loc: str, n: int = 256) -> tuple[float, float]:
    """Seconds per estimate committed by ``Store.write`` with the fleet's lease check, in
    batches of 1 and of 64 (the service's batches), a realistic record (≈ 6 kB)."""
    from shm.monitor.store import Batch

    store = open_store(loc)
    token = store.acquire("beam", "a", 60)
    record = {"alpha": {f"e{k}": 0.01 for k in range(20)}, "charts": {"x": list(range(400))}}
    rows = [{"structure": "beam", "sequence": q, "time": f"2026-01-01T00:00:{q % 60:02d}Z",
             "received": "2026-01-01T00:00:00Z", "status": "updated", "reason": None,
             "record": {**record, "sequence": q}, "payload": "x" * 2000, "member": "a"}
            for q in range(2 * n)]
    fence = {"beam": ("a", token)}
    t0 = time.perf_counter()
    for r in rows[:n]:
        store.write(Batch(estimates=[r], states={"beam": ({}, {})}), fence)
    one = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for k in range(n, 2 * n, 64):
        store.write(Batch(estimates=rows[k:k + 64], states={"beam": ({}, {})}), fence)
    many = (time.perf_counter() - t0) / n
    store.close()
    return one, many


def access_rules(certs: Path) -> list[tuple[str, bool, bool]]:
    from test_deploy_access import PUTS, run_exchange

    tmp = Path(tempfile.mkdtemp(prefix="shm-acl-"))
    with Router(tmp, certs) as router:
        got, queries, tokens = run_exchange(router)
    state = queries["state"]  # replies by asker (the control request's: queries["control"])
    rows = [(c.rule, c.allowed, f"case-{n}".encode() in got[c.observer])
            for n, c in enumerate(PUTS)]
    rows.append(("dashboard queries state", True, state["dashboard"] > 0))
    rows.append(("publisher queries state", False, state["pub_beam"] > 0))
    rows.append(("publisher holds a service token", False, "shm/lab/service" in tokens))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--outages", type=float, nargs="*", default=[2.0, 10.0, 30.0])
    ap.add_argument("--rate", type=float, default=50.0, help="estimates/s during outages")
    ap.add_argument("--estimates", type=int, default=1500, help="per structure, fleet run")
    ap.add_argument("--postgresql", action="store_true",
                    help="also on a PostgreSQL store (a throw-away server: tests/pg_support.py)")
    args = ap.parse_args()
    certs = make_certs(Path(tempfile.mkdtemp(prefix="shm-certs-")) / "certs",
                       "--publisher", "tower")
    print(f"shm site benchmark ({os.cpu_count()} cores, loopback, mutual TLS + access control,"
          " Python router standing in for zenohd, shm run processes)")
    print(f"\nestimates at {args.rate:g}/s; publisher cache 10000, recovery.history 10000")
    print("\n| router outage (kill -9) | advanced subscriber | published | lost | counted as "
          "missed | reconnect |")
    print("|---|---|---|---|---|---|")
    for k, seconds in enumerate(args.outages):
        for rec in (True, False) if k == 0 else (True,):
            n, lost, counted, reconnect = outage(certs, seconds, args.rate, rec)
            print(f"| {seconds:g} s | {'on' if rec else 'off'} | {n} | {lost} | "
                  f"{counted if rec else '-'} | {reconnect:.2f} s |", flush=True)
    print(f"\n| service processes ({' + '.join(FLEET)}, {args.estimates} estimates each, "
          f"publishers flat out; {os.cpu_count()} cores) | estimates/s stored |\n|---|---|")
    server = None
    if args.postgresql:
        from pg_support import start

        server = start(durable=True)  # fsync and synchronous commits on, as SQLite's "full"
    try:
        for database in ("SQLite", "PostgreSQL") if server else ("SQLite",):
            for members in (("solo",), ("a", "b"), ("a", "b", "c")):
                url = server.database(f"fleet_{len(members)}") if database != "SQLite" \
                    else None
                rate, _ = fleet_rate(certs, args.estimates, members, url)
                label = ("one process" if len(members) == 1 else
                         f"{len(members)} fleet members")
                print(f"| {label}, {database} | {rate:.0f} |", flush=True)
        print("\n| member killed (-9), lease 10 s | other member holds the lease | stores "
              "its next estimate | lost |\n|---|---|---|---|")
        for database in ("SQLite", "PostgreSQL") if server else ("SQLite",):
            url = server.database("takeover") if database != "SQLite" else None
            leased, stores, lost = takeover(certs, url)
            print(f"| {database} | {leased:.1f} s | {stores:.1f} s | {lost} |", flush=True)
        print("\n| store round trip (loopback) | per estimate, batches of 1 | batches of 64 |"
              "\n|---|---|---|")
        locations = {"SQLite": str(Path(tempfile.mkdtemp()) / "cost.sqlite")}
        if server:
            locations["PostgreSQL"] = server.database("cost")
        for database, loc in locations.items():
            one, many = write_cost(loc)
            print(f"| {database} | {one * 1e3:.2f} ms | {many * 1e3:.3f} ms |", flush=True)
    finally:
        if server:
            server.stop()
    print("\n| access rule | expected | observed |\n|---|---|---|")
    ok = True
    for rule, allowed, arrived in access_rules(certs):
        ok &= allowed == arrived
        print(f"| {rule} | {'allowed' if allowed else 'denied'} | "
              f"{'arrived' if arrived else 'did not arrive'} |")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
