"""Modal analysis: complex eigenpairs of (λ²M + λC + K)φ = 0, MAC, pairing, mode families.

Dense models go through the symmetric state-space pencil of Eqs. 5–6 with λ scaled by
√(‖K‖/‖M‖), then each pair is refined by Newton steps on the quadratic eigenproblem until its
relative residual ‖(λ²M+λC+K)φ‖/‖Kφ‖ is at round-off (≈1e-13 on the paper's beam, where an
unscaled solve leaves ≈2e-7). Undamped and classically damped models get real modes. Large sparse
models: the lowest modes by shift-invert Lanczos, damped ones projected on them and refined in
full.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sl
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from scipy.optimize import linear_sum_assignment

from shm.engine.basis import real_times
from shm.errors import ShmError

DENSE_LIMIT = 1500  # DOFs above which sparse solvers are used
# DOFs above which a few damped modes come from the lowest real modes (projected, then Newton on
# the sparse matrices) instead of the dense 2n state space, whose cost grows as n³: plane frames
# of 99, 297 and 666 DOFs took 0.05, 0.96 and 18 s for 20 modes that way, 0.08, 0.13 and 0.21 s
# projected and refined (eigenvalues equal to 3e-13)
STATE_SPACE_LIMIT = 100
PROPORTIONAL_TOL = 1e-10
MODE_FAMILIES = ("bending", "axial")  # what :func:`with_families` labels a frame's modes


@dataclass(frozen=True)
class Modes:
    """Oscillatory modes: eigenvalues (Im λ > 0, ascending |λ|) and shapes as columns."""

    eigenvalues: np.ndarray
    shapes: np.ndarray
    dofs: tuple[str, ...]
    residuals: np.ndarray
    families: tuple[str, ...] | None = None
    n_nonoscillatory: int = 0

    def __len__(self) -> int:
        return len(self.eigenvalues)

    @property
    def frequency_hz(self) -> np.ndarray:
        return np.abs(self.eigenvalues) / (2 * np.pi)

    @property
    def damping_ratio(self) -> np.ndarray:
        return -self.eigenvalues.real / np.abs(self.eigenvalues)

    def select(self, index: Sequence[int] | np.ndarray) -> Modes:
        index = np.asarray(index, int)
        fam = None if self.families is None else tuple(self.families[i] for i in index)
        return Modes(self.eigenvalues[index], self.shapes[:, index], self.dofs,
                     self.residuals[index], fam)

    def of_family(self, family: str | None) -> Modes:
        """The modes of one family ('bending', 'axial'); all modes when None or not known."""
        if family is None or self.families is None:
            return self
        return self.select([k for k, f in enumerate(self.families) if f == family])

    def on(self, dofs: Sequence[str]) -> np.ndarray:
        """Shapes restricted to named DOFs."""
        pos = {d: k for k, d in enumerate(self.dofs)}
        return self.shapes[[pos[d] for d in dofs]]


@dataclass(frozen=True)
class RealModes:
    """Mass-normalized real modes of (K, M): ω² ascending and Φ with ΦᵀMΦ = I."""

    omega2: np.ndarray
    shapes: np.ndarray


# ----------------------------------------------------------------------------- solvers

def _dense(a) -> np.ndarray:
    return a.toarray() if sp.issparse(a) else np.asarray(a, float)


def real_modes(K, M, n: int | None = None) -> RealModes:
    """Lowest ``n`` (all when None) mass-normalized modes of K φ = ω² M φ."""
    ndof = K.shape[0]
    if ndof <= DENSE_LIMIT or n is None or n >= ndof - 1:
        sub = None if n is None else (0, min(n, ndof) - 1)
        w2, phi = sl.eigh(_dense(K), _dense(M), subset_by_index=sub)
    else:
        w2, phi = spl.eigsh(sp.csc_array(K), k=n, M=sp.csc_array(M), sigma=0.0, which="LM")
        order = np.argsort(w2)
        w2, phi = w2[order], phi[:, order]
        phi = phi / np.sqrt(np.einsum("ik,ik->k", phi, M @ phi))
    return RealModes(w2, phi)


def quadratic_residual(K, C, M, lam: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """‖(λ²M + λC + K)φ‖ / ‖Kφ‖ per column."""
    kp, cp, mp = K @ phi, C @ phi, M @ phi
    r = kp + lam * cp + lam**2 * mp
    return np.linalg.norm(r, axis=0) / np.linalg.norm(kp, axis=0)


def _newton_refine(K, C, M, lam: complex, phi: np.ndarray, max_steps: int = 8,
                   tol: float = 1e-14) -> tuple[complex, np.ndarray]:
    """Newton on the bordered quadratic eigenproblem, normalization v·φ = 1 with v = φ₀*.

    Stops when the relative residual ‖Q(λ)φ‖/‖Kφ‖ no longer drops below ``tol`` or after
    ``max_steps`` (quadratic convergence: two or three steps from a scaled dense solve).
    """
    v = phi.conj() / np.vdot(phi, phi)
    sparse = sp.issparse(K)
    best = (quadratic_residual(K, C, M, lam, phi[:, None])[0], lam, phi)
    for _ in range(max_steps):
        Q = K + lam * C + lam**2 * M
        dq = (C + 2 * lam * M) @ phi
        r = -(Q @ phi)
        if sparse:
            top = sp.hstack([sp.csc_array(Q), sp.csc_array(dq[:, None])])
            bordered = sp.vstack([top, sp.csc_array(np.append(v, 0.0)[None, :])]).tocsc()
            step = spl.spsolve(bordered, np.append(r, 1.0 - v @ phi))
        else:
            bordered = np.block([[Q, dq[:, None]], [np.append(v, 0.0)[None, :]]])
            step = np.linalg.solve(bordered, np.append(r, 1.0 - v @ phi))
        phi, lam = phi + step[:-1], lam + step[-1]
        res = quadratic_residual(K, C, M, lam, phi[:, None])[0]
        if res >= best[0]:
            break
        best = (res, lam, phi)
        if res < tol:
            break
    return best[1], best[2]


def complex_modes(K, C, M, dofs: Sequence[str] | None = None, n: int | None = None,
                  refine: bool = True) -> Modes:
    """Oscillatory eigenpairs of (λ²M + λC + K)φ = 0, lowest ``n`` by |λ| (all when None).

    Shapes are normalized to their largest entry. Real modes are returned (with complex
    eigenvalues from modal damping) when C is zero or classically proportional.
    """
    ndof = K.shape[0]
    dofs = tuple(dofs) if dofs is not None else tuple(str(k) for k in range(ndof))
    large = n is not None and ndof > STATE_SPACE_LIMIT  # projected (see STATE_SPACE_LIMIT)
    n_real = None if not large else min(ndof - 2, max(2 * n, n + 20))
    rm = real_modes(K, M, n_real)
    cm = rm.shapes.T @ (C @ rm.shapes)
    off = cm - np.diag(np.diag(cm))
    scale = max(np.abs(np.diag(cm)).max(initial=0.0), 1e-300)
    if not np.any(C.data if sp.issparse(C) else C) or np.abs(off).max() <= PROPORTIONAL_TOL * \
            scale:
        lam, phi = _classical(rm, np.diag(cm))
    elif large:
        lam, phi = _projected(K, C, M, rm, cm)
    else:
        lam, phi = _state_space(_dense(K), _dense(C), _dense(M))
    keep = lam.imag > 1e-12 * np.abs(lam)
    n_nonosc = int(np.count_nonzero(~keep))
    lam, phi = lam[keep], phi[:, keep]
    order = np.argsort(np.abs(lam), kind="stable")[: n if n is not None else None]
    lam, phi = lam[order], phi[:, order]
    if refine:
        if large and not sp.issparse(K):  # Newton's bordered solves stay sparse
            K, C, M = (sp.csr_array(np.asarray(A, float)) for A in (K, C, M))
        for k in range(len(lam)):
            lam[k], phi[:, k] = _newton_refine(K, C, M, lam[k], phi[:, k])
    phi = normalize_largest(phi)
    return Modes(lam, phi, dofs, quadratic_residual(K, C, M, lam, phi),
                 n_nonoscillatory=n_nonosc)


def _classical(rm: RealModes, modal_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """λ = −c/2 + i√(ω² − c²/4) for each real mode (classical damping)."""
    half = modal_c / 2
    lam = -half + 1j * np.sqrt((rm.omega2 - half**2).astype(complex))
    return lam, rm.shapes.astype(complex)


def _state_space(K, C, M) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 5–6 with λ = s·μ, s = √(‖K‖/‖M‖), so that the pencil is balanced."""
    s = np.sqrt(np.linalg.norm(K, 1) / np.linalg.norm(M, 1))
    z = np.zeros_like(K)
    A = np.block([[C / s, M], [M, z]])
    B = np.block([[-K / s**2, z], [z, M]])
    mu, vec = sl.eig(B, A)
    finite = np.isfinite(mu)
    return s * mu[finite], vec[: K.shape[0], finite]


