"""What a diagnosis could have seen: the smallest size of each candidate effect, at each place,
that its detection test would flag with a stated probability (the test's power).

The detection test (:func:`shm.diagnosis.search.beyond_noise`) compares the weighted CMCM misfit
T = ‖r‖² of the model's own fit with its noise distribution. To first order, after the fit of
the own parameters (projector H onto the columns of their Jacobian J_p, prior rows included),

    r = (I − H)(Nξ + θ J_c) = Rξ + θu,    ξ ~ N(0, I),

with N the noise map (Σ_r = NNᵀ), J_c the candidate term's Jacobian column (per unit of its
coefficient θ), R = (I − H)N and u = (I − H)J_c — the own parameters profiled out, as the
screen of :mod:`shm.diagnosis.search` does. So T = ‖Rξ + θu‖² is a noncentral quadratic form
in normal variables with cumulants (for Q = ξᵀAξ + 2aᵀξ + c, A = RᵀR, a = θRᵀu)

    κ₁ = tr G + θ²uᵀu,   κ₂ = 2 tr G² + 4θ²uᵀGu,   κ₃ = 8 tr G³ + 24θ²uᵀG²u,   G = RRᵀ,

and the same Pearson three-cumulant χ² that gives the test's p-value
(:func:`shm.engine.propagate.tail_probability`) gives its power P(T > t_α) at the critical
value t_α of the null (θ = 0). The minimum detectable size is the θ whose power is the stated
one (monotone in θ², found by a root finder). For reference each place also carries σ_c, the
std of the term were it fitted alone — its score test's, ‖Nᵀu‖/uᵀu — whose one-degree-of-freedom
minimum detectable size would be (z₁₋α/₂ + z_power)·σ_c; the omnibus T test, which does not
know the term's direction, needs more.

The diagnosis also flags a mismatch when held-out modes are predicted worse than noise allows
(Σz² over the modes against χ²(2·modes) at a stricter level): a term θ moves each held-out
prediction error by θgₕ (:func:`held_out_gain`, linearized), so Σz² is a noncentral χ² (F
with an estimated noise level) of noncentrality θ²ΣₕgₕᵀCₕ⁻¹gₕ (:func:`held_out_detectable`).
A damping term the element damping absorbs at the fitted modes shows mostly there. The size
stated at a place is the smaller of the two tests' — the diagnosis flags when either does, so
its power there is at least the stated one.

A released DOF (a support's fixed DOF, an element end's rotation) is screened in its condensed
form θ = 1/(k_rr + k): what shows is a spring *softer* than 1/θ − k_rr. Limits: first order (a
size that changes the modes by much more than their noise is not linear in θ, but such sizes
are detected anyway), and the noise is the one the measurement states at the data in hand —
noise stated relative to a value (a damping ratio's std as a share of it) grows with the
effect, so at the stated size the share detected falls a little below the stated power.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize, stats

from shm.diagnosis import physics
from shm.diagnosis.misfit import Fit, extra_jacobian
from shm.engine.basis import Block
from shm.engine.measurement import eigenvalue_covariance
from shm.engine.modal import pair_modes
from shm.engine.model import Model
from shm.engine.propagate import Misfit, gram_cumulants, statistics, tail_probability

POWER = 0.9  # the probability of detection the sizes are stated at
LAMBDA_POWER = {"stiffness": 0, "damping": 1, "mass": 2}  # the power of λ of each family


def candidate_blocks(model: Model, f: Fit, candidates: Sequence[physics.Candidate]
                     ) -> tuple[list[Block], list[int], np.ndarray]:
    """Each candidate's term as blocks (a release in its condensed form at the fit's α), the
    power of λ of each block and the candidate each belongs to."""
    blocks, powers, owner = [], [], []
    for k, c in enumerate(candidates):
        bs = (physics.condensed_block(model, c.release, f.alpha)[0],) \
            if c.release is not None else c.blocks
        blocks += bs
        powers += [LAMBDA_POWER[c.family]] * len(bs)
        owner += [k] * len(bs)
    return blocks, powers, np.array(owner, int)


def candidate_columns(model: Model, f: Fit, candidates: Sequence[physics.Candidate]
                      ) -> np.ndarray:
    """Jacobian columns (rows as the misfit's) of each candidate's term at fit ``f``, per unit of
    its coefficient."""
    blocks, powers, owner = candidate_blocks(model, f, candidates)
    jac = extra_jacobian(f, blocks, powers)
    cols = np.zeros((jac.shape[0], len(candidates)))
    np.add.at(cols.T, owner, jac.T)
    return cols


def block_forms(blocks: Sequence[Block], owner: np.ndarray, n: int, phi: np.ndarray
                ) -> np.ndarray:
    """φᵀXₖφ of each of ``n`` terms given as blocks (block i belongs to term ``owner[i]``),
    without assembling them (a fixed DOF, index −1, reads φ = 0)."""
    ext = np.append(phi, 0.0)
    out = np.zeros(n, complex)
    for b, k in zip(blocks, owner, strict=True):
        p = ext[b.dofs]
        out[k] += np.einsum("ra,rab,rb->", p, b.mats, p)
    return out


def eigenvalue_slopes(f: Fit, forms: Callable[[np.ndarray], np.ndarray], powers: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(Re, Im) ∂λⱼ/∂x, (Nⱼ, 2, k), of each measured mode j's partner in the fitted model for
    terms λ^p·Xₖ (``forms``: φ ↦ φᵀXₖφ per term; ``powers``: p per term): −λ^p φᵀXₖφ /
    φᵀ(C' + 2λM')φ, the sensitivity of the symmetric quadratic eigenproblem (as
    :func:`shm.diagnosis.misfit.predict_modes`). Also the measured modes paired (index)."""
    meas = f.measurement
    dofs = [f.model.dofs[i] for i in meas.dof_index]
    pm = f.modes
    pairing = pair_modes(meas.eigenvalues, meas.shapes, pm, dofs, mac_min=0.0,
                         max_frequency_error=np.inf)
    _, C, M = f.matrices()
    out = np.zeros((meas.n, 2, len(powers)))
    for j, a in zip(pairing.measured, pairing.analytical, strict=True):
        lam, phi = pm.eigenvalues[a], pm.shapes[:, a]
        g = -forms(phi) * lam ** np.asarray(powers) / (phi @ (C @ phi + 2 * lam * (M @ phi)))
        out[j] = np.stack([g.real, g.imag])
    return out, np.asarray(pairing.measured, int)


def held_out_gain(model: Model, f: Fit, candidates: Sequence[physics.Candidate],
                  cols: np.ndarray) -> np.ndarray:
    """Per candidate, the noncentrality per θ² of the held-out test's Σz²: Σₕ gₕᵀCₕ⁻¹gₕ.

    Mode h is predicted by the fit to the other modes; a term θ moves the measured λₕ by θsₕ and
    the other modes' fit by Δx = θ·J₋ₕ⁺c₋ₕ (their rows of the own Jacobian and of the term's
    column, linearized at the full fit: each equation's weight depends on its own mode only), so
    the prediction error moves by θgₕ, gₕ = (∂λₕ/∂x)·J₋ₕ⁺c₋ₕ − sₕ; Cₕ is the prediction's
    covariance (the fit's, propagated) plus the measurement's, as
    :func:`shm.diagnosis.misfit.predict_modes` weighs z².
    """
    mis, meas = f.misfit, f.measurement
    ni, nj = f.problem.phi.shape[1], meas.n
    blocks, _, owner = candidate_blocks(model, f, candidates)
    stack = f.problem.stack
    own, paired = eigenvalue_slopes(f, lambda phi: np.einsum("a,kab,b->k", phi, stack, phi),
                                    f.problem.power)
    term, _ = eigenvalue_slopes(f, lambda phi: block_forms(blocks, owner, len(candidates), phi),
                                np.array([LAMBDA_POWER[c.family] for c in candidates]))
    meas_cov = eigenvalue_covariance(meas.eigenvalues, f.noise)
    mode = np.tile(np.arange(nj), 2 * ni)  # the misfit's rows: (re|im, i, j), then prior rows
    n_prior = len(mis.residual) - len(mode)
    gain = np.zeros(len(candidates))
    for h in paired:
        rows = np.concatenate([np.flatnonzero(mode != h), len(mode) + np.arange(n_prior)])
        J = mis.jacobian[rows]
        rest = statistics(mis.residual[rows], J, mis.noise_map[rows], np.inf, n_prior)
        scale = np.linalg.norm(J, axis=0)
        scale[scale == 0] = 1.0
        dx = np.linalg.lstsq(J / scale, cols[rows], rcond=None)[0] / scale[:, None]
        g = own[h] @ dx - term[h]
        cov = own[h] @ rest.covariance @ own[h].T + meas_cov[h]
        cov = cov + (1e-12 * np.trace(cov) + 1e-300) * np.eye(2)
        gain += np.sum(g * np.linalg.solve(cov, g), axis=0)
    return gain


def held_out_detectable(gain: np.ndarray, n_held: int, significance: float, noise_dof: float,
                        power: float) -> np.ndarray:
    """|θ| the held-out test (Σz² over ``n_held`` modes against χ²(2n), or F with an estimated
    noise level, at ``significance``) flags with ``power``: noncentral χ² (F) with
    noncentrality θ²·gain."""
    df = 2 * n_held
    if np.isfinite(noise_dof):
        crit = stats.f.isf(significance, df, noise_dof)
        sf = lambda nc: stats.ncf.sf(crit, df, noise_dof, nc)  # noqa: E731
    else:
        crit = stats.chi2.isf(significance, df)
        sf = lambda nc: stats.ncx2.sf(crit, df, nc)  # noqa: E731
    hi = 1.0
    while sf(hi) < power:
        hi *= 2.0
    nc = optimize.brentq(lambda x: sf(x) - power, 0.0, hi, rtol=1e-10)
    with np.errstate(divide="ignore"):
        return np.where(gain > 0, np.sqrt(nc / np.where(gain > 0, gain, 1.0)), np.inf)


@dataclass(frozen=True)
class Detectable:
    """One candidate at one place: the size the test flags with the stated power.

    ``value``: in the effect's units — at least this (``bound`` 'above'), or for a release a
    spring at most this stiff ('below'; 0 when not even a full release would show); ``std``:
    σ_c of the term fitted alone; ``coefficient``: the minimum detectable coefficient θ.
    """

    effect: str
    place: str
    value: float
    units: str
    bound: str
    std: float
    coefficient: float
    test: str = "misfit"  # the test that flags it first: 'misfit' or 'held-out'
    misfit_coefficient: float = np.inf
    held_out_coefficient: float = np.inf

    def to_dict(self) -> dict[str, Any]:
        return {"effect": self.effect, "place": self.place, "value": self.value,
                "units": self.units, "bound": self.bound, "std": self.std,
                "coefficient": self.coefficient, "test": self.test,
                "misfit_coefficient": self.misfit_coefficient,
                "held_out_coefficient": self.held_out_coefficient}

    @property
    def seen(self) -> bool:
        """Some size of the term would show (a release: at least a full one)."""
        return bool(np.isfinite(self.value) and (self.bound == "above" or self.value > 0))

    def phrase(self) -> str:
        if not self.seen:
            return f"not seen at {self.place}"
        if self.bound == "below":
            return f"softer than {self.value:.2g} {self.units} at {self.place}"
        return f"≥ {self.value:.2g} {self.units} at {self.place}"


@dataclass
class Power:
    """Per kind of effect, the minimum detectable size at every place (best first)."""

    significance: float
    power: float
    n_modes: int
    critical_T: float  # t_α: the misfit the test flags
    held_out_significance: float | None = None  # the held-out test's level (None: not run)
    estimates: int = 1  # a temperature series: the estimates it fits together
    places: dict[str, list[Detectable]] = field(default_factory=dict)  # effect → best first

    def best(self, effect: str) -> Detectable:
        return self.places[effect][0]

    def worst(self, effect: str) -> Detectable:
        return self.places[effect][-1]

    def to_dict(self) -> dict[str, Any]:
        return {"significance": self.significance, "power": self.power,
                "n_modes": self.n_modes, "critical_T": self.critical_T,
                "held_out_significance": self.held_out_significance,
                "estimates": self.estimates,
                "kinds": {e: {"smallest": ps[0].to_dict(), "largest": ps[-1].to_dict(),
                              "places": [p.to_dict() for p in ps]}
                          for e, ps in self.places.items()}}

    def text(self, skip: Sequence[str] = ()) -> str:
        """One sentence: per kind (but ``skip``), where the data see best and worst, and how
        many places they do not see at all."""
        parts = []
        for effect, ps in self.places.items():
            if effect in skip:
                continue
            shown = [p for p in ps if p.seen]
            if not shown:
                parts.append(f"{effect} at none of {len(ps)} places")
                continue
            text = f"{effect} {shown[0].phrase()}"
            if len(shown) >= 4:  # the median place: what "at a place" usually needs
                text += f", median {shown[len(shown) // 2].phrase()}"
            if len(shown) > 1:
                text += f" (worst: {shown[-1].phrase()})"
            blind = sum(not np.isfinite(p.coefficient) for p in ps)
            stiff = len(ps) - len(shown) - blind
            if stiff:
                text += f", not even a full release at {_count(stiff, 'place')} (first order)"
            if blind:
                text += f", none at {_count(blind, 'place')} the modes do not move"
            parts.append(text)
        tests = f"misfit p < {self.significance:.2g}"
        if self.held_out_significance is not None and self.n_modes >= 3:
            tests += f" or held-out p < {self.held_out_significance:.2g}"
        data = f"these {self.n_modes} modes" + (f" of {self.estimates} estimates"
                                                 if self.estimates > 1 else "")
        return (f"with {data} the diagnosis ({tests}) would have flagged, "
                f"with {self.power:.0%} probability: " + "; ".join(parts))


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'s' if n != 1 else ''}"


