"""Temperature compensation: chart only what the stiffness–temperature relation does not explain.

Over the baseline period the :class:`Compensator` holds each charted estimate's coefficients
with its ``environment.temperature_c``; when the period is full it learns one κ for the whole
structure — the slope of every element's α on T, pooled over the elements with weights
1/σₑ² (σₑ the element's scatter about its own line; the tip of a beam scatters ±0.1 and hardly
counts) — and hands the period back to the detector corrected, so the charts learn μ and σ at
T_ref. Afterwards each estimate's α is brought to T_ref,
α' = (1 + α)/(1 + κ(T − T_ref)) − 1 (the model of
:class:`shm.diagnosis.temperature.TemperatureRelation`, K(T) = (1 + κ(T − T_ref))·K). The relation
is used only when κ is significant and the period spanned ``min_range_c``; a stream whose first
estimate carries no temperature is never held.
:func:`at_reference` brings an estimate's modes to T_ref for the diagnosis.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from shm.diagnosis.report import _clean
from shm.diagnosis.temperature import TemperatureRelation
from shm.estimates import ModalEstimate
from shm.monitor.config import TemperatureConfig

Coefficients = dict[str, dict[str, float]]  # {'alpha': {e: α}, 'gamma': {e: γ}}


@dataclass
class Held:
    """One estimate of the baseline period, waiting for κ."""

    t: float | None
    coefficients: Coefficients
    time: str
    sequence: int


@dataclass
class Compensator:
    """Learns κ over the first ``needed`` charted estimates, then corrects every α."""

    cfg: TemperatureConfig
    needed: int
    mode: str = "new"  # new | learning | learned | off (the stream has no temperature)
    held: list[Held] = field(default_factory=list)
    relation: TemperatureRelation | None = None
    in_use: bool = False

    def observe(self, t: float | None, coefficients: Coefficients, time: str,
                sequence: int) -> tuple[list[Held], str | None]:
        """What the detector is to chart now (corrected), and a note when nothing is."""
        if self.mode == "new":
            self.mode = "learning" if self.cfg.compensate and t is not None else "off"
        if self.mode == "off":
            return [Held(t, coefficients, time, sequence)], None
        if self.mode == "learning":
            self.held.append(Held(t, coefficients, time, sequence))
            if len(self.held) < self.needed:
                return [], None
            self._learn()
            out, self.held = [h for h in map(self._corrected, self.held) if h is not None], []
            return out, None
        h = self._corrected(Held(t, coefficients, time, sequence))
        return ([h], None) if h is not None else \
            ([], f"not charted: no environment.{self.cfg.channel}")

    @property
    def learning(self) -> bool:
        return self.mode == "learning"

    def _corrected(self, h: Held) -> Held | None:
        if not self.in_use:
            return h
        if h.t is None:
            return None
        alpha = self.relation.correct(h.coefficients.get("alpha", {}), h.t)
        return Held(h.t, {**h.coefficients, "alpha": alpha}, h.time, h.sequence)

    def _learn(self) -> None:
        self.mode = "learned"
        self.relation = pooled_relation([h.t for h in self.held],
                                        [h.coefficients.get("alpha", {}) for h in self.held],
                                        self.cfg.channel)
        r = self.relation
        self.in_use = bool(r is not None and r.significant
                           and r.t_max - r.t_min >= self.cfg.min_range_c)

    def alpha_offset(self, t: float | None) -> float:
        """The α temperature alone puts on every element at ``t`` (0 when not in use)."""
        return self.relation.alpha_offset(t) if self.in_use and t is not None else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "in_use": self.in_use,
                "held": [[h.t, h.coefficients, h.time, h.sequence] for h in self.held],
                "relation": None if self.relation is None else {
                    "kappa": self.relation.kappa, "std": self.relation.std,
                    "t_ref": self.relation.t_ref, "n": self.relation.n,
                    "t_min": self.relation.t_min, "t_max": self.relation.t_max,
                    "z2": self.relation.z2, "channel": self.relation.channel}}

    @classmethod
    def restore(cls, cfg: TemperatureConfig, needed: int,
                data: Mapping[str, Any] | None) -> Compensator:
        out = cls(cfg, needed)
        if data:
            out.mode, out.in_use = data.get("mode", "new"), bool(data.get("in_use"))
            out.held = [Held(*h) for h in data.get("held", [])]
            rel = data.get("relation")
            out.relation = None if rel is None else TemperatureRelation(**rel)
        return out

    def state(self) -> dict[str, Any]:
        """For the state queryable."""
        out: dict[str, Any] = {"mode": self.mode, "in_use": self.in_use,
                               "channel": self.cfg.channel}
        if self.mode == "learning":
            out["learning"] = f"{len(self.held)}/{self.needed}"
        if self.relation is not None:
            out["relation"] = _clean(self.relation.to_dict())
        return out


def pooled_relation(temperatures: list[float | None], alphas: list[Mapping[str, float]],
                    channel: str = "temperature_c") -> TemperatureRelation | None:
    """One κ from every element's α against T: a common slope, element intercepts, weights
    1/σₑ² from each element's scatter about its line (two passes)."""
    rows = [(t, a) for t, a in zip(temperatures, alphas, strict=True)
            if t is not None and math.isfinite(t)]
    if len(rows) < 3:
        return None
    t = np.array([r[0] for r in rows], float)
    elements = sorted({e for _, a in rows for e in a})
    y = np.array([[a.get(e, np.nan) for e in elements] for _, a in rows], float)
    ok = np.isfinite(y)
    dt = t - t.mean()
    if not ok.any() or float(np.sum(dt**2)) == 0.0:
        return None
    y0 = np.where(ok, y, 0.0)
    counts = np.maximum(ok.sum(0), 1)
    w = np.ones(len(elements))
    kappa = 0.0
    for _ in range(2):
        yc = y0 - np.where(ok, (y0.sum(0) / counts)[None, :], 0.0)
        xc = np.where(ok, dt[:, None] - ((dt[:, None] * ok).sum(0) / counts)[None, :], 0.0)
        sxx = np.sum(w * np.sum(xc**2, 0))
        kappa = float(np.sum(w * np.sum(xc * yc, 0)) / sxx)
        resid = np.where(ok, yc - kappa * xc, 0.0)
        var = np.sum(resid**2, 0) / np.maximum(counts - 2, 1)
        w = 1.0 / np.maximum(var, 1e-12)
    std = float(1.0 / math.sqrt(sxx)) if sxx > 0 else float("inf")
    z2 = kappa**2 / std**2 if std > 0 else float("inf")
    return TemperatureRelation(kappa, std, float(t.mean()), len(t), float(t.min()),
                               float(t.max()), float(z2), channel)