def _projected(K, C, M, rm: RealModes, cm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Damped modes of a large model in the basis of its lowest real modes (refined later)."""
    lam, q = _state_space(np.diag(rm.omega2), cm, np.eye(len(rm.omega2)))
    return lam, real_times(rm.shapes, q)


# ----------------------------------------------------------------------------- model helpers

def model_modes(model, n: int | None = None, alpha=None, beta=None, gamma=None,
                family: str | None = None) -> Modes:
    """Modes of a :class:`~shm.engine.model.Model` (with optional corrections), classified by
    family."""
    K, C, M = (model.dense_matrices if model.ndof <= DENSE_LIMIT else model.matrices)(
        alpha, beta, gamma)
    wanted = None if n is None else (n if family is None else 2 * n + 10)
    modes = complex_modes(K, C, M, model.dofs, wanted)
    modes = with_families(model, modes)
    if family is not None:
        modes = modes.of_family(family)
    return modes.select(np.arange(min(n, len(modes)))) if n is not None else modes


def massless(model) -> ShmError:
    """Why the baseline's K φ = ω² M φ has no solution (eigh's Cholesky of M failed): the free
    DOFs without mass, named — a zero density or a zero lumped mass leaves them, and the modes
    of a model need M positive definite (condense massless DOFs out of the model first)."""
    diagonal = model.M.diagonal()
    empty = [d for d, m in zip(model.dofs, diagonal, strict=True) if not m > 0]
    if not empty:
        return ShmError("the mass matrix is not positive definite (a negative lumped mass?)",
                        model.source)
    more = f" (and {len(empty) - 1} more DOFs)" if len(empty) > 1 else ""
    return ShmError(f"DOF {empty[0]} has no mass{more}: a zero density or lumped mass? "
                    "(modes need mass at every free DOF)", model.source)


def baseline_modes(model, n: int | None = None) -> Modes:
    """:func:`model_modes` of the model as it stands; a mass matrix without a solution is bad
    input (the :func:`massless` error naming the DOF), not a LinAlgError."""
    try:
        return model_modes(model, n)
    except np.linalg.LinAlgError:
        raise massless(model) from None


def with_families(model, modes: Modes) -> Modes:
    """Label each mode 'bending' or 'axial' by where its strain energy lives (frames only)."""
    if not {"axial", "bending"} <= set(model.energy):
        return modes
    phi = modes.shapes
    e_ax = np.real(np.einsum("ik,ik->k", phi.conj(), model.energy["axial"] @ phi))
    e_b = np.real(np.einsum("ik,ik->k", phi.conj(), model.energy["bending"] @ phi))
    fam = tuple("axial" if a > b else "bending" for a, b in zip(e_ax, e_b, strict=True))
    return Modes(modes.eigenvalues, modes.shapes, modes.dofs, modes.residuals, fam,
                 modes.n_nonoscillatory)


# ----------------------------------------------------------------------------- correlation

def mac(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Modal assurance criterion |aᴴb|² / (aᴴa · bᴴb) between the columns of ``a`` and ``b``.

    Vectors give a scalar; (n, p) and (n, q) arrays give a (p, q) matrix (0 for a zero column).
    """
    a, b = np.asarray(a), np.asarray(b)
    a2, b2 = np.atleast_2d(a.T).T, np.atleast_2d(b.T).T
    cross = np.abs(a2.conj().T @ b2) ** 2
    norms = np.outer(np.sum(np.abs(a2) ** 2, axis=0), np.sum(np.abs(b2) ** 2, axis=0))
    out = np.divide(cross, norms, out=np.zeros_like(cross), where=norms > 0)
    return out[0, 0] if a.ndim == 1 and b.ndim == 1 else out


