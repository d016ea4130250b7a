"""One update of a model from measured modes: the CMCM answer (Eqs. 10–27) as the fast global
start, refined to the maximum-likelihood one (:mod:`shm.engine.likelihood`), with a standard
deviation on every coefficient and a χ² test of the fit — ``success`` only when the updated model
reproduces the measured modes within their noise.

The noise is what the estimate states (``std_frequency_hz``, ``std_damping_ratio``, top-level
``std_shape``), else the scatter of several estimates of one state, else assumed defaults,
flagged as such (:mod:`shm.engine.measurement`, :mod:`shm.engine.noise`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from scipy import special

from shm.engine.cmcm import (
    Baseline,
    CmcmSolution,
    Parameters,
    constraint_rows,
    expansion_method,
    prepare,
    solve_cmcm,
)
from shm.engine.cmcm_check import bound_problems, cmcm_statistics, unphysical
from shm.engine.following import FollowedModes
from shm.engine.likelihood import (
    MAX_EVALUATIONS,
    PRIOR_STD,
    Refinement,
    refine,
)
from shm.engine.measurement import Measurement, Noise
from shm.engine.modal import Modes, mac, model_modes, pair_modes
from shm.engine.model import FAMILIES, Model
from shm.engine.noise import combine
from shm.engine.solve import LstsqResult, describe_direction
from shm.engine.starts import (
    cmcm_fits_better,
    cold_candidates,
    keep_better,
    ordered_starts,
)
from shm.errors import ShmError
from shm.estimates import ModalEstimate

ESTIMATORS = ("ml", "cmcm")
UNDETERMINED_STD = 0.5  # a coefficient with a larger std is not determined by the modes
# With the noise (partly) assumed, a misfit up to this many times its degrees of freedom is put
# down to the guess (noise up to 10× the assumed levels) and the std is scaled by √(χ²/ν); the
# χ² test at ``significance`` applies when the estimate states all of its noise.
ASSUMED_NOISE_LIMIT = 100.0
START_TOL = 1e-6  # tolerance of the CMCM start's dynamic expansion under the 'ml' estimator
# DOFs above which the 'ml' estimator does not retry with the iterated (dynamic) expansion: its
# dense joint solves grow as n³ (cold CMCM updates of plane frames on their translations: 99
# DOFs 0.10 s, 207 DOFs 0.81 s, 297 DOFs 2.4 s, 666 DOFs 35 s), and the refinement's cold
# starts include the baseline
RETRY_DYNAMIC_LIMIT = 100
# A warm start not converged in this many model evaluations is lost in a flat valley of weakly
# determined directions; the cold start is tried then (one whose first step leaves the trust
# region is given up at once: the 14,220-DOF frame's, where cold starts take 9). The beam's warm
# updates take 3.
WARM_EVALUATIONS = 12


@dataclass(frozen=True)
class ModeFit:
    """How the updated model reproduces one measured mode."""

    measured: int
    frequency_hz: float
    predicted_frequency_hz: float
    frequency_error: float  # relative
    damping_ratio: float
    predicted_damping_ratio: float
    damping_error: float  # relative to the measured ζ (absolute when ζ = 0)
    mac: float

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class UpdateResult:
    """One update: the coefficients with their uncertainty, how they were found, how they fit.

    ``alpha``, ``beta``, ``gamma`` map parameter ids to corrections and ``std`` holds their 1σ
    under the same keys (empty when the family was not updated). ``success`` is False when the
    system was rank deficient, an iteration did not converge or the fit fails its χ² test;
    ``message`` says why, and the coefficients are then the best point found (never one that
    fits worse than its start: :mod:`shm.engine.starts`). ``estimator`` is 'ml' (maximum
    likelihood, the default) or 'cmcm'.
    """

    alpha: dict[str, float]
    beta: dict[str, float]
    gamma: dict[str, float]
    std: dict[str, dict[str, float]]
    x: np.ndarray
    labels: list[str]
    solve: LstsqResult  # the CMCM least-squares solve (rank, condition, null directions)
    success: bool
    message: str
    estimator: str
    fit_ok: bool  # the χ² test of the fit passed (or did not apply)
    problems: tuple[str, ...]  # why success is False, one line each
    expansion: str
    iterations: int
    n_equations: int
    chi2: float  # the fit's misfit statistic
    chi2_dof: float  # its degrees of freedom
    p_value: float  # P(a misfit this large | the stated noise)
    baseline: Baseline = field(repr=False)
    measurement: Measurement = field(repr=False)
    noise: Noise = field(repr=False)
    expanded_shapes: np.ndarray = field(repr=False)
    dofs: tuple[str, ...] = field(repr=False, default=())
    cov: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    start: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  # CMCM answer
    evaluations: int = 0  # model evaluations of the maximum-likelihood refinement
    jacobians: int = 0  # … of which derived its Jacobian (the others carried it)
    model_modes: Modes | None = field(repr=False, default=None)  # paired with the measured
    followed: FollowedModes | None = field(repr=False, default=None)  # the refinement's modes

    def covariance(self) -> np.ndarray:
        """(p, p) covariance of ``x`` (order of ``labels``); zero rows for fixed coefficients."""
        return self.cov

    @property
    def undetermined(self) -> list[str]:
        """Combinations the modes cannot determine: null directions of the CMCM system and
        coefficients whose std exceeds their plausible range."""
        return [describe_direction(d, self.labels) for d in self.solve.null_directions] + \
            vague(self.labels, np.sqrt(np.clip(np.diag(self.cov), 0, None)))

    def matrices(self):
        """Updated K', C', M' (scipy.sparse)."""
        return self.baseline.model.matrices(self.alpha, self.beta, self.gamma)

    @cached_property
    def modes(self) -> Modes:
        """Modes of the updated model (enough to pair every measured mode)."""
        n = min(self.baseline.model.ndof, max(2 * self.measurement.n + 10, 20))
        return model_modes(self.baseline.model, n, self.alpha, self.beta, self.gamma)

    @cached_property
    def fit(self) -> list[ModeFit]:
        if self.model_modes is not None:
            return mode_fit(self.model_modes, self.measurement, self.baseline.model,
                            paired=True)
        return mode_fit(self.modes, self.measurement, self.baseline.model)

    @property
    def noise_source(self) -> dict[str, str]:
        return dict(self.noise.source)

    def diagnostics(self) -> dict[str, Any]:
        s = self.solve
        return {
            "success": self.success, "message": self.message, "estimator": self.estimator,
            "fit_ok": self.fit_ok,
            "rank": s.rank, "unknowns": len(self.labels), "free_unknowns": s.n_free,
            "equations": self.n_equations, "condition": s.condition,
            "singular_values": s.singular_values.tolist(), "residual_norm": s.residual_norm,
            "relative_residual": s.relative_residual, "constraint_error": s.constraint_error,
            "undetermined": self.undetermined, "expansion": self.expansion,
            "iterations": self.iterations, "evaluations": self.evaluations,
            "jacobians": self.jacobians,
            "chi2": self.chi2, "chi2_dof": self.chi2_dof, "p_value": self.p_value,
            "noise": self.noise_source,
        }

    def to_dict(self, covariance: bool = False) -> dict[str, Any]:
        out = {"alpha": self.alpha, "beta": self.beta, "gamma": self.gamma, "std": self.std,
               "fit": [f.to_dict() for f in self.fit], "diagnostics": self.diagnostics()}
        if covariance:
            out["covariance"] = {"labels": self.labels, "matrix": self.cov.tolist()}
        return out