def at_reference(estimate: ModalEstimate, relation: TemperatureRelation,
                 channel: str = "temperature_c") -> ModalEstimate:
    """``estimate``'s modes as at T_ref: ω² / (1 + κ(T − T_ref)) with Re λ kept (exact for
    proportionally damped modes when only K depends on T), without the temperature channel
    (so that a window at several temperatures is one state to the diagnosis)."""
    t = estimate.environment.get(channel)
    env = {k: v for k, v in estimate.environment.items() if k != channel}
    if t is None:
        return replace(estimate, environment=env)
    f = relation.factor(t)
    modes = []
    for m in estimate.modes:
        lam = m.eigenvalue
        w2 = abs(lam) ** 2 / f
        im = math.sqrt(max(w2 - lam.real**2, 1e-30))
        root = math.sqrt(f)  # f scales by 1/√(1 + κΔT), ζ = −Re λ/|λ| by √(1 + κΔT)
        sf = None if m.std_frequency_hz is None else m.std_frequency_hz / root
        sz = None if m.std_damping_ratio is None else m.std_damping_ratio * root
        modes.append(replace(m, eigenvalue=complex(lam.real, im), std_frequency_hz=sf,
                             std_damping_ratio=sz))
    return replace(estimate, modes=tuple(modes), environment=env)

