"""One store interface, two databases: SQLite (the embedded default) and PostgreSQL (a site on
several machines) keep the same guarantees — a batch commits atomically, a duplicate estimate
is refused by the unique key even when two members race, the detector state is read back for a
take-over, retention and backup work, the schema is versioned."""

from __future__ import annotations

import threading

import pytest
from pg_support import start

from shm.cli import main
from shm.monitor.store import Batch, PostgresStore, SqliteStore, backup, open_store, redact

T0 = "2026-01-01T00:00:00Z"


@pytest.fixture(scope="module")
def server():
    s = start()
    yield s
    s.stop()


@pytest.fixture(params=["sqlite", "postgresql"])
def location(request, tmp_path):
    if request.param == "sqlite":
        return str(tmp_path / "store.sqlite")
    name = "t_" + request.node.name.split("[")[0][-40:]
    return request.getfixturevalue("server").database(name)


def estimate(seq: int, structure: str = "beam", alerts: int = 0) -> dict:
    return {"structure": structure, "sequence": seq, "time": f"2026-01-01T00:{seq:02d}:00Z",
            "received": T0, "status": "updated", "reason": None,
            "record": {"structure": structure, "sequence": seq, "status": "updated",
                       "time": f"2026-01-01T00:{seq:02d}:00Z", "received": T0,
                       "alpha": {"e1": -0.01 * seq},
                       "charts": {"e1": [1, 2]}, "fit": {"p": 0.5}},
            "payload": f'{{"sequence": {seq}}}',
            "alerts": [{"structure": structure, "element": "e1", "parameter": "alpha",
                        "kind": "statistical", "severity": "warning", "state": "raised",
                        "time": T0, "sequence": seq} for _ in range(alerts)]}


def test_a_batch_commits_whole_and_reads_back_the_same(location):
    store = open_store(location)
    assert isinstance(store, PostgresStore if location.startswith("postgresql") else SqliteStore)
    ids = store.write(Batch(
        estimates=[estimate(1), estimate(2, alerts=1), estimate(1)],  # the last: a duplicate
        rejected=[{"structure": "beam", "key": "shm/beam/modal", "received": T0,
                   "reason": "bad", "size": 3}],
        states={"beam": ({"n": 2}, {"accepted": 2})},
        advisories=[{"structure": "beam", "verdict": "explained", "sequence": [1, 2],
                     "publish": True}]))
    assert ids[0] is not None and ids[1] is not None and ids[2] is None
    assert store.count() == 2 == store.count("beam") and store.structures() == ["beam"]
    assert [r["sequence"] for r in store.records("beam")] == [1, 2]
    assert store.latest("beam") == ("2026-01-01T00:02:00Z", 2)
    assert store.seen("beam", 1, "2026-01-01T00:01:00Z") and not store.seen("beam", 3, T0)
    assert store.time_of("beam", 2) == "2026-01-01T00:02:00Z"
    assert store.keys("beam") == [(1, "2026-01-01T00:01:00Z"), (2, "2026-01-01T00:02:00Z")]
    assert store.payloads("beam", 1, 2) == ['{"sequence": 1}', '{"sequence": 2}']
    assert [a["sequence"] for a in store.alerts("beam")] == [2]
    assert store.rejected("beam")[0]["reason"] == "bad"
    assert store.advisories("beam", published=True)[0]["verdict"] == "explained"
    assert store.state("beam") == ({"n": 2}, {"accepted": 2})
    assert store.has_table("advisories") and store.migrations() == ["0001_initial", "0002_leases"]
    assert store.size() > 0
    store.close()


def test_a_failed_batch_leaves_nothing(location):
    store = open_store(location)
    bad = estimate(1)
    bad["alerts"] = [{"structure": "beam"}]  # an alert without its fields fails mid-batch
    with pytest.raises(KeyError):
        store.write(Batch(estimates=[estimate(2), bad]))
    assert store.count() == 0
    store.close()


