"""The normal equations of one Gauss–Newton point of the maximum-likelihood refinement
(:mod:`shm.engine.likelihood`): diagonalized once, column-scaled, for every damped
(Levenberg–Marquardt) step tried there, the trust region's edge, geodesic acceleration and
the covariance; and Broyden's update of a carried Jacobian."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl

STEP_RCOND = 1e-6  # directions of J (column-scaled) weaker than this are not stepped along


def bounded_step(normal: Normal, null: np.ndarray, limit: np.ndarray,
                 gauss_newton: tuple[np.ndarray, float]
                 ) -> tuple[bool, np.ndarray, float, float]:
    """(boxed, step, its predicted decrease, its damping): the Gauss–Newton step
    (``normal.step(0)``, given) or, when it moves a coefficient (``null`` maps the step to
    them) by more than ``limit``, the step at the least damping at which none moves farther
    (the trust region's edge, by geometric bisection: the steps are cheap once ``normal`` is
    diagonalized). A non-finite step is returned as it is (its trial fails and shrinks the
    region)."""
    def fits(step: np.ndarray) -> bool:
        return not np.any(np.abs(null @ step) > limit)

    step, predicted = gauss_newton
    if fits(step):
        return False, step, predicted, 0.0
    lo = hi = 1e-9
    for _ in range(40):  # bracket: 10× per try, until the step fits
        hi *= 10.0
        step, predicted = normal.step(hi)
        if fits(step):
            break
    for _ in range(12):  # a factor √(hi/lo) per halving, in log space: within 3 % of the edge
        if hi <= 1.03 * lo:
            break
        mid = np.sqrt(hi * lo)
        trial, pred = normal.step(mid)
        if fits(trial):
            hi, step, predicted = mid, trial, pred
        else:
            lo = mid
    return True, step, predicted, hi


def broyden(normal: Normal, step: np.ndarray, change: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Broyden's rank-one update J + u·wᵀ, the J nearest the old one with J·step = the residual's
    change, and its Gram matrix from the old one (no product over a large model's rows). The
    old J is overwritten (BLAS ger on its transpose: no temporary of J's size)."""
    J = normal.J
    w = step / (step @ step)
    u = change - J @ step
    ju = J.T @ u
    gram = normal.gram + np.outer(ju, w) + np.outer(w, ju) + (u @ u) * np.outer(w, w)
    ger = sl.get_blas_funcs("ger", (J,))
    if J.flags.f_contiguous:
        J = ger(1.0, u, w, a=J, overwrite_a=True)
    elif J.flags.c_contiguous:
        J = ger(1.0, w, u, a=J.T, overwrite_a=True).T
    else:
        J = J + np.outer(u, w)
    return J, gram


def scaled_eigh(gram: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(scale, s², V, known): the eigenpairs of the column-scaled Gram matrix S⁻¹GS⁻¹ (S its
    diagonal's root, 1 where zero), and the directions above 1e-20 of the largest."""
    scale = np.sqrt(np.maximum(np.diag(gram), 0.0))
    scale = np.where(scale > 0, scale, 1.0)
    s2, v = np.linalg.eigh(gram / np.outer(scale, scale))
    return scale, s2, v, s2 > 1e-20 * s2.max(initial=0.0)


class Normal:
    """The normal equations (JᵀJ + JₚᵀJₚ) δ = −(Jᵀr + Jₚᵀrₚ) of one point, the prior's rows
    (rₚ, Jₚ) beside the data's, column-scaled and diagonalized once for every damped step tried
    there and for the covariance (rank-revealing)."""

    def __init__(self, J: np.ndarray, r: np.ndarray, prior: tuple[np.ndarray, np.ndarray],
                 gram: np.ndarray | None = None):
        self.J, self.r = J, r
        r_p, J_p = prior
        self.prior_gram = J_p.T @ J_p
        if gram is None:
            gram = J.T @ J + self.prior_gram  # one symmetric product, no copy of a large J
        self.gram = gram
        self.objective = float(r @ r + r_p @ r_p)
        # keep: the directions in the covariance (huge where barely determined)
        self.scale, self.s2, self.v, self.keep = scaled_eigh(gram)
        top = self.s2.max() if len(self.s2) else 0.0
        self.moves = self.s2 > STEP_RCOND**2 * top  # directions a step may move along
        self.g = self.v.T @ ((J.T @ r + J_p.T @ r_p) / self.scale)

    def step(self, damping: float) -> tuple[np.ndarray, float]:
        """argmin ‖r + Jδ‖² + ‖rₚ + Jₚδ‖² + λ·σ²_max‖Sδ‖² (λ = ``damping``; 0: Gauss–Newton) and
        the decrease it predicts."""
        y = self._rotated(self.g, damping)
        predicted = float(-np.sum(y * (2 * self.g + self.s2 * y)))
        return (self.v @ y) / self.scale, predicted

    def damped(self, second: np.ndarray, damping: float) -> np.ndarray:
        """−(JᵀJ + JₚᵀJₚ + λ·σ²_max‖S·‖²)⁻¹Jᵀ·``second`` (a data residual's second directional
        derivative; the prior's is 0): the geodesic acceleration at the damping λ of
        :meth:`step`."""
        g = self.v.T @ ((self.J.T @ second) / self.scale)
        return (self.v @ self._rotated(g, damping)) / self.scale

    def _rotated(self, g: np.ndarray, damping: float) -> np.ndarray:
        """−g/(s² + λ·s²_max) in the scaled Gram matrix's eigenbasis, the directions a step may
        not move along left out."""
        s2 = np.where(self.moves, self.s2, np.inf)
        top = self.s2.max() if len(self.s2) else 0.0
        return -g / (s2 + damping * top)

    def inverse(self) -> np.ndarray:
        """(JᵀJ + JₚᵀJₚ)⁺, the covariance of a whitened least-squares fit."""
        inv = np.where(self.keep, 1.0 / np.where(self.keep, self.s2, 1.0), 0.0)
        return ((self.v * inv) @ self.v.T) / np.outer(self.scale, self.scale)