def critical_value(cumulants: tuple[float, float, float, float], significance: float,
                   noise_dof: float) -> float:
    """t_α with P(T > t_α) = α under noise alone, the test's own tail probability."""
    top = cumulants[0]
    if top <= 0:
        return 0.0
    g = lambda t: tail_probability(t, cumulants, noise_dof) - significance  # noqa: E731
    hi = 2.0 * top
    while g(hi) > 0:
        hi *= 2.0
    return float(optimize.brentq(g, 0.0, hi, xtol=1e-10 * top))


def detection_probability(theta2: float, t_alpha: float, null: tuple[float, float, float],
                          shift: tuple[float, float, float]) -> float:
    """P(T > t_α) for a term of squared size θ²: the noncentral cumulants (module docstring),
    null ones (tr G, 2 tr G², 8 tr G³) plus θ² times (uᵀu, 4uᵀGu, 24uᵀG²u)."""
    k = [a + theta2 * b for a, b in zip(null, shift, strict=True)]
    s = k[0]
    return tail_probability(t_alpha, (s, 1.0, k[1] / s**2, k[2] / s**3))


def minimum_detectable(t_alpha: float, null: tuple[float, float, float],
                       shift: tuple[float, float, float], power: float) -> float:
    """|θ| with detection probability ``power`` (∞ when the data do not see the term)."""
    if shift[0] <= 0:
        return np.inf
    g = lambda d: detection_probability(d, t_alpha, null, shift) - power  # noqa: E731
    hi = null[0] / shift[0]
    for _ in range(200):
        if g(hi) > 0:
            break
        hi *= 4.0
    else:
        return np.inf
    return float(np.sqrt(optimize.brentq(g, 0.0, hi, xtol=1e-12 * hi, rtol=1e-10)))