def vague(labels: Sequence[str], std: np.ndarray) -> list[str]:
    """The coefficients whose std exceeds :data:`UNDETERMINED_STD`, as 'label (std …)'."""
    return [f"{labels[k]} (std {std[k]:.2g})" for k in np.flatnonzero(std > UNDETERMINED_STD)]


def mode_fit(modes: Modes, measurement: Measurement, model: Model,
             paired: bool = False) -> list[ModeFit]:
    """Each measured mode beside its partner in ``modes`` (MAC on measured DOFs); ``paired``:
    ``modes`` are already the partners, in the measured order."""
    dofs = [model.dofs[i] for i in measurement.dof_index]
    if paired:
        idx = np.arange(measurement.n)
        macs = np.diag(np.atleast_2d(mac(modes.on(dofs), measurement.shapes)))
        triples = zip(idx, idx, macs, strict=True)
    else:
        p = pair_modes(measurement.eigenvalues, measurement.shapes, modes, dofs, mac_min=0.0,
                       max_frequency_error=np.inf)
        triples = zip(p.measured, p.analytical, p.mac, strict=True)
    out = []
    for j, a, m in triples:
        lm, la = measurement.eigenvalues[j], modes.eigenvalues[a]
        fm, fa = abs(lm) / 2 / np.pi, abs(la) / 2 / np.pi
        zm, za = -lm.real / abs(lm), -la.real / abs(la)
        out.append(ModeFit(int(j), fm, fa, (fa - fm) / fm, zm, za,
                           (za - zm) / zm if zm else za - zm, float(m)))
    return out


