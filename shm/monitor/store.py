"""Durable history: accepted estimates with their results, alarms, rejections and each
structure's detector state, written in one transaction per batch *before* anything of that
batch is published — in SQLite (WAL; the embedded default, one machine, nothing to set up) or
PostgreSQL (``postgresql://…``: a site on several machines), behind one interface.

An estimate is identified by (structure, sequence, time); a second copy is a duplicate, refused
by that unique key inside the insert (not by a read-then-write race between members) and neither
stored nor charted again. The detector state is saved in the same transaction as the estimates
that produced it, so a restart after kill -9 — or another member taking the structure over —
continues exactly where the last commit left off.

The schema is versioned: the plain SQL files in ``migrations/<dialect>/`` are applied in order,
each recorded in ``schema_migrations`` (one member at a time: an advisory lock in PostgreSQL, an
immediate transaction in SQLite).
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from shm.errors import ShmError
from shm.estimates import format_time
from shm.monitor.jsonsafe import dumps

log = logging.getLogger(__name__)

MIGRATIONS = Path(__file__).with_name("migrations")


class Fenced(ShmError):
    """A write for a structure whose lease this member no longer holds (another member took
    it over, with a higher fencing token): refused, nothing of the batch committed."""

    def __init__(self, structure: str, member: str):
        super().__init__(f"{member} no longer holds the lease of {structure}", structure)
        self.structure, self.member = structure, member
TABLES = ("estimates", "alerts", "rejected", "advisories", "state")  # in dependency order
URL_SCHEMES = ("postgresql://", "postgres://")
IDLE_IN_TRANSACTION_MS = 10_000  # PostgreSQL ends a session idle this long inside a transaction
LOCK_TIMEOUT_MS = 5_000  # a statement waiting this long for a lock fails (and is retried)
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
    """The service's history (one writer per structure: the worker thread that opened it).

    Written once over a DB-API connection; :class:`SqliteStore` and :class:`PostgresStore` add
    the few statements the dialects spell differently. Open one with :func:`open_store`."""

    dialect = ""
    db: Any
    location = ""

    def _x(self, sql: str, args: tuple | list = ()) -> Any:
        """Execute ``sql`` written with ``?`` placeholders."""
        return self.db.execute(sql, args)

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[None]:
        with self.db:
            yield

    def _migrate(self) -> list[str]:
        """Apply the dialect's migrations not yet recorded; their names."""
        applied = []
        with self._transaction():
            self._lock()
            self._x("CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY KEY, "
                    "name TEXT NOT NULL, applied TEXT NOT NULL)")
            done = {int(v) for (v,) in self._x("SELECT version FROM schema_migrations")}
            for path in sorted((MIGRATIONS / self.dialect).glob("[0-9]*.sql")):
                version = int(path.name.split("_", 1)[0])
                if version in done:
                    continue
                for statement in _statements(path.read_text()):
                    self._x(statement)
                self._x("INSERT INTO schema_migrations (version, name, applied) VALUES (?,?,?)",
                        (version, path.stem, format_time(datetime.now(UTC))))
                applied.append(path.stem)
        return applied

    def _lock(self) -> None:
        """Serialize migrations between members (inside the migration's transaction)."""

    def migrations(self) -> list[str]:
        """The applied migrations, in order."""
        return [n for (n,) in self._x("SELECT name FROM schema_migrations ORDER BY version")]

    def has_table(self, name: str) -> bool:
        raise NotImplementedError

    # -- writing --------------------------------------------------------------------------

    def seen(self, structure: str, sequence: int, time: str) -> bool:
        row = self._x("SELECT 1 FROM estimates WHERE structure=? AND sequence=? AND "
                              "time=?", (structure, sequence, time)).fetchone()
        return row is not None

    def time_of(self, structure: str, sequence: int) -> str | None:
        """The time of the stored estimate with this sequence (the first), or None."""
        row = self._x("SELECT time FROM estimates WHERE structure=? AND sequence=? "
                              "ORDER BY id LIMIT 1", (structure, sequence)).fetchone()
        return None if row is None else row[0]

    def prune(self, payload_days: float | None, rejected_keep: int | None,
              now: datetime | None = None, detail_days: float | None = None
              ) -> dict[str, int]:
        """Retention: raw payloads received more than ``payload_days`` ago are emptied, the
        per-estimate details of results older than ``detail_days`` (``charts``: the detector's
        values, ``fit``: per-mode fit quality) are dropped — α, γ, their std, the fit test,
        pairing and alarms stay forever —, only the last ``rejected_keep`` rejections are kept
        (the counters keep counting); freed space is returned (SQLite: incremental vacuum, the
        WAL truncated). None keeps everything."""
        out = {"payloads": 0, "rejected": 0, "details": 0}
        now = now or datetime.now(UTC)
        with self._transaction():
            if payload_days is not None:
                cutoff = now - timedelta(days=payload_days)
                out["payloads"] = self._x(
                    "UPDATE estimates SET payload='' WHERE payload!='' AND received<?",
                    (format_time(cutoff),)).rowcount
            if detail_days is not None:
                cutoff = now - timedelta(days=detail_days)
                out["details"] = self._x(self.DROP_DETAILS, (format_time(cutoff),)).rowcount
            if rejected_keep is not None:
                top = self._x("SELECT max(id) FROM rejected").fetchone()[0] or 0
                out["rejected"] = self._x("DELETE FROM rejected WHERE id<=?",
                                                  (top - rejected_keep,)).rowcount
        if any(out.values()):
            self._compact()
        return out

    DROP_DETAILS = ""  # UPDATE … SET record = record without charts and fit WHERE received < ?

    def _compact(self) -> None:
        """Return freed space after a prune (PostgreSQL: its autovacuum does)."""

    def size(self) -> int:
        raise NotImplementedError

    def write(self, batch: Batch, fence: dict[str, tuple[str, int]] | None = None
              ) -> list[int | None]:
        """Commit a batch atomically; the row id of each estimate (None: already stored).

        ``fence`` ({structure: (member, token)}): first check, in the same transaction and
        with the lease rows locked, that each structure of the batch is in it and still leased
        to that member with that token — else :class:`Fenced`, and nothing is written."""
        ids: list[int | None] = []
        with self._transaction():
            if fence is not None:
                self._check_fence(batch, fence)
            for e in batch.estimates:
                row = self._x(
                    "INSERT INTO estimates (structure, sequence, time, received, status, "
                    "reason, record, payload, member) VALUES (?,?,?,?,?,?,?,?,?) ON CONFLICT "
                    "(structure, sequence, time) DO NOTHING RETURNING id",
                    (e["structure"], e["sequence"], e["time"], e["received"], e["status"],
                     e["reason"], dumps(e["record"], "a stored record"), e["payload"],
                     e.get("member"))).fetchone()
                rowid = None if row is None else int(row[0])
                ids.append(rowid)
                if rowid is None:
                    continue
                for a in e.get("alerts", []):
                    self._alert(rowid, a)
            for a in batch.alerts:
                row = self._x("SELECT id FROM estimates WHERE structure=? AND "
                                      "sequence=? AND time=?",
                                      (a["structure"], a["sequence"], a["time"])).fetchone()
                self._alert(row[0] if row else None, a)
            for v in batch.advisories:
                seq = v.get("sequence") or [None, None]
                self._x(
                    "INSERT INTO advisories (structure, kind, verdict, time, first_sequence, "
                    "last_sequence, published, advisory) VALUES (?,?,?,?,?,?,?,?)",
                    (v["structure"], v.get("kind", "advisory"), v.get("verdict"), v.get("time"),
                     seq[0], seq[-1], int(bool(v.get("publish"))),
                     dumps(v, "a stored advisory")))
            for r in batch.rejected:
                self._x("INSERT INTO rejected (structure, key, received, reason, size) "
                        "VALUES (?,?,?,?,?)", (r["structure"], r["key"][:MAX_REASON],
                                               r["received"], r["reason"][:MAX_REASON],
                                               r["size"]))
            for structure, (detector, counters) in batch.states.items():
                self._x(
                    "INSERT INTO state (structure, detector, counters) VALUES (?,?,?) "
                    "ON CONFLICT (structure) DO UPDATE SET detector=excluded.detector, "
                    "counters=excluded.counters",
                    (structure, None if detector is None else dumps(detector, "a stored detector"),
                     dumps(counters, "stored counters")))
        return ids

    # -- leases: which fleet member owns a structure ----------------------------------------

    NOW = ""  # the database's clock, seconds since 1970
    LOCK_ROW = ""  # appended to the lease read of a fenced write (PostgreSQL: FOR UPDATE)

    def acquire(self, structure: str, member: str, seconds: float) -> int | None:
        """Lease ``structure`` to ``member`` for ``seconds``: its fencing token — the same
        token when it holds the lease already (renewed), a higher one when it takes over an
        expired lease — or None while another member's lease runs."""
        with self._transaction():
            self._lock()
            row = self._x("SELECT owner, token, expires <= " + self.NOW +
                          " FROM leases WHERE structure=?", (structure,)).fetchone()
            if row is None:
                self._x("INSERT INTO leases (structure, owner, token, expires) VALUES "
                        f"(?, ?, 1, {self.NOW} + ?)", (structure, member, seconds))
                return 1
            owner, token, expired = row[0], int(row[1]), bool(row[2])
            if owner != member and not expired:
                return None
            if owner != member:
                token += 1
            self._x(f"UPDATE leases SET owner=?, token=?, expires={self.NOW} + ? "
                    "WHERE structure=?", (member, token, seconds, structure))
            return token

    def renew(self, leases: dict[str, int], member: str, seconds: float) -> set[str]:
        """Extend ``member``'s leases ({structure: token}) by ``seconds`` from now; the
        structures whose lease it no longer holds."""
        lost = set()
        with self._transaction():
            for structure, token in leases.items():
                if not self._x(f"UPDATE leases SET expires={self.NOW} + ? WHERE structure=? "
                               "AND owner=? AND token=?",
                               (seconds, structure, member, token)).rowcount:
                    lost.add(structure)
        return lost

    def release(self, structure: str, member: str, token: int) -> None:
        """End ``member``'s lease now (a clean hand-over: the next owner need not wait)."""
        with self._transaction():
            self._x(f"UPDATE leases SET expires={self.NOW} WHERE structure=? AND owner=? AND "
                    "token=?", (structure, member, token))

    def leases(self) -> dict[str, tuple[str, int, float]]:
        """{structure: (owner, token, seconds left)}."""
        return {s: (o, int(t), float(left)) for s, o, t, left in self._x(
            f"SELECT structure, owner, token, expires - {self.NOW} FROM leases")}

    def _check_fence(self, batch: Batch, fence: dict[str, tuple[str, int]]) -> None:
        touched = ({e["structure"] for e in batch.estimates} | set(batch.states)
                   | {a["structure"] for a in batch.alerts}
                   | {v["structure"] for v in batch.advisories})
        for structure in sorted(touched):
            if structure not in fence:  # a structure this member holds no lease of
                raise Fenced(structure, "this member")
            member, token = fence[structure]
            row = self._x("SELECT owner, token FROM leases WHERE structure=?" + self.LOCK_ROW,
                          (structure,)).fetchone()
            if row is None or row[0] != member or int(row[1]) != token:
                raise Fenced(structure, member)

    def _alert(self, estimate_id: int | None, a: dict[str, Any]) -> None:
        self._x(
            "INSERT INTO alerts (estimate_id, structure, element, parameter, kind, "
            "severity, state, time, sequence, alert) VALUES (?,?,?,?,?,?,?,?,?,?)",
            (estimate_id, a["structure"], a["element"], a["parameter"], a["kind"],
             a["severity"], a["state"], a["time"], a["sequence"], dumps(a, "a stored alert")))

    def close(self) -> None:
        self.db.close()

    # -- reading --------------------------------------------------------------------------

    def state(self, structure: str) -> tuple[dict | None, dict]:
        row = self._x("SELECT detector, counters FROM state WHERE structure=?",
                              (structure,)).fetchone()
        if row is None:
            return None, {}
        return (None if row[0] is None else json.loads(row[0])), json.loads(row[1])

    def structures(self) -> list[str]:
        return [r[0] for r in self._x(
            "SELECT DISTINCT structure FROM estimates ORDER BY structure")]

    def records(self, structure: str | None = None) -> Iterator[dict[str, Any]]:
        """Stored result records in measurement-time order (then arrival order)."""
        sql = "SELECT record FROM estimates"
        args: tuple = ()
        if structure:
            sql, args = sql + " WHERE structure=?", (structure,)
        for (rec,) in self._x(sql + " ORDER BY structure, time, id", args):
            yield json.loads(rec)

    def latest(self, structure: str) -> tuple[str, int] | None:
        """(time, sequence) of the structure's latest estimate in measurement time."""
        row = self._x("SELECT time, sequence FROM estimates WHERE structure=? "
                              "ORDER BY time DESC, id DESC LIMIT 1", (structure,)).fetchone()
        return None if row is None else (row[0], int(row[1]))

    def alerts(self, structure: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT alert FROM alerts"
        args: tuple = ()
        if structure:
            sql, args = sql + " WHERE structure=?", (structure,)
        return [json.loads(a) for (a,) in self._x(sql + " ORDER BY time, id", args)]

    def advisories(self, structure: str | None = None, published: bool | None = None
                   ) -> list[dict[str, Any]]:
        """Recorded diagnoses and advisories in order (``published``: only those, or not)."""
        sql, args = "SELECT advisory FROM advisories WHERE 1=1", []
        if structure:
            sql, args = sql + " AND structure=?", [structure]
        if published is not None:
            sql, args = sql + " AND published=?", args + [int(published)]
        return [json.loads(a) for (a,) in self._x(sql + " ORDER BY id", args)]

    def rejected(self, structure: str | None = None) -> list[dict[str, Any]]:
        sql = "SELECT structure, key, received, reason, size FROM rejected"
        args: tuple = ()
        if structure:
            sql, args = sql + " WHERE structure=?", (structure,)
        cols = ("structure", "key", "received", "reason", "size")
        return [dict(zip(cols, r, strict=True)) for r in self._x(sql + " ORDER BY id",
                                                                         args)]

    def count(self, structure: str | None = None) -> int:
        if structure:
            return self._x("SELECT COUNT(*) FROM estimates WHERE structure=?",
                                   (structure,)).fetchone()[0]
        return self._x("SELECT COUNT(*) FROM estimates").fetchone()[0]

    def payloads(self, structure: str, first: int, last: int) -> list[str]:
        """The received estimates with sequences ``first``…``last``, in order."""
        return [p for (p,) in self._x(
            "SELECT payload FROM estimates WHERE structure=? AND sequence BETWEEN ? AND ? "
            "ORDER BY sequence, id", (structure, first, last))]

    def members(self, structure: str) -> list[tuple[int, str | None]]:
        """(sequence, member that stored it) of every stored estimate of ``structure``."""
        return [(int(q), m) for q, m in self._x(
            "SELECT sequence, member FROM estimates WHERE structure=? ORDER BY id",
            (structure,))]

    def keys(self, structure: str) -> list[tuple[int, str]]:
        """(sequence, time) of every stored estimate of ``structure``."""
        return [(s, t) for s, t in self._x(
            "SELECT sequence, time FROM estimates WHERE structure=? ORDER BY id", (structure,))]




def _statements(text: str) -> list[str]:
    """The statements of a migration file (``;`` at a line's end ends one; ``--`` comments)."""
    text = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("--"))
    return [s.strip() for s in re.split(r";\s*\n", text + "\n") if s.strip()]