UNSEEN = 1e-8  # a column this small relative to its kind's largest is rounding: not seen


def seen(cols: np.ndarray, u: np.ndarray, candidates: Sequence[physics.Candidate]
         ) -> np.ndarray:
    """Whether the data see each term beyond rounding: its column not negligible beside the
    largest of its kind (a damper along ux, which bending modes do not move), and not all
    absorbed by the own parameters."""
    norm, left = np.linalg.norm(cols, axis=0), np.linalg.norm(u, axis=0)
    top: dict[str, float] = {}
    for c, n in zip(candidates, norm, strict=True):
        top[c.effect] = max(top.get(c.effect, 0.0), float(n))
    scale = np.array([top[c.effect] for c in candidates])
    return (norm > UNSEEN * scale) & (left > UNSEEN * norm)


def place(c: physics.Candidate) -> str:
    """Where a candidate acts, as the report names it (n5.uy, n1~n5.uy, n5.rz@e6)."""
    where = c.location + (f".{c.dof}" if c.dof else "")
    where += f"~{c.to}" if c.to else ""
    return where + (f"@{c.element}" if c.element else "")


def detectable(c: physics.Candidate, misfit_theta: float, held_theta: float, std: float,
               k_rr: float) -> Detectable:
    """The physical size of the smaller of the two tests' minimum detectable coefficients."""
    theta = min(misfit_theta, held_theta)
    test = "misfit" if misfit_theta <= held_theta else "held-out"
    common = dict(std=std, coefficient=theta, test=test, misfit_coefficient=misfit_theta,
                  held_out_coefficient=held_theta)
    if c.release is None:
        return Detectable(c.effect, place(c), theta, c.units, "above", **common)
    k = 1.0 / theta - k_rr if np.isfinite(theta) and theta > 0 else -np.inf
    return Detectable(c.effect, place(c), max(k, 0.0), c.units, "below", **common)


