"""One message through the stages: decode → validate → dedupe → pair → update → temperature
compensation → detect → advisory gate.

:class:`Pipeline` holds the structures, their detectors, temperature compensators, advisors
and the counters; it does no I/O except asking the store whether an estimate was already
recorded. The worker turns its outcomes into a store batch, then publishes and draws them; it
also calls :meth:`Pipeline.advise` to apply finished misfit checks and diagnoses (checks on
its own thread while no estimate waits, :meth:`Pipeline.run_idle`; diagnoses in a child
process; :mod:`shm.monitor.checks`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time as _time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from typing import Any

from shm.errors import ShmError
from shm.estimates import Budget, ModalEstimate, format_time, parse_time
from shm.monitor.advisor import Advice, Advisor, Entry
from shm.monitor.checks import augmented, run_check, run_diagnosis
from shm.monitor.compensate import Compensator, at_reference
from shm.monitor.config import MonitorConfig
from shm.monitor.detect import Alert, Detector
from shm.monitor.partial import ENOUGH, LeaveOneOut
from shm.monitor.stages import (
    Monitored,
    PairOutcome,
    Rejected,
    UpdateOutcome,
    decode,
    pair,
    run_update,
    structure_of_key,
    validate,
)
from shm.monitor.workers import InlineWorker, Worker

log = logging.getLogger(__name__)
ERROR_LOG_INTERVAL = 60.0  # s between log lines of one kind of internal error
COUNTERS = ("received", "accepted", "updated", "unusable", "misfit", "rejected", "duplicates")


@dataclass(frozen=True)
class Message:
    """A sample as the zenoh callback hands it over."""

    key: str
    payload: bytes
    received: float  # time.time() at arrival


@dataclass
class Accepted:
    """An estimate that passed validation: its record (updated or unusable) and alerts."""

    structure: str
    sequence: int
    time: str
    record: dict[str, Any]
    payload: str
    alerts: list[Alert] = field(default_factory=list)  # to publish now
    received: float = 0.0
    kept: list[dict[str, Any]] = field(default_factory=list)  # recorded only: held, withdrawn
    advisories: list[dict[str, Any]] = field(default_factory=list)  # inline pipelines only

    @property
    def status(self) -> str:
        return self.record["status"]

    def row(self) -> dict[str, Any]:
        return {"structure": self.structure, "sequence": self.sequence, "time": self.time,
                "received": self.record["received"], "status": self.status,
                "reason": self.record["reason"], "record": self.record,
                "payload": self.payload,
                "alerts": [a.to_dict() for a in self.alerts] + self.kept}


@dataclass
class Refused:
    """A rejected message and why (``structure`` from its key, when the key names one)."""

    structure: str | None
    key: str
    reason: str
    size: int
    received: float = 0.0

    def row(self) -> dict[str, Any]:
        return {"structure": self.structure, "key": self.key, "reason": self.reason,
                "size": self.size, "received": iso(self.received)}


@dataclass
class Duplicate:
    structure: str
    sequence: int
    time: str


Outcome = Accepted | Refused | Duplicate


def iso(t: float) -> str:
    return format_time(datetime.fromtimestamp(t, UTC))


class Pipeline:
    """Stages of every structure, with their detectors and counters."""

    def __init__(self, cfg: MonitorConfig, structures: Mapping[str, Monitored],
                 seen: Callable[[str, int, str], bool],
                 detectors: Mapping[str, Detector] | None = None,
                 counters: Mapping[str, Mapping[str, int]] | None = None,
                 workers: tuple[Worker, Any] | None = None,
                 sequence_time: Callable[[str, int], str | None] = lambda s, q: None):
        self.cfg = cfg
        self.sequence_time = sequence_time  # the stored time of a structure's sequence
        self.structures = dict(structures)
        self.originals = dict(structures)  # as configured: adoption builds on these
        self.seen = seen
        self.detectors = dict(detectors or {})
        for name, m in self.structures.items():
            self.detectors.setdefault(name, Detector(name, m.elements, m.cfg.detection))
        self.counters: dict[str, Counter] = {n: Counter() for n in self.structures}
        for name, c in (counters or {}).items():
            if name in self.counters:
                self.counters[name].update(c)
        self.unknown = Counter()  # rejections whose key names no configured structure
        self._pending: set[tuple[str, int, str]] = set()  # accepted, not yet committed
        self._pending_times: dict[tuple[str, int], str] = {}  # their times, by sequence
        self._last_charted: dict[str, datetime] = {}  # measurement time, per structure
        self._errors: dict[str, tuple[float, int]] = {}  # internal errors: last logged, since
        self._last: dict[str, UpdateOutcome] = {}  # last usable update: warm start
        self._last_seen: dict[str, tuple[str, int]] = {}  # (time, sequence) last accepted
        self.workers = workers  # None: checks and diagnoses run inline, in process()
        self.inline = workers is None and any(m.cfg.advisories.enabled
                                              for m in self.structures.values())
        if self.inline:
            self.workers = (InlineWorker("inline-checks", run_check),
                            InlineWorker("inline-diagnosis", run_diagnosis))
        self.wake: Callable[[], None] = lambda: None  # a result is waiting for advise()
        if self.workers:
            for w in self.workers:
                w.on_result = lambda: self.wake()
        self.compensators: dict[str, Compensator] = {}
        self.advisors: dict[str, Advisor] = {}
        self.partial: dict[str, LeaveOneOut] = {}  # what a missing mode does to α and γ
        for name in self.structures:
            self._attach(name)

    def _attach(self, name: str) -> None:
        """Compensator and advisor of ``name``, continuing from its detector's stored extras."""
        m, det = self.originals[name], self.detectors[name]
        cfg = m.cfg
        self.compensators[name] = Compensator.restore(
            cfg.temperature, cfg.detection.baseline_estimates, det.extra.get("temperature"))
        self.partial[name] = LeaveOneOut.from_dict(det.extra.get("partial"))
        state = det.extra.get("advisor") or {}
        if state.get("adopted"):
            try:
                m = augmented(m, state["adopted"])
            except Exception:
                log.exception("%s: the adopted model cannot be rebuilt; back to the configured "
                              "model", name)
                state = {**state, "adopted": []}
        self.structures[name] = m
        self.advisors[name] = Advisor(m, cfg.advisories, cfg.detection, self._submit_check,
                                      self._submit_diagnosis, state, self.originals[name])

    def _submit_check(self, job, now: bool = False) -> bool:
        if self.workers is None:
            return False
        return self.workers[0].run_now(job) if now else self.workers[0].submit(job)

    def _submit_diagnosis(self, job) -> bool:
        return self.workers is not None and self.workers[1].submit(job)

    def run_idle(self, busy: bool = False) -> bool:
        """Between rounds: compute one routine check if one is due (True when one ran;
        ``busy``: estimates are waiting, only an overdue check runs)."""
        return bool(self.workers) and self.workers[0].run_idle(busy)

    def close(self) -> None:
        """Stop the check and diagnosis workers (a running diagnosis is waited for ≤ 5 s)."""
        for w in self.workers or ():
            w.close()

    def adopt(self, structure: str, detector: Detector, counters: Mapping[str, int]) -> None:
        """Continue ``structure`` from stored state (a fleet member taking it over)."""
        self.detectors[structure] = detector
        self.counters[structure] = Counter(counters)
        self._last.pop(structure, None)
        self._attach(structure)

    def _internal_error(self, exc: Exception, key: str) -> None:
        """Log an internal error once per kind per ``ERROR_LOG_INTERVAL`` (with a traceback the
        first time, then one line with the count): a hostile publisher cannot flood the log."""
        kind = type(exc).__name__
        now = _time.monotonic()
        last, count = self._errors.get(kind, (-math.inf, 0))
        if now - last < ERROR_LOG_INTERVAL:
            self._errors[kind] = (last, count + 1)
            return
        if last == -math.inf:
            log.exception("internal error on a message from %s", key)
        else:
            log.error("internal error %s on a message from %s (%d more since the last report)",
                      kind, key, count)
        self._errors[kind] = (now, 0)

    def committed(self) -> None:
        """The last batch is in the store: forget its keys."""
        self._pending.clear()
        self._pending_times.clear()

    def process(self, msg: Message) -> Outcome:
        """Run one message through every stage (never raises)."""
        structure = structure_of_key(msg.key, self.cfg.key_prefix)
        counts = self.counters.get(structure) if structure else None
        if counts is not None:
            counts["received"] += 1
        try:
            out = self._stages(msg, structure)
        except Rejected as exc:
            out = Refused(structure, msg.key, exc.reason, len(msg.payload), msg.received)
            if exc.counter and counts is not None:
                counts[exc.counter] += 1
        except Exception as exc:  # a bug must not stop the service: reject and log
            self._internal_error(exc, msg.key)
            out = Refused(structure, msg.key, f"internal error: {type(exc).__name__}: {exc}",
                          len(msg.payload), msg.received)
        if isinstance(out, Refused):
            if counts is not None:
                counts["rejected"] += 1
            else:
                self.unknown["rejected"] += 1
            log.info("rejected %s: %s", msg.key, out.reason)
        elif isinstance(out, Duplicate):
            counts["duplicates"] += 1
        else:
            counts["accepted"] += 1
            counts[out.status] += 1
            if out.record.get("fit_test", {}).get("ok") is False:
                counts["misfit"] += 1  # its update does not fit it within noise (χ² test)
            self._last_seen[structure] = (out.time, out.sequence)
            if self.inline:
                self._advise_inline(out)
        return out

    def _advise_inline(self, out: Accepted) -> None:
        """Without workers: apply this estimate's check (and diagnosis) at once."""
        for _, advice in self.advise():
            fields = Alert.__dataclass_fields__
            out.alerts += [Alert(**{k: a[k] for k in fields}) for a in advice.publish]
            done = {(a["element"], a["parameter"], a["kind"], a["sequence"])
                    for a in advice.publish + advice.suppressed}
            out.kept = [k for k in out.kept if (k["element"], k["parameter"], k["kind"],
                                                k["sequence"]) not in done]
            out.kept += advice.suppressed
            out.advisories += advice.advisories

    def _stages(self, msg: Message, structure: str | None) -> Outcome:
        if structure is None:
            raise Rejected(f"key {msg.key!r} is not {self.cfg.key_prefix}/<structure>/modal")
        monitored = self.structures.get(structure)
        if monitored is None:
            raise Rejected(f"unknown structure {structure!r} (monitored: "
                           f"{', '.join(sorted(self.structures))})")
        source = f"{structure} estimate"
        budget = Budget(self.cfg.max_decode_seconds)
        estimate = decode(msg.payload, source, self.cfg.max_message_bytes, budget)
        if estimate.sequence is not None:
            source = f"{structure} estimate {estimate.sequence}"
        measurement = validate(estimate, structure, monitored, source, budget)
        sequence = -1 if estimate.sequence is None else estimate.sequence
        time = format_time(estimate.time)
        key = (structure, sequence, time)
        if key in self._pending or self.seen(*key):
            return Duplicate(structure, sequence, time)
        if sequence >= 0:
            prior = self._pending_times.get((structure, sequence)) or \
                self.sequence_time(structure, sequence)
            if prior is not None and prior != time:
                raise Rejected(f"{source}: sequence: {sequence} was received with time {prior}; "
                               f"this one says {time} (a conflict: a new estimate needs a new "
                               "sequence)")
        ahead = estimate.time.timestamp() - msg.received
        if self.cfg.max_future is not None and ahead > self.cfg.max_future:
            raise Rejected(f"{source}: time: {time} is {ahead / 3600:.3g} h after its receipt "
                           f"(at most {self.cfg.max_future / 3600:g} h: max_future)")
        self._pending.add(key)
        self._pending_times[(structure, sequence)] = time
        pairing = pair(measurement, estimate.dofs, monitored)
        result = run_update(monitored, measurement, pairing, self.cfg.fit,
                            self._last.get(structure))
        if result.usable:
            self._last[structure] = result
            if (not pairing.missing and self.detectors[structure].learning
                    and monitored.cfg.detection.partial_estimates):
                self._learn_partial(monitored, measurement, pairing, result)
        record: dict[str, Any] = {
            "structure": structure, "sequence": sequence, "time": time,
            "received": iso(msg.received), "status": result.status, "reason": result.reason,
            "pairing": pairing.to_dict(), "alpha": result.alpha, "gamma": result.gamma,
            "residual": result.residual, "expansion": result.expansion, "fit": result.fit,
            "std": result.std, "fit_test": result.fit_test, "seconds": result.seconds,
        }
        channel = monitored.cfg.temperature.channel
        if channel in estimate.environment:
            record["temperature_c"] = float(estimate.environment[channel])
        out = Accepted(structure, sequence, time, record, _text(msg.payload), [],
                       msg.received)
        self._detect(monitored, out, pairing, estimate)
        return out

    def _detect(self, monitored: Monitored, out: Accepted, pairing: PairOutcome,
                estimate: ModalEstimate) -> None:
        """Compensate, chart, and let the advisor gate the alerts (into ``out``)."""
        name, record = monitored.name, out.record
        det, comp, adv = self.detectors[name], self.compensators[name], self.advisors[name]
        alerts: list[Alert] = []
        held: list[Alert] = []
        gone: list[Alert] = []
        missing = pairing.missing
        last = self._last_charted.get(name)
        why = "unusable"  # the counter's name for why it is not charted (``note`` says more)
        if record["status"] != "updated":
            note = f"not charted: unusable ({record.get('reason') or 'no reason'})"
        elif last is not None and estimate.time < last and not self.cfg.backfill:
            why = "late"
            note = (f"not charted: measured before the last charted estimate ({format_time(last)}"
                    "): late or time going backwards (backfill: true charts it)")
        elif missing:
            why = "modes_missing"
            alerts, held, gone, note = self._chart_partial(name, record, missing)
        else:
            why = "no_temperature"
            learning = det.learning
            feed, note = comp.observe(record.get("temperature_c"),
                                      {"alpha": record["alpha"], "gamma": record["gamma"],
                                       "std": record["std"]},
                                      record["time"], record["sequence"])
            for h in feed:
                alerts += det.observe(adv.chart(h.coefficients), h.time, h.sequence)
            if adv.charted == 1 and self.workers:  # the diagnosis process takes ~1 s to start
                getattr(self.workers[1], "warm", lambda: None)()
            alerts, held, gone = adv.gate(alerts)
            entry = estimate.select(pairing.measured)
            if comp.in_use:
                entry = at_reference(entry, comp.relation, comp.cfg.channel)
            values = {k: dict(v) for k, v in feed[-1].coefficients.items() if k != "std"} \
                if feed and feed[-1].sequence == record["sequence"] else None
            test = record.get("fit_test") or {}
            fit = (test["p_value"], test["chi2"] / test["dof"]) if test.get("dof") else None
            adv.observe(Entry(record["sequence"], record["time"], entry, values, fit),
                        learning and not det.learning)
        if note is None:
            self._last_charted[name] = max(estimate.time, last or estimate.time)
            self.counters[name]["charted"] += 1
        else:
            self.counters[name][f"not_charted_{why}"] += 1
        record["detection"] = {"charted": note is None, "note": note,
                               "learning": det.learning, "estimates_charted": det.used}
        if comp.mode != "off":
            record["detection"]["temperature"] = {
                "in_use": comp.in_use, "alpha_offset": comp.alpha_offset(
                    record.get("temperature_c"))} if comp.mode == "learned" else \
                {"learning": f"{len(comp.held)}/{comp.needed}"}
        record["charts"] = det.chart_values()
        record["alarms"] = [list(a) for a in det.active() if a not in adv.suppressed]
        out.alerts = alerts
        out.kept = [{**a.to_dict(), "state": "held"} for a in held] + \
            [{**a.to_dict(), "state": "withdrawn"} for a in gone]
        record["alerts"] = [a.to_dict() for a in alerts] + out.kept
        for a in alerts + held:
            log.warning("%s %s %s %s alarm %s at %s (sequence %d): EWMA %.4g beyond %.4g",
                        a.structure, a.element, a.parameter, a.kind, a.state, a.time,
                        a.sequence, a.value, a.threshold)

    def _learn_partial(self, monitored: Monitored, measurement, pairing: PairOutcome,
                       full: UpdateOutcome) -> None:
        """Baseline period: this complete estimate updated once more per left-out mode."""
        if len(pairing.measured) - 1 < monitored.cfg.min_modes:
            return
        loo = self.partial[monitored.name]
        for k, mode in enumerate(pairing.modes):
            if loo.samples(mode) >= ENOUGH:
                continue
            keep = [i for i in range(len(pairing.measured)) if i != k]
            sub = replace(pairing, measured=tuple(pairing.measured[i] for i in keep),
                          modes=tuple(pairing.modes[i] for i in keep), missing=(mode,))
            r = run_update(monitored, measurement, sub, False, full)
            if r.usable:
                loo.learn(mode, {"alpha": full.alpha, "gamma": full.gamma},
                          {"alpha": r.alpha, "gamma": r.gamma})

    def _chart_partial(self, name: str, record: dict[str, Any], missing: tuple[int, ...]
                       ) -> tuple[list[Alert], list[Alert], list[Alert], str | None]:
        """An estimate one mode short: chart its well-determined elements, corrected by what
        the baseline period showed leaving that mode out does (:mod:`shm.monitor.partial`)."""
        det, comp, adv = self.detectors[name], self.compensators[name], self.advisors[name]
        loo = self.partial[name]
        why = (f"not charted: mode(s) {list(missing)} did not pair; the charts are learned "
               f"on modes {list(self.structures[name].cfg.modes)}")
        if len(missing) != 1 or det.learning or comp.learning or not loo.ready(missing[0]):
            return [], [], [], why
        sigma = {k: c.sigma for k, c in det.charts.items()}
        coefficients = loo.correct(missing[0], {"alpha": record["alpha"],
                                                "gamma": record["gamma"]}, sigma)
        if not any(coefficients.values()):
            return [], [], [], why
        coefficients["std"] = record["std"]
        feed, note = comp.observe(record.get("temperature_c"), coefficients, record["time"],
                                  record["sequence"])
        alerts: list[Alert] = []
        for h in feed:
            alerts += det.observe(adv.chart(h.coefficients), h.time, h.sequence)
        record["partial"] = {"missing": missing[0],
                             "charted": loo.usable(missing[0], sigma)}
        return (*adv.gate(alerts), note)

    # -- advisories -----------------------------------------------------------------------

    def advise(self, final: bool = False) -> list[tuple[str, Advice]]:
        """Apply finished checks and diagnoses and expire held alarms (``final``: all of them,
        the service is stopping): what to record and publish, per structure."""
        if not self.workers:
            return []
        outs: dict[str, Advice] = {}
        checks, diagnoses = self.workers
        ready = [r for adv in self.advisors.values() for r in adv.ready]
        for adv in self.advisors.values():
            adv.ready = []
        for r in ready + checks.take():
            if r.structure in self.advisors:
                outs.setdefault(r.structure, Advice()).extend(
                    self.advisors[r.structure].checked(r, self.detectors[r.structure]))
        for r in diagnoses.take():
            s = r.job.structure
            if s not in self.advisors:
                continue
            out = self.advisors[s].diagnosed(r, self.detectors[s])
            if out.adopt:
                self._adopt_model(s, out)
            outs.setdefault(s, Advice()).extend(out)
        for s, adv in self.advisors.items():
            if adv.held:
                outs.setdefault(s, Advice()).extend(adv.expire(math.inf if final else None))
        return [(s, o) for s, o in outs.items() if o]

    def _adopt_model(self, structure: str, out: Advice) -> None:
        """An explained advisory's augmented model becomes the structure's baseline."""
        adv, new = self.advisors[structure], out.augmented
        out.publish += self._cleared(structure, "adopted model")
        self.structures[structure] = new
        old = self.detectors[structure]
        self.detectors[structure] = Detector(structure, new.elements, new.cfg.detection)
        self.detectors[structure].extra = dict(old.extra)
        self.partial[structure] = LeaveOneOut()
        self._last.pop(structure, None)
        adv.adopted_model(out.adopt, new)
        log.warning("%s: adopted the augmented model (%s); the charts re-learn their baseline",
                    structure, ", ".join(f"{e['effect']} at {e['location']}"
                                         for e in out.adopt))

    def rebaseline(self, structure: str, reason: str, by: str | None = None) -> Advice:
        """Restart ``structure``'s charts (after a repair, a retrofit, a sensor change): every
        active alarm is cleared, held ones withdrawn, and the next
        ``detection.baseline_estimates`` usable estimates are learned as the new normal. The
        temperature relation and an adopted model are kept. What to record and publish."""
        old, adv = self.detectors[structure], self.advisors[structure]
        when, seq = self._now(structure)
        cleared = self._cleared(structure, "rebaseline")
        withdrawn = [{**h.alert.to_dict(), "state": "withdrawn", "reason": "rebaseline"}
                     for h in adv.rebaselined()]
        self.detectors[structure] = Detector(structure, old.elements, old.cfg)
        self.detectors[structure].extra = dict(old.extra)
        self.partial[structure] = LeaveOneOut()  # learned again with the charts
        self.counters[structure]["rebaselines"] += 1
        body = {"structure": structure, "kind": "rebaseline", "time": when,
                "sequence": [seq, seq], "reason": reason, "by": by,
                "cleared_alarms": [{k: a[k] for k in ("element", "parameter", "kind")}
                                   for a in cleared],
                "withdrawn_alarms": len(withdrawn),
                "baseline_estimates": old.cfg.baseline_estimates, "publish": True}
        log.warning("%s: rebaseline (%s): %d alarms cleared; the charts learn again from the "
                    "next %d estimates", structure, reason, len(cleared),
                    old.cfg.baseline_estimates)
        return Advice(publish=cleared, suppressed=withdrawn, advisories=[body])

    def resume_at(self, structure: str, time: str, sequence: int) -> None:
        """The last estimate accepted before a restart (see :meth:`_now`); later ones measured
        before it are not charted (unless ``backfill``)."""
        self._last_seen[structure] = (time, sequence)
        with contextlib.suppress(ShmError):
            self._last_charted[structure] = parse_time(time, "store")

    def _now(self, structure: str) -> tuple[str, int]:
        """(time, sequence) of the structure's last accepted estimate: where events that no
        estimate carries (a rebaseline, an adoption) stand on the measurement timeline."""
        return self._last_seen.get(structure) or (iso(_time.time()), -1)

    def _cleared(self, structure: str, reason: str) -> list[dict[str, Any]]:
        """The published alarms still raised, cleared with ``reason`` (the structure's charts
        are about to restart; alarms an advisory explained were never published)."""
        suppressed = self.advisors[structure].suppressed
        return [{**a.to_dict(), "reason": reason}
                for a in self.detectors[structure].clear_all(*self._now(structure))
                if (a.element, a.parameter, a.kind) not in suppressed]

    def state(self, structure: str, dropped: int = 0) -> dict[str, Any]:
        """Every element's current state, as the queryable answers it."""
        det, adv = self.detectors[structure], self.advisors[structure]
        out = {"structure": structure, "time": iso(_time.time()),
               "counters": dict(self.counters[structure]), "dropped": dropped,
               "learning": det.learning, "estimates_charted": det.used,
               "latest": self._latest(structure),
               "elements": det.state(),
               "active_alarms": [{"element": e, "parameter": p, "kind": k}
                                 for e, p, k in det.active() if (e, p, k) not in
                                 adv.suppressed],
               "advisories": adv.state(),
               "temperature": self.compensators[structure].state(),
               "partial_estimates": self._partial_state(structure)}
        if self.workers:
            out["advisories"]["workers"] = {w.name: w.counters() for w in self.workers}
        return out

    def _latest(self, structure: str) -> dict[str, Any] | None:
        """The last usable update: α and γ with their 1σ, and its fit test."""
        r = self._last.get(structure)
        if r is None:
            return None
        return {"alpha": r.alpha, "gamma": r.gamma, "std": r.std, "fit_test": r.fit_test}

    def _partial_state(self, structure: str) -> dict[str, list[str]]:
        """Per configured mode: the '<element>.<parameter>' charts an estimate without it
        still feeds (empty until the baseline period has learned it)."""
        det, loo = self.detectors[structure], self.partial[structure]
        if det.learning:
            return {}
        sigma = {k: c.sigma for k, c in det.charts.items()}
        return {str(k): loo.usable(k, sigma) for k in sorted(loo.stats) if loo.ready(k)}

    def snapshot(self, structure: str) -> tuple[dict, dict]:
        """(detector state — with the compensator's and advisor's —, counters) to store."""
        det = self.detectors[structure]
        det.extra = {"temperature": self.compensators[structure].to_dict(),
                     "advisor": self.advisors[structure].to_dict(),
                     "partial": self.partial[structure].to_dict()}
        return det.to_dict(), dict(self.counters[structure])


def _text(payload: bytes) -> str:
    return payload.decode("utf-8", errors="replace")
