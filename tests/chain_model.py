"""A 5-DOF spring–mass chain with discrete dashpots: non-proportional damping, complex modes.

Shared by the recording and identification tests. Masses m1…m5 (DOFs ``m1.ux`` … ``m5.ux``),
springs from the ground to m1 and between neighbours, a light Rayleigh part (0.3·M + 1e-4·K)
plus a dashpot from m1 to the ground (6 N·s/m) and one between m3 and m4 (6 N·s/m).
Modes: 2.58, 6.26, 9.65, 12.38, 14.33 Hz; damping 1.6–4.7 %; MPC down to 0.92.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

DOFS = tuple(f"m{i}.ux" for i in range(1, 6))


def _connect(matrix: np.ndarray, i: int | None, j: int, value: float) -> None:
    """Add a two-node element between DOFs i and j (i None: between the ground and j)."""
    matrix[j, j] += value
    if i is not None:
        matrix[i, i] += value
        matrix[i, j] -= value
        matrix[j, i] -= value


def chain(c_ground: float = 6.0, c_mid: float = 6.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, C, M) of the chain."""
    m = np.array([2.0, 1.5, 1.2, 1.0, 0.8])
    k = np.array([4e3, 3.5e3, 3e3, 2.5e3, 2e3])
    K = np.zeros((5, 5))
    for e in range(5):
        _connect(K, e - 1 if e else None, e, k[e])
    M = np.diag(m)
    C = 0.3 * M + 1e-4 * K
    _connect(C, None, 0, c_ground)
    _connect(C, 2, 3, c_mid)
    return K, C, M


def exact_modes(K, C, M) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (Im > 0, ascending |λ|) and displacement shapes of the quadratic problem."""
    n = K.shape[0]
    a = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam, vec = sla.eig(a)
    keep = lam.imag > 0
    lam, vec = lam[keep], vec[:n, keep]
    order = np.argsort(np.abs(lam))
    return lam[order], vec[:, order]
