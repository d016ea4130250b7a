"""The hand-over queue's overflow on disk (policy ``spool``): FIFO across memory and file,
never blocking until the spool's bytes are used up, and what is left survives a restart."""

from __future__ import annotations

import threading
import time

from shm.monitor.pipeline import Message
from shm.site.spool import Spool
from shm.site.transport import HandOver


def msg(k: int, size: int = 10) -> Message:
    return Message("shm/s/modal", bytes([k % 256]) * size, float(k))


def drain(q: HandOver) -> list[float]:
    out = []
    while items := q.take(5, 0):
        out += [m.received for m in items]
    return out


def test_overflow_goes_to_the_spool_and_comes_back_in_arrival_order(tmp_path):
    q = HandOver(4, "spool", Spool(tmp_path / "spool.sqlite", 10**6))
    for k in range(10):
        q.put(msg(k))
    assert (len(q._items), q.spooled, len(q)) == (4, 6, 10)
    first = [m.received for m in q.take(2, 0)]
    q.put(msg(10))  # the spool is not empty: behind it, not into the freed memory slots
    assert q.spooled == 7
    assert first + drain(q) == [float(k) for k in range(11)]
    assert q.blocked == 0 and q.dropped == 0 and q.put_count == 11
    q.put(msg(11))  # empty again: memory first
    assert (len(q._items), q.spooled) == (1, 0)


def test_a_full_spool_blocks_until_the_worker_takes(tmp_path):
    q = HandOver(1, "spool", Spool(tmp_path / "spool.sqlite", limit_bytes=25))
    for k in range(4):  # 1 in memory, 3 × 10 bytes spooled: the third fills it
        q.put(msg(k))
    done = threading.Event()
    threading.Thread(target=lambda: (q.put(msg(4)), done.set()), daemon=True).start()
    time.sleep(0.3)
    assert not done.is_set() and q.blocked == 1
    assert len(q.take(3, 0)) == 3  # memory's one and two of the spool's: room again
    assert done.wait(5)
    assert [m.received for m in q.take(10, 0)] == [3.0, 4.0]


def test_what_is_spooled_at_a_stop_is_processed_at_the_next_start(tmp_path):
    path = tmp_path / "spool.sqlite"
    q = HandOver(2, "spool", Spool(path, 10**6))
    for k in range(6):
        q.put(msg(k))
    q.take(1, 0)
    q.close()
    q.spool.close()  # the 1 left in memory is lost with the process; the spooled 4 are not
    again = HandOver(2, "spool", Spool(path, 10**6))
    assert again.spooled == 4 and again.put_count == 4
    again.put(msg(6))
    assert drain(again) == [2.0, 3.0, 4.0, 5.0, 6.0]


def test_a_spool_that_is_not_one_is_one_clear_error(tmp_path):
    import pytest

    from shm.errors import ShmError

    path = tmp_path / "spool.sqlite"
    path.write_bytes(b"not a database" * 100)
    with pytest.raises(ShmError, match=r"spool.sqlite: not a usable spool .*queue.spool"):
        Spool(path, 10**6)


def test_an_emptied_spool_gives_its_disk_back(tmp_path, monkeypatch):
    import shm.site.spool as spool_module

    monkeypatch.setattr(spool_module, "SHRINK_ABOVE", 50_000)
    path = tmp_path / "spool.sqlite"
    s = Spool(path, 10**8)
    for k in range(200):
        s.append(msg(k, size=1000))
    s.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    full = path.stat().st_size
    while s.take(64):
        pass
    assert len(s) == 0 and path.stat().st_size < full / 10
