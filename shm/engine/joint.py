"""CMCM with incomplete shapes: coefficients and unmeasured shape entries found together.

For measured mode j with shape entries φₘ on the measured DOFs, the unmeasured entries u are
those minimizing the modal dynamic residual ‖Q(x)s‖, Q(x) = K' + λⱼC' + λⱼ²M', over *all* rows
(NOTES.md) — a linear least-squares problem for fixed coefficients x. Eliminating u that way
(variable projection), the weighted cross equations r(x) = W Φᵀ Q(x) s(x) (Eq. 20 with the
expanded shape) depend on x alone, and are solved by Levenberg–Marquardt with the exact
Jacobian

    ∂r/∂xₖ = W Φᵀ (Xₖ s + Q_u ∂u/∂xₖ),   ∂u/∂xₖ = −(Q_uᴴQ_u)⁻¹ (Q_uᴴ Xₖ s + Xₖ[:, u]ᴴ Q s),

with Xₖ = λ^p·(Kₖ, Cₖ or Mₖ). At a noise-free truth r = 0; convergence takes a few dozen
steps where alternating expansion and update with relaxation needs hundreds — or diverges.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg as sl
import scipy.optimize as so

from shm.engine.basis import real_times
from shm.engine.modal import DENSE_LIMIT
from shm.errors import ShmError

POWER = {"stiffness": 0, "damping": 1, "mass": 2}


class JointProblem:
    """Residual and Jacobian of the cross equations with shapes expanded by the model at x."""

    def __init__(self, baseline, measured, params, weights: Callable[[np.ndarray], np.ndarray]):
        mdl = baseline.model
        if mdl.ndof > DENSE_LIMIT:
            raise ShmError(f"dynamic expansion is limited to {DENSE_LIMIT} DOFs; model has "
                           f"{mdl.ndof} (use expansion 'serep' or measure more DOFs)",
                           mdl.source)
        self.phi = baseline.test_vectors
        self.measured = measured
        self.weights = weights
        self.base = [x.toarray() for x in (mdl.K, mdl.C, mdl.M)]
        stacks = {f: mdl.family(f).dense_stack() for f in POWER}
        self.stack = np.stack([stacks[f][mdl.family(f).names.index(n)]
                               for f, n in params.entries]) if params.entries else \
            np.zeros((0, mdl.ndof, mdl.ndof))
        self.power = np.array([POWER[f] for f, _ in params.entries])
        self.unmeasured = np.setdiff1d(np.arange(mdl.ndof), measured.dof_index)
        self.stack_u = self.stack[:, self.unmeasured, :].reshape(-1, mdl.ndof)  # Xₖ[u, :]

    def shapes(self, x: np.ndarray) -> np.ndarray:
        return self._evaluate(x, jacobian=False)[2]

    def _evaluate(self, x: np.ndarray, jacobian: bool = True):
        """Residual (Nᵢ, Nⱼ), Jacobian (Nᵢ, Nⱼ, p) and expanded shapes (ndof, Nⱼ), every mode
        at once (stacked QR and triangular solves)."""
        K0, C0, M0 = self.base
        m, u = self.measured.dof_index, self.unmeasured
        lam = self.measured.eigenvalues
        ndof, p = K0.shape[0], len(x)
        scale = lam[:, None] ** self.power[None, :]  # (Nⱼ, p)
        Q = (K0[None] + lam[:, None, None] * C0[None] + (lam**2)[:, None, None] * M0[None]
             + ((x * scale) @ self.stack.reshape(p, ndof * ndof)).reshape(-1, ndof, ndof))
        s = np.zeros((len(lam), ndof), complex)
        s[:, m] = self.measured.shapes.T
        if len(u):
            qu = Q[:, :, u]
            q_, r_ = np.linalg.qr(qu)
            rhs = np.einsum("jab,jb->ja", q_.conj().transpose(0, 2, 1),
                            np.einsum("jab,jb->ja", Q[:, :, m], s[:, m]))
            s[:, u] = -_upper_solve(r_, rhs[..., None])[..., 0]
        rho = np.einsum("jab,jb->ja", Q, s)  # Q s per mode
        r = (rho @ self.phi).T  # Φᵀ Q s, (Nᵢ, Nⱼ)
        if not jacobian:
            return r, None, s.T
        D = real_times(self.stack.reshape(p * ndof, ndof), s.T)  # Xₖ s, rows (k, a)
        D = D.reshape(p, ndof, -1).transpose(2, 1, 0) * scale[:, None, :]  # (Nⱼ, ndof, p)
        if len(u):  # Xₖ[u, :] ρ, (Nⱼ, u, p)
            E = real_times(self.stack_u, rho.T).reshape(p, len(u), -1).transpose(2, 1, 0)
            grad = qu.conj().transpose(0, 2, 1) @ D + E * scale.conj()[:, None, :]
            du = -_upper_solve(r_, _upper_solve(r_, grad, adjoint=True))
            D = D + qu @ du
        jac = np.einsum("ai,jak->ijk", self.phi, D, optimize=True)
        return r, jac, s.T

    def real_residual(self, x: np.ndarray):
        r, jac, shapes = self._evaluate(x)
        w = self.weights(shapes).reshape(r.shape)
        wr, wj = (w * r).reshape(-1), (w[:, :, None] * jac).reshape(-1, len(x))
        return np.concatenate([wr.real, wr.imag]), np.vstack([wj.real, wj.imag])


def _upper_solve(R: np.ndarray, b: np.ndarray, adjoint: bool = False) -> np.ndarray:
    """R⁻¹b (or R⁻ᴴb) for a stack of upper-triangular R (…, n, n) and b (…, n, k)."""
    A = R.conj().transpose(0, 2, 1) if adjoint else R
    return np.linalg.solve(A, b)


def solve_joint(problem: JointProblem, A: np.ndarray, b: np.ndarray, start: np.ndarray | None,
                max_nfev: int, tol: float) -> tuple[np.ndarray, int, bool]:
    """Levenberg–Marquardt in the null space of the constraints Ax = b; returns x, evaluations
    and whether it converged (False: stopped at ``max_nfev``)."""
    p = problem.stack.shape[0]
    null = sl.null_space(A) if len(A) else np.eye(p)
    x0 = np.linalg.lstsq(A, b, rcond=None)[0] if len(A) else np.zeros(p)
    cache: dict = {}

    def evaluate(z: np.ndarray):
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = problem.real_residual(x0 + null @ z)
        return cache[key]

    z_start = np.zeros(null.shape[1]) if start is None else null.T @ (start - x0)
    sol = so.least_squares(lambda z: evaluate(z)[0], z_start, jac=lambda z: evaluate(z)[1] @ null,
                           method="lm", x_scale="jac", xtol=tol, ftol=max(tol, 1e-10),
                           gtol=max(tol, 1e-10),
                           max_nfev=max_nfev)
    return x0 + null @ sol.x, int(sol.nfev), bool(sol.status > 0)
