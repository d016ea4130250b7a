"""Damage detection: one EWMA control chart per element coefficient, with alarm lifecycles.

Each element's α (stiffness correction) and γ (damping correction) is charted. The first
``baseline_estimates`` usable estimates learn the chart's mean μ and scatter σ (floored by
``min_sigma_*``); afterwards the EWMA z ← λx + (1−λ)z (started at μ) is compared with

- the **control limit** μ − w for α (a drop), μ + w for γ (a rise), w = max(L·σ·√(λ/(2−λ)),
  ``min_change_*``): beyond it for ``persistence`` consecutive estimates raises a *statistical*
  alarm (severity ``warning``). The dead band ``min_change_*`` keeps changes too small to matter
  from alarming: a damaged element makes the estimates of its neighbours scatter more than in
  the baseline period (measured: ×2–4 for γ next to a 25 % stiffness loss), which a limit of
  L·σ alone would flag;
- the **absolute limit** ``alpha_min`` / ``gamma_max``: beyond it *and* beyond the control limit
  for ``persistence`` estimates raises an *absolute* alarm (severity ``critical``), so that a
  poorly determined element cannot raise one on noise alone.

Each estimate comes with its own std s (the update's): an estimate with fewer modes or DOFs
determines a coefficient less well than the estimates the chart learned on. Its point enters
the EWMA with the gain λ·w, w = σ² / (σ² + max(s² − s₀², 0)) (s₀ the median std of the
learning period, σ² the chart's scatter, which holds s₀²): the weight of a measurement of known
extra variance, as in a Kalman filter's update. The EWMA's variance, λ·w·σ²/(2 − λ·w) at a
steady w, never exceeds the λσ²/(2 − λ) the limit is drawn for, so the false-alarm rate stays
at most the configured one when precise and imprecise estimates mix. A point with w below
``MIN_WEIGHT`` (s ≳ 5σ) is not determined by its estimate: it is skipped on that chart only.

An alarm is cleared after ``clear_after`` consecutive estimates back inside its limit. The EWMA
of a step of size δ·σ reaches the limit in about log(1 − L√(λ/(2−λ))/δ)/log(1 − λ) estimates;
with the defaults (λ = 0.25, L = 6) a 6σ step is flagged within 4 + persistence − 1 estimates.
The state is plain data (``to_dict``/``from_dict``) so that the store can persist it atomically
with every estimate.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from shm.monitor.config import DetectionConfig

PARAMETERS = ("alpha", "gamma")
DIRECTION = {"alpha": -1.0, "gamma": +1.0}  # the harmful direction of each coefficient
KINDS = {"statistical": "warning", "absolute": "critical"}
MIN_WEIGHT = 0.04  # below: the estimate does not determine the coefficient (s ≳ 5σ): skipped


@dataclass(frozen=True)
class Alert:
    """A change of alarm state, as published on ``<prefix>/<structure>/alerts``."""

    structure: str
    element: str
    parameter: str
    kind: str  # statistical | absolute
    severity: str  # warning | critical
    state: str  # raised | cleared
    value: float  # the EWMA of the coefficient when the state changed
    estimate: float  # the coefficient estimated from this estimate
    threshold: float
    baseline_mean: float
    time: str
    sequence: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Alarm:
    """One limit of one chart: how long it has been beyond or inside, and whether raised."""

    active: bool = False
    beyond: int = 0
    inside: int = 0
    since: str | None = None

    def step(self, breached: bool, persistence: int, clear_after: int) -> str | None:
        """Advance by one estimate; 'raised' or 'cleared' when the state changes."""
        if breached:
            self.beyond, self.inside = self.beyond + 1, 0
            if not self.active and self.beyond >= persistence:
                self.active = True
                return "raised"
        else:
            self.beyond, self.inside = 0, self.inside + 1
            if self.active and self.inside >= clear_after:
                self.active = False
                return "cleared"
        return None


@dataclass
class Chart:
    """The EWMA chart of one coefficient of one element."""

    element: str
    parameter: str
    learning: list[float] = field(default_factory=list)
    mean: float | None = None
    sigma: float | None = None
    ewma: float | None = None
    last: float | None = None
    n: int = 0
    alarms: dict[str, Alarm] = field(default_factory=lambda: {k: Alarm() for k in KINDS})
    stds: list[float] = field(default_factory=list)  # the learning estimates' own std
    reference_std: float | None = None  # s₀: their median
    skipped: int = 0  # estimates that did not determine this coefficient

    @property
    def learned(self) -> bool:
        return self.mean is not None

    def control_limit(self, cfg: DetectionConfig) -> float | None:
        if not self.learned:
            return None
        lam = cfg.ewma_lambda
        width = cfg.control_limit * self.sigma * math.sqrt(lam / (2 - lam))
        dead = cfg.min_change_alpha if self.parameter == "alpha" else cfg.min_change_gamma
        width = max(width, dead)
        return self.mean + DIRECTION[self.parameter] * width

    def absolute_limit(self, cfg: DetectionConfig) -> float | None:
        lim = cfg.limits_for(self.element)
        return lim.alpha_min if self.parameter == "alpha" else lim.gamma_max

    def beyond(self, value: float, limit: float | None) -> bool:
        return limit is not None and DIRECTION[self.parameter] * (value - limit) > 0

    def weight(self, std: float | None) -> float:
        """w of a point of std ``std`` (module docstring); 1 without a std to weigh."""
        if std is None or self.reference_std is None:
            return 1.0
        extra = max(std**2 - self.reference_std**2, 0.0)
        return self.sigma**2 / (self.sigma**2 + extra)

    def observe(self, x: float, cfg: DetectionConfig, std: float | None = None
                ) -> list[tuple[str, str, float]]:
        """Take one estimate (``std``: its own); the (kind, state, threshold) of every alarm
        that changed."""
        if std is not None and not math.isfinite(std):
            self.skipped += 1  # the estimate does not determine it at all
            return []
        if not self.learned:
            self.n += 1
            self.last = x
            self.learning.append(x)
            self.stds.append(math.nan if std is None else float(std))
            if len(self.learning) >= cfg.baseline_estimates:
                self._learn(cfg)
            return []
        w = self.weight(std)
        if w < MIN_WEIGHT:
            self.skipped += 1
            return []
        self.n += 1
        self.last = x
        gain = cfg.ewma_lambda * w
        self.ewma = gain * x + (1 - gain) * self.ewma
        stat, absolute = self.control_limit(cfg), self.absolute_limit(cfg)
        stat_breach = self.beyond(self.ewma, stat)
        checks = {"statistical": (stat_breach, stat),
                  "absolute": (stat_breach and self.beyond(self.ewma, absolute), absolute)}
        changes = []
        for kind, (breached, limit) in checks.items():
            if limit is None:
                continue
            change = self.alarms[kind].step(breached, cfg.persistence, cfg.clear_after)
            if change:
                changes.append((kind, change, limit))
        return changes

    def _learn(self, cfg: DetectionConfig) -> None:
        values = self.learning
        mean = sum(values) / len(values)
        var = sum((v - mean) ** 2 for v in values) / (len(values) - 1)
        floor = cfg.min_sigma_alpha if self.parameter == "alpha" else cfg.min_sigma_gamma
        self.mean, self.sigma = mean, max(math.sqrt(var), floor)
        self.ewma, self.learning = mean, []
        stated = sorted(v for v in self.stds if math.isfinite(v))
        self.reference_std = stated[len(stated) // 2] if stated else None
        self.stds = []

    def state(self, cfg: DetectionConfig) -> dict[str, Any]:
        """What the state queryable answers for this chart."""
        return {
            "last": self.last, "ewma": self.ewma, "mean": self.mean, "sigma": self.sigma,
            "control_limit": self.control_limit(cfg), "absolute_limit": self.absolute_limit(cfg),
            "estimates": self.n, "skipped": self.skipped, "reference_std": self.reference_std,
            "learning": None if self.learned else f"{len(self.learning)}/"
                                                   f"{cfg.baseline_estimates}",
            "alarms": {k: {"active": a.active, "severity": KINDS[k], "since": a.since}
                       for k, a in self.alarms.items()},
        }

    def to_dict(self) -> dict[str, Any]:
        return {"element": self.element, "parameter": self.parameter,
                "learning": list(self.learning), "mean": self.mean, "sigma": self.sigma,
                "ewma": self.ewma, "last": self.last, "n": self.n, "stds": list(self.stds),
                "reference_std": self.reference_std, "skipped": self.skipped,
                "alarms": {k: {"active": a.active, "beyond": a.beyond, "inside": a.inside,
                               "since": a.since} for k, a in self.alarms.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Chart:
        d = dict(d)
        d["alarms"] = {k: Alarm(**a) for k, a in d.get("alarms", {}).items()}
        for k in KINDS:
            d["alarms"].setdefault(k, Alarm())
        return cls(**d)


@dataclass
class Detector:
    """All charts of one structure."""

    structure: str
    elements: tuple[str, ...]
    cfg: DetectionConfig
    charts: dict[tuple[str, str], Chart] = field(default_factory=dict)
    used: int = 0
    extra: dict[str, Any] = field(default_factory=dict)  # state of the stages around it

    def __post_init__(self) -> None:
        for e in self.elements:
            for p in PARAMETERS:
                self.charts.setdefault((e, p), Chart(e, p))

    @property
    def learning(self) -> bool:
        return any(not c.learned for c in self.charts.values())

    def observe(self, coefficients: Mapping[str, Mapping[str, Any]], time: str,
                sequence: int) -> list[Alert]:
        """Feed one usable estimate's {'alpha': {e: α}, 'gamma': {e: γ}} (and its own std
        under 'std': {'alpha': {e: σ}, …}, when it states them); the alerts."""
        self.used += 1
        alerts = []
        stds = coefficients.get("std") or {}
        for (e, p), chart in self.charts.items():
            value = coefficients.get(p, {}).get(e)
            if value is None or not math.isfinite(value):
                continue
            std = stds.get(p, {}).get(e)
            for kind, state, limit in chart.observe(float(value), self.cfg,
                                                    None if std is None else float(std)):
                chart.alarms[kind].since = time if state == "raised" else None
                alerts.append(self._alert(chart, kind, state, limit, time, sequence))
        return alerts

    def clear_all(self, time: str, sequence: int) -> list[Alert]:
        """A ``cleared`` alert for every raised alarm, whose charts are about to restart (a
        rebaseline, an adopted model): no raised alarm is left without its end."""
        return [self._alert(c, k, "cleared", c.control_limit(self.cfg) if k == "statistical"
                            else c.absolute_limit(self.cfg), time, sequence)
                for c in self.charts.values() for k, a in c.alarms.items() if a.active]

    def _alert(self, chart: Chart, kind: str, state: str, limit: float | None, time: str,
               sequence: int) -> Alert:
        return Alert(self.structure, chart.element, chart.parameter, kind, KINDS[kind], state,
                     float(chart.ewma), float(chart.last), float(limit), float(chart.mean),
                     time, sequence)

    def chart_values(self) -> dict[str, dict[str, list[float | None]]]:
        """Per element and coefficient: [last, ewma, control limit, absolute limit]."""
        out: dict[str, dict[str, list[float | None]]] = {}
        for (e, p), c in self.charts.items():
            out.setdefault(e, {})[p] = [c.last, c.ewma, c.control_limit(self.cfg),
                                        c.absolute_limit(self.cfg)]
        return out

    def active(self) -> list[tuple[str, str, str]]:
        """(element, parameter, kind) of every raised alarm."""
        return [(e, p, k) for (e, p), c in self.charts.items()
                for k, a in c.alarms.items() if a.active]

    def state(self) -> dict[str, Any]:
        out: dict[str, Any] = {e: {} for e in self.elements}
        for (e, p), c in self.charts.items():
            out[e][p] = c.state(self.cfg)
        return out

    def to_dict(self) -> dict[str, Any]:
        out = {"used": self.used, "charts": [c.to_dict() for c in self.charts.values()]}
        if self.extra:
            out["extra"] = self.extra
        return out

    @classmethod
    def restore(cls, structure: str, elements: Iterable[str], cfg: DetectionConfig,
                data: Mapping[str, Any] | None) -> Detector:
        """A detector continuing from ``data`` (charts of unknown elements are dropped)."""
        det = cls(structure, tuple(elements), cfg)
        if data:
            det.used = int(data.get("used", 0))
            det.extra = dict(data.get("extra", {}))
            for d in data.get("charts", []):
                key = (d["element"], d["parameter"])
                if key in det.charts:
                    det.charts[key] = Chart.from_dict(d)
        return det
