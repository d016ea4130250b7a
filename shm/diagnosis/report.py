"""The result of :func:`shm.diagnosis.search.diagnose`: :class:`Diagnosis`, as text, as one
JSON-able object and as a Rerun recording."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shm.diagnosis.locate import Suspect
from shm.diagnosis.misfit import Prediction
from shm.diagnosis.power import Power

IDENTIFIABLE = 0.05  # relative std below which a value counts as identified
DETERMINED = 0.10  # relative std up to which the data determine a value


@dataclass(frozen=True)
class Effect:
    """A named effect: where, how large (``value`` ± ``std`` in ``units``)."""

    effect: str
    location: str
    dof: str | None
    value: float
    units: str
    std: float
    element: str | None = None
    to: str | None = None
    equivalent: tuple[str, ...] = ()  # other places the data cannot tell from this one

    @property
    def identifiable(self) -> bool:
        return bool(np.isfinite(self.std) and self.std < IDENTIFIABLE * abs(self.value))

    @property
    def determined(self) -> bool:
        """The data determine the value: std ≤ :data:`DETERMINED` of it."""
        return bool(np.isfinite(self.std) and self.std <= DETERMINED * abs(self.value))

    def needs(self) -> dict[str, float] | None:
        """How much more data would determine an undetermined value: the std falls as 1/√n
        with the Fisher information, so (std / (DETERMINED·|value|))² times this data — a
        record that much longer, or that many such estimates averaged; None when determined
        (or when the std says nothing)."""
        if self.determined or not np.isfinite(self.std) or self.value == 0:
            return None
        factor = float((self.std / (DETERMINED * abs(self.value))) ** 2)
        return {"data_factor": factor, "estimates": int(np.ceil(factor))}

    def to_dict(self) -> dict[str, Any]:
        out = {"effect": self.effect, "location": self.location, "dof": self.dof,
               "value": self.value, "units": self.units, "std": self.std,
               "identifiable": self.identifiable, "determined": self.determined}
        if (need := self.needs()) is not None:
            out["needs"] = need
        out.update({k: v for k, v in (("element", self.element), ("to", self.to)) if v})
        if self.equivalent:
            out["equivalent_locations"] = list(self.equivalent)
        return out

    def text(self) -> str:
        where = self.location + (f"–{self.to}" if self.to else "")
        where += f".{self.dof}" if self.dof else ""
        where += f" (end of {self.element})" if self.element else ""
        same = f" (indistinguishable from {', '.join(self.equivalent)})" if self.equivalent \
            else ""
        power = ""
        need = self.needs()
        if need:
            power = (f" — not determined by these data (std {self.std / abs(self.value):.0%} of "
                     f"the value): about {need['data_factor']:.2g}× as much (a record that much "
                     f"longer, or {need['estimates']} such estimates averaged) would determine "
                     f"it to {DETERMINED:.0%}")
        return (f"{self.effect} at {where}: {self.value:.4g} ± {self.std:.2g} {self.units}"
                f"{same}{power}")


@dataclass(frozen=True)
class FitReport:
    """How a model reproduces the measurement: fitted and held-out modes, CMCM residual."""

    fitted: list[Prediction]
    held_out: list[Prediction]
    relative_residual: float
    T: float
    expected_T: float
    p_value: float

    @property
    def held_out_score(self) -> float:
        return float(sum(p.z2 for p in self.held_out))

    def to_dict(self) -> dict[str, Any]:
        return {"fitted": [p.to_dict() for p in self.fitted],
                "held_out": [p.to_dict() for p in self.held_out],
                "held_out_score": self.held_out_score,
                "cmcm_relative_residual": self.relative_residual, "T": self.T,
                "expected_T": self.expected_T, "misfit_ratio": self.T / self.expected_T
                if self.expected_T else None, "p_value": self.p_value}


@dataclass
class Diagnosis:
    """The answer. ``verdict``: 'no mismatch beyond noise', 'explained' or 'unexplained'."""

    mismatch: bool
    explained: bool
    verdict: str
    effects: list[Effect]
    location: list[Suspect]
    fit_before: FitReport
    fit_after: FitReport | None
    alpha_before: dict[str, float]
    alpha_after: dict[str, float]
    gamma_before: dict[str, float] = field(default_factory=dict)
    gamma_after: dict[str, float] = field(default_factory=dict)
    std_before: dict[str, dict[str, float]] = field(default_factory=dict)  # alpha, gamma: 1σ
    std_after: dict[str, dict[str, float]] = field(default_factory=dict)
    partial: list[Effect] = field(default_factory=list)  # accepted, but not enough
    tried: list[dict[str, Any]] = field(default_factory=list)
    noise: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    model: str = ""
    temperature: Any = None  # a TemperatureRelation for a series
    residual_map: dict[str, float] = field(default_factory=dict, repr=False)  # node → score
    power: Power | None = None  # the minimum detectable size of each candidate kind

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    def text(self) -> str:
        return text(self)




def _clean(v: Any) -> Any:
    """NaN/inf → None and numpy scalars → Python, recursively (for strict JSON)."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_dict(d) -> dict[str, Any]:
    out = {
        "model": d.model, "verdict": d.verdict, "mismatch": d.mismatch,
        "explained": d.explained, "effects": [e.to_dict() for e in d.effects],
        "location": [s.to_dict() for s in d.location],
        "fit_before": d.fit_before.to_dict(),
        "fit_after": d.fit_after.to_dict() if d.fit_after else None,
        "alpha_before": d.alpha_before, "alpha_after": d.alpha_after,
        "gamma_before": d.gamma_before, "gamma_after": d.gamma_after,
        "std_before": d.std_before, "std_after": d.std_after,
        "modal_force_residual": d.residual_map,
        "partial": [e.to_dict() for e in d.partial], "tried": d.tried, "noise": d.noise,
        "notes": d.notes, "seconds": d.seconds,
        "power": d.power.to_dict() if d.power is not None else None,
    }
    if d.temperature is not None:
        out["temperature"] = d.temperature.to_dict()
    return _clean(out)


