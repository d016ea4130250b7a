"""Least squares with exact linear equality constraints, column scaling and an SVD report.

min ‖W(Gx − f)‖² (+ μ²‖Sx‖²)  subject to  Ax = b, solved in the null space of A so that the
constraints hold to round-off — not as one more weighted row, which lets the solution drift by a
common factor (the source of the paper's 0.12 error on β₁, see NOTES.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sl


@dataclass(frozen=True)
class LstsqResult:
    """Solution and diagnostics of one constrained least-squares solve."""

    x: np.ndarray
    rank: int  # numerical rank of the reduced (constrained, scaled) system
    n_free: int  # unknowns left free by the constraints
    singular_values: np.ndarray  # of the reduced, column-scaled system
    condition: float  # σ_max / σ_min of the kept singular values
    residual_norm: float  # ‖W(Gx − f)‖
    rhs_norm: float  # ‖Wf‖
    constraint_error: float  # ‖Ax − b‖∞
    null_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (k, n)
    operator: np.ndarray = field(default=None, repr=False)  # (n, rows): δx = operator @ δf
    range_basis: np.ndarray = field(default=None, repr=False)  # (rows, rank): of G (reduced)

    @property
    def full_rank(self) -> bool:
        return self.rank == self.n_free

    @property
    def relative_residual(self) -> float:
        return self.residual_norm / self.rhs_norm if self.rhs_norm else 0.0


def constrained_lstsq(G: np.ndarray, f: np.ndarray, A: np.ndarray | None = None,
                      b: np.ndarray | None = None, regularization: float = 0.0,
                      rcond: float = 1e-12) -> LstsqResult:
    """Solve min ‖Gx − f‖ s.t. Ax = b (rows of G and f already weighted).

    Columns are scaled to unit norm; singular values below ``rcond``·σ_max are treated as zero
    and their right singular vectors, mapped back to x, returned as ``null_directions``.
    ``regularization`` μ adds Tikhonov damping μ²‖Sx‖² (S the column scaling).
    """
    G = np.asarray(G, float)
    f = np.asarray(f, float)
    n = G.shape[1]
    scale = np.linalg.norm(G, axis=0)
    scale[scale == 0] = 1.0
    Gs = G / scale  # columns of unit norm: y = scale·x
    constrained = A is not None and len(A) > 0
    if constrained:
        As = np.asarray(A, float) / scale
        y0 = np.linalg.lstsq(As, np.asarray(b, float), rcond=None)[0]
        null = sl.null_space(As)
        Gr, rhs = Gs @ null, f - Gs @ y0
    else:  # every unknown free: the null space of A is the identity
        y0, null, Gr, rhs = 0.0, None, Gs, f
    n_free = n if null is None else null.shape[1]
    short = max(n_free - len(rhs), 0)  # pad rows so that vt spans every free unknown
    if short:
        Gr = np.vstack([Gr, np.zeros((short, Gr.shape[1]))])
        rhs = np.append(rhs, np.zeros(short))
    u, s, vt = np.linalg.svd(Gr, full_matrices=False)
    keep = s > rcond * (s[0] if len(s) else 0.0)
    rank = int(np.count_nonzero(keep))
    u, sk, vk = u[:, :rank], s[:rank], vt[:rank]
    damped = sk / (sk**2 + regularization**2)
    z = vk.T @ (damped * (u.T @ rhs))  # y0 ⟂ null space, so ‖y‖² = ‖y0‖² + ‖z‖²
    operator = (vk.T * damped) @ u[: len(f)].T  # free unknowns from the (unpadded) rows
    null_dirs = vt[rank:]
    if null is not None:  # from the null space of A back to every unknown
        z, operator, null_dirs = null @ z, null @ operator, null_dirs @ null.T
    x = (y0 + z) / scale
    operator = operator / scale[:, None]
    null_dirs = null_dirs / scale
    if len(null_dirs):
        null_dirs /= np.linalg.norm(null_dirs, axis=1, keepdims=True)
    cond = float(sk[0] / sk[-1]) if rank else float("inf")
    return LstsqResult(
        x=x, rank=rank, n_free=n_free, singular_values=s, condition=cond,
        residual_norm=float(np.linalg.norm(G @ x - f)), rhs_norm=float(np.linalg.norm(f)),
        constraint_error=float(np.abs(np.asarray(A) @ x - b).max()) if constrained else 0.0,
        null_directions=null_dirs, operator=operator, range_basis=u[: len(f)],
    )


def describe_direction(direction: np.ndarray, names: Sequence[str], top: int = 4,
                       tol: float = 0.05) -> str:
    """A null direction as text, e.g. '+0.71·e1.alpha −0.71·e2.alpha'."""
    order = np.argsort(-np.abs(direction))[:top]
    terms = [f"{direction[k]:+.2f}·{names[k]}" for k in order if abs(direction[k]) >= tol]
    return " ".join(terms)