def mpc(shape: np.ndarray) -> np.ndarray:
    """Modal phase collinearity |Σφ²|² / (Σ|φ|²)² ∈ [0, 1] (1: every entry in phase).

    Equal to ((s₁ − s₂)/(s₁ + s₂))² with s₁, s₂ the eigenvalues of the scatter of the real and
    imaginary parts; invariant to complex scaling. Columns of a 2-D array are shapes.
    """
    shape = np.asarray(shape)
    num = np.abs(np.sum(shape**2, axis=0)) ** 2
    den = np.sum(np.abs(shape) ** 2, axis=0) ** 2
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0)


def normalize_largest(shapes: np.ndarray) -> np.ndarray:
    """Each column (or a vector) divided by its entry of largest modulus, which becomes 1 + 0j."""
    shapes = np.asarray(shapes)
    flat = shapes.ndim == 1
    s2 = shapes[:, None] if flat else shapes
    k = np.argmax(np.abs(s2), axis=0)
    cols = np.arange(s2.shape[1])
    out = s2 / s2[k, cols]
    out[k, cols] = 1.0
    return out[:, 0] if flat else out


@dataclass(frozen=True)
class Pairing:
    """Which measured mode goes with which analytical mode, and what did not pair."""

    measured: np.ndarray  # indices into the measured modes
    analytical: np.ndarray  # the analytical partner of each
    mac: np.ndarray  # MAC of each pair
    frequency_error: np.ndarray  # (f_measured − f_analytical)/f_analytical per pair
    unpaired_measured: tuple[int, ...] = ()
    unpaired_analytical: tuple[int, ...] = ()
    reasons: dict[int, str] = field(default_factory=dict)  # measured index → why unpaired


