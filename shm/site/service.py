"""The monitoring service: zenoh in, a worker thread through the pipeline, store, publish, Rerun.

Threads: zenoh's callback threads only copy samples into the :class:`HandOver` queue (and the
state queryable replies with bytes the worker prepared); one worker thread takes batches of up
to ``BATCH`` messages, runs each through the :class:`Pipeline`, commits the batch to the store
in one transaction, and only then publishes alerts, rejections and updates and draws them in
Rerun. ``stop()`` undeclares the subscribers, lets the worker drain the queue, closes the Rerun
recording and the store, and always closes the zenoh session (a session with callbacks left
open keeps the process from exiting).

Keys (``p`` the prefix, ``s`` a structure): subscribes ``p/*/modal`` (in a fleet: ``p/s/modal``
of each structure it owns, see :mod:`shm.site.fleet`); publishes ``p/s/alerts``,
``p/s/advisories`` (:mod:`shm.monitor.advisor`), ``p/s/rejected``, ``p/s/updates``; answers
``p/s/state`` and ``p/s/control/rebaseline`` (:mod:`shm.site.control`); holds liveliness
``p/s/service``. Estimates come through zenoh's advanced subscriber when ``recovery`` is on
(:mod:`shm.site.intake`): nothing published during a short outage of the router is lost.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from shm.errors import ShmError
from shm.monitor.checks import start_workers
from shm.monitor.config import MonitorConfig, ZenohConfig
from shm.monitor.deliver import deliver, public
from shm.monitor.detect import Detector
from shm.monitor.drawer import Drawer
from shm.monitor.jsonsafe import dumps
from shm.monitor.pipeline import Accepted, Message, Pipeline, Refused
from shm.monitor.stages import Monitored
from shm.monitor.store import Batch, Fenced, open_store
from shm.monitor.viz import RerunSink
from shm.site.control import REBASELINE, parse_rebaseline
from shm.site.fleet import Fleet, presumed_gone
from shm.site.intake import Intake, Misses
from shm.site.links import Link
from shm.site.spool import Spool
from shm.site.transport import HandOver, open_session

log = logging.getLogger(__name__)
BATCH = 64
DRAW_YIELD = 0.05  # s: the drawer waits at most this long for the worker to be idle


def run_name(now: datetime | None = None) -> str:
    return (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")


ZENOH_LEASE_S = 10.0  # zenoh's own session lease


def member_zenoh(cfg: MonitorConfig) -> ZenohConfig:
    """The zenoh settings of ``cfg``'s session: a fleet member announces a session lease no
    longer than its store lease (``fleet.lease_s``) unless ``zenoh.lease_ms`` says otherwise,
    so a member cut off is dropped by its router — its owner tokens gone — as soon as its
    lease in the store runs out (else zenoh's 10 s decided: 8.8–10.2 s with lease_s 3)."""
    z, fleet = cfg.zenoh, cfg.fleet
    if fleet.member and z.lease_ms is None and fleet.lease < ZENOH_LEASE_S:
        return replace(z, lease_ms=max(500, round(fleet.lease * 1000)))
    return z


class Service:
    """One process watching every configured structure."""

    def __init__(self, cfg: MonitorConfig, rrd: str | None = None,
                 structures: dict[str, Monitored] | None = None):
        self.cfg = cfg
        self.structures = structures or {n: Monitored.build(s, cfg.source)
                                         for n, s in cfg.structures.items()}
        file = rrd if rrd is not None else cfg.rerun.file
        self.rrd = file.replace("{run}", run_name()) if file else None
        self.queue = HandOver(cfg.queue_size, cfg.queue_policy, _spool(cfg))
        if self.queue.spooled:
            log.warning("%d estimate(s) left in the spool %s by the last run: processed first",
                        self.queue.spooled, self.queue.spool.path)
        self.misses = Misses()
        self.links: dict[str, Link] = {}  # the structures this process owns
        self.fleet: Fleet | None = None
        self.leases: dict[str, int] = {}  # fleet: the fencing token of each owned structure
        self._renewed = 0.0  # monotonic time of the last successful lease renewal
        self._tried: dict[str, float] = {}  # when a lease held by another was last asked for
        self._gone: set[str] = set()  # members the store's leases show gone (fleet.presumed_gone)
        self._gone_read = -math.inf  # monotonic time the store's leases were last read for it
        self.processed = 0
        self.store_errors = 0
        self.fenced = 0  # writes refused because another member holds the lease now
        self._sized = (-math.inf, 0)  # (monotonic time, bytes) of the last store size read
        self._idle = threading.Condition()
        self._advice_lock = threading.Lock()  # held while finished checks/diagnoses apply
        self._controls: deque[tuple[str, Any]] = deque()  # operator queries to answer
        self._stopping = threading.Event()
        self._pruned_at = -math.inf  # monotonic time of the last retention pass
        self._lost_told = (0, 0)  # (dropped, missed) last published as a loss notice
        self._worker_idle = threading.Event()  # the Rerun drawer works while this is set
        self._state: dict[str, bytes] = {}
        self._last_time: dict[str, str] = {}
        self.session = self.store = self.viz = self.pipeline = self._worker = None
        self.drawer: Drawer | None = None
        self._intake: Intake | None = None  # the one wildcard subscriber outside a fleet
        self.started = False
        self._closing = False

    # -- lifecycle ------------------------------------------------------------------------

    def start(self) -> Service:
        """Open store, Rerun and zenoh; restore state; start the worker."""
        try:
            self.store = open_store(self.cfg.store, self.cfg.synchronous)
            self.pipeline = self._restore()
            self.viz = RerunSink(self.structures, self.rrd, self.cfg.rerun.connect,
                                 recording_id=f"shm-monitor-{run_name()}")
            if self.cfg.rerun.history and not self.cfg.fleet.member:
                self._replay_history()
            self.viz.pace = lambda: self._worker_idle.wait(DRAW_YIELD)
            self.drawer = Drawer(self.viz)
            for s in self.structures:
                self._refresh_state(s)
            self.session = open_session(member_zenoh(self.cfg), stop=self._stopping)
            self._declare()
            self._worker = threading.Thread(target=self._work, name="shm-worker", daemon=True)
            self._worker.start()
        except BaseException:
            self.stop()
            raise
        self.started = True
        member = self.cfg.fleet.member
        log.info("monitoring %s on %s/*/modal%s", ", ".join(self.structures),
                 self.cfg.key_prefix, f" as fleet member {member}" if member else "")
        return self

    def _restore(self) -> Pipeline:
        detectors, counters = {}, {}
        for name, m in self.structures.items():
            state, counts = self.store.state(name)
            detectors[name] = Detector.restore(name, m.elements, m.cfg.detection, state)
            counters[name] = counts
            if state:
                log.info("%s: continuing from %d stored estimates", name, self.store.count(name))
        workers = self.pipeline.workers if self.pipeline is not None else \
            start_workers([m.cfg.advisories for m in self.structures.values()])
        pipeline = Pipeline(self.cfg, self.structures, self.store.seen, detectors, counters,
                            workers, sequence_time=self.store.time_of)
        pipeline.wake = self._wake
        for name in self.structures:
            if (latest := self.store.latest(name)) is not None:
                pipeline.resume_at(name, *latest)
        return pipeline

    def _replay_history(self, chunk: int = 2000) -> None:
        batch = []
        for r in self.store.records():
            if r["structure"] in self.structures:
                batch.append(r)
                self._last_time[r["structure"]] = r["time"]
            if len(batch) >= chunk:
                self.viz.records(batch)
                batch = []
        self.viz.records(batch)

    def _declare(self) -> None:
        p, fleet = self.cfg.key_prefix, self.cfg.fleet
        if fleet.member:  # the worker claims structures once it knows the other members
            self.fleet = Fleet(self.session, p, fleet.member, self.structures, fleet.settle)
            return
        for s in self.structures:
            self.links[s] = Link(self.session, p, s).open(self._answer(s),
                                                         control=self._control(s))
        self._intake = self._subscribe(f"{p}/*/modal")

    def _subscribe(self, key: str) -> Intake:
        return Intake(self.session, key, self._on_sample, self.cfg.recovery, self.misses)

    def _on_sample(self, sample) -> None:
        """zenoh callback: copy and hand over, nothing else."""
        self.queue.put(Message(str(sample.key_expr), sample.payload.to_bytes(), time.time()))

    # -- fleet: claim and give up structures (on the worker thread) -------------------------

    def _rebalance(self) -> None:
        give_up, claim = self.fleet.decide(set(self.links), self._presumed_gone())
        for s in sorted(give_up):
            self._give_up(s)
        for s in sorted(claim):
            self._claim(s)

    def _presumed_gone(self) -> set[str]:
        """The members whose leases in the store all ran out a lease ago (read every lease/3
        s; on a store error the last answer stands — the renewal or the claim that meets the
        same store reports it, with its traceback), each named in the log once."""
        lease, now = self.cfg.fleet.lease, time.monotonic()
        if now - self._gone_read < lease / 3:
            return self._gone
        self._gone_read = now
        try:
            gone = presumed_gone(self.store.leases(), self.structures, lease,
                                 self.cfg.fleet.member)
        except Exception:
            log.debug("reading the store's leases failed", exc_info=True)
            return self._gone
        for m in sorted(gone - self._gone):
            log.warning("fleet member %s: its leases ran out over %g s ago, unrenewed: presumed "
                        "gone (its zenoh tokens, if still shown, are ignored)", m, lease)
        self._gone = gone
        return gone

    def _claim(self, structure: str) -> None:
        """Lease ``structure`` in the store, continue it from there, then subscribe (history
        included). While another member's lease runs (it may be cut off, not stopped), wait."""
        now = time.monotonic()
        if now - self._tried.get(structure, -math.inf) < min(1.0, self.cfg.fleet.lease / 4):
            return
        self._tried[structure] = now
        token = self.store.acquire(structure, self.cfg.fleet.member, self.cfg.fleet.lease)
        if token is None:
            return
        self.leases[structure] = token
        self._renewed = self._renewed or now
        m = self.structures[structure]
        state, counts = self.store.state(structure)
        log.warning("%s: continuing from the store (token %d, %s)", structure, token,
                    ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "no counters")
        self.pipeline.adopt(structure, Detector.restore(structure, m.elements,
                                                        m.cfg.detection, state), counts)
        if self.cfg.rerun.history:
            self.drawer.add(list(self.store.records(structure)), {})
        key = self.cfg.key(structure, "modal")
        self.links[structure] = Link(self.session, self.cfg.key_prefix, structure).open(
            self._answer(structure), intake=lambda: self._subscribe(key),
            control=self._control(structure))
        self._refresh_state(structure)  # the restored state, naming it as owned, before the
        self.fleet.claim(structure)  # owner token tells the others

    def _give_up(self, structure: str) -> None:
        """Stop intake, finish and commit what is queued, then let the others have it."""
        self.links[structure].close_intake()
        self._drain()
        token = self.leases.pop(structure, None)
        if token is not None:  # before the owner token goes: the next owner need not wait
            try:
                self.store.release(structure, self.cfg.fleet.member, token)
            except Exception:  # the lease then runs out by itself
                log.exception("releasing the lease of %s failed", structure)
        self._unlink(structure)

    def _lose(self, structure: str, why: str) -> None:
        """The lease is gone (another member took the structure over, or it could not be
        renewed in time): stop at once, commit nothing more of it."""
        log.warning("fleet member %s lost %s: %s", self.cfg.fleet.member, structure, why)
        self.leases.pop(structure, None)
        self._unlink(structure)

    def _fenced(self, structure: str, what: str) -> None:
        """A write of ``what`` for ``structure`` was refused by its lease: it is lost."""
        self.fenced += 1
        self._lose(structure, f"its {what} write was refused (fenced: another member holds "
                              "the lease)")

    def _unlink(self, structure: str) -> None:
        """Close the structure's intake and keys and drop its owner token (given up or lost)."""
        link = self.links.pop(structure, None)
        if link is not None:
            link.close_intake()
            link.close()
        self.fleet.release(structure)

    def _renew(self) -> None:
        """Renew the leases every lease/3 s; a lease another member holds now is lost, and
        all are given up when the store could not be reached for a whole lease."""
        lease, now = self.cfg.fleet.lease, time.monotonic()
        if not self.leases or now - self._renewed < lease / 3:
            return
        try:
            lost = self.store.renew(self.leases, self.cfg.fleet.member, lease)
        except Exception:
            log.exception("renewing the leases failed")
            if now - self._renewed > lease:
                for s in list(self.leases):
                    self._lose(s, f"the store was out of reach for {lease:g} s")
            return
        self._renewed = now
        for s in sorted(lost):
            self._lose(s, "another member holds its lease")

    def _drain(self) -> None:
        while items := self.queue.take(BATCH, 0):
            self._round(items)
            self._done(len(items))

    def _answer(self, structure: str) -> Callable:
        key = self.cfg.key(structure, "state")

        def reply(query) -> None:  # a wildcard query gets the concrete key
            query.reply(key, self._state[structure])
        return reply

    def stop(self, drain_timeout: float = 30.0) -> None:
        """Stop intake, drain the queue, flush store and Rerun, close zenoh (idempotent)."""
        self._closing = True  # no more fleet claims
        try:
            if self._worker is None:
                self._stopping.set()  # maybe still waiting for the router: give up
            if self._intake is not None:
                self._intake.close()
                self._intake = None
            for link in list(self.links.values()):  # the worker may be claiming one
                link.close_intake()
            self._stopping.set()  # only now: the worker drains what the intake handed over
            if self._worker is not None:
                self._worker.join(drain_timeout)
                if self._worker.is_alive():
                    log.error("worker still busy after %.0f s; %d messages not processed",
                              drain_timeout, len(self.queue))
            self.queue.close()
            if self.queue.spool is not None:
                if self.queue.spooled:
                    log.warning("%d estimate(s) left in the spool %s for the next start",
                                self.queue.spooled, self.queue.spool.path)
                self.queue.spool.close()
            if self.pipeline is not None:
                self.pipeline.close()
            self._worker_idle.set()
            self._close_links()
            if self.drawer is not None:
                self.drawer.close()
                self.drawer = None
            if self.viz is not None:
                self.viz.close()
                self.viz = None
            if self.store is not None:
                self.store.close()
                self.store = None
        finally:
            if self.session is not None:
                try:
                    self.session.close()
                finally:
                    self.session = None

    def _close_links(self) -> None:
        for link in self.links.values():
            link.close()
        self.links = {}
        if self.fleet is not None:
            self.fleet.close()
            self.fleet = None

    # -- the worker -----------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            self._worker_idle.set()
            if self.fleet is not None and not self._closing:
                try:
                    self._renew()
                    self._rebalance()
                except Exception:
                    log.exception("fleet hand-over failed")
            items = self.queue.take(BATCH, 0.05)
            self._worker_idle.clear()
            if items:
                try:
                    self._round(items)
                except Exception:  # never let the worker die
                    log.exception("worker round failed")
                self._done(len(items))
            final = not items and self._stopping.is_set()
            self._tell_losses()
            self._retain()
            self._advise(final)
            self._answer_controls(final)
            if self.pipeline.run_idle(busy=len(self.queue) > 0):
                self._advise()  # a routine check, computed between rounds
            if final:
                return

    def _tell_losses(self) -> None:
        """When estimates were lost (dropped by a ``drop-oldest`` queue, or missed by the
        intake and not recoverable), say so on every structure's ``rejected`` key, once per
        change, with the totals (the state has them too)."""
        lost = (self.queue.dropped, self.misses.count)
        if lost == self._lost_told:
            return
        new = (lost[0] - self._lost_told[0], lost[1] - self._lost_told[1])
        self._lost_told = lost
        now = datetime.now(UTC).isoformat().replace("+00:00", "Z")
        for structure in self.structures:
            self._put(structure, "rejected", {
                "structure": structure, "key": "(intake)", "received": now, "size": 0,
                "reason": f"lost: {new[0]} dropped by the full queue, {new[1]} missed and not "
                          f"recoverable (in all: dropped {lost[0]}, missed {lost[1]})",
                "lost": {"dropped": lost[0], "missed": lost[1]}})

    def _retain(self) -> None:
        """Apply the store's retention every ``store.retention.every_s`` (the worker is the
        store's one writer)."""
        keep = self.cfg.retention
        if time.monotonic() - self._pruned_at < keep.every_s:
            return
        self._pruned_at = time.monotonic()
        try:
            done = self.store.prune(keep.payload_days, keep.rejected_keep,
                                    detail_days=keep.detail_days)
        except Exception:
            log.exception("store retention failed")
            return
        if any(done.values()):
            log.info("retention: %d payload(s) emptied, %d result(s) without details, %d "
                     "rejection(s) deleted; store %.1f MB", done["payloads"], done["details"],
                     done["rejected"], self.store.size() / 1e6)

    def _advise(self, final: bool = False) -> None:
        """Apply finished misfit checks and diagnoses (:mod:`shm.monitor.advisor`); ``final``:
        alarms still held go out."""
        with self._advice_lock:
            try:
                for s, advice in self.pipeline.advise(final):
                    if self.fleet is not None and s not in self.leases:
                        continue  # given up or lost: its owner continues from the store
                    try:  # fenced: else a lost structure's stale state overwrites its owner's
                        deliver(s, advice, self.store, self._put, self.viz,
                                self.pipeline.snapshot(s), self._fence())
                    except Fenced as exc:
                        self._fenced(exc.structure, "advisory's")
                        continue
                    self._refresh_state(s)
            except Exception:
                log.exception("applying advisories failed")

    def _control(self, structure: str) -> Callable:
        def on_query(query) -> None:  # zenoh callback: hand over, the worker answers
            self._controls.append((structure, query))
            self._wake()
        return on_query

    def _answer_controls(self, final: bool = False) -> None:
        while self._controls:
            structure, query = self._controls.popleft()
            try:
                self._rebaseline(structure, query, final)
            except Exception:
                log.exception("%s: answering a control request failed", structure)
            finally:
                query.drop()

    def _rebaseline(self, structure: str, query, final: bool) -> None:
        """Apply an operator's rebaseline: record, publish, reply (on the worker thread)."""
        key = self.cfg.key(structure, REBASELINE)

        def fail(message: str) -> None:
            log.warning("%s: %s", key, message)
            query.reply_err(dumps({"error": message}, "a control error reply"))

        if final or structure not in self.links:
            return fail(f"{key}: the service is stopping or no longer owns {structure}")
        payload = query.payload.to_bytes() if query.payload is not None else None
        try:
            req = parse_rebaseline(payload, key)
        except ShmError as exc:
            return fail(str(exc))
        with self._advice_lock:
            advice = self.pipeline.rebaseline(structure, req.reason, req.by)
            try:
                done = deliver(structure, advice, self.store, self._put, self.viz,
                               self.pipeline.snapshot(structure), self._fence())
            except Fenced:
                self._fenced(structure, "rebaseline's")
                return fail(f"{key}: this member no longer owns {structure}; nothing changed")
            if not done:
                self.pipeline = self._restore()  # back to what the store holds
                return fail(f"{key}: the store could not record it; nothing changed")
            self._refresh_state(structure)
        query.reply(key, dumps(public(advice.advisories[0]), "a rebaseline reply"))

    def _wake(self) -> None:
        """A check or diagnosis finished: let the worker apply it now."""
        with self.queue._cv:
            self.queue._cv.notify_all()

    def _done(self, n: int) -> None:
        with self._idle:
            self.processed += n
            self._idle.notify_all()

    def _round(self, items: list[Message]) -> None:
        pipe = self.pipeline
        outcomes = [pipe.process(m) for m in items]
        if self.fleet is not None:  # a structure given up or lost meanwhile is not written
            outcomes = [o for o in outcomes if o.structure is None or o.structure in self.leases
                        or o.structure not in self.structures]
        accepted = [o for o in outcomes if isinstance(o, Accepted)]
        refused = [o for o in outcomes if isinstance(o, Refused)]
        touched = {o.structure for o in outcomes if o.structure in self.structures}
        try:
            while True:
                batch = Batch([{**a.row(), "member": self.cfg.fleet.member}
                               for a in accepted], [r.row() for r in refused],
                              {s: pipe.snapshot(s) for s in touched})
                try:
                    self.store.write(batch, self._fence())
                    break
                except Fenced as exc:  # cut off, it came back: the new owner has it
                    self._fenced(exc.structure, "estimates'")
                    accepted = [a for a in accepted if a.structure != exc.structure]
                    refused = [r for r in refused if r.structure != exc.structure]
                    touched.discard(exc.structure)
        except Exception:
            self.store_errors += 1
            log.exception("store write failed; %d estimates not recorded", len(accepted))
            self.pipeline = self._restore()  # back to what the store holds
            return
        finally:
            pipe.committed()
        self._publish(accepted, refused)
        for a in accepted:
            self._last_time[a.structure] = a.time
        self.drawer.add([a.record for a in accepted],
                        {s: (self._last_time.get(s), self.counters(s)) for s in touched})
        for s in touched:
            self._refresh_state(s)

    def _fence(self) -> dict[str, tuple[str, int]] | None:
        """What each write must still hold: this member's lease of each owned structure."""
        if self.fleet is None:
            return None
        return {s: (self.cfg.fleet.member, t) for s, t in self.leases.items()}

    def _publish(self, accepted: list[Accepted], refused: list[Refused]) -> None:
        for a in accepted:
            for alert in a.alerts:
                self._put(a.structure, "alerts", alert.to_dict())
            rec = a.record
            self._put(a.structure, "updates", {
                "structure": a.structure, "sequence": a.sequence, "time": a.time,
                "status": rec["status"], "reason": rec["reason"], "alpha": rec["alpha"],
                "gamma": rec["gamma"], "std": rec.get("std", {}),
                "fit_test": rec.get("fit_test", {}), "charted": rec["detection"]["charted"],
                "alarms": rec["alarms"]})
        for r in refused:
            body = r.row()
            if r.structure in self.structures:
                body["rejected"] = self.pipeline.counters[r.structure]["rejected"]
                self._put(r.structure, "rejected", body)
            elif r.structure:
                self._put(r.structure, "rejected", body)

    def _put(self, structure: str, leaf: str, body: dict[str, Any]) -> None:
        data = dumps(body, f"a {leaf} message").encode()
        try:
            link = self.links.get(structure)
            pub = link.publishers.get(leaf) if link is not None else None
            if pub is not None:
                pub.put(data)
            else:
                self.session.put(f"{self.cfg.key_prefix}/{structure}/{leaf}", data)
        except Exception:
            log.exception("publishing on %s/%s failed", structure, leaf)

    # -- state ----------------------------------------------------------------------------

    def counters(self, structure: str) -> dict[str, int]:
        c = dict(self.pipeline.counters[structure])
        c["dropped"] = self.queue.dropped
        c["missed"] = self.misses.count
        return c

    def _refresh_state(self, structure: str) -> None:
        q = self.queue
        state = self.pipeline.state(structure, q.dropped)
        state["queue"] = {"size": q.size, "waiting": len(q), "dropped": q.dropped,
                          "blocked": q.blocked, "policy": q.policy, "spooled": q.spooled}
        state["missed"] = self.misses.count  # by zenoh's advanced subscriber, unrecoverable
        state["store_errors"] = self.store_errors
        state["store"] = {"bytes": self._store_bytes(), "retention": {
            "payload_days": self.cfg.retention.payload_days,
            "detail_days": self.cfg.retention.detail_days,
            "rejected_keep": self.cfg.retention.rejected_keep}}
        if self.cfg.fleet.member:
            state["fleet"] = {"member": self.cfg.fleet.member, "owned": sorted(self.links),
                              "leases": dict(sorted(self.leases.items())),
                              "fenced": self.fenced}
        self._state[structure] = dumps(state, "a state reply").encode()

    def _store_bytes(self) -> int:
        """The store's size, read at most once a second (on PostgreSQL a round trip: not one
        per structure per round on the worker's path)."""
        now = time.monotonic()
        if now - self._sized[0] >= 1.0:
            self._sized = (now, self.store.size())
        return self._sized[1]

    def state(self, structure: str) -> dict[str, Any]:
        return json.loads(self._state[structure])

    def wait_processed(self, n: int, timeout: float) -> bool:
        """Block until ``n`` messages in all have been through the worker."""
        deadline = time.monotonic() + timeout
        with self._idle:
            while self.processed < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._idle.wait(left)
        return True

    def wait_settled(self, n: int, timeout: float) -> bool:
        """Block until ``n`` messages have been processed and every misfit check and diagnosis
        they started has finished and been applied — the state a site is in during the hours
        between two estimates (used to pace simulations in lockstep)."""
        deadline = time.monotonic() + timeout
        if not self.wait_processed(n, timeout):
            return False
        while time.monotonic() < deadline:
            with self._advice_lock:
                workers = self.pipeline.workers or ()
                if all(w.idle for w in workers) and all(
                        a.pending is None for a in self.pipeline.advisors.values()):
                    return True
            time.sleep(0.01)
        return False

    def wait_idle(self, timeout: float, quiet: float = 0.3) -> bool:
        """Block until nothing has arrived or been processed for ``quiet`` seconds, and no
        publisher's cache is being asked for its backlog."""
        deadline = time.monotonic() + timeout
        last = (-1, -1)
        while time.monotonic() < deadline:
            now = (self.queue.put_count, self.processed)
            done = self.processed + self.queue.dropped == self.queue.put_count
            intakes = [self._intake, *(link.intake for link in list(self.links.values()))]
            asking = any(i is not None and i.busy for i in intakes)
            if now == last and not len(self.queue) and done and not asking:
                return True
            last = now
            time.sleep(quiet)
        return False


def _spool(cfg: MonitorConfig) -> Spool | None:
    """The queue's spool (policy ``spool``): ``queue.spool``, else beside the store, one file
    per fleet member."""
    if cfg.queue_policy != "spool":
        return None
    store = Path(cfg.store)
    member = f"-{cfg.fleet.member}" if cfg.fleet.member else ""
    path = cfg.spool or store.with_name(f"{store.stem}-spool{member}.sqlite")
    return Spool(path, int(cfg.spool_mb * 2**20))


def run_forever(cfg: MonitorConfig, stop: threading.Event | None = None,
                ready: Callable[[Service], None] | None = None) -> int:
    """``shm run``: serve until SIGTERM or SIGINT, then shut down cleanly."""
    stop = stop or threading.Event()
    service = Service(cfg)
    if threading.current_thread() is threading.main_thread():
        def on_signal(*_: Any) -> None:
            stop.set()
            if not service.started:  # still waiting for the router: give up
                service._stopping.set()

        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, on_signal)
    try:
        try:
            service.start()
        except ShmError:
            if stop.is_set():  # asked to stop while waiting for the router
                return 0
            raise
        if ready:
            ready(service)
        while not stop.wait(0.2):
            pass
        log.info("stopping")
    finally:
        service.stop()
    return 0
