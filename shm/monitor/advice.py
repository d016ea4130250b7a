"""What the advisor hands over and records: the estimates it keeps, the alarms it holds, the
decisions of one round (:class:`Advice`) and the advisory body published on
``<prefix>/<structure>/advisories``::

    {"structure", "id", "kind": "advisory"|"diagnosis"|"resolved", "trigger":
     "misfit"|"alarm"|"commissioning"|"periodic", "time", "sequence": [first, last],
     "estimates", "verdict", "mismatch", "explained",
     "effects": [{"effect", "location", "dof", "value", "units", "std", ...}],
     "location": [ranked suspects], "fit_before", "fit_after": {"cmcm_relative_residual",
     "misfit_ratio", "p_value", "held_out_score", "modes": [...]},
     "attributed": {"alpha": {e: {"before", "after", "service_change"}}, "gamma": {...}},
     "suppressed_alarms", "released_alarms", "adopted", "diagnosis_seconds",
     "latency_estimates", "notes"}
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from shm.diagnosis.report import Diagnosis
from shm.diagnosis.report import _clean as clean
from shm.estimates import ModalEstimate, format_time
from shm.monitor.checks import DiagnosisResult
from shm.monitor.detect import Alert
from shm.monitor.stages import Monitored

PARAMETERS = ("alpha", "gamma")


@dataclass(frozen=True)
class Entry:
    """A charted estimate the diagnosis may use: paired modes only, at T_ref; and the
    coefficients it gave the charts (temperature-compensated, before the advisor's correction;
    None while the compensator holds it)."""

    sequence: int
    time: str
    estimate: ModalEstimate
    values: dict[str, dict[str, float]] | None = None
    fit: tuple[float, float] | None = None  # the update's own fit test: (p-value, χ²/ν)


@dataclass
class HeldAlert:
    alert: Alert
    since: float  # time.monotonic() when held


@dataclass
class Advice:
    """What applying a worker's result decided: alerts to publish now, alerts suppressed,
    advisory rows to record (``publish`` set on the ones to put on the advisories key), and an
    augmented model to adopt."""

    publish: list[dict[str, Any]] = field(default_factory=list)
    suppressed: list[dict[str, Any]] = field(default_factory=list)
    advisories: list[dict[str, Any]] = field(default_factory=list)
    adopt: list[dict[str, Any]] | None = None
    augmented: Monitored | None = None

    def extend(self, other: Advice) -> None:
        self.publish += other.publish
        self.suppressed += other.suppressed
        self.advisories += other.advisories
        if other.adopt:
            self.adopt, self.augmented = other.adopt, other.augmented

    def __bool__(self) -> bool:
        return bool(self.publish or self.suppressed or self.advisories or self.adopt)


def zero() -> dict[str, dict[str, float]]:
    return {p: {} for p in PARAMETERS}


def advisory_body(structure: str, r: DiagnosisResult, d: Diagnosis | None,
                  attributed: dict[str, dict[str, float]], suppressed: list[HeldAlert],
                  kind: str, charted: int) -> dict[str, Any]:
    """The advisory as recorded and published (see the module docstring)."""
    job = r.job
    seqs = job.sequences
    body: dict[str, Any] = {
        "structure": structure, "id": job.id, "kind": kind, "trigger": job.trigger,
        "time": format_time(job.estimates[-1].time), "sequence": [min(seqs), max(seqs)],
        "estimates": len(seqs), "verdict": "failed" if d is None else d.verdict,
        "mismatch": bool(d and d.mismatch), "explained": bool(d and d.explained),
        "effects": [] if d is None else [e.to_dict() for e in d.effects],
        "location": [] if d is None else [s.to_dict() for s in d.location[:15]],
        "fit_before": None if d is None else fit_summary(d.fit_before),
        "fit_after": None if d is None or d.fit_after is None else fit_summary(d.fit_after),
        "attributed": {p: {e: {"before": (d.alpha_before if p == "alpha" else
                                          d.gamma_before).get(e),
                               "after": (d.alpha_after if p == "alpha" else
                                         d.gamma_after).get(e),
                               "service_change": v}
                           for e, v in attributed.get(p, {}).items()} for p in PARAMETERS}
        if d is not None else {},
        "suppressed_alarms": [alert_key(h.alert) for h in suppressed],
        "diagnosis_seconds": round(r.seconds, 3),
        "latency_estimates": charted - job.charted,
        "notes": [r.error] if d is None else list(d.notes), "publish": False,
    }
    return clean(body)


def combine(delta: dict, at_learn: dict, n_learn: dict) -> dict[str, dict[str, float]]:
    """c = Δ − Δ₀ + c₀, per parameter and element (zeros left out)."""
    out = zero()
    for p in PARAMETERS:
        for e in set(delta[p]) | set(at_learn[p]) | set(n_learn[p]):
            v = delta[p].get(e, 0.0) - at_learn[p].get(e, 0.0) + n_learn[p].get(e, 0.0)
            if v:
                out[p][e] = v
    return out


def effects_text(body: dict[str, Any]) -> str:
    return "; ".join(f"{e['effect']} at {e['location']}" + (f".{e['dof']}" if e.get("dof")
                                                            else "") for e in body["effects"])


def alert_key(a: Alert) -> dict[str, Any]:
    return {"element": a.element, "parameter": a.parameter, "kind": a.kind,
            "sequence": a.sequence, "time": a.time}


def fit_summary(report) -> dict[str, Any]:
    return {"cmcm_relative_residual": report.relative_residual,
            "misfit_ratio": report.T / report.expected_T if report.expected_T else None,
            "p_value": report.p_value, "held_out_score": report.held_out_score,
            "modes": [{"mode": p.measured + 1, "frequency_hz": p.frequency_hz,
                       "frequency_error": p.frequency_error,
                       "damping_error": p.damping_error, "mac": p.mac}
                      for p in report.fitted]}
