"""How large a CMCM misfit noise explains, and the coefficients' covariance: first-order noise
propagation through the cross equations.

For measured modes with shape noise δφ (per entry, complex) and eigenvalue noise (δf, δζ), the
weighted cross-equation residual r = W Φᵀ Q'(λⱼ) φⱼ (Eq. 20, shapes completed by the solve's
expansion) moves by δr = N ξ, ξ ~ N(0, I), with N from the derivatives of r in every noise
variable (:func:`noise_map`). After the least-squares fit (Jacobian J, projector H),
r ≈ (I − H) δr, so T = ‖r‖² has

    E[T] = ‖(I − H)N‖²_F,   Var[T] = 2‖((I − H)N)ᵀ(I − H)N‖²_F,

and is compared with a scaled χ² of Satterthwaite's degrees of freedom. The same quantities give
the parameter covariance J⁺NNᵀJ⁺ᵀ (the CMCM answer's, :func:`statistics`), score tests of extra
columns (a candidate's χ²₁ at a zero coefficient), and the uncertainty of predictions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sl
from scipy import special

from shm.engine.measurement import Measurement, Noise, eigenvalue_derivatives
from shm.estimates import eigenvalue_from


@dataclass(frozen=True)
class Misfit:
    """The weighted CMCM residual and what noise makes of it (see the module docstring)."""

    T: float  # ‖r‖²
    mean: float  # E[T] from noise
    var: float  # Var[T] from noise
    p_value: float
    residual: np.ndarray = field(repr=False)
    jacobian: np.ndarray = field(repr=False)  # (n, p), ∂r/∂x
    noise_map: np.ndarray = field(repr=False)  # (n, q), Σ_r = N Nᵀ
    basis: np.ndarray = field(repr=False)  # orthonormal range of J
    covariance: np.ndarray = field(repr=False)  # (p, p) of the coefficients

    @property
    def ratio(self) -> float:
        """T / E[T]: about 1 when noise explains the misfit."""
        return self.T / self.mean if self.mean > 0 else float("inf")

    @property
    def dof(self) -> float:
        return 2 * self.mean**2 / self.var if self.var > 0 else float("inf")

    def std(self, k: int) -> float:
        return float(np.sqrt(max(self.covariance[k, k], 0.0)))

    def score(self, columns: np.ndarray) -> np.ndarray:
        """χ²₁ score statistic of each extra Jacobian column (n, c) at a zero coefficient."""
        u = columns - self.basis @ (self.basis.T @ columns)
        s = columns.T @ self.residual
        v = np.sum((u.T @ self.noise_map) ** 2, axis=1)
        return np.where(v > 0, s**2 / np.where(v > 0, v, 1.0), 0.0)


def statistics(r: np.ndarray, J: np.ndarray, N: np.ndarray, noise_dof: float = np.inf,
               n_prior: int = 0) -> Misfit:
    """T, its noise distribution and the coefficient covariance from r, J and N.

    T/c is χ²(ν) (Satterthwaite); when the noise level is itself estimated with
    ``noise_dof`` degrees of freedom, (T/c)/ν is compared with F(ν, noise_dof) instead. The
    last ``n_prior`` rows are prior rows (x/σ): no noise of their own in T's distribution,
    unit noise in the covariance (so a direction only the prior fixes keeps the prior's std).
    """
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    u, s, vt = np.linalg.svd(J / scale, full_matrices=False)
    rank = int(np.count_nonzero(s > 1e-10 * (s[0] if len(s) else 0)))
    U = u[:, :rank]
    R = N - U @ (U.T @ N)
    gram = R.T @ R if R.shape[1] < R.shape[0] else R @ R.T
    mean = float(np.trace(gram))
    var = float(2 * np.sum(gram**2))
    T = float(r @ r)
    pinv = (vt[:rank].T / s[:rank]) @ U.T / scale[:, None]
    cov = pinv @ N @ (pinv @ N).T
    if n_prior:
        part = pinv[:, -n_prior:]
        cov = cov + part @ part.T
    return Misfit(T, mean, var, gram_tail_probability(T, gram, noise_dof), r, J, N, U, cov)


def gram_tail_probability(T: float, gram: np.ndarray, noise_dof: float = np.inf) -> float:
    """P(Q > T) for Q = ξᵀGξ, ξ ~ N(0, I), G symmetric (see :func:`tail_probability`)."""
    return tail_probability(T, gram_cumulants(gram), noise_dof)


def gram_cumulants(B: np.ndarray) -> tuple[float, float, float, float]:
    """(s, κ₁, κ₂, κ₃) of Q = ξᵀGξ scaled by s, for symmetric positive semi-definite G given
    as G itself or as any B with tr Bᵏ = tr Gᵏ — e.g. B = PS for G = PSP with P a projector
    (idempotent, traces cyclic), which spares forming G. From traces, no eigen-decomposition:
    κ₁ = tr G, κ₂ = 2 tr G², κ₃ = 8 tr G³, G scaled by s = tr G to keep tr G³ in range (s = 0
    for G = 0)."""
    top = float(np.trace(B))
    if top <= 0:
        return 0.0, 0.0, 0.0, 0.0
    B = B / top
    Bt = B.T
    return top, 1.0, 2 * float(np.vdot(B, Bt)), 8 * float(np.vdot(B @ B, Bt))


def tail_probability(T: float, cumulants: tuple[float, float, float, float],
                     noise_dof: float = np.inf) -> float:
    """P(Q > T) from Q's :func:`gram_cumulants`: Pearson's three-cumulant χ², which keeps the
    heavier tail when a few noise directions dominate; with an estimated noise level
    (``noise_dof``), the F distribution of the two-cumulant approximation when that is
    larger."""
    top, k1, k2, k3 = cumulants
    t = T / top if top > 0 else 0.0
    if k1 <= 0 or k2 <= 0 or k3 <= 0:
        return 0.0 if T > 0 else 1.0
    nu = 8 * k2**3 / k3**2
    p = float(special.chdtrc(nu, max((t - k1) * np.sqrt(2 * nu / k2) + nu, 0.0)))
    if np.isfinite(noise_dof):
        c, nu2 = k2 / (2 * k1), 2 * k1**2 / k2
        p = max(p, float(special.fdtrc(nu2, noise_dof, t / c / nu2)))
    return p


def noise_map(problem, matrices, shapes: np.ndarray, noise: Noise) -> np.ndarray:
    """N with Σ_r = NNᵀ for a :class:`~shm.engine.joint.JointProblem`'s residual: columns for
    each shape entry (re, im) and each mode's δf, δζ; the unmeasured entries follow the measured
    ones through the model at λ (none are when every DOF is measured).

    ``matrices``: the fitted K', C', M' (dense, or sparse to be made dense); ``shapes`` the
    measured shapes as the problem expanded them.
    """
    K, C, M = (a.toarray() if hasattr(a, "toarray") else np.asarray(a) for a in matrices)
    measured, phi = problem.measured, problem.phi
    m_idx, u_idx = measured.dof_index, problem.unmeasured
    ni, nj, m = phi.shape[1], measured.n, len(m_idx)
    w = np.asarray(problem.weights(shapes)).reshape(ni, nj)
    dlam = eigenvalue_derivatives(measured.eigenvalues)  # ∂λ/∂f, ∂λ/∂ζ
    cols = []
    for j, lam in enumerate(measured.eigenvalues):
        Q = K + lam * C + lam**2 * M
        if len(u_idx):
            q, _ = sl.qr(Q[:, u_idx], mode="economic")
            A = Q[:, m_idx] - q @ (q.conj().T @ Q[:, m_idx])
        else:
            A = Q[:, m_idx]
        A = w[:, j, None] * (phi.T @ A) * (noise.std_shape[:, j] / np.sqrt(2))[None, :]
        block = np.zeros((ni, nj, 2 * m + 2), complex)
        block[:, j, :m] = A
        block[:, j, m: 2 * m] = 1j * A
        stds = (noise.std_frequency_hz[j], noise.std_damping_ratio[j])
        if len(u_idx):
            block[:, j, 2 * m:] = _eigenvalue_columns(K, C, M, phi, w[:, j], measured, j,
                                                      u_idx) * np.array(stds)
        else:  # shapes fixed: r is holomorphic in λ
            dr = w[:, j] * (phi.T @ ((C + 2 * lam * M) @ shapes[:, j]))
            block[:, j, 2 * m:] = dr[:, None] * dlam[j][None, :] * np.array(stds)
        flat = block.reshape(ni * nj, -1)
        cols.append(np.vstack([flat.real, flat.imag]))
    return np.hstack(cols)


def _eigenvalue_columns(K, C, M, phi, w, measured: Measurement, j: int,
                        u_idx: np.ndarray) -> np.ndarray:
    """∂r/∂f and ∂r/∂ζ of mode j's residual when the unmeasured entries follow λ (central
    differences; the expansion is not holomorphic in λ)."""
    m_idx = measured.dof_index
    lam = measured.eigenvalues[j]

    def residual(lam_: complex) -> np.ndarray:
        Q = K + lam_ * C + lam_**2 * M
        s = np.zeros(K.shape[0], complex)
        s[m_idx] = measured.shapes[:, j]
        s[u_idx] = -np.linalg.lstsq(Q[:, u_idx], Q[:, m_idx] @ s[m_idx], rcond=None)[0]
        return w * (phi.T @ (Q @ s))

    f, zeta = abs(lam) / 2 / np.pi, -lam.real / abs(lam)
    out = np.zeros((len(w), 2), complex)
    for k, (df, dz) in enumerate(((1e-6 * f, 0.0), (0.0, 1e-6 * max(zeta, 1e-3)))):
        hi = residual(eigenvalue_from(f + df, zeta + dz))
        lo = residual(eigenvalue_from(f - df, zeta - dz))
        out[:, k] = (hi - lo) / (2 * (df + dz))
    return out


def fixed_shape_noise_covariance(products: tuple[np.ndarray, np.ndarray, np.ndarray],
                                 weights: np.ndarray, measured: Measurement, noise: Noise,
                                 shapes: np.ndarray,
                                 transform: np.ndarray | None = None) -> np.ndarray:
    """NNᵀ of the cross equations' noise for shapes completed by a fixed map (complete,
    SEREP, Guyan: φ = T φ_m, ``transform`` T; None: every DOF measured), all modes at once.

    ``products``: ΦᵀK', ΦᵀC', ΦᵀM' (Nᵢ, ndof) of the fitted model. Per mode, the complex map
    A = W Φᵀ Q(λ) T of the shape noise gives the block [[Re H, −Im H], [Im H, Re H]] with
    H = A diag(σ²/2) Aᴴ, plus the eigenvalue terms."""
    pk, pc, pm = products
    lam = measured.eigenvalues
    ni, nj = pk.shape[0], measured.n
    w = np.asarray(weights).reshape(ni, nj).T  # (Nⱼ, Nᵢ)
    dq = w * ((pc @ shapes).T + 2 * lam[:, None] * (pm @ shapes).T)  # W Φᵀ(C + 2λM)φ
    if transform is not None:
        pk, pc, pm = pk @ transform, pc @ transform, pm @ transform
    elif not np.array_equal(measured.dof_index, np.arange(pk.shape[1])):  # (in order: as is)
        pk, pc, pm = (a[:, measured.dof_index] for a in (pk, pc, pm))
    A = pk + lam[:, None, None] * pc + (lam**2)[:, None, None] * pm
    A *= w[:, :, None] * (noise.std_shape.T / np.sqrt(2))[:, None, :]  # (Nⱼ, Nᵢ, m)
    H = A @ A.conj().transpose(0, 2, 1)  # shapes
    d = eigenvalue_derivatives(lam)
    d[:, 0] *= noise.std_frequency_hz
    d[:, 1] *= noise.std_damping_ratio
    g = dq[:, :, None] * d[:, None, :]  # (Nⱼ, Nᵢ, 2)
    parts = np.concatenate([g.real, g.imag], axis=1)  # (Nⱼ, 2Nᵢ, 2)
    block = parts @ parts.transpose(0, 2, 1)  # (Nⱼ, 2Nᵢ, 2Nᵢ): eigenvalue terms
    block[:, :ni, :ni] += H.real
    block[:, ni:, ni:] += H.real
    block[:, :ni, ni:] -= H.imag
    block[:, ni:, :ni] += H.imag
    S = np.zeros((2, ni, nj, 2, ni, nj))  # rows and columns: (re|im, i, j), as the equations
    j = np.arange(nj)
    S[:, :, j, :, :, j] = block.reshape(nj, 2, ni, 2, ni)
    return S.reshape(2 * ni * nj, 2 * ni * nj)
