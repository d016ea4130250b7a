"""Fits of a model (its own coefficients and candidate terms) to noisy modes, and what they
predict: the diagnosis's CMCM fit with exact noise weights and a weak prior, the Jacobian of
extra terms, and predictions of held-out modes with their uncertainty. The noise statistics
themselves (T against what noise explains, the covariance) are :mod:`shm.engine.propagate`'s.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.linalg as sl
import scipy.optimize as so

from shm.engine.basis import Block
from shm.engine.cmcm import Baseline, Measurement, Parameters, prepare
from shm.engine.joint import JointProblem
from shm.engine.measurement import Noise, eigenvalue_covariance
from shm.engine.modal import Modes, model_modes, pair_modes
from shm.engine.model import FAMILIES, Model
from shm.engine.propagate import Misfit, noise_map, statistics
from shm.errors import ShmError

# ----------------------------------------------------------------------------- fitting

@dataclass(frozen=True)
class Fit:
    """Coefficients of one model fitted to one measurement, with its noise statistics.

    The residual and Jacobian are the engine's (:class:`shm.engine.joint.JointProblem`: Eq. 20 with
    unmeasured shape entries eliminated, weighted as :func:`shm.engine.cmcm.update` weights them);
    the model's own element coefficients carry a weak prior N(0, σ²) (``prior``), which keeps
    directions the modes cannot see — e.g. the tip element with only transverse DOFs measured
    — from drifting to unphysical values, while candidate coefficients are free.
    """

    model: Model
    baseline: Baseline
    families: tuple[str, ...]
    noise: Noise = field(repr=False)
    measurement: Measurement = field(repr=False)
    problem: JointProblem = field(repr=False)
    x: np.ndarray
    shapes: np.ndarray = field(repr=False)  # measured shapes, expanded to every DOF
    misfit: Misfit = field(repr=False)
    relative_residual: float  # ‖r(x)‖ / ‖r(0)‖, the CMCM relative residual

    @cached_property
    def problem_params(self) -> Parameters:
        return Parameters.of(self.model, self.families)

    @cached_property
    def split(self) -> dict[str, dict[str, float]]:
        return self.problem_params.split(self.x)

    @property
    def alpha(self) -> dict[str, float]:
        return self.split["alpha"]

    @property
    def beta(self) -> dict[str, float]:
        return self.split["beta"]

    @property
    def gamma(self) -> dict[str, float]:
        return self.split["gamma"]

    @property
    def coefficients(self) -> dict[str, float]:
        return {**self.alpha, **self.gamma, **self.beta}

    def matrices(self):
        return self.model.matrices(self.alpha, self.beta, self.gamma)

    @cached_property
    def modes(self) -> Modes:
        n = min(self.model.ndof, max(2 * self.measurement.n + 10, 20))
        return model_modes(self.model, n, self.alpha, self.beta, self.gamma)

    def std_of(self, family: str, name: str) -> float:
        return self.misfit.std(self.problem_params.entries.index((family, name)))

    @property
    def start(self) -> dict[tuple[str, str], float]:
        """{(family, name): value}, to start another fit from this one."""
        return dict(zip(self.problem_params.entries, self.x.tolist(), strict=True))


PRIOR = {"stiffness": 0.5, "damping": 1.0, "mass": 0.5}  # std of an own element coefficient


def fit(model: Model, baseline: Baseline, measurement: Measurement, noise: Noise,
        families: Sequence[str], own: Mapping[str, set[str]] | None = None,
        start: Mapping[tuple[str, str], float] | None = None) -> Fit:
    """Fit ``families`` of ``model`` with weights from ``noise`` (Levenberg–Marquardt).

    ``own``: per family, the parameters that get the weak prior (default all); ``start``:
    {(family, name): value} to start from (e.g. the previous fit), zero elsewhere.
    """
    meas = Measurement(measurement.eigenvalues, measurement.shapes, measurement.dof_index,
                       noise.std_eigenvalue(measurement.eigenvalues))
    families = tuple(f for f in families if model.family(f).n)
    params = Parameters.of(model, families)

    x0 = np.array([(start or {}).get(e, 0.0) for e in params.entries])
    w = exact_weights(baseline, meas, params, noise)
    problem = JointProblem(baseline, meas, params, lambda shapes: w)
    inv = np.array([1 / PRIOR[f] if own is None or n in own.get(f, set()) else 0.0
                    for f, n in params.entries])
    x = solve(problem, x0, inv)
    r, J = problem.real_residual(x)
    shapes = problem.shapes(x)
    split = params.split(x)
    N = noise_map(problem, model.dense_matrices(split["alpha"], split["beta"],
                                                      split["gamma"]), shapes, noise)
    prior = inv > 0
    P = np.diag(inv)[prior]
    mis = statistics(np.concatenate([r, P @ x]), np.vstack([J, P]),
                     np.vstack([N, np.zeros((len(P), N.shape[1]))]), noise.dof, len(P))
    r0 = np.linalg.norm(problem.real_residual(np.zeros_like(x))[0])
    return Fit(model, baseline, families, noise, meas, problem, x, shapes, mis,
               float(np.linalg.norm(r) / r0) if r0 else 0.0)


def exact_weights(baseline: Baseline, meas: Measurement, params: Parameters,
                  noise: Noise) -> np.ndarray:
    """1/σ of each cross equation from the full first-order noise map at the model's baseline.

    The sensitivity weighting of the notes (``../shared/notes/cmcm-with-noise.md``: shape
    noise enters as (ωᵢ² + λⱼ²)ΦᵢᵀMδφ) evaluated exactly for the stated noise of every shape
    entry and eigenvalue, so that every equation has unit variance and no few noise directions
    dominate the misfit.
    """
    unit = JointProblem(baseline, meas, params, lambda shapes: np.ones(baseline.n_test * meas.n))
    x = np.zeros(len(params.entries))
    N = noise_map(unit, baseline.model.dense_matrices(), unit.shapes(x), noise)
    n = N.shape[0] // 2
    var = (np.sum(N[:n] ** 2, axis=1) + np.sum(N[n:] ** 2, axis=1)) / 2
    return 1.0 / np.sqrt(var + 1e-12 * var.max() + 1e-300)


def solve(problem: JointProblem, x0: np.ndarray, prior: np.ndarray,
          max_nfev: int = 200) -> np.ndarray:
    """min ‖r(x)‖² + ‖diag(prior)·x‖² by Levenberg–Marquardt with the exact Jacobian."""
    cache: dict = {}
    rows = prior > 0
    P = np.diag(prior)[rows]

    def evaluate(x: np.ndarray):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            r, J = problem.real_residual(x)
            cache[key] = (np.concatenate([r, P @ x]), np.vstack([J, P]))
        return cache[key]

    sol = so.least_squares(lambda x: evaluate(x)[0], x0, jac=lambda x: evaluate(x)[1],
                           method="lm", x_scale="jac", xtol=1e-8, ftol=1e-8, gtol=1e-8,
                           max_nfev=max_nfev)
    return sol.x


def extra_jacobian(f: Fit, blocks: Sequence[Block], power: Sequence[int]) -> np.ndarray:
    """Real Jacobian columns of extra terms (one block each, ``power`` of λ: 0 K, 1 C, 2 M) at
    the fit, zero coefficient — :class:`shm.engine.joint.JointProblem`'s derivative (incl. the
    expansion of unmeasured entries) without building a model per term. Rows as the misfit's
    (prior rows zero)."""
    problem, x = f.problem, f.x
    K0, C0, M0 = problem.base
    ndof = K0.shape[0]
    X = np.stack([b.coo(np.ones(len(b.group)), ndof).toarray() for b in blocks])
    pw = np.asarray(power)
    meas = problem.measured
    u = problem.unmeasured
    phi = problem.phi
    w = problem.weights(f.shapes).reshape(phi.shape[1], meas.n)
    jac = np.zeros((phi.shape[1], meas.n, len(blocks)), complex)
    for j, lam in enumerate(meas.eigenvalues):
        Q = K0 + lam * C0 + lam**2 * M0 + np.tensordot(x * lam ** problem.power, problem.stack, 1)
        s = f.shapes[:, j]
        scale = lam**pw
        D = np.einsum("kab,b->ak", X, s) * scale
        if len(u):
            qu = Q[:, u]
            q_, r_ = sl.qr(qu, mode="economic")
            rho = Q @ s
            E = np.einsum("kab,b->ak", X[:, u, :], rho) * scale.conj()
            rhs = qu.conj().T @ D + E
            du = -sl.solve_triangular(r_, sl.solve_triangular(r_, rhs, trans="C"))
            D = D + qu @ du
        jac[:, j] = w[:, j, None] * (phi.T @ D)
    flat = jac.reshape(-1, len(blocks))
    out = np.vstack([flat.real, flat.imag])
    return np.vstack([out, np.zeros((len(f.misfit.residual) - len(out), len(blocks)))])


def weights_problem(f: Fit, model: Model) -> JointProblem:
    """``f``'s residual problem for ``model`` (same DOFs, e.g. with extra parameters)."""
    b = f.baseline
    base = Baseline(model, b.test_vectors, b.omega2, {}, b.base_products)
    return JointProblem(base, f.measurement, Parameters.of(model, FAMILIES), f.problem.weights)


