"""Stiffness that depends on temperature, learned from a series of estimates.

Model: every element's stiffness scales with the temperature of the estimate,
K(T) = Σₙ (1 + αₙ)(1 + κ(T − T₀))·Kₙ, so one more stiffness parameter κ (1/°C) whose
submatrix for estimate e is (T_e − T₀)·Σₙ(1 + αₙ)Kₙ (updated at the current α, a fixed point).
All estimates share α, γ and κ: their cross equations (Eq. 20, shapes expanded per estimate)
are stacked and solved together, and the misfit statistics of :mod:`shm.diagnosis.misfit` apply with
the noise of each estimate. :func:`learn_temperature` is what a monitoring service calls over its
baseline period; :meth:`TemperatureRelation.alpha_offset` is then the uniform α every element
shows at a temperature, to be subtracted before alarms.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sl
from scipy import stats

from shm.diagnosis import physics
from shm.diagnosis.locate import Suspect
from shm.diagnosis.misfit import (
    PRIOR,
    Prediction,
    exact_weights,
    predict_modes,
    prepared_baseline,
    solve,
)
from shm.diagnosis.power import POWER, temperature_power
from shm.diagnosis.report import Diagnosis, Effect, FitReport
from shm.engine.basis import Block
from shm.engine.cmcm import Baseline, Measurement, Parameters
from shm.engine.joint import JointProblem
from shm.engine.measurement import Noise, stated_noise
from shm.engine.model import COEFFICIENT, FAMILIES, Model
from shm.engine.noise import paired
from shm.engine.propagate import Misfit, noise_map, statistics
from shm.errors import ShmError
from shm.estimates import ModalEstimate

PARAMETER = "temperature-stiffness"


@dataclass(frozen=True)
class TemperatureRelation:
    """K(T) = (1 + κ(T − T₀))·K(T₀) over every element, learned from ``n`` estimates."""

    kappa: float  # 1/°C
    std: float
    t_ref: float
    n: int
    t_min: float
    t_max: float
    z2: float  # χ²₁ of κ ≠ 0 against the misfit left
    channel: str = "temperature_c"

    @property
    def significant(self) -> bool:
        return self.z2 > stats.chi2.isf(1e-3, 1)

    def factor(self, t: float) -> float:
        """Stiffness at ``t`` relative to ``t_ref``."""
        return 1.0 + self.kappa * (t - self.t_ref)

    def alpha_offset(self, t: float) -> float:
        """The α every element shows at ``t`` from temperature alone (relative to ``t_ref``)."""
        return self.factor(t) - 1.0

    def correct(self, alpha: dict[str, float], t: float) -> dict[str, float]:
        """Element α measured at ``t`` brought to ``t_ref``: (1 + α)/(1 + κ(t − t₀)) − 1."""
        return {k: (1 + v) / self.factor(t) - 1 for k, v in alpha.items()}

    def to_dict(self) -> dict[str, Any]:
        return {"kappa_per_c": self.kappa, "std": self.std, "t_ref_c": self.t_ref,
                "n_estimates": self.n, "t_range_c": [self.t_min, self.t_max],
                "z2": self.z2, "significant": self.significant, "channel": self.channel}

    def text(self) -> str:
        return (f"stiffness {self.kappa * 100:+.3f} ± {self.std * 100:.3f} %/°C around "
                f"{self.t_ref:.1f} °C from {self.n} estimates over {self.t_min:.1f}…"
                f"{self.t_max:.1f} °C (χ² {self.z2:.3g}"
                f"{', significant' if self.significant else ', not significant'})")


# ----------------------------------------------------------------------------- series fit

@dataclass(frozen=True)
class Series:
    """A series of measurements of one structure at known temperatures."""

    model: Model  # restricted to the updated families
    baseline: Baseline
    measurements: tuple[Measurement, ...]
    noises: tuple[Noise, ...]
    temperatures: np.ndarray
    t_ref: float
    families: tuple[str, ...]

    def select(self, keep: Sequence[int]) -> Series:
        keep = list(keep)
        return Series(self.model, self.baseline, tuple(self.measurements[k] for k in keep),
                      tuple(self.noises[k] for k in keep), self.temperatures[keep],
                      self.t_ref, self.families)


@dataclass(frozen=True)
class SeriesFit:
    x: np.ndarray
    params: Parameters
    misfit: Misfit
    models: tuple[Model, ...]  # per estimate (with its temperature term)
    problems: tuple[JointProblem, ...]
    with_temperature: bool

    def coefficients(self) -> tuple[dict, dict, dict]:
        return tuple(self.params.split(self.x)[c] for c in ("alpha", "beta", "gamma"))

    @property
    def kappa(self) -> float:
        return self.params.split(self.x)["alpha"].get(PARAMETER, 0.0)

    @property
    def kappa_std(self) -> float:
        k = kappa_index(self)
        return float(np.sqrt(max(self.misfit.covariance[k, k], 0.0)))


def kappa_index(f: SeriesFit) -> int:
    """κ's column among the fit's parameters."""
    return [n for _, n in f.params.entries].index(PARAMETER)


def series_of(model: Model, estimates: Sequence[ModalEstimate], baseline: Baseline,
              families: Sequence[str], channel: str = "temperature_c",
              shape_noise: float | None = None) -> Series:
    """Measurements of the modes every estimate has (paired with the first), and their noise."""
    first = Measurement.from_estimate(model, estimates[0], "estimate 1")
    meas = [first]
    keep = np.ones(first.n, bool)
    for k, e in enumerate(estimates[1:], start=2):
        m = Measurement.from_estimate(model, e, f"estimate {k}")
        lam, phi = paired(first, m)
        keep &= ~np.isnan(lam.real)
        meas.append(Measurement.of(np.where(np.isnan(lam), first.eigenvalues, lam),
                                   np.where(np.isnan(lam)[None, :], first.shapes, phi),
                                   m.dof_index))
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        raise ShmError("no mode is in every estimate of the series", "estimates")
    noises = []
    for e in estimates:
        order = paired(first, Measurement.from_estimate(model, e))[0]
        own = Measurement.from_estimate(model, e)
        cols = [int(np.argmin(np.abs(own.eigenvalues - lam))) for lam in order[idx]]
        noises.append(stated_noise(e, own, shape_noise).select(cols))
    temps = np.array([e.environment[channel] for e in estimates], float)
    return Series(model, baseline, tuple(m.select(idx) for m in meas), tuple(noises),
                  temps, float(np.mean(temps)), tuple(families))


def temperature_blocks(model: Model, alpha: dict[str, float], dt: float) -> list[Block]:
    """dt·Σₙ(1 + αₙ)Kₙ as blocks of one parameter (group 0, weight 0)."""
    names = model.stiffness.names
    out = []
    for b in model.stiffness.blocks:
        a = np.array([alpha.get(names[g], 0.0) if g >= 0 else 0.0 for g in b.group])
        factor = (b.weight + a) * dt
        out.append(Block(b.dofs, b.mats * factor[:, None, None], np.zeros(len(b.group), int),
                         np.zeros(len(b.group)), np.zeros(len(b.group))))
    return out


def fit_series(series: Series, with_temperature: bool, passes: int = 2) -> SeriesFit:
    """Shared α, γ (and κ) for every estimate of the series (stacked joint least squares)."""
    alpha: dict[str, float] = {}
    x = None
    for _ in range(passes if with_temperature else 1):
        models = tuple(physics.with_parameter(series.model, "stiffness", PARAMETER,
                                              temperature_blocks(series.model, alpha,
                                                                 t - series.t_ref))
                       if with_temperature else series.model for t in series.temperatures)
        fams = series.families
        params = Parameters.of(models[0], fams)
        problems = tuple(_problem(series.baseline, m, meas, noise, params)
                         for m, meas, noise in zip(models, series.measurements, series.noises,
                                                   strict=True))
        inv = np.array([1 / PRIOR[f] if n != PARAMETER else 0.0 for f, n in params.entries])
        x = solve(_Stacked(problems), np.zeros(len(params.entries)) if x is None else x, inv)
        alpha = params.split(x)["alpha"]
    rs, js, ns = [], [], []
    coeffs = tuple(params.split(x)[c] for c in ("alpha", "beta", "gamma"))
    for m, p, noise in zip(models, problems, series.noises, strict=True):
        r, J = p.real_residual(x)
        rs.append(r)
        js.append(J)
        ns.append(noise_map(p, m.matrices(*coeffs), p.shapes(x), noise))
    P = np.diag(inv)[inv > 0]
    N = sl.block_diag(*ns)
    mis = statistics(np.concatenate(rs + [P @ x]), np.vstack(js + [P]),
                     np.vstack([N, np.zeros((len(P), N.shape[1]))]), n_prior=len(P))
    return SeriesFit(x, params, mis, models, problems, with_temperature)


def _problem(baseline: Baseline, model: Model, meas: Measurement, noise: Noise,
             params: Parameters) -> JointProblem:
    meas = Measurement(meas.eigenvalues, meas.shapes, meas.dof_index,
                       noise.std_eigenvalue(meas.eigenvalues))
    base = Baseline(model, baseline.test_vectors, baseline.omega2, {}, baseline.base_products)
    w = exact_weights(base, meas, Parameters.of(model, ()), noise)
    return JointProblem(base, meas, params, lambda shapes: w)


class _Stacked:
    """Several estimates' problems with one coefficient vector (for
    :func:`shm.diagnosis.misfit.solve`)."""

    def __init__(self, problems: Sequence[JointProblem]):
        self.problems = problems

    def real_residual(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        parts = [p.real_residual(x) for p in self.problems]
        return np.concatenate([r for r, _ in parts]), np.vstack([j for _, j in parts])


def predict_series(f: SeriesFit, series: Series, k: int) -> list[Prediction]:
    """Estimate ``k``'s modes predicted by ``f`` at its temperature (f need not include k)."""
    t = series.temperatures[k]
    alpha, beta, gamma = f.coefficients()
    if f.with_temperature:
        base_alpha = {n: v for n, v in alpha.items() if n != PARAMETER}
        model = physics.with_parameter(series.model, "stiffness", PARAMETER,
                                       temperature_blocks(series.model, base_alpha,
                                                          t - series.t_ref))
    else:
        model = series.model
    problem = _problem(series.baseline, model, series.measurements[k], series.noises[k],
                       f.params)
    return predict_modes(model, (alpha, beta, gamma), problem, f.misfit.covariance,
                         series.measurements[k], series.noises[k])