# ----------------------------------------------------------------------------- update

def measured_with_noise(model: Model, measured, noise: Noise | None
                        ) -> tuple[Measurement, Noise]:
    """The measurement and its noise from an estimate, several estimates of one state (averaged,
    noise from their scatter unless stated), or a :class:`Measurement` (its own noise, else
    assumed); ``noise`` overrides."""
    if isinstance(measured, ModalEstimate):
        meas = Measurement.from_estimate(model, measured)
        return meas, noise or meas.noise_or_assumed()
    if isinstance(measured, Measurement):
        return measured, noise or measured.noise_or_assumed()
    estimates = list(measured)
    if not estimates or not all(isinstance(e, ModalEstimate) for e in estimates):
        raise ShmError("measured modes must be an estimate, a list of estimates or a "
                       "Measurement", model.source)
    meas, scatter, _ = combine(model, estimates)
    return meas, noise or scatter


def update(model: Model | Baseline,
           measured: ModalEstimate | Sequence[ModalEstimate] | Measurement, *,
           families: Sequence[str] = ("stiffness", "damping"),
           fix: Mapping[str, float] | None = None, total_mass_change: float | None = None,
           expansion: str = "auto", estimator: str = "ml", noise: Noise | None = None,
           weighting: str = "sensitivity", shape_noise: float = 1e-3,
           significance: float = 1e-3, regularization: float = 0.0, rcond: float = 1e-12,
           max_iterations: int = 200, tol: float = 1e-13,
           initial: Mapping[str, float] | UpdateResult | None = None) -> UpdateResult:
    """Update ``families`` of ``model`` from measured complex modes.

    ``estimator``: 'ml' refines the CMCM answer to the maximum-likelihood one (unbiased, at the
    precision the data hold); 'cmcm' keeps the CMCM answer, its std by first-order propagation.
    A rank-deficient or regularized CMCM system is not refined (there is no unique answer).
    ``expansion`` completes shapes measured on a subset of DOFs for the CMCM solve: 'complete'
    (all measured), 'guyan', 'serep' or 'dynamic'; 'auto' picks 'complete' when every DOF is
    measured, else 'dynamic' (iterated with the update; above the dense limit 'serep'). The
    'ml' refinement itself needs no expansion: cold on a DOF subset it starts from the one-shot
    SEREP answer, and from the iterated one only when that does not fit, converge or is not
    determined by the data alone (up to :data:`RETRY_DYNAMIC_LIMIT` DOFs). ``initial``
    ({label: value}, labels like 'e4.alpha') warm-starts it, e.g. from the previous estimate's
    answer, or that answer itself (an :class:`UpdateResult` of this model: the refinement then
    also resumes from the modes it followed, when they are still the measured ones — no start-up
    solve): a monitored state changes slowly, so the refinement starts there (on a DOF subset
    after a one-shot SEREP solve for the diagnostics) and the CMCM start is taken only if that
    does not fit or converge — at once when its first step leaves the trust region, after
    :data:`WARM_EVALUATIONS` otherwise. ``weighting`` of the
    cross equations: 'sensitivity' (each divided by its noise sensitivity) or 'none'.
    ``significance``: the χ² test's level (0 turns it off); it applies when the noise is stated
    (see :data:`ASSUMED_NOISE_LIMIT` otherwise).
    """
    baseline = model if isinstance(model, Baseline) else prepare(model)
    mdl = baseline.model
    meas, noise = measured_with_noise(mdl, measured, noise)
    bad = [f for f in families if f not in FAMILIES]
    if bad:
        raise ShmError(f"unknown family {bad[0]!r} (use {', '.join(FAMILIES)})", "--update")
    if weighting not in ("sensitivity", "none"):
        raise ShmError(f"unknown weighting {weighting!r} (use sensitivity or none)", "weighting")
    if estimator not in ESTIMATORS:
        raise ShmError(f"unknown estimator {estimator!r} (use {' or '.join(ESTIMATORS)})",
                       "estimator")
    params = Parameters.of(mdl, families)
    if not params.entries:
        raise ShmError("no parameter to update in the chosen families", mdl.source)
    A, b = constraint_rows(mdl, params, fix, total_mass_change)
    method = expansion_method(expansion, meas.complete(mdl.ndof), mdl.ndof, len(meas.dof_index))
    resume = None
    if isinstance(initial, UpdateResult):
        if (initial.labels == params.labels and initial.baseline.model is mdl
                and np.array_equal(initial.measurement.dof_index, meas.dof_index)):
            resume = initial.followed  # (its derivatives are kept at the measured DOFs)
        # from where its modes were followed (its answer less the last Gauss–Newton step, at
        # most POLISH_LIMIT): the refinement's first evaluation then needs no solve at all
        initial = dict(zip(initial.labels, initial.x if resume is None else resume.x,
                           strict=True))
    start = None if initial is None else np.array([initial.get(lab, 0.0)
                                                   for lab in params.labels])
    ml = estimator == "ml" and regularization == 0
    settings = dict(weighting=weighting, shape_noise=shape_noise, regularization=regularization,
                    rcond=rcond, max_iterations=max_iterations,
                    tol=max(tol, START_TOL) if ml else tol)  # a start need not be at round-off
    # warm: refined from the caller's start (on a DOF subset after a one-shot CMCM solve, for
    # the diagnostics); cold on a DOF subset: refined from the one-shot SEREP answer. The
    # iterated expansion (20–30 joint evaluations, most of a cold update's time) only if that
    # does not fit or converge — or, cold, if the data alone leave the answer to its start
    warm = ml and start is not None
    quick = "serep" if ml and method == "dynamic" else method
    step = _solve(baseline, meas, noise, params, A, b, quick, ml, start, warm,
                  significance, settings, resume)
    good = step.ref is not None and step.fit_ok and step.ref.converged
    # (above RETRY_DYNAMIC_LIMIT DOFs the iterated expansion costs more than it can give a
    # refinement that also starts from the baseline: a warm failure is retried cold as quick)
    retry = quick if mdl.ndof > RETRY_DYNAMIC_LIMIT else method
    if (warm and not good) or (quick != retry and not (good and _determined(step))):
        again = _solve(baseline, meas, noise, params, A, b, retry, ml, start, False,
                       significance, settings)
        step = keep_better(step, again)  # never a retry that fits worse than the first
    sol, ref = step.sol, step.ref
    coeffs = params.split(step.x)
    notes = [f"std scaled by √(χ²/ν) = {np.sqrt(step.scale):.3g}"] if step.scale > 1 else []
    sd = np.sqrt(np.maximum(step.cov.diagonal(), 0))
    labels = params.labels
    undetermined = vague(labels, sd)
    if undetermined:
        notes.append("not determined by these modes: " + ", ".join(undetermined))
    if ref is not None and ref.held.any():
        notes.append(f"{int(ref.held.sum())} held near the baseline by the prior (the data alone "
                     f"leave them a std over its α {PRIOR_STD['stiffness']:g}, γ "
                     f"{PRIOR_STD['damping']:g}, β {PRIOR_STD['mass']:g})")
    if step.dof <= 0:
        notes.append("no degrees of freedom are left to test the fit")
    return UpdateResult(
        alpha=coeffs["alpha"], beta=coeffs["beta"], gamma=coeffs["gamma"],
        std=params.split(sd), x=step.x,
        labels=labels, solve=sol.solve, success=not step.problems,
        message="; ".join([*step.problems, *notes] if step.problems else
                          [_fits(step.chi2, step.dof, step.p, noise, ref), *notes]),
        estimator="ml" if ref is not None else "cmcm", fit_ok=step.fit_ok,
        problems=tuple(step.problems), expansion=sol.expansion, iterations=sol.iterations,
        n_equations=sol.n_equations, chi2=step.chi2, chi2_dof=step.dof, p_value=step.p,
        baseline=sol.baseline, measurement=meas, noise=noise, expanded_shapes=sol.shapes,
        dofs=mdl.dofs, cov=step.cov, start=sol.x,
        evaluations=0 if ref is None else ref.evaluations,
        jacobians=0 if ref is None else ref.jacobians,
        model_modes=None if ref is None else Modes(ref.eigenvalues, ref.shapes, mdl.dofs,
                                                   np.zeros(meas.n)),
        followed=None if ref is None else ref.followed)