def test_two_members_racing_on_one_estimate_store_it_once(location):
    """Each member checks nothing first: the unique key inside the insert decides."""
    stores = [open_store(location) for _ in range(2)]
    barrier, ids = threading.Barrier(2), [None, None]

    def write(k: int) -> None:
        barrier.wait()
        ids[k] = stores[k].write(Batch(estimates=[estimate(n) for n in range(1, 21)]))

    threads = [threading.Thread(target=write, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert stores[0].count() == 20
    for n in range(20):  # every estimate stored by exactly one of the two
        assert (ids[0][n] is None) != (ids[1][n] is None)
    for s in stores:
        s.close()


def test_retention_empties_payloads_drops_details_keeps_the_answer(location):
    store = open_store(location)
    store.write(Batch(estimates=[estimate(1), estimate(2)], rejected=[
        {"structure": "beam", "key": "k", "received": T0, "reason": f"r{k}", "size": 1}
        for k in range(5)]))
    done = store.prune(payload_days=0, rejected_keep=2, detail_days=0)
    assert done == {"payloads": 2, "rejected": 3, "details": 2}
    (first, _) = list(store.records("beam"))
    assert "charts" not in first and "fit" not in first and first["alpha"] == {"e1": -0.01}
    assert store.payloads("beam", 1, 2) == ["", ""]
    assert [r["reason"] for r in store.rejected()] == ["r3", "r4"]
    assert store.prune(payload_days=0, rejected_keep=2, detail_days=0) == {
        "payloads": 0, "rejected": 0, "details": 0}
    store.close()


def test_backup_is_a_checked_sqlite_copy_of_either(location, tmp_path):
    store = open_store(location)
    store.write(Batch(estimates=[estimate(n, alerts=1) for n in range(1, 6)],
                      states={"beam": ({"n": 5}, {"accepted": 5})}))
    target = tmp_path / "copy.sqlite"
    assert backup(location, target) == 5
    copy = open_store(target, readonly=True)
    assert list(copy.records()) == list(store.records())
    assert copy.alerts() == store.alerts() and copy.state("beam") == store.state("beam")
    assert main(["backup", "--store", location, "--output", str(tmp_path / "cli.sqlite")]) == 0
    assert open_store(tmp_path / "cli.sqlite", readonly=True).count() == 5
    out = tmp_path / "history.csv"
    assert main(["history", "--store", location, "--output", str(out)]) == 0
    assert len(out.read_text().splitlines()) == 6  # a header and 5 estimates
    store.close()


def test_migrations_apply_once_even_when_members_start_together(location):
    stores: list = []
    threads = [threading.Thread(target=lambda: stores.append(open_store(location)))
               for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(stores) == 3
    assert all(s.migrations() == ["0001_initial", "0002_leases"] for s in stores)
    for s in stores:
        s.close()


def test_a_readonly_store_refuses_writes(location):
    open_store(location).close()
    ro = open_store(location, readonly=True)
    with pytest.raises(Exception):  # noqa: B017 (sqlite3 and psycopg raise their own)
        ro.write(Batch(estimates=[estimate(1)]))
    ro.close()


def test_a_server_that_is_not_there_is_one_clear_error_without_the_password():
    from shm.errors import ShmError

    pytest.importorskip("psycopg", reason="psycopg 3 is not installed")
    url = "postgresql://shm:hunter2@127.0.0.1:1/none"
    with pytest.raises(ShmError) as err:
        open_store(url)
    assert "cannot open the store" in str(err.value) and "hunter2" not in str(err.value)
    assert redact(url) == "postgresql://shm:***@127.0.0.1:1/none"


def test_a_lease_is_held_renewed_taken_over_when_expired_and_fences_late_writes(location):
    """Member a leases the structure; b cannot while a's lease runs; once it has expired b takes
    it over with a higher token, and a's late write — a was cut off, not stopped — is refused
    whole; b's goes through. A clean release lets the next owner in at once."""
    import time

    from shm.monitor.store import Fenced

    a, b = open_store(location), open_store(location)
    token_a = a.acquire("beam", "a", 0.5)
    assert token_a == 1 and a.acquire("beam", "a", 0.5) == 1  # renewed, same token
    assert b.acquire("beam", "b", 0.5) is None  # a's lease runs
    assert a.renew({"beam": token_a}, "a", 0.5) == set()
    a.write(Batch(estimates=[estimate(1)]), fence={"beam": ("a", token_a)})
    time.sleep(0.7)  # a is silent: its lease expires
    token_b = b.acquire("beam", "b", 30)
    assert token_b == 2
    with pytest.raises(Fenced):
        a.write(Batch(estimates=[estimate(2)], states={"beam": ({"n": 9}, {})}),
                fence={"beam": ("a", token_a)})
    assert a.renew({"beam": token_a}, "a", 30) == {"beam"}  # a learns it lost the lease
    b.write(Batch(estimates=[estimate(2)]), fence={"beam": ("b", token_b)})
    assert [r["sequence"] for r in a.records()] == [1, 2] and a.state("beam") == (None, {})
    assert b.leases()["beam"][:2] == ("b", 2)
    # a's advisory for the structure it lost, written with the leases a still holds (none of
    # beam): refused too — unfenced, its stale state and counters overwrote b's
    b.write(Batch(states={"beam": ({"n": 2}, {"accepted": 2})}), fence={"beam": ("b", token_b)})
    with pytest.raises(Fenced):
        a.write(Batch(states={"beam": ({"n": 1}, {"accepted": 1})}), fence={})
    assert a.state("beam") == ({"n": 2}, {"accepted": 2})
    b.release("beam", "b", token_b)
    assert a.acquire("beam", "a", 30) == 3  # released: no wait
    for s in (a, b):
        s.close()


def test_a_postgresql_store_connects_again_after_the_server_closed_its_session(server):
    """A restart or a cut link ends the session: the statement that finds it lost fails (the
    service counts the batch as not recorded), the next one reconnects."""
    import psycopg

    store = open_store(server.database("again"))
    store.write(Batch(estimates=[estimate(1)]))
    with psycopg.connect(server.url(), autocommit=True) as admin:
        admin.execute("SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                      "WHERE datname = 'again' AND pid <> pg_backend_pid()")
    with pytest.raises(psycopg.OperationalError):
        store.write(Batch(estimates=[estimate(2)]))
    store.write(Batch(estimates=[estimate(2)]))
    assert store.count() == 2
    store.close()
