"""The overflow of the hand-over queue on disk (queue policy ``spool``).

A callback that blocks on a full queue stalls zenoh's receiving side: the publisher is slowed
(no loss), but every other query on the runtime waits too — a dashboard's state query waited up
to 59 s behind a publisher flat out (``benchmarks/bench_soak.py --policy block``). With the
spool the callback never waits: what does not fit in memory is appended to a small SQLite file
beside the store, and the worker takes it back in arrival order. Only past ``limit_bytes`` of
waiting payload does the queue block again (zenoh's flow control then slows the publisher).

What is spooled survives a kill -9 (it is processed at the next start, before anything new);
what the worker has taken but not yet committed is not, as with the memory queue — the
publishers' caches hold it (:mod:`shm.site.intake`).

Not the default: in a 200,000-estimate flood flat out (``benchmarks/bench_soak.py --policy
spool``) the spool filled (1 GB) and 66,777 estimates never reached the service, with one
counted as missed — not yet explained; ``block`` lost none in the same soak.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from shm.errors import ShmError
from shm.monitor.pipeline import Message

SCHEMA = ("CREATE TABLE IF NOT EXISTS spool (id INTEGER PRIMARY KEY, key TEXT NOT NULL, "
          "payload BLOB NOT NULL, received REAL NOT NULL)")


SHRINK_ABOVE = 64 * 2**20  # bytes spooled at once past which the emptied file is vacuumed


class Spool:
    """A FIFO of :class:`Message` in one SQLite file (not thread-safe: the caller locks)."""

    def __init__(self, path: str | Path, limit_bytes: int):
        self.path, self.limit_bytes = str(path), limit_bytes
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")  # survives a crash, not a power cut
            self.db.execute(SCHEMA)
            self.count, self.bytes = self.db.execute(
                "SELECT COUNT(*), COALESCE(SUM(LENGTH(payload)), 0) FROM spool").fetchone()
        except sqlite3.Error as exc:
            raise ShmError(f"{self.path}: not a usable spool ({exc}); move it aside (what it "
                           "holds is in the publishers' caches) or set queue.spool") from None
        self.grown = self.bytes > SHRINK_ABOVE  # the file is vacuumed when it empties

    @property
    def full(self) -> bool:
        return self.bytes >= self.limit_bytes

    def append(self, msg: Message) -> None:
        self.db.execute("INSERT INTO spool (key, payload, received) VALUES (?, ?, ?)",
                        (msg.key, msg.payload, msg.received))
        self.count += 1
        self.bytes += len(msg.payload)
        self.grown = self.grown or self.bytes > SHRINK_ABOVE

    def take(self, most: int) -> list[Message]:
        """The ``most`` oldest, removed."""
        rows = self.db.execute("SELECT id, key, payload, received FROM spool ORDER BY id "
                               "LIMIT ?", (most,)).fetchall()
        if rows:
            self.db.execute("DELETE FROM spool WHERE id <= ?", (rows[-1][0],))
            self.count -= len(rows)
            self.bytes -= sum(len(r[2]) for r in rows)
        if not self.count:
            if self.grown:  # give the disk back once a large backlog is worked off
                self.db.execute("VACUUM")
                self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                self.grown = False
            self.bytes = 0
        return [Message(key, bytes(payload), received) for _id, key, payload, received in rows]

    def close(self) -> None:
        self.db.close()

    def __len__(self) -> int:
        return self.count