def held_out_series(series: Series, with_temperature: bool,
                    folds: int = 6) -> list[Prediction]:
    """Each estimate's modes predicted by a fit to the others (at most ``folds`` folds)."""
    n = len(series.measurements)
    groups = np.array_split(np.arange(n), min(folds, n))
    out = []
    for g in groups:
        rest = [k for k in range(n) if k not in set(g)]
        f = fit_series(series.select(rest), with_temperature)
        for k in g:
            out.extend(predict_series(f, series, int(k)))
    return out


def relation_of(f: SeriesFit, series: Series, channel: str) -> TemperatureRelation:
    """κ with its std widened by any misfit beyond the noise (an F-like test when the noise
    level is only assumed)."""
    std = f.kappa_std * np.sqrt(max(f.misfit.ratio, 1.0))
    z2 = f.kappa**2 / std**2 if std > 0 else np.inf
    t = series.temperatures
    return TemperatureRelation(float(f.kappa), float(std), series.t_ref, len(t),
                               float(t.min()), float(t.max()), float(z2), channel)


def learn_temperature(model: Model, estimates: Sequence[ModalEstimate],
                      baseline: Baseline | None = None,
                      families: Sequence[str] = ("stiffness", "damping"),
                      channel: str = "temperature_c", n_modes: int | None = None,
                      family: str | None = None) -> TemperatureRelation:
    """The stiffness–temperature relation of ``model`` over a baseline period of estimates."""
    base_model = physics.restrict(model, families)
    first = Measurement.from_estimate(model, estimates[0])
    base = prepared_baseline(base_model, baseline, first.n, n_modes, family)
    series = series_of(base_model, estimates, base, tuple(FAMILIES), channel)
    return relation_of(fit_series(series, True), series, channel)