def _modes_table(report, title: str) -> list[str]:
    lines = [f"  {title}: CMCM relative residual {report.relative_residual:.3g}, misfit "
             f"{report.T / report.expected_T if report.expected_T else float('nan'):.3g}× "
             f"noise (p = {report.p_value:.2g})"]
    held = {p.measured: p for p in report.held_out}
    lines.append(f"    {'mode':>4} {'f meas':>10} {'f model':>10} {'Δf':>9} {'ζ meas':>8} "
                 f"{'Δζ/ζ':>8} {'MAC':>7} | {'held-out Δf':>11} {'Δζ/ζ':>8} {'z²':>8}")
    for p in report.fitted:
        h = held.get(p.measured)
        tail = (f"{h.frequency_error:>+11.2e} {h.damping_error:>+8.2%} {h.z2:>8.3g}" if h
                else f"{'':>11} {'':>8} {'':>8}")
        lines.append(f"    {p.measured + 1:>4} {p.frequency_hz:>10.5g} "
                     f"{p.predicted_frequency_hz:>10.5g} {p.frequency_error:>+9.2e} "
                     f"{p.damping_ratio:>8.4f} {p.damping_error:>+8.2%} {p.mac:>7.4f} | "
                     + tail)
    if report.held_out:
        lines.append(f"    held-out Σz² = {report.held_out_score:.4g} "
                     f"({len(report.held_out)} modes, ≈{2 * len(report.held_out)} expected)")
    return lines


def _coefficients(before: dict, after: dict, symbol: str, std_before: dict | None = None,
                  std_after: dict | None = None) -> list[str]:
    keys = sorted(set(before) | set(after), key=lambda k: -abs(before.get(k, 0.0)))
    big = [k for k in keys if abs(before.get(k, 0.0)) > 0.05 or abs(after.get(k, 0.0)) > 0.05]
    if not big:
        return [f"  element {symbol}: all within ±5% before and after"]

    def value(v: dict, sd: dict | None, k: str) -> str:
        s = (sd or {}).get(k)
        return f"{v.get(k, 0.0):+.1%}" + ("" if s is None else f" ± {s:.1%}")

    return [f"  element {symbol} beyond ±5%: " + ", ".join(
        f"{k} {value(before, std_before, k)} → {value(after, std_after, k)}"
        for k in big[:8])]


def text(d) -> str:
    lines = [f"diagnosis of {d.model}: {d.verdict.upper()}"]
    fb = d.fit_before
    ratio = fb.T / fb.expected_T if fb.expected_T else float("nan")  # as in the table above
    lines.append(f"  own parameterization: misfit {ratio:.3g}× what noise "
                 f"explains (p = {fb.p_value:.2g}; noise from {d.noise})")
    if d.temperature is not None:
        lines.append(f"  temperature: {d.temperature.text()}")
    if d.effects:
        lines.append("  effects:")
        lines += [f"    {e.text()}" for e in d.effects]
    if d.partial:
        lines.append("  terms that reduce the misfit but do not explain it (not named):")
        lines += [f"    {e.text()}" for e in d.partial]
    if d.mismatch:
        where = [s for s in d.location if s.kind == "node"][:3]
        lines.append("  located at: " + ", ".join(
            f"{s.id} ({s.share:.0%}{', ' + s.scaling if s.scaling else ''})" for s in where))
        terms = [s for s in d.location if s.kind == "term"][:2]
        if terms:
            lines.append("  best local terms (k, c, m on a DOF or between nodes): " + ", ".join(
                f"{s.id} (removes {s.share:.0%}; {s.scaling})" if s.scaling else
                f"{s.id} (removes {s.share:.0%})" for s in terms))
        kinds = [s for s in d.location if s.kind == "kind"]
        if kinds:
            lines.append("  kind of misfit: " + ", ".join(f"{s.id} ({s.share:.0%})"
                                                          for s in kinds))
        cands = [s for s in d.location if s.kind == "candidate"][:3]
        if cands:
            lines.append("  strongest candidate terms: " + ", ".join(
                f"{s.id} (χ² {s.score:.3g})" for s in cands))
    lines += _modes_table(d.fit_before, "fit before")
    if d.fit_after is not None:
        lines += _modes_table(d.fit_after, "fit after")
        lines += _coefficients(d.alpha_before, d.alpha_after, "α (stiffness)",
                               d.std_before.get("alpha"), d.std_after.get("alpha"))
    if d.power is not None and (power := power_text(d)):
        lines.append("  power: " + power)
    lines += [f"  note: {n}" for n in d.notes]
    lines.append(f"  ({d.seconds:.2f} s)")
    return "\n".join(lines)