# ----------------------------------------------------------------------------- prediction

@dataclass(frozen=True)
class Prediction:
    """A predicted mode beside the measured one, with the prediction's uncertainty."""

    measured: int
    frequency_hz: float
    predicted_frequency_hz: float
    damping_ratio: float
    predicted_damping_ratio: float
    mac: float
    z2: float  # Mahalanobis² of (Re, Im) Δλ under measurement + prediction covariance
    spread: float = 0.0  # log det(measurement + prediction cov) / det(measurement cov)

    @property
    def deviance(self) -> float:
        """z² + log-det spread: the predictive deviance (a vague prediction is not a good one)."""
        return self.z2 + self.spread

    @property
    def frequency_error(self) -> float:
        return (self.predicted_frequency_hz - self.frequency_hz) / self.frequency_hz

    @property
    def damping_error(self) -> float:
        z = self.damping_ratio
        return (self.predicted_damping_ratio - z) / z if z else self.predicted_damping_ratio

    def to_dict(self) -> dict[str, float]:
        return {"mode": self.measured + 1, "frequency_hz": self.frequency_hz,
                "predicted_frequency_hz": self.predicted_frequency_hz,
                "frequency_error": self.frequency_error, "damping_ratio": self.damping_ratio,
                "predicted_damping_ratio": self.predicted_damping_ratio,
                "damping_error": self.damping_error, "mac": self.mac, "z2": self.z2,
                "deviance": self.deviance}