class SqliteStore(Store):
    """SQLite in WAL mode: the embedded default (members on one machine share the file)."""

    dialect = "sqlite"
    NOW = "((julianday('now') - 2440587.5) * 86400.0)"
    DROP_DETAILS = ("UPDATE estimates SET record=json_remove(record, '$.charts', '$.fit') "
                    "WHERE received<? AND (json_type(record, '$.charts') IS NOT NULL OR "
                    "json_type(record, '$.fit') IS NOT NULL)")

    def __init__(self, path: str | Path, synchronous: str = "full", readonly: bool = False):
        self.path = Path(path)
        self.location = str(path)
        try:
            if readonly:
                if not self.path.is_file():
                    raise ShmError("no such store file", str(path))
                self.db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True,
                                          check_same_thread=False)
                # connect reads nothing: a JSON or empty file would fail at the first query
                # as a traceback; here it is refused, naming the file (read-only: no migration
                # makes an empty file a store)
                if not self.has_table("estimates"):
                    self.db.close()
                    raise ShmError("is not a monitor store (no estimates table: an empty file "
                                   "or another SQLite database)", str(path))
            else:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                # timeout: fleet members sharing the file wait for each other's commits
                self.db = sqlite3.connect(self.path, check_same_thread=False, timeout=30)
                new = not self.path.exists() or self.path.stat().st_size == 0
                if new:  # freed pages go back to the file system on prune (retention)
                    self.db.execute("PRAGMA auto_vacuum=INCREMENTAL")
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute(f"PRAGMA synchronous={synchronous.upper()}")
                self._migrate()
        except sqlite3.Error as exc:
            raise ShmError(f"cannot open the store ({exc})", str(path)) from None

    def _lock(self) -> None:
        if not self.db.in_transaction:
            self.db.execute("BEGIN IMMEDIATE")

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[None]:
        """A write transaction that takes the database's write lock at once: what it reads
        (a lease, the applied migrations) cannot change before it commits."""
        with self.db:
            self._lock()
            yield

    def has_table(self, name: str) -> bool:
        return self._x("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?",
                       (name,)).fetchone() is not None

    def _compact(self) -> None:
        self._x("PRAGMA incremental_vacuum")
        self._x("PRAGMA wal_checkpoint(TRUNCATE)")

    def size(self) -> int:
        """Bytes on disk: the database and its WAL."""
        return sum(p.stat().st_size for p in (self.path, Path(f"{self.path}-wal"))
                   if p.exists())

    def close(self) -> None:
        """Checkpoint the WAL into the database file and close."""
        with contextlib.suppress(sqlite3.Error):
            self._x("PRAGMA wal_checkpoint(TRUNCATE)")
        self.db.close()