REFUSED = 1e6  # cost of a refused pair in the assignment (admissible costs are below 3)


def pair_modes(measured_eigenvalues: np.ndarray, measured_shapes: np.ndarray,
               analytical: Modes, dofs: Sequence[str], mac_min: float = 0.8,
               max_frequency_error: float = 0.3, frequency_weight: float = 1.0) -> Pairing:
    """One-to-one assignment of measured to analytical modes by MAC and frequency.

    Cost of a pair: (1 − MAC) + w·|Δf|/f; pairs below ``mac_min`` or beyond
    ``max_frequency_error`` are refused, and those modes reported unpaired. A refused pair costs
    ``REFUSED``, more than any admissible assignment: the assignment pairs as many modes as can
    be paired, and only then the closest — an estimate without its first mode is not paired one
    mode over (its 2nd measured with the 1st analytical, and so on), as a cost unbounded in
    frequency would.
    """
    shapes_a = analytical.on(dofs)
    m = mac(measured_shapes, shapes_a)
    fm = np.abs(measured_eigenvalues) / (2 * np.pi)
    fa = analytical.frequency_hz
    rel = (fm[:, None] - fa[None, :]) / fa[None, :]
    cost = (1 - m) + frequency_weight * np.abs(rel)
    admissible = (m >= mac_min) & (np.abs(rel) <= max_frequency_error)
    rows, cols = linear_sum_assignment(np.where(admissible, cost, REFUSED))
    ok = admissible[rows, cols]
    reasons = {}
    for r_, good in zip(rows, ok, strict=True):
        if not good:
            c_ = int(np.argmin(cost[r_]))
            reasons[int(r_)] = (f"best partner analytical mode {c_ + 1} at {fa[c_]:.4g} Hz has "
                                f"MAC {m[r_, c_]:.3f} and frequency error {rel[r_, c_]:+.1%}")
    for r_ in set(range(len(fm))) - set(rows.tolist()):
        reasons[int(r_)] = "more measured modes than analytical modes to pair with"
    rows, cols = rows[ok], cols[ok]
    order = np.argsort(rows)
    rows, cols = rows[order], cols[order]
    return Pairing(rows, cols, m[rows, cols], rel[rows, cols],
                   tuple(sorted(reasons)), tuple(sorted(set(range(len(fa))) - set(cols.tolist()))),
                   reasons)