@dataclass
class _Step:
    """One way through an update: the CMCM solve, its refinement, the fit test."""

    sol: CmcmSolution
    ref: Refinement | None
    x: np.ndarray
    cov: np.ndarray
    chi2: float
    dof: float
    p: float
    fit_ok: bool
    scale: float  # the covariance was multiplied by this (assumed noise, χ²/ν > 1)
    problems: list[str]


def _solve(baseline: Baseline, meas: Measurement, noise: Noise, params: Parameters,
           A: np.ndarray, b: np.ndarray, method: str, ml: bool, start: np.ndarray | None,
           from_start: bool, significance: float, settings: dict,
           resume: FollowedModes | None = None) -> _Step:
    """The CMCM solve by ``method``, refined to maximum likelihood when ``ml`` (from ``start``
    when ``from_start``, its followed modes ``resume`` if any, else from the CMCM answer), and
    the χ² test of the fit."""
    sol = solve_cmcm(baseline, meas, params, A, b, method, start=start, **settings)
    problems = []
    if not sol.solve.full_rank:
        problems.append(f"rank deficient: rank {sol.solve.rank} of {sol.solve.n_free} free "
                        "unknowns; undetermined: " + "; ".join(
                            describe_direction(d, params.labels)
                            for d in sol.solve.null_directions))
    if not sol.converged:
        problems.append(f"the {method} expansion did not converge in {sol.iterations} "
                        "evaluations")
    ref = None
    if ml and sol.solve.full_rank:
        # cold: from the CMCM answer and from the baseline, the one the data fit better first,
        # the other if that does not fit: the local minimum of a biased start (a tip element
        # at 3 % shape noise) is no reason to refuse an estimate, and a CMCM answer far off
        # (a 666-DOF frame on its translations: χ² 1e8 after 100 evaluations, where the
        # baseline's took 6) no reason to wait
        failure, cmcm_misfit = None, None
        if from_start:
            starts = [(start, sol.shapes, None)]
        else:
            starts, failure, cmcm_misfit = ordered_starts(
                baseline, meas, noise, params,
                cold_candidates(baseline, meas, params, A, b, method, sol, start, settings))
        # a prior is weighed against the data's noise: with assumed levels (a guess) there is
        # none to weigh it against, so none (noise-free data then give the truth exactly)
        prior = {} if any(v == "assumed" for v in noise.source.values()) else PRIOR_STD
        for x0, shapes, started in starts:
            try:
                found = refine(baseline.model, meas, noise, params.entries, x0, A, b, shapes,
                               max_evaluations=WARM_EVALUATIONS if from_start else MAX_EVALUATIONS,
                               prior_std=prior, warm=from_start,
                               resume=resume if from_start else None,
                               basis=baseline.test_vectors, started=started)
            except (np.linalg.LinAlgError, ValueError) as exc:
                failure = failure or exc
                continue
            if ref is None or found.chi2 < ref.chi2:
                ref = found
            if _tail(ref.chi2, ref.dof, noise.dof) >= significance and ref.converged:
                break
        if ref is not None and cmcm_fits_better(ref, cmcm_misfit):
            problems.append(f"the maximum-likelihood refinement did not converge ({ref.message}) "
                            f"and fits worse than its CMCM start (misfit {ref.chi2:.4g} against "
                            f"{cmcm_misfit:.4g}): the CMCM answer is given")
            ref = None
        elif ref is None:
            problems.append(f"the maximum-likelihood refinement failed ({failure}); the CMCM "
                            "answer is given")
        elif not ref.converged:
            problems.append(f"the maximum-likelihood refinement did not converge ({ref.message})")
        elif ref.rank < sol.solve.n_free:
            problems.append(f"the measured frequencies, damping ratios and shapes determine "
                            f"{ref.rank} of the {sol.solve.n_free} free coefficients")
    if ref is not None:
        x, cov, chi2, dof = ref.x, ref.covariance, ref.chi2, float(ref.dof)
        p = _tail(chi2, dof, noise.dof)
    else:
        x, cov, chi2, dof, p = cmcm_statistics(sol, meas, noise, params, A)
    # assumed noise levels are a guess: the fit scales them, and only an absurd misfit fails;
    # without degrees of freedom there is nothing to test
    assumed = any(v == "assumed" for v in noise.source.values())
    scale = chi2 / dof if assumed and 0 < dof < chi2 else 1.0
    fit_ok = not (significance > 0 and dof > 0 and (
        chi2 > ASSUMED_NOISE_LIMIT * dof if assumed else p < significance))
    if not fit_ok:
        limit = (f"χ²/ν above {ASSUMED_NOISE_LIMIT:g}, the limit for assumed noise" if assumed
                 else f"p = {p:.2g} < {significance:g}")
        problems.append(f"{_fitted(ref, False)} within their {_noise_words(noise)}: misfit "
                        f"χ² = {chi2:.4g} for {dof:.4g} degrees of freedom ({limit})")
    if ref is None:  # the CMCM answer: a model at all, its std possible (under assumed noise,
        wrong = unphysical(params, x)  # a guess, no bound; a failed refinement: a problem)
        if not (wrong or ml or assumed):
            wrong = bound_problems(baseline, meas, noise, params, A, sol, cov)
        problems.extend(wrong)
    return _Step(sol, ref, x, cov * scale, chi2, dof, p, fit_ok, scale, problems)