class PostgresStore(Store):
    """PostgreSQL through psycopg 3: the store of a site on several machines."""

    dialect = "postgresql"
    NOW = "extract(epoch from clock_timestamp())::double precision"
    LOCK_ROW = " FOR UPDATE"
    DROP_DETAILS = ("UPDATE estimates SET record=((record::jsonb) - 'charts' - 'fit')::text "
                    "WHERE received<? AND jsonb_exists_any(record::jsonb, "
                    "array['charts', 'fit'])")
    LOCK = 7447_0001  # pg_advisory_xact_lock key of the migrations

    def __init__(self, url: str, readonly: bool = False, connect_timeout: float = 10.0):
        self.location = redact(url)
        try:
            import psycopg
        except ImportError:
            raise ShmError("the PostgreSQL store needs psycopg 3: pip install "
                           "'shm[postgresql]'", self.location) from None
        self._errors = (psycopg.Error,)
        self._connect = lambda: _connect(psycopg, url, readonly, connect_timeout)
        self._depth = 0  # transactions open (a lost connection is made again outside one)
        try:
            self.db = self._connect()
            if not readonly:
                self._migrate()
        except psycopg.Error as exc:
            raise ShmError(f"cannot open the store ({_first_line(exc)})", self.location) \
                from None

    def _live(self) -> Any:
        """The connection — made again if the server closed it (a restart, a cut link); the
        error of the statement that found it lost has gone to its caller already."""
        if self.db.closed or self.db.broken:
            log.warning("the store %s: connecting again", self.location)
            self.db = self._connect()
        return self.db

    def _x(self, sql: str, args: tuple | list = ()) -> Any:
        db = self.db if self._depth else self._live()
        return db.execute(sql.replace("?", "%s"), args)

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[None]:
        db = self._live()
        self._depth += 1
        try:
            with db.transaction():
                yield
        finally:
            self._depth -= 1

    def _lock(self) -> None:
        """Serialize migrations and lease changes (transaction-scoped advisory lock)."""
        self.db.execute("SELECT pg_advisory_xact_lock(%s)", (self.LOCK,))

    def has_table(self, name: str) -> bool:
        return self._x("SELECT to_regclass(?) IS NOT NULL", (name,)).fetchone()[0]

    def size(self) -> int:
        """Bytes of the database on the server."""
        return int(self._x("SELECT pg_database_size(current_database())").fetchone()[0])


