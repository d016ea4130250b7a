"""The 'cmcm' estimator's answer checked: its first-order covariance and its cross equations'
misfit against what their noise makes of them (Eq. 20 through :mod:`shm.engine.propagate`),
whether it is a model at all, and whether the precision it claims is possible at all (the
Cramér–Rao bound of the measured data)."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl

from shm.engine.cmcm import Baseline, CmcmSolution, Parameters
from shm.engine.joint import JointProblem
from shm.engine.likelihood import fisher_information
from shm.engine.measurement import Measurement, Noise
from shm.engine.modal import DENSE_LIMIT
from shm.engine.propagate import (
    fixed_shape_noise_covariance,
    gram_cumulants,
    noise_map,
    statistics,
    tail_probability,
)
from shm.engine.solve import describe_direction


def unphysical(params: Parameters, x: np.ndarray) -> list[str]:
    """A problem when the CMCM answer takes an element's stiffness or mass to zero or below
    (α or β ≤ −1: no model; the cross equations can fit that within their noise when the
    expansion amplifies it, e.g. a large frame's 4 modes on its translations)."""
    out = [f"{lab} = {v:.3g}" for lab, v in zip(params.labels, x, strict=True)
           if lab.endswith((".alpha", ".beta")) and v <= -1.0]
    if not out:
        return []
    shown = ", ".join(out[:3]) + (f" and {len(out) - 3} more" if len(out) > 3 else "")
    return [f"the CMCM answer leaves the physical range ({shown}: no stiffness or mass)"]


# a covariance whose variance in some direction is below this share of the bound's is reported:
# an estimator's variance cannot be below the Cramér–Rao bound's unless it is biased, so a
# share below 1 beyond Monte-Carlo scatter flags an answer biased along that direction (the
# beam with every DOF measured stays above it; at its 10 uy DOFs the expansion's bias does not:
# tests/test_uncertainty.py)
BOUND_SHARE = 0.9


def bound_share(covariance: np.ndarray, fisher: np.ndarray, A: np.ndarray
                ) -> tuple[float, np.ndarray]:
    """The least share min eig(ΣF) of the Cramér–Rao bound's variance that ``covariance`` Σ
    claims in some direction of the free coefficients (the null space of the constraints
    ``A``; F the data's Fisher information), and that direction d in x (its scale arbitrary):
    dᵀΣd / dᵀF⁻¹d. Below 1 no unbiased estimate is that precise."""
    null = sl.null_space(A) if len(A) else np.eye(len(covariance))
    w, V = np.linalg.eigh(null.T @ covariance @ null)
    root = (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T  # Σ^½ (free coefficients)
    share, U = np.linalg.eigh(root @ (null.T @ fisher @ null) @ root)  # eig(ΣF)
    if not len(share):
        return float("inf"), np.zeros(len(covariance))
    return float(share[0]), null @ (root @ U[:, 0])


def below_bound(params: Parameters, covariance: np.ndarray, fisher: np.ndarray,
                A: np.ndarray) -> list[str]:
    """A problem when ``covariance`` claims more precision than the data hold in some
    direction (:func:`bound_share` below ``BOUND_SHARE``): the answer is biased there (an
    expansion's bias: CMCM on a DOF subset) or its std is wrong."""
    share, direction = bound_share(covariance, fisher, A)
    if share >= BOUND_SHARE:
        return []
    sd = np.sqrt(np.maximum(covariance.diagonal(), 0.0))
    in_sd = np.where(sd > 0, direction / np.where(sd > 0, sd, 1.0), 0.0)  # in each one's std
    in_sd /= np.linalg.norm(in_sd) or 1.0
    return [f"the CMCM std is below the Cramér–Rao bound of these data: its variance along "
            f"{describe_direction(in_sd, params.labels)} is {share:.2g}× the bound's — the "
            "answer is biased there (as an expansion of the unmeasured DOFs makes it) or its "
            "std is wrong; the 'ml' estimator is neither"]


def bound_problems(baseline: Baseline, meas: Measurement, noise: Noise, params: Parameters,
                   A: np.ndarray, sol: CmcmSolution, covariance: np.ndarray) -> list[str]:
    """:func:`below_bound` for the CMCM answer ``sol`` with its ``covariance`` under stated
    ``noise``, on a DOF subset — where an expansion biases it (with every DOF measured it does
    not: nothing is checked). Nothing either where its modes cannot be started."""
    if sol.expansion == "complete":
        return []
    try:
        fisher = fisher_information(baseline.model, meas, noise, params.entries, sol.x,
                                    sol.shapes, baseline.test_vectors)
    except (np.linalg.LinAlgError, ValueError):  # no model's modes there: nothing to bound
        return []
    return below_bound(params, covariance, fisher, A)


def cmcm_statistics(sol: CmcmSolution, meas: Measurement, noise: Noise, params: Parameters,
                     A: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """The CMCM answer with its first-order covariance J⁺NNᵀJ⁺ᵀ and the cross-equation
    misfit against what the noise explains (:mod:`shm.engine.propagate`): (x, covariance,
    χ², ν, p), χ² = T/c in the units where Satterthwaite's χ²(ν) approximates it (c =
    Var T/(2 E T), ν = 2 (E T)²/Var T: its mean is ν, like the refinement's χ²; the raw T's
    scale is the cross equations'), p from T's three cumulants. With fixed expanded shapes the
    final least-squares solve's own SVD gives J⁺ and the residual's projector."""
    if sol.expansion == "dynamic":  # the expansion moves with x: the joint problem's Jacobian
        mdl = sol.baseline.model
        split = params.split(sol.x)
        mats = (mdl.dense_matrices if mdl.ndof <= DENSE_LIMIT else mdl.matrices)(
            split["alpha"], split["beta"], split["gamma"])
        problem = JointProblem(sol.baseline, meas, params, lambda s: sol.weights)
        N = noise_map(problem, mats, sol.shapes, noise)
        r, J = problem.real_residual(sol.x)
        null = sl.null_space(A) if len(A) else np.eye(len(sol.x))
        mis = statistics(r, J @ null, N, noise.dof)
        return (sol.x, null @ mis.covariance @ null.T, in_chi2_units(mis.T, mis.mean, mis.dof),
                mis.dof, mis.p_value)
    S = fixed_shape_noise_covariance(sol.baseline.left_products(params, sol.x), sol.weights,
                                     meas, noise, sol.shapes, sol.transform)
    J, f = sol.system
    r = J @ sol.x - f
    P, U = sol.solve.operator, sol.solve.range_basis  # δx = −J⁺δr; the range of J
    cumulants = gram_cumulants(S - U @ (U.T @ S))  # of (I − UUᵀ) S (I − UUᵀ)
    top, k1, k2, _ = cumulants
    mean, var = top * k1, top**2 * k2
    T = float(r @ r)
    dof = 2 * mean**2 / var if var > 0 else float("inf")
    return (sol.x, P @ S @ P.T, in_chi2_units(T, mean, dof), dof,
            tail_probability(T, cumulants, noise.dof))


def in_chi2_units(T: float, mean: float, dof: float) -> float:
    """T·ν/E[T]: a misfit whose noise mean is E[T] in the units of χ²(ν)."""
    return T * dof / mean if mean > 0 and np.isfinite(dof) else T
