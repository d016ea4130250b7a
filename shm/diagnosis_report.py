"""A :class:`~shm.diagnose.Diagnosis` as text, as one JSON-able object and as a Rerun file."""

from __future__ import annotations

import math
from typing import Any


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
        "partial": [e.to_dict() for e in d.partial], "tried": d.tried, "noise": d.noise,
        "notes": d.notes, "seconds": d.seconds,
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


def _coefficients(before: dict, after: dict, symbol: str) -> list[str]:
    keys = sorted(set(before) | set(after), key=lambda k: -abs(before.get(k, 0.0)))
    big = [k for k in keys if abs(before.get(k, 0.0)) > 0.05 or abs(after.get(k, 0.0)) > 0.05]
    if not big:
        return [f"  element {symbol}: all within ±5% before and after"]
    return [f"  element {symbol} beyond ±5%: " + ", ".join(
        f"{k} {before.get(k, 0.0):+.1%} → {after.get(k, 0.0):+.1%}" for k in big[:8])]


def text(d) -> str:
    lines = [f"diagnosis of {d.model}: {d.verdict.upper()}"]
    fb = d.fit_before
    lines.append(f"  own parameterization: misfit {fb.T / fb.expected_T:.3g}× what noise "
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
        cands = [s for s in d.location if s.kind == "candidate"][:3]
        if cands:
            lines.append("  strongest candidate terms: " + ", ".join(
                f"{s.id} (χ² {s.score:.3g})" for s in cands))
    lines += _modes_table(d.fit_before, "fit before")
    if d.fit_after is not None:
        lines += _modes_table(d.fit_after, "fit after")
        lines += _coefficients(d.alpha_before, d.alpha_after, "α (stiffness)")
    lines += [f"  note: {n}" for n in d.notes]
    lines.append(f"  ({d.seconds:.2f} s)")
    return "\n".join(lines)