def sensitivity(d: Detectable) -> float:
    """Larger is better seen: the size for 'below' (softer springs show), minus it else."""
    return d.value if d.bound == "below" else -d.value


def misfit_detectable(mis: Misfit, cols: np.ndarray, significance: float,
                      noise_dof: float = np.inf, power: float = POWER
                      ) -> tuple[np.ndarray, np.ndarray, float]:
    """For the misfit test of ``mis`` (T against its noise at ``significance``): each extra
    column's minimum detectable coefficient (∞ for a zero column), its one-term std σ_c and
    the critical value t_α (see the module docstring)."""
    U, N = mis.basis, mis.noise_map
    R = N - U @ (U.T @ N)
    gram = R.T @ R if R.shape[1] < R.shape[0] else R @ R.T
    cum = gram_cumulants(gram)
    t_alpha = critical_value(cum, significance, noise_dof)
    s = cum[0]
    null = (s, cum[2] * s**2, cum[3] * s**3)  # tr G, 2 tr G², 8 tr G³
    u = cols - U @ (U.T @ cols)
    ru = R.T @ u  # Rᵀu: uᵀGu = ‖Rᵀu‖², uᵀG²u = ‖RRᵀu‖²
    uu, ugu, ug2u = (np.sum(a**2, axis=0) for a in (u, ru, R @ ru))
    theta = np.array([minimum_detectable(t_alpha, null, (uu[k], 4 * ugu[k], 24 * ug2u[k]),
                                         power) for k in range(cols.shape[1])])
    with np.errstate(divide="ignore", invalid="ignore"):
        std = np.where(uu > 0, np.sqrt(ugu) / np.where(uu > 0, uu, 1.0), np.inf)
    return theta, std, t_alpha


