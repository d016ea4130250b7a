"""Charting estimates in which one configured mode did not pair.

The charts learn each element's α and γ from updates on all configured modes. An update on
one mode fewer reads the same state differently: another offset (leaving the fourth bending
mode out shifts the paper beam's tip by +0.04 ± 0.12 at the translations,
`benchmarks/bench_detection.py`) and more scatter. Over the baseline period every complete
estimate is therefore also updated with each mode left out in turn; the mean difference
Δₖ = α₋ₖ − α (per element and coefficient) and its scatter are learned with the charts. After
it, an estimate missing mode k is charted as α₋ₖ − Δₖ for the elements whose difference
scatters by at most ``MAX_EXTRA`` of the chart's own σ (the others are left out of that
estimate), so that a mode dropping out now and then neither blinds the charts nor moves them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

PARAMETERS = ("alpha", "gamma")
MAX_EXTRA = 1.0  # σ of a difference, in units of the chart's σ, up to which an element is kept
MIN_SAMPLES = 20  # baseline estimates behind a mode's differences before they are used
ENOUGH = 50  # baseline estimates after which a mode's differences are not learned further


@dataclass
class Running:
    """Mean and variance of a stream (Welford)."""

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0

    def add(self, x: float) -> None:
        self.n += 1
        d = x - self.mean
        self.mean += d / self.n
        self.m2 += d * (x - self.mean)

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / (self.n - 1)) if self.n > 1 else math.inf


@dataclass
class LeaveOneOut:
    """Δₖ per left-out mode k, element and coefficient: ``stats[k][parameter][element]``."""

    stats: dict[int, dict[str, dict[str, Running]]] = field(default_factory=dict)

    def learn(self, mode: int, full: Mapping[str, Mapping[str, float]],
              without: Mapping[str, Mapping[str, float]]) -> None:
        """One complete baseline estimate updated with and without ``mode``."""
        per = self.stats.setdefault(mode, {p: {} for p in PARAMETERS})
        for p in PARAMETERS:
            for e, v in without.get(p, {}).items():
                if e in full.get(p, {}) and math.isfinite(v) and math.isfinite(full[p][e]):
                    per[p].setdefault(e, Running()).add(v - full[p][e])

    def samples(self, mode: int) -> int:
        per = self.stats.get(mode)
        return min((r.n for d in per.values() for r in d.values()), default=0) if per else 0

    def ready(self, mode: int) -> bool:
        return self.samples(mode) >= MIN_SAMPLES

    def correct(self, mode: int, without: Mapping[str, Mapping[str, float]],
                sigma: Mapping[tuple[str, str], float | None]) -> dict[str, dict[str, float]]:
        """α₋ₖ − Δₖ for the elements determined well enough without ``mode`` (``sigma``: the
        charts' σ by (element, parameter)); the others are left out."""
        per = self.stats[mode]
        out: dict[str, dict[str, float]] = {p: {} for p in PARAMETERS}
        for p in PARAMETERS:
            for e, v in without.get(p, {}).items():
                r, s = per[p].get(e), sigma.get((e, p))
                if r is not None and s and r.std <= MAX_EXTRA * s:
                    out[p][e] = v - r.mean
        return out

    def usable(self, mode: int, sigma: Mapping[tuple[str, str], float | None]) -> list[str]:
        """'<element>.<parameter>' charted when ``mode`` is missing."""
        per = self.stats.get(mode, {})
        return sorted(f"{e}.{p}" for p in PARAMETERS for e, r in per.get(p, {}).items()
                      if sigma.get((e, p)) and r.std <= MAX_EXTRA * sigma[(e, p)])

    def to_dict(self) -> dict[str, Any]:
        return {str(k): {p: {e: [r.n, r.mean, r.m2] for e, r in d.items()}
                         for p, d in per.items()} for k, per in self.stats.items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> LeaveOneOut:
        out = cls()
        for k, per in (data or {}).items():
            out.stats[int(k)] = {p: {e: Running(int(v[0]), float(v[1]), float(v[2]))
                                     for e, v in d.items()} for p, d in per.items()}
        return out