def predict(f: Fit, measurement: Measurement, noise: Noise,
            modes: Sequence[int] | None = None) -> list[Prediction]:
    """The fitted model's modes paired with measured ``modes`` (default all of them)."""
    return predict_modes(f.model, (f.alpha, f.beta, f.gamma), f.problem, f.misfit.covariance,
                         measurement, noise, modes)


def predict_modes(model: Model, coefficients, problem: JointProblem, covariance: np.ndarray,
                  measurement: Measurement, noise: Noise,
                  modes: Sequence[int] | None = None) -> list[Prediction]:
    """Modes of ``model`` with ``coefficients`` (α, β, γ) paired with measured ``modes``.

    The prediction's covariance comes from the coefficients' (``problem`` gives ∂X/∂x):
    ∂λ/∂xₖ = −φᵀ(λ^p Xₖ)φ / φᵀ(C' + 2λM')φ for the symmetric quadratic eigenproblem.
    """
    alpha, beta, gamma = coefficients
    modes = list(range(measurement.n)) if modes is None else list(modes)
    n = min(model.ndof, max(2 * measurement.n + 10, 20))
    sub = measurement.select(modes)
    try:
        pm = model_modes(model, n, alpha, beta, gamma)
    except (np.linalg.LinAlgError, ValueError):  # an unphysical fit (e.g. M' not definite)
        return [Prediction(m, abs(lm) / 2 / np.pi, np.nan, -lm.real / abs(lm), np.nan, 0.0,
                           np.inf) for m, lm in zip(modes, sub.eigenvalues, strict=True)]
    dofs = [model.dofs[i] for i in measurement.dof_index]
    pairing = pair_modes(sub.eigenvalues, sub.shapes, pm, dofs, mac_min=0.0,
                         max_frequency_error=np.inf)
    _, C, M = (a.toarray() for a in model.matrices(alpha, beta, gamma))
    meas_cov = eigenvalue_covariance(sub.eigenvalues, noise.select(modes))
    out = []
    for jj, a, mc in zip(pairing.measured, pairing.analytical, pairing.mac, strict=True):
        lam, phi = pm.eigenvalues[a], pm.shapes[:, a]
        lm = sub.eigenvalues[jj]
        g = -np.einsum("a,kab,b->k", phi, problem.stack, phi) * lam ** problem.power
        g = g / (phi @ ((C + 2 * lam * M) @ phi))
        gr = np.stack([g.real, g.imag])
        cov = gr @ covariance @ gr.T + meas_cov[jj]
        d = np.array([lam.real - lm.real, lam.imag - lm.imag])
        cov = cov + (1e-12 * np.trace(cov) + 1e-300) * np.eye(2)
        finite = bool(np.all(np.isfinite(cov)))
        z2 = float(d @ np.linalg.lstsq(cov, d, rcond=None)[0]) if finite else np.inf
        base = meas_cov[jj] + (1e-12 * np.trace(meas_cov[jj]) + 1e-300) * np.eye(2)
        spread = float(np.linalg.slogdet(cov)[1] - np.linalg.slogdet(base)[1]) if finite \
            else np.inf
        out.append(Prediction(modes[jj], abs(lm) / 2 / np.pi, abs(lam) / 2 / np.pi,
                              -lm.real / abs(lm), -lam.real / abs(lam), float(mc), z2, spread))
    return out


def held_out(f: Fit, measurement: Measurement, noise: Noise,
             own: Mapping[str, set[str]] | None = None) -> list[Prediction]:
    """Leave-one-mode-out: each measured mode predicted by a fit to the others (≥ 3 modes)."""
    if measurement.n < 3:
        return []
    out = []
    for h in range(measurement.n):
        rest = [j for j in range(measurement.n) if j != h]
        sub = fit(f.model, f.baseline, measurement.select(rest), noise.select(rest),
                  f.families, own, f.start)
        out.extend(predict(sub, measurement, noise, [h]))
    return out


def prepared_baseline(model: Model, given: Baseline | None, n_measured: int,
                      n_modes: int | None,
                      family: str | None) -> Baseline:
    """The CMCM baseline of ``model``: the caller's test vectors when ``given``, else ``n_modes``
    (default ``max(10, 3 × measured)``) of ``family``."""
    if given is not None:
        if given.model.ndof != model.ndof:
            raise ShmError("the baseline was prepared for a different model", model.source)
        return prepare(model, test_vectors=given.test_vectors)
    n = n_modes or min(model.ndof, max(10, 3 * n_measured))
    return prepare(model, n_modes=n, family=family)