def _connect(psycopg: Any, url: str, readonly: bool, timeout: float) -> Any:
    db = psycopg.connect(url, autocommit=True, connect_timeout=max(1, int(timeout)))
    # a member frozen or cut off inside a transaction must not hold its locks for ever, nor
    # block the one taking over
    for name, ms in (("idle_in_transaction_session_timeout", IDLE_IN_TRANSACTION_MS),
                     ("lock_timeout", LOCK_TIMEOUT_MS)):
        db.execute("SELECT set_config(%s, %s, false)", (name, str(ms)))
    if readonly:
        db.execute("SET SESSION CHARACTERISTICS AS TRANSACTION READ ONLY")
    return db


def is_url(location: str | Path) -> bool:
    return str(location).startswith(URL_SCHEMES)


def redact(url: str) -> str:
    """A database URL without its password (for logs and errors)."""
    return re.sub(r"(://[^:/@]+):[^@]*@", r"\1:***@", url)


def _first_line(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def open_store(location: str | Path, synchronous: str = "full", readonly: bool = False
               ) -> Store:
    """The store at ``location``: a ``postgresql://user@host:port/db`` URL, else an SQLite
    file."""
    if is_url(location):
        return PostgresStore(str(location), readonly)
    return SqliteStore(location, synchronous, readonly)


def backup(source: str | Path, target: str | Path) -> int:
    """Copy a store, live or not, into the SQLite file ``target``: an SQLite store with SQLite's
    online backup API (consistent while the service writes; the WAL included), a PostgreSQL
    store table by table in one repeatable-read snapshot. The copy is checked, then moved into
    place. Returns its estimates."""
    target = Path(target)
    partial = target.with_name(target.name + ".partial")
    partial.unlink(missing_ok=True)
    try:
        if is_url(source):
            _copy_postgres(str(source), partial)
        else:
            _copy_sqlite(Path(source), partial)
        dst = sqlite3.connect(partial)
        try:
            check = dst.execute("PRAGMA integrity_check").fetchone()[0]
            if check != "ok":
                raise ShmError(f"the copy fails its integrity check ({check})", str(target))
            count = dst.execute("SELECT COUNT(*) FROM estimates").fetchone()[0]
        finally:
            dst.close()
    except sqlite3.Error as exc:
        partial.unlink(missing_ok=True)
        raise ShmError(f"backup failed ({exc})", str(source)) from None
    except ShmError:
        partial.unlink(missing_ok=True)
        raise
    partial.replace(target)
    return count


def _copy_sqlite(source: Path, target: Path) -> None:
    if not source.is_file():
        raise ShmError("no such store file", str(source))
    src, dst = sqlite3.connect(source, timeout=30), sqlite3.connect(target)
    try:
        src.backup(dst)  # one step: a WAL reader never blocks the writer
    finally:
        dst.close()
        src.close()


def _copy_postgres(url: str, target: Path) -> None:
    src = PostgresStore(url, readonly=True)
    dst = SqliteStore(target, synchronous="off")
    try:
        with src.db.transaction():
            src.db.execute("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ")
            for table in TABLES:
                cur = src.db.execute(f"SELECT * FROM {table}")  # our own table names
                cols = [c.name for c in cur.description]
                sql = (f"INSERT INTO {table} ({', '.join(cols)}) VALUES "
                       f"({', '.join('?' * len(cols))})")
                with dst.db:
                    dst.db.executemany(sql, cur)
    except src._errors as exc:
        raise ShmError(f"backup failed ({_first_line(exc)})", src.location) from None
    finally:
        dst.close()
        src.close()
