"""Model-form advisories: when a structure's misfit stays beyond noise, diagnose it, publish the
physics the model leaves out, and keep the element alarms it explains from going out.

Per structure, on the service's worker thread (the computations run on their own workers,
:mod:`shm.monitor.checks`):

1. **Check.** Every charted estimate's misfit is checked: its own update's χ² test of the
   model's stiffness+damping fit against the estimate's stated noise (p-value), taken at once.
   (Entries without one get the diagnosis's own fit as a check, computed on the check worker:
   at most one in flight per structure, at least ``check_interval`` apart, and at once for an
   estimate that raised an alarm.)
2. **Hold.** A raised alarm waits for the check of its estimate: within noise, the elements'
   own α and γ explain the data and the alarm goes out in the same round; beyond noise, it
   waits for the diagnosis (at most ``hold_seconds``).
3. **Diagnose** (:func:`shm.diagnosis.search.diagnose` on a window of recent estimates) after
   ``persistence`` consecutive checks beyond noise, for a held alarm beyond noise, at the end of
   the baseline period (commissioning) and every ``rediagnose_every`` charted estimates.
4. **Advise.** A mismatch is published on ``<prefix>/<structure>/advisories`` when its verdict
   or effects changed. When explained, Δ — what the effects put on each element's α and γ as
   the service's own update sees them (the window updated with and without them) — is taken
   out of the charts: they see α − c, c = Δ − Δ₀ + c₀ with Δ₀ what the effects put there in
   the baseline period (Δ when the window reaches back into it) and c₀ the correction the
   charts learned with; the elements with |Δ| beyond the dead band are reported as
   *attributed*. Held alarms whose corrected EWMA is back inside its limit (give or take 3
   standard errors of Δ) are suppressed — recorded with the advisory, never published; the
   others go out, annotated with the advisory. With ``adopt`` the augmented model becomes the
   structure's baseline instead (the charts re-learn). Checks within noise ``clear_after``
   times in a row resolve the advisory.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

from shm.diagnosis.adopt import ADOPTABLE
from shm.monitor.advice import (
    PARAMETERS,
    Advice,
    Entry,
    HeldAlert,
    advisory_body,
    alert_key,
    combine,
    effects_text,
    zero,
)
from shm.monitor.checks import (
    CheckJob,
    CheckResult,
    DiagnosisJob,
    DiagnosisResult,
    MisfitCheck,
)
from shm.monitor.config import AdvisoryConfig, DetectionConfig
from shm.monitor.detect import DIRECTION, Alert, Detector
from shm.monitor.stages import Monitored

__all__ = ["Advice", "Advisor", "Entry"]


class Advisor:
    """The advisory state machine of one structure (see the module docstring)."""

    def __init__(self, monitored: Monitored, cfg: AdvisoryConfig, detection: DetectionConfig,
                 submit_check: Callable[..., bool],
                 submit_diagnosis: Callable[[DiagnosisJob], bool],
                 state: dict[str, Any] | None = None, original: Monitored | None = None):
        self.name, self.cfg, self.detection = monitored.name, cfg, detection
        self.original = original or monitored  # as configured
        self.submit_check, self.submit_diagnosis = submit_check, submit_diagnosis
        self.counters: Counter = Counter()
        # persistent (stored with the detector)
        self.offset = zero()  # c: taken off the coefficients before charting
        self.at_learn, self.n_learn = zero(), zero()  # Δ₀, c₀
        self.current: dict[str, Any] | None = None  # the standing advisory (summary)
        self.adopted: list[dict[str, Any]] = []
        self.suppressed: set[tuple[str, str, str]] = set()
        self.next_id, self.charted, self.last_diagnosis = 1, 0, 0
        self.learned_seq: int | None = None  # the estimate with which the charts learned
        if state:
            self._restore(state)
        # transient
        self.window: deque[Entry] = deque(maxlen=max(4 * cfg.window, 24))
        self.held: list[HeldAlert] = []
        self.ready: list[CheckResult] = []  # checks that needed no computation, to apply
        self.pending: DiagnosisJob | None = None
        self.checking = False
        self.last_check = -math.inf
        self.beyond = self.within = 0
        self.last_within = -1  # sequence of the last check within noise
        self.onset = -1  # sequence of the first check beyond noise of the current run
        self.last_p: float | None = None
        self.last_ratio: float | None = None
        self.generation = 0
        self.rebind(monitored)

    def rebind(self, monitored: Monitored) -> None:
        """Watch ``monitored`` (at start, and after adopting an augmented model)."""
        self.monitored = monitored
        self.check = MisfitCheck(monitored, self.cfg.shape_noise) if self.cfg.enabled else None
        self.generation += 1
        self.window.clear()
        self.checking, self.beyond, self.within = False, 0, 0
        self.last_p = self.last_ratio = None  # checks of the model watched before

    # -- the charts ------------------------------------------------------------------------

    def chart(self, coefficients: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
        """Coefficients as the charts see them: what an explained effect puts on the elements
        (beyond what it put there in the baseline period) taken out."""
        out = {}
        for p in PARAMETERS:
            values = dict(coefficients.get(p, {}))
            for e, c in self.offset[p].items():
                if e in values:
                    values[e] -= c
            out[p] = values
        if "std" in coefficients:  # each coefficient's own std, for the charts' weights
            out["std"] = coefficients["std"]
        return out

    def gate(self, alerts: list[Alert]) -> tuple[list[Alert], list[Alert], list[Alert]]:
        """Split the detector's alerts: (publish now, hold, suppress)."""
        if not self.cfg.enabled:
            return alerts, [], []
        now, held, gone = [], [], []
        for a in alerts:
            key = (a.element, a.parameter, a.kind)
            if a.state == "raised":
                self.held.append(HeldAlert(a, time.monotonic()))
                held.append(a)
                self.counters["held"] += 1
            elif key in self.suppressed:
                self.suppressed.discard(key)
                gone.append(a)
            elif any((h.alert.element, h.alert.parameter, h.alert.kind) == key
                     for h in self.held):
                self.held = [h for h in self.held if (h.alert.element, h.alert.parameter,
                                                      h.alert.kind) != key]
                gone.append(a)  # raised and cleared while held: neither goes out
            else:
                now.append(a)
        return now, held, gone

    # -- estimates in ----------------------------------------------------------------------

    def observe(self, entry: Entry, learned_now: bool) -> None:
        """A charted estimate: keep it for the diagnosis, check it, diagnose when due."""
        if not self.cfg.enabled:
            return
        self.window.append(entry)
        self.charted += 1
        alarm = any(h.alert.sequence == entry.sequence for h in self.held)
        if alarm:  # at once: its alarm waits for it
            self._check(entry, now=True)
        elif time.monotonic() - self.last_check >= self.cfg.check_interval:
            self._check(entry)
        if learned_now:
            self.learned_seq = entry.sequence
            self.learned()
            self._diagnose("commissioning", list(self.window)[-self.cfg.window:])
        elif (self.cfg.rediagnose_every and self.pending is None
              and self.charted - self.last_diagnosis >= self.cfg.rediagnose_every
              and not self.held):
            self._diagnose("periodic", list(self.window)[-self.cfg.window:])

    def _check(self, entry: Entry, now: bool = False) -> None:
        """Check ``entry``'s misfit: the update's own χ² test when the entry carries it (taken
        at once, nothing to compute); else submit a misfit check (``now``: computed at once on
        this thread, for an estimate whose alarm waits for it; otherwise one in flight)."""
        if entry.fit is not None:
            self.last_check = time.monotonic()
            self.ready.append(CheckResult(self.name, self.generation, entry.sequence,
                                          entry.fit[0], entry.fit[1], 0.0, None, now))
            return
        if self.checking and not now:
            self.counters["checks_skipped"] += 1
            return
        job = CheckJob(self.name, self.generation, entry.sequence, entry.estimate, self.check,
                       now)
        if now:
            self.last_check = time.monotonic()
            self.submit_check(job, now=True)
        elif self.submit_check(job):
            self.checking, self.last_check = True, time.monotonic()
        else:
            self.counters["checks_dropped"] += 1

    def _diagnose(self, trigger: str, entries: list[Entry]) -> None:
        if self.pending is not None or not entries:
            return
        job = DiagnosisJob(self.name, self.generation, self.next_id, trigger,
                           tuple(e.estimate for e in entries), self.monitored, self.original,
                           tuple(self.adopted), self.cfg.significance, self.cfg.shape_noise,
                           self.charted, time.monotonic())
        self.last_diagnosis = self.charted
        if self.submit_diagnosis(job):
            self.pending, self.next_id = job, self.next_id + 1
            self.counters["diagnoses"] += 1
        else:
            self.counters["diagnoses_dropped"] += 1

    # -- results in ------------------------------------------------------------------------

    def checked(self, r: CheckResult, det: Detector) -> Advice:
        """A misfit check came back."""
        out = Advice()
        if r.generation != self.generation:
            return out
        self.checking = self.checking and r.inline
        self.counters["checks"] += 1
        self.last_p, self.last_ratio = r.p_value, r.ratio
        beyond = r.p_value < self.cfg.significance
        if beyond:
            self.counters["checks_beyond"] += 1
            if self.beyond == 0:
                self.onset = r.sequence
            self.beyond, self.within = self.beyond + 1, 0
        else:
            self.beyond, self.within, self.last_within = 0, self.within + 1, r.sequence
        mine = [h for h in self.held if h.alert.sequence <= r.sequence]
        if not beyond:  # the elements' own coefficients explain the data: genuine
            out.publish += [self._release(h, {"p_value": r.p_value}) for h in mine]
            self.held = [h for h in self.held if h not in mine]
        # the window: estimates from the first check of this run beyond noise on (those
        # between the last check within noise and it are in doubt: a mixed window averages
        # two states)
        since = [e for e in self.window if e.sequence >= self.onset]
        if beyond and mine and self.pending is None:
            self._diagnose("alarm", since[-self.cfg.window:])
        elif beyond and self.beyond >= self.cfg.persistence and self._due():
            self._diagnose("misfit", since[-self.cfg.window:])
        if self.current is not None and not self.adopted_current and \
                self.within >= self.cfg.clear_after:
            out.advisories.append(self._resolved(r))
        later = [h for h in self.held if h.alert.sequence > r.sequence]
        if later and self.window:  # alarms raised while this check ran: check the newest
            self._check(self.window[-1])
        return out

    @property
    def adopted_current(self) -> bool:
        return bool(self.current and self.current.get("adopted"))

    def _due(self) -> bool:
        """A misfit is diagnosed on fresh estimates (``window`` since the last diagnosis), a
        standing one again only every ``rediagnose_every`` estimates."""
        if self.pending is not None:
            return False
        since = self.charted - self.last_diagnosis
        if self.current is None:
            return since >= self.cfg.window
        return since >= (self.cfg.rediagnose_every or 10**12)

    def diagnosed(self, r: DiagnosisResult, det: Detector) -> Advice:
        """A diagnosis came back: advise, attribute, suppress or release held alarms."""
        out = Advice()
        if self.pending is not None and r.job.id == self.pending.id:
            self.pending = None
        if r.job.generation != self.generation:
            return out
        d = r.diagnosis
        last = max(r.job.sequences)
        if d is None or not d.mismatch:  # held alarms of the window's estimates go out
            row = advisory_body(self.name, r, d, {}, [], "diagnosis", self.charted)
            out.advisories.append(row)
            done = [h for h in self.held if h.alert.sequence <= last]
            out.publish += [self._release(h, {"diagnosis": row["id"]}) for h in done]
            self.held = [h for h in self.held if h not in done]
            self._again()
            return out
        delta = r.delta if d.explained and r.delta is not None else zero()
        attributed = {p: {e: v for e, v in delta[p].items() if abs(v) >= self._band(p)}
                      for p in PARAMETERS}  # reported; the charts take all of Δ
        adopt = d.explained and self.cfg.adopt and r.augmented is not None
        offset, at_learn = self._target(det, delta, min(r.job.sequences))
        spread = r.delta_std or zero()
        suppressed, released = [], []
        for h in self.held:
            if d.explained and self._explains(h.alert, offset, det, spread,
                                              len(r.job.estimates)):
                suppressed.append(h)
            elif h.alert.sequence <= last or adopt:
                released.append(h)
        self.held = [h for h in self.held if h not in suppressed and h not in released]
        body = advisory_body(self.name, r, d, attributed, suppressed, "advisory",
                             self.charted)
        body["adopted"] = bool(adopt)
        out.suppressed += [self._suppress(h, body) for h in suppressed]
        note = {"advisory": body["id"]}
        if d.explained:  # not explained by the correction, but the model is known wrong
            note["note"] = (f"raised while advisory {body['id']} ({effects_text(body)}) stands: "
                            "the model-form error also affects this element's estimates")
        out.publish += [self._release(h, note) for h in released]
        body["released_alarms"] = [alert_key(h.alert) for h in released]
        if d.explained and not adopt:
            self._apply(det, offset, at_learn)
        self._again()
        body["publish"] = adopt or self._changed(body)
        if body["publish"]:
            self.counters["advisories"] += 1
            self.current = {k: body[k] for k in ("id", "verdict", "effects", "adopted")}
        out.advisories.append(body)
        if adopt:
            out.adopt = [e for e in body["effects"] if e["effect"] in ADOPTABLE]
            out.augmented = r.augmented
        return out

    def _again(self) -> None:
        """Alarms of estimates after the last window still held, the misfit still beyond
        noise: diagnose the newest window."""
        if self.held and self.beyond > 0:
            self._diagnose("alarm", [e for e in self.window
                                     if e.sequence >= self.onset][-self.cfg.window:])

    def expire(self, now: float | None = None) -> Advice:
        """Held alarms past ``hold_seconds`` go out."""
        now = time.monotonic() if now is None else now
        late = [h for h in self.held if now - h.since >= self.cfg.hold_seconds]
        if not late:
            return Advice()
        self.held = [h for h in self.held if h not in late]
        self.counters["held_timeouts"] += len(late)
        return Advice(publish=[self._release(h, {"timeout": True}) for h in late])

    def adopted_model(self, effects: list[dict[str, Any]], monitored: Monitored) -> None:
        """The augmented model is now the baseline: offsets gone, a fresh start."""
        self.adopted += effects
        self.offset, self.at_learn, self.n_learn = zero(), zero(), zero()
        self.suppressed.clear()
        self.learned_seq = None
        self.rebind(monitored)

    def rebaselined(self) -> list[HeldAlert]:
        """The operator restarted the charts' baseline: offsets and explained alarms belong
        to the old one. Returns the alarms that were held (they are withdrawn, not raised)."""
        held, self.held = self.held, []
        self.offset, self.at_learn, self.n_learn = zero(), zero(), zero()
        self.suppressed.clear()
        self.learned_seq = None
        self.rebind(self.monitored)
        return held

    # -- helpers ---------------------------------------------------------------------------

    def _band(self, p: str) -> float:
        return self.detection.min_change_alpha if p == "alpha" else \
            self.detection.min_change_gamma

    def _ewma_change(self, det: Detector, element: str, parameter: str,
                     change: float) -> float:
        """How much of ``change`` the chart's EWMA holds: the EWMA weights λ(1 − λ)ᵏ of the
        recent estimates that show it (closer to μ + change than to μ); the estimates before
        the window count as showing it when all in the window do."""
        chart = det.charts.get((element, parameter))
        lam, mu = self.detection.ewma_lambda, chart.mean
        c_old = self.offset[parameter].get(element, 0.0)
        total, w, every = 0.0, 1.0, True
        for entry in reversed(self.window):
            raw = (entry.values or {}).get(parameter, {}).get(element)
            if raw is None:
                continue
            x = raw - c_old
            if abs(x - mu - change) < abs(x - mu):
                total += lam * w
            else:
                every = False
            w *= 1 - lam
        return change * (total + (w if every else 0.0))

    def _explains(self, a: Alert, offset: dict[str, dict[str, float]], det: Detector,
                  spread: dict[str, dict[str, float]], n: int) -> bool:
        """Is the alarm's chart back inside its limit once the new correction is applied,
        give or take 3 standard errors of the correction (at least the chart's own σ/√n: the
        scatter over a few estimates says little)?"""
        chart = det.charts.get((a.element, a.parameter))
        if a.element not in offset[a.parameter] or chart is None or chart.ewma is None:
            return False
        change = offset[a.parameter][a.element] - self.offset[a.parameter].get(a.element, 0.0)
        std = spread[a.parameter].get(a.element, 0.0)
        std = max(std if math.isfinite(std) else 0.0, (chart.sigma or 0.0) / math.sqrt(n))
        tol = min(3 * std, abs(change))
        value = chart.ewma - self._ewma_change(det, a.element, a.parameter, change)
        value -= DIRECTION[a.parameter] * tol  # towards the inside
        limit = chart.control_limit(det.cfg) if a.kind == "statistical" else \
            chart.absolute_limit(det.cfg)
        return not chart.beyond(value, limit)

    def _target(self, det: Detector, delta: dict[str, dict[str, float]],
                first: int) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
        """(c, Δ₀) for an explained window starting at ``first`` (see the module docstring)."""
        if det.learning:
            return delta, self.at_learn
        at_learn = self.at_learn
        if self.learned_seq is not None and first <= self.learned_seq and \
                not any(at_learn.values()):  # the effect was there when the charts learned
            at_learn = delta
        return combine(delta, at_learn, self.n_learn), at_learn

    def _apply(self, det: Detector, offset: dict[str, dict[str, float]],
               at_learn: dict[str, dict[str, float]]) -> None:
        """Take the correction into the charts (still learning: they start again)."""
        self.at_learn = at_learn
        if det.learning:
            for chart in det.charts.values():
                if not chart.learned:
                    chart.learning.clear()
            self.offset = offset
        else:
            self._shift(det, offset)

    def _shift(self, det: Detector, offset: dict[str, dict[str, float]]) -> None:
        """Charts continue as if the estimates that show the change had been corrected."""
        for p in PARAMETERS:
            for e in set(offset[p]) | set(self.offset[p]):
                change = offset[p].get(e, 0.0) - self.offset[p].get(e, 0.0)
                chart = det.charts.get((e, p))
                if chart is not None and chart.ewma is not None:
                    chart.ewma -= self._ewma_change(det, e, p, change)
        self.offset = offset

    def learned(self) -> None:
        """The charts just learned: remember the correction they learned with (c₀) and what a
        standing explained effect put into their baseline (Δ₀)."""
        self.n_learn = {p: dict(self.offset[p]) for p in PARAMETERS}
        self.at_learn = {p: dict(self.offset[p]) for p in PARAMETERS} \
            if self.current and self.current.get("verdict") == "explained" else zero()

    def _changed(self, body: dict[str, Any]) -> bool:
        """A new verdict, other effects or values that moved beyond their uncertainty."""
        cur = self.current
        if cur is None or cur["verdict"] != body["verdict"]:
            return True
        old = {(e["effect"], e["location"], e.get("dof")): e for e in cur["effects"]}
        new = {(e["effect"], e["location"], e.get("dof")): e for e in body["effects"]}
        if set(old) != set(new):
            return True
        for k, e in new.items():
            o = old[k]
            tol = 3 * math.hypot(e.get("std") or 0.0, o.get("std") or 0.0)
            if abs(e["value"] - o["value"]) > max(tol, 0.1 * abs(o["value"])):
                return True
        return False

    def _resolved(self, r: CheckResult) -> dict[str, Any]:
        body = {"structure": self.name, "id": self.next_id, "kind": "resolved",
                "verdict": "resolved", "previous": self.current["id"],
                "sequence": [r.sequence, r.sequence], "time": self._time(r.sequence),
                "effects": [], "publish": True,
                "note": f"misfit within noise in {self.within} checks in a row"}
        self.next_id += 1
        self.current = None
        self.offset = combine(zero(), self.at_learn, self.n_learn)  # the effect is gone
        return body

    def _time(self, sequence: int) -> str | None:
        return next((e.time for e in reversed(self.window) if e.sequence == sequence),
                    self.window[-1].time if self.window else None)

    def _release(self, h: HeldAlert, why: dict[str, Any]) -> dict[str, Any]:
        self.counters["released"] += 1
        return {**h.alert.to_dict(), "held_ms": round(1e3 * (time.monotonic() - h.since), 1),
                **why}

    def _suppress(self, h: HeldAlert, body: dict[str, Any]) -> dict[str, Any]:
        a = h.alert
        self.suppressed.add((a.element, a.parameter, a.kind))
        self.counters["suppressed"] += 1
        return {**a.to_dict(), "state": "suppressed", "explained_by": body["id"],
                "effects": effects_text(body)}

    # -- state -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {"offset": self.offset, "at_learn": self.at_learn, "n_learn": self.n_learn,
                "current": self.current,
                "adopted": self.adopted, "suppressed": sorted(self.suppressed),
                "next_id": self.next_id, "charted": self.charted,
                "last_diagnosis": self.last_diagnosis, "learned_seq": self.learned_seq}

    def _restore(self, s: dict[str, Any]) -> None:
        self.offset = {p: dict(s.get("offset", {}).get(p, {})) for p in PARAMETERS}
        self.at_learn = {p: dict(s.get("at_learn", {}).get(p, {})) for p in PARAMETERS}
        self.n_learn = {p: dict(s.get("n_learn", {}).get(p, {})) for p in PARAMETERS}
        self.current, self.adopted = s.get("current"), list(s.get("adopted", []))
        self.suppressed = {tuple(k) for k in s.get("suppressed", [])}
        self.next_id = int(s.get("next_id", 1))
        self.charted = int(s.get("charted", 0))
        self.last_diagnosis = int(s.get("last_diagnosis", 0))
        self.learned_seq = s.get("learned_seq")

    def state(self) -> dict[str, Any]:
        """For the state queryable."""
        return {"enabled": self.cfg.enabled, "current": self.current,
                "misfit": {"p_value": self.last_p, "ratio": self.last_ratio,
                           "beyond": self.beyond, "within": self.within},
                "held": len(self.held), "pending": None if self.pending is None else
                self.pending.id,
                "attributed": {p: sorted(e for e, v in self.offset[p].items()
                                         if abs(v) >= self._band(p)) for p in PARAMETERS},
                "adopted": self.adopted, "counters": dict(self.counters)}