def coefficient_dicts(f: SeriesFit, model: Model) -> tuple[dict, dict]:
    split = f.params.split(f.x)
    own = set(model.stiffness.names)
    return ({k: v for k, v in split["alpha"].items() if k in own},
            dict(split[COEFFICIENT["damping"]]))


# ----------------------------------------------------------------------------- diagnosis

def diagnose_series(model: Model, estimates: Sequence[ModalEstimate], *,
                    baseline: Baseline | None, families: Sequence[str], significance: float,
                    n_modes: int | None, family: str | None, channel: str,
                    shape_noise: float | None, penalty: float = 2.0, power: float = POWER):
    """Is the scatter of a temperature series explained by a temperature-stiffness term?"""
    import time

    start = time.perf_counter()
    base_model = physics.restrict(model, families)
    first = Measurement.from_estimate(model, estimates[0])
    base = prepared_baseline(base_model, baseline, first.n, n_modes, family)
    series = series_of(base_model, estimates, base, tuple(FAMILIES), channel, shape_noise)
    naive, warm = fit_series(series, False), fit_series(series, True)
    relation = relation_of(warm, series, channel)
    stated = all(n.source.get("eigenvalues") == "stated" for n in series.noises)
    threshold = stats.chi2.isf(significance, 1)
    mismatch = (naive.misfit.p_value < significance) if stated else relation.z2 > threshold
    held0 = held_out_series(series, False)
    held1 = held_out_series(series, True) if mismatch else []
    h0, h1 = sum(p.z2 for p in held0), sum(p.z2 for p in held1)

    def report(f: SeriesFit, held: list[Prediction]) -> FitReport:
        fitted = [p for k in range(len(series.measurements)) for p in predict_series(f, series, k)]
        return FitReport(fitted, held, float("nan"), f.misfit.T, f.misfit.mean,
                         f.misfit.p_value)

    alpha0, gamma0 = coefficient_dicts(naive, base_model)
    out = Diagnosis(mismatch, False, "no mismatch beyond noise", [], [
        Suspect("channel", channel, relation.z2, 1.0)], report(naive, held0), None, alpha0,
        alpha0, gamma0, gamma0, noise=dict(series.noises[0].source), model=model.name,
        temperature=relation, power=temperature_power(
            naive.misfit, warm.misfit.jacobian[:, kappa_index(warm)], relation.std, stated,
            significance, series.measurements[0].n, len(estimates), power))
    out.tried.append({"candidate": f"{PARAMETER}:structure", "score": relation.z2,
                      "value": relation.kappa, "std": relation.std, "units": "1/°C",
                      "p_value": warm.misfit.p_value, "held_out_score": h1 if held1 else None})
    if mismatch:
        alpha1, gamma1 = coefficient_dicts(warm, base_model)
        out.fit_after, out.alpha_after, out.gamma_after = report(warm, held1), alpha1, gamma1
        good = relation.z2 > threshold and h1 + penalty < h0
        if good and (not stated or warm.misfit.p_value >= significance):
            out.explained, out.verdict = True, "explained"
            out.effects = [Effect(PARAMETER, "structure", None, relation.kappa, "1/°C",
                                  relation.std)]
        else:
            out.verdict = "unexplained"
            out.notes.append("a temperature-stiffness term does not explain the series")
    out.notes.append(f"series of {len(estimates)} estimates over {channel} "
                     f"{relation.t_min:.1f}…{relation.t_max:.1f}; α reported at "
                     f"{relation.t_ref:.1f} °C")
    out.seconds = time.perf_counter() - start
    return out
