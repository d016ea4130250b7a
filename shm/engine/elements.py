"""Element kernels, vectorized across all elements of one type (global coordinates).

Each kernel takes arrays with one entry per element and returns stacked element matrices of shape
(n_elements, d, d). Local DOF order: frame2d (ux₁, uy₁, rz₁, ux₂, uy₂, rz₂); truss2d (ux₁, uy₁,
ux₂, uy₂); spring (u₁, u₂) or (u₁) to ground.
"""

from __future__ import annotations

import numpy as np

FRAME_DOFS = ("ux", "uy", "rz")
TRUSS_DOFS = ("ux", "uy")


def _geometry(xy1: np.ndarray, xy2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(xy2, float) - np.asarray(xy1, float)
    length = np.hypot(d[:, 0], d[:, 1])
    return length, d[:, 0] / length, d[:, 1] / length


def _frame_rotation(c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """T with local = T·global, (n, 6, 6)."""
    t = np.zeros((len(c), 6, 6))
    for o in (0, 3):
        t[:, o, o], t[:, o, o + 1] = c, s
        t[:, o + 1, o], t[:, o + 1, o + 1] = -s, c
        t[:, o + 2, o + 2] = 1.0
    return t


def _to_global(local: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.einsum("nab,nbc,ncd->nad", t.transpose(0, 2, 1), local, t)


def frame2d_stiffness(xy1, xy2, E, A, I) -> tuple[np.ndarray, np.ndarray]:
    """Euler–Bernoulli frame stiffness split into (axial part, bending part), each (n, 6, 6)."""
    length, c, s = _geometry(xy1, xy2)
    L = length
    ea, ei = np.asarray(E) * np.asarray(A) / L, np.asarray(E) * np.asarray(I) / L**3
    n = len(L)
    ax = np.zeros((n, 6, 6))
    ax[:, 0, 0] = ax[:, 3, 3] = ea
    ax[:, 0, 3] = ax[:, 3, 0] = -ea
    b = np.zeros((n, 6, 6))
    idx = np.array([1, 2, 4, 5])
    kb = np.array([[12, 6, -12, 6], [6, 4, -6, 2], [-12, -6, 12, -6], [6, 2, -6, 4]], float)
    powers = np.array([[0, 1, 0, 1], [1, 2, 1, 2], [0, 1, 0, 1], [1, 2, 1, 2]])
    b[:, idx[:, None], idx[None, :]] = ei[:, None, None] * kb * L[:, None, None] ** powers
    t = _frame_rotation(c, s)
    return _to_global(ax, t), _to_global(b, t)


def frame2d_mass(xy1, xy2, rho, A, lumped: np.ndarray | bool = False) -> np.ndarray:
    """Consistent (or, where ``lumped``, lumped) frame mass, (n, 6, 6)."""
    L, c, s = _geometry(xy1, xy2)
    m = np.asarray(rho) * np.asarray(A) * L
    n = len(L)
    loc = np.zeros((n, 6, 6))
    loc[:, 0, 0] = loc[:, 3, 3] = m / 3
    loc[:, 0, 3] = loc[:, 3, 0] = m / 6
    idx = np.array([1, 2, 4, 5])
    mb = np.array([[156, 22, 54, -13], [22, 4, 13, -3], [54, 13, 156, -22], [-13, -3, -22, 4]],
                  float) / 420
    powers = np.array([[0, 1, 0, 1], [1, 2, 1, 2], [0, 1, 0, 1], [1, 2, 1, 2]])
    loc[:, idx[:, None], idx[None, :]] = m[:, None, None] * mb * L[:, None, None] ** powers
    consistent = _to_global(loc, _frame_rotation(c, s))
    lumped = np.broadcast_to(np.asarray(lumped, bool), (n,))
    if lumped.any():
        diag = np.zeros((n, 6, 6))
        for k in (0, 1, 3, 4):
            diag[:, k, k] = m / 2
        consistent[lumped] = diag[lumped]
    return consistent


def truss2d_stiffness(xy1, xy2, E, A) -> np.ndarray:
    L, c, s = _geometry(xy1, xy2)
    g = np.stack([-c, -s, c, s], axis=1)  # axial strain direction
    return (np.asarray(E) * np.asarray(A) / L)[:, None, None] * np.einsum("na,nb->nab", g, g)


def truss2d_mass(xy1, xy2, rho, A, lumped: np.ndarray | bool = False) -> np.ndarray:
    L, _, _ = _geometry(xy1, xy2)
    m = np.asarray(rho) * np.asarray(A) * L
    consistent = np.array([[2, 0, 1, 0], [0, 2, 0, 1], [1, 0, 2, 0], [0, 1, 0, 2]], float) / 6
    out = m[:, None, None] * consistent
    lumped = np.broadcast_to(np.asarray(lumped, bool), (len(m),))
    out[lumped] = m[lumped, None, None] * np.eye(4) / 2
    return out


def two_node_spring(k: np.ndarray) -> np.ndarray:
    """k·[[1, −1], [−1, 1]] for each value of k, (n, 2, 2)."""
    return np.asarray(k, float)[:, None, None] * np.array([[1.0, -1.0], [-1.0, 1.0]])


def frame2d_geometric_stiffness(xy1, xy2, N) -> np.ndarray:
    """Geometric stiffness of a frame element under axial force N (tension positive), (n, 6, 6).

    The consistent Euler–Bernoulli form N/(30L)·[36, 3L, −36, 3L; …] on the transverse DOFs plus
    N/L on the axial-transverse string term.
    """
    L, c, s = _geometry(xy1, xy2)
    n = len(L)
    loc = np.zeros((n, 6, 6))
    idx = np.array([1, 2, 4, 5])
    kg = np.array([[36, 3, -36, 3], [3, 4, -3, -1], [-36, -3, 36, -3], [3, -1, -3, 4]], float)
    powers = np.array([[0, 1, 0, 1], [1, 2, 1, 2], [0, 1, 0, 1], [1, 2, 1, 2]])
    scale = np.asarray(N, float) / (30 * L)
    loc[:, idx[:, None], idx[None, :]] = scale[:, None, None] * kg * L[:, None, None] ** powers
    return _to_global(loc, _frame_rotation(c, s))