def power_of(model: Model, f: Fit, candidates: Sequence[physics.Candidate],
             significance: float, held_significance: float | None = None,
             noise_dof: float = np.inf, power: float = POWER) -> Power:
    """The minimum detectable size of every candidate at fit ``f`` (see the module docstring).

    ``model``: the model the candidates were built for (restricted to the updated families);
    ``held_significance``: the held-out test's level (None: no held-out test); ``noise_dof``:
    the degrees of freedom of the noise level, as the tests use them. A place's size is the
    smaller of the two tests' (the diagnosis flags when either does, so its power there is at
    least the stated one).
    """
    cols = candidate_columns(model, f, candidates) if candidates else \
        np.zeros((len(f.misfit.residual), 0))
    mis = f.misfit
    visible = seen(cols, cols - mis.basis @ (mis.basis.T @ cols), candidates)
    theta, std, t_alpha = misfit_detectable(mis, np.where(visible, 1.0, 0.0) * cols,
                                            significance, noise_dof, power)
    held = np.full(len(candidates), np.inf)
    if held_significance is not None and f.measurement.n >= 3 and candidates:
        gain = np.where(visible, held_out_gain(model, f, candidates, cols), 0.0)
        held = held_out_detectable(gain, f.measurement.n, held_significance, noise_dof, power)
    out = Power(significance, power, f.measurement.n, t_alpha, held_significance)
    for k, c in enumerate(candidates):
        k_rr = physics.condensed_block(model, c.release, f.alpha)[1] if c.release else 0.0
        out.places.setdefault(c.effect, []).append(
            detectable(c, float(theta[k]), float(held[k]), float(std[k]), k_rr))
    for ps in out.places.values():
        ps.sort(key=sensitivity, reverse=True)
    return out


def one_term(d: Detectable, significance: float, power: float = POWER) -> float:
    """The one-degree-of-freedom reference (z₁₋α/₂ + z_power)·σ_c of a coefficient: what a test
    that knew the term's direction would detect."""
    return float((stats.norm.isf(significance / 2) + stats.norm.ppf(power)) * d.std)


def temperature_power(misfit: Misfit, column: np.ndarray, std: float, stated: bool,
                      significance: float, n_modes: int, estimates: int,
                      power: float = POWER) -> Power:
    """The smallest |κ| (1/°C) a temperature series' test flags with ``power``.

    With stated noise the test is the series' misfit T (``misfit``: the fit without κ;
    ``column``: κ's Jacobian column), as :func:`misfit_detectable`; with noise only assumed it
    is κ's own z² = (κ/σ_κ)² against χ²₁ (``std``: σ_κ, widened by the misfit), whose minimum
    detectable size is (z₁₋α/₂ + z_power)·σ_κ.
    """
    if stated:
        theta, sd, t_alpha = misfit_detectable(misfit, column[:, None], significance,
                                               power=power)
        kappa, sigma = float(theta[0]), float(sd[0])
    else:
        z = stats.norm.isf(significance / 2) + stats.norm.ppf(power)
        kappa, sigma, t_alpha = float(z * std), float(std), float(stats.chi2.isf(significance, 1))
    d = Detectable("temperature-stiffness", "structure", kappa, "1/°C", "above", sigma, kappa,
                   "misfit" if stated else "z", kappa if stated else np.inf)
    return Power(significance, power, n_modes, t_alpha, None, estimates,
                 {"temperature-stiffness": [d]})