def power_text(d) -> str:
    """What the tests could have seen: every kind when nothing was found, else the kinds not
    named (a named kind's size is its value ± std); empty when every kind was named."""
    named = {e.effect for e in d.effects}
    if set(d.power.places) <= named:
        return ""
    return d.power.text(skip=named)


# ----------------------------------------------------------------------------- rerun

def _color(v: float) -> list[int]:
    """0 → blue, 1 → red."""
    v = float(min(max(v, 0.0), 1.0))
    return [int(255 * v), int(80 * (1 - abs(2 * v - 1))), int(255 * (1 - v)), 255]


def write_rrd(d, model, path: str, application_id: str = "shm-diagnose") -> None:
    """Measured vs predicted frequencies before/after (on a ``mode`` timeline) and the
    residual map on the structure (nodes sized and coloured by their modal force residual,
    named effects and the top suspects marked), plus the text report."""
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream(application_id, recording_id=f"diagnose-{d.model}")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    blueprint = rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(rrb.Spatial2DView(name="residual map", origin="/structure"),
                     rrb.TextDocumentView(name="report", origin="/report")),
        rrb.Vertical(rrb.TimeSeriesView(name="frequency (Hz)", origin="/frequency_hz"),
                     rrb.TimeSeriesView(name="frequency error", origin="/frequency_error"),
                     rrb.TimeSeriesView(name="damping ratio", origin="/damping_ratio"))),
        collapse_panels=True)
    rec.save(path, default_blueprint=blueprint)
    rec.log("report", rr.TextDocument(text(d)), static=True)
    for name, style in (("measured", ([40, 40, 40, 255], "measured")),
                        ("before", ([220, 60, 60, 255], "own parameterization")),
                        ("after", ([40, 160, 60, 255], "with the named effects"))):
        for group in ("frequency_hz", "frequency_error", "damping_ratio"):
            rec.log(f"{group}/{name}", rr.SeriesPoints(colors=[style[0]], names=[style[1]],
                                                      marker_sizes=[4.0]), static=True)
    reports = {"before": d.fit_before, "after": d.fit_after}
    for p in d.fit_before.fitted:
        rec.set_time("mode", sequence=p.measured + 1)
        rec.log("frequency_hz/measured", rr.Scalars(p.frequency_hz))
        rec.log("damping_ratio/measured", rr.Scalars(p.damping_ratio))
    for name, rep in reports.items():
        if rep is None:
            continue
        for p in rep.fitted:
            rec.set_time("mode", sequence=p.measured + 1)
            rec.log(f"frequency_hz/{name}", rr.Scalars(p.predicted_frequency_hz))
            rec.log(f"frequency_error/{name}", rr.Scalars(p.frequency_error))
            rec.log(f"damping_ratio/{name}", rr.Scalars(p.predicted_damping_ratio))
    nodes = list(model.nodes)
    xy = np.array([model.nodes[n] for n in nodes], float)
    strips = [[model.nodes[a] for a in e.nodes] for e in model.elements.values()
              if len(e.nodes) == 2]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    span = float(max(np.ptp(xy, axis=0).max(), 1e-9))
    pad = 0.15 * span
    rec.log("structure/frame", rr.Boxes2D(mins=[lo - pad], sizes=[hi - lo + 2 * pad],
                                          colors=[[60, 60, 60, 255]]), static=True)
    rec.log("structure/elements", rr.LineStrips2D(strips, colors=[[150, 150, 150, 255]],
                                                  radii=0.004 * span), static=True)
    score = np.array([d.residual_map.get(n, 0.0) for n in nodes])
    rel = np.sqrt(score / score.max()) if score.max() > 0 else score
    rec.log("structure/residual", rr.Points2D(
        xy, radii=0.01 * span + 0.04 * span * rel, colors=[_color(v) for v in rel],
        labels=[f"{n}: {s:.3g}" for n, s in zip(nodes, score, strict=True)]), static=True)
    suspects = [s.id for s in d.location if s.kind == "node" and s.id in model.nodes][:3]
    if suspects:
        rec.log("structure/suspects", rr.Points2D(
            [model.nodes[n] for n in suspects], radii=0.06 * span,
            colors=[[255, 200, 0, 90]], labels=[f"suspect {k + 1}: {n}"
                                                 for k, n in enumerate(suspects)]),
            static=True)
    named = [(e, n) for e in d.effects for n in (e.location, e.to) if n in model.nodes]
    if named:
        rec.log("structure/effects", rr.Points2D(
            [model.nodes[n] for _, n in named], radii=0.03 * span,
            colors=[[40, 160, 60, 255]], labels=[e.text() for e, _ in named]), static=True)
    rec.flush()
