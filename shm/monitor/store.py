"""Durable history in SQLite (WAL): accepted estimates with their results, alarms, rejections
and each structure's detector state, written in one transaction per batch *before* anything of
that batch is published.

An estimate is identified by (structure, sequence, time); a second copy is a duplicate and is
neither stored nor charted again. The detector state is saved in the same transaction as the
estimates that produced it, so a restart after kill -9 continues exactly where the last commit
left off.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from shm.errors import ShmError
from shm.estimates import format_time

SCHEMA = """
CREATE TABLE IF NOT EXISTS estimates (
    id INTEGER PRIMARY KEY,
    structure TEXT NOT NULL,
    sequence INTEGER NOT NULL,
    time TEXT NOT NULL,
    received TEXT NOT NULL,
    status TEXT NOT NULL,
    reason TEXT,
    record TEXT NOT NULL,
    payload TEXT NOT NULL,
    UNIQUE (structure, sequence, time)
);
CREATE INDEX IF NOT EXISTS estimates_by_time ON estimates (structure, time);
CREATE TABLE IF NOT EXISTS alerts (
    id INTEGER PRIMARY KEY,
    estimate_id INTEGER REFERENCES estimates (id),
    structure TEXT NOT NULL,
    element TEXT NOT NULL,
    parameter TEXT NOT NULL,
    kind TEXT NOT NULL,
    severity TEXT NOT NULL,
    state TEXT NOT NULL,
    time TEXT NOT NULL,
    sequence INTEGER NOT NULL,
    alert TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS rejected (
    id INTEGER PRIMARY KEY,
    structure TEXT,
    key TEXT NOT NULL,
    received TEXT NOT NULL,
    reason TEXT NOT NULL,
    size INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS advisories (
    id INTEGER PRIMARY KEY,
    structure TEXT NOT NULL,
    kind TEXT NOT NULL,
    verdict TEXT,
    time TEXT,
    first_sequence INTEGER,
    last_sequence INTEGER,
    published INTEGER NOT NULL,
    advisory TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS state (
    structure TEXT PRIMARY KEY,
    detector TEXT,
    counters TEXT NOT NULL
);
"""
MAX_REASON = 500


@dataclass
class Batch:
    """What one worker round writes: estimates (each with its alerts), rejections, states —
    or, applying an advisory, alert decisions (alerts of stored estimates: released after being
    held, or suppressed) and advisories."""

    estimates: list[dict[str, Any]] = field(default_factory=list)  # keys: see Store.write
    rejected: list[dict[str, Any]] = field(default_factory=list)
    states: dict[str, tuple[dict | None, dict]] = field(default_factory=dict)
    alerts: list[dict[str, Any]] = field(default_factory=list)
    advisories: list[dict[str, Any]] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.estimates or self.rejected or self.states or self.alerts
                    or self.advisories)


class Store:
    """The service's SQLite database (one writer: the worker thread that opened it)."""

    def __init__(self, path: str | Path, synchronous: str = "full", readonly: bool = False):
        self.path = Path(path)
        try:
            if readonly:
                if not self.path.is_file():
                    raise ShmError("no such store file", str(path))
                self.db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True,
                                          check_same_thread=False)
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                # timeout: fleet members sharing the file wait for each other's commits
                self.db = sqlite3.connect(self.path, check_same_thread=False, timeout=30)
                new = not self.path.exists() or self.path.stat().st_size == 0
                if new:  # freed pages go back to the file system on prune (retention)
                    self.db.execute("PRAGMA auto_vacuum=INCREMENTAL")
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute(f"PRAGMA synchronous={synchronous.upper()}")
                self.db.executescript(SCHEMA)
        except sqlite3.Error as exc:
            raise ShmError(f"cannot open the store ({exc})", str(path)) from None

    # -- writing --------------------------------------------------------------------------

    def seen(self, structure: str, sequence: int, time: str) -> bool:
        row = self.db.execute("SELECT 1 FROM estimates WHERE structure=? AND sequence=? AND "
                              "time=?", (structure, sequence, time)).fetchone()
        return row is not None

    def time_of(self, structure: str, sequence: int) -> str | None:
        """The time of the stored estimate with this sequence (the first), or None."""
        row = self.db.execute("SELECT time FROM estimates WHERE structure=? AND sequence=? "
                              "ORDER BY id LIMIT 1", (structure, sequence)).fetchone()
        return None if row is None else row[0]

    def prune(self, payload_days: float | None, rejected_keep: int | None,
              now: datetime | None = None, detail_days: float | None = None
              ) -> dict[str, int]:
        """Retention: raw payloads received more than ``payload_days`` ago are emptied, the
        per-estimate details of results older than ``detail_days`` (``charts``: the detector's
        values, ``fit``: per-mode fit quality) are dropped — α, γ, their std, the fit test,
        pairing and alarms stay forever —, only the last ``rejected_keep`` rejections are kept
        (the counters keep counting); freed pages are returned (incremental vacuum) and the
        WAL truncated. None keeps everything."""
        out = {"payloads": 0, "rejected": 0, "details": 0}
        now = now or datetime.now(UTC)
        with self.db:
            if payload_days is not None:
                cutoff = now - timedelta(days=payload_days)
                out["payloads"] = self.db.execute(
                    "UPDATE estimates SET payload='' WHERE payload!='' AND received<?",
                    (format_time(cutoff),)).rowcount
            if detail_days is not None:
                cutoff = now - timedelta(days=detail_days)
                out["details"] = self.db.execute(
                    "UPDATE estimates SET record=json_remove(record, '$.charts', '$.fit') "
                    "WHERE received<? AND (json_type(record, '$.charts') IS NOT NULL OR "
                    "json_type(record, '$.fit') IS NOT NULL)", (format_time(cutoff),)).rowcount
            if rejected_keep is not None:
                top = self.db.execute("SELECT max(id) FROM rejected").fetchone()[0] or 0
                out["rejected"] = self.db.execute("DELETE FROM rejected WHERE id<=?",
                                                  (top - rejected_keep,)).rowcount
        if any(out.values()):
            self.db.execute("PRAGMA incremental_vacuum")
            self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        return out

    def size(self) -> int:
        """Bytes on disk: the database and its WAL."""
        return sum(p.stat().st_size for p in (self.path, Path(f"{self.path}-wal"))
                   if p.exists())

    def write(self, batch: Batch) -> list[int | None]:
        """Commit a batch atomically; the row id of each estimate (None: already stored)."""
        ids: list[int | None] = []
        with self.db:
            for e in batch.estimates:
                cur = self.db.execute(
                    "INSERT OR IGNORE INTO estimates (structure, sequence, time, received, "
                    "status, reason, record, payload) VALUES (?,?,?,?,?,?,?,?)",
                    (e["structure"], e["sequence"], e["time"], e["received"], e["status"],
                     e["reason"], json.dumps(e["record"]), e["payload"]))
                rowid = cur.lastrowid if cur.rowcount else None
                ids.append(rowid)
                if rowid is None:
                    continue
                for a in e.get("alerts", []):
                    self._alert(rowid, a)
            for a in batch.alerts:
                row = self.db.execute("SELECT id FROM estimates WHERE structure=? AND "
                                      "sequence=? AND time=?",
                                      (a["structure"], a["sequence"], a["time"])).fetchone()
                self._alert(row[0] if row else None, a)
            for v in batch.advisories:
                seq = v.get("sequence") or [None, None]
                self.db.execute(
                    "INSERT INTO advisories (structure, kind, verdict, time, first_sequence, "
                    "last_sequence, published, advisory) VALUES (?,?,?,?,?,?,?,?)",
                    (v["structure"], v.get("kind", "advisory"), v.get("verdict"), v.get("time"),
                     seq[0], seq[-1], int(bool(v.get("publish"))), json.dumps(v)))
            self.db.executemany(
                "INSERT INTO rejected (structure, key, received, reason, size) "
                "VALUES (?,?,?,?,?)",
                [(r["structure"], r["key"][:MAX_REASON], r["received"],
                  r["reason"][:MAX_REASON], r["size"]) for r in batch.rejected])
            for structure, (detector, counters) in batch.states.items():
                self.db.execute(
                    "INSERT INTO state (structure, detector, counters) VALUES (?,?,?) "
                    "ON CONFLICT (structure) DO UPDATE SET detector=excluded.detector, "
                    "counters=excluded.counters",
                    (structure, None if detector is None else json.dumps(detector),
                     json.dumps(counters)))
        return ids

    def _alert(self, estimate_id: int | None, a: dict[str, Any]) -> None:
        self.db.execute(
            "INSERT INTO alerts (estimate_id, structure, element, parameter, kind, "
            "severity, state, time, sequence, alert) VALUES (?,?,?,?,?,?,?,?,?,?)",
            (estimate_id, a["structure"], a["element"], a["parameter"], a["kind"],
             a["severity"], a["state"], a["time"], a["sequence"], json.dumps(a)))

    def close(self) -> None:
        """Checkpoint the WAL into the database file and close."""
        with contextlib.suppress(sqlite3.Error):
            self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        self.db.close()

    # -- reading --------------------------------------------------------------------------

    def state(self, structure: str) -> tuple[dict | None, dict]:
        row = self.db.execute("SELECT detector, counters FROM state WHERE structure=?",
                              (structure,)).fetchone()
        if row is None:
            return None, {}
        return (None if row[0] is None else json.loads(row[0])), json.loads(row[1])

    def structures(self) -> list[str]:
        return [r[0] for r in self.db.execute(
            "SELECT DISTINCT structure FROM estimates ORDER BY structure")]

    def records(self, structure: str | None = None) -> Iterator[dict[str, Any]]:
        """Stored result records in measurement-time order (then arrival order)."""
        sql = "SELECT record FROM estimates"
        args: tuple = ()
        if structure:
            sql, args = sql + " WHERE structure=?", (structure,)
        for (rec,) in self.db.execute(sql + " ORDER BY structure, time, id", args):
            yield json.loads(rec)

    def latest(self, structure: str) -> tuple[str, int] | None:
        """(time, sequence) of the structure's latest estimate in measurement time."""
        row = self.db.execute("SELECT time, sequence FROM estimates WHERE structure=? "
                              "ORDER BY time DESC, id DESC LIMIT 1", (structure,)).fetchone()
        return None if row is None else (row[0], int(row[1]))

    def alerts(self, structure: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT alert FROM alerts"
        args: tuple = ()
        if structure:
            sql, args = sql + " WHERE structure=?", (structure,)
        return [json.loads(a) for (a,) in self.db.execute(sql + " ORDER BY time, id", args)]

    def advisories(self, structure: str | None = None, published: bool | None = None
                   ) -> list[dict[str, Any]]:
        """Recorded diagnoses and advisories in order (``published``: only those, or not)."""
        sql, args = "SELECT advisory FROM advisories WHERE 1=1", []
        if structure:
            sql, args = sql + " AND structure=?", [structure]
        if published is not None:
            sql, args = sql + " AND published=?", args + [int(published)]
        return [json.loads(a) for (a,) in self.db.execute(sql + " ORDER BY id", args)]

    def rejected(self, structure: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT structure, key, received, reason, size FROM rejected"
        args: tuple = ()
        if structure:
            sql, args = sql + " WHERE structure=?", (structure,)
        cols = ("structure", "key", "received", "reason", "size")
        return [dict(zip(cols, r, strict=True)) for r in self.db.execute(sql + " ORDER BY id",
                                                                         args)]

    def count(self, structure: str | None = None) -> int:
        if structure:
            return self.db.execute("SELECT COUNT(*) FROM estimates WHERE structure=?",
                                   (structure,)).fetchone()[0]
        return self.db.execute("SELECT COUNT(*) FROM estimates").fetchone()[0]

    def payloads(self, structure: str, first: int, last: int) -> list[str]:
        """The received estimates with sequences ``first``…``last``, in order."""
        return [p for (p,) in self.db.execute(
            "SELECT payload FROM estimates WHERE structure=? AND sequence BETWEEN ? AND ? "
            "ORDER BY sequence, id", (structure, first, last))]

    def keys(self, structure: str) -> list[tuple[int, str]]:
        """(sequence, time) of every stored estimate of ``structure``."""
        return [(s, t) for s, t in self.db.execute(
            "SELECT sequence, time FROM estimates WHERE structure=? ORDER BY id", (structure,))]


def backup(source: str | Path, target: str | Path) -> int:
    """Copy a store, live or not, with SQLite's online backup API (consistent while the service
    writes; the WAL included), check the copy and move it into place. Returns its estimates."""
    source, target = Path(source), Path(target)
    if not source.is_file():
        raise ShmError("no such store file", str(source))
    partial = target.with_name(target.name + ".partial")
    partial.unlink(missing_ok=True)
    try:
        src = sqlite3.connect(source, timeout=30)
        dst = sqlite3.connect(partial)
        try:
            src.backup(dst)  # one step: a WAL reader never blocks the writer
            check = dst.execute("PRAGMA integrity_check").fetchone()[0]
            if check != "ok":
                raise ShmError(f"the copy fails its integrity check ({check})", str(target))
            count = dst.execute("SELECT COUNT(*) FROM estimates").fetchone()[0]
        finally:
            dst.close()
            src.close()
    except sqlite3.Error as exc:
        partial.unlink(missing_ok=True)
        raise ShmError(f"backup failed ({exc})", str(source)) from None
    partial.replace(target)
    return count
