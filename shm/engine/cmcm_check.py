"""The 'cmcm' estimator's answer checked: its first-order covariance and its cross equations'
misfit against what their noise makes of them (Eq. 20 through :mod:`shm.engine.propagate`),
and whether it is a model at all."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl

from shm.engine.cmcm import CmcmSolution, Parameters
from shm.engine.joint import JointProblem
from shm.engine.measurement import Measurement, Noise
from shm.engine.modal import DENSE_LIMIT
from shm.engine.propagate import (
    fixed_shape_noise_covariance,
    gram_cumulants,
    noise_map,
    statistics,
    tail_probability,
)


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