def _determined(step: _Step) -> bool:
    """Whether the data pin the refined answer down by themselves: at least twice as many
    measured quantities as free coefficients, and every std within its plausible range."""
    return (step.ref is not None and step.ref.dof >= step.ref.rank
            and not np.any(np.sqrt(np.maximum(step.cov.diagonal(), 0)) > UNDETERMINED_STD))


def _tail(chi2: float, dof: float, noise_dof: float) -> float:
    """P(misfit ≥ chi2): χ²(dof), or F(dof, noise_dof) when the noise is itself estimated."""
    if dof <= 0:
        return 1.0
    if np.isfinite(noise_dof):
        return float(special.fdtrc(dof, noise_dof, chi2 / dof))
    return float(special.chdtrc(dof, chi2))  # (scipy.stats' sf: ~0.2 ms a call, 2 per update)


def _noise_words(noise: Noise) -> str:
    kinds = sorted(set(noise.source.values()))
    if kinds == ["stated"]:
        return "stated noise"
    return "noise (" + ", ".join(f"{k} {v}" for k, v in sorted(noise.source.items())) + ")"


def _fitted(ref: Refinement | None, fits: bool) -> str:
    """What the χ² test found: whether the refined model fits the measured modes, or (no
    refinement) whether the CMCM cross equations (Eq. 20) fit what their noise makes of them."""
    if ref is not None:
        return f"the updated model {'fits' if fits else 'does not fit'} the measured modes"
    return f"the CMCM cross equations {'fit' if fits else 'do not fit'}"


def _fits(chi2: float, dof: float, p: float, noise: Noise, ref: Refinement | None) -> str:
    words = _noise_words(noise)
    if "assumed" in words:
        return (f"fit χ² = {chi2:.4g} for {dof:.4g} degrees of freedom under {words}: state the "
                "estimate's std_frequency_hz, std_damping_ratio and std_shape for a test of the "
                "fit")
    return (f"{_fitted(ref, True)} within their {words} (χ² = {chi2:.4g} for {dof:.4g} "
            f"degrees of freedom, p = {p:.2g})")
