"""An independent truth for the paper's beam: a finely meshed Timoshenko cantilever (shear
deformation and rotary inertia, which the model's Euler–Bernoulli frame elements leave out),
assembled here with numpy and solved with scipy's state-space eigensolver — no ``shm`` code.

Steel bar 25 mm × 50 mm, 1 m, bending in the 50 mm direction (L/h = 20), clamped at x = 0;
stiffness-proportional damping C = βK. :func:`modes` returns its lowest bending modes sampled
at x = 0.1 … 1.0 m, as transverse displacements (the model's ``n1.uy`` … ``n10.uy``);
:func:`matrices` its K, C, M and those sensors' DOFs (to record it).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sl

E, NU, RHO = 2.05e11, 0.3, 7860.0
B, H, LENGTH = 0.025, 0.05, 1.0
AREA, INERTIA = B * H, B * H**3 / 12
KAPPA = 10 * (1 + NU) / (12 + 11 * NU)  # Cowper's shear coefficient of a rectangle


def element(h: float) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness and mass of one element on (u₁, w₁, θ₁, u₂, w₂, θ₂)."""
    g = E / (2 * (1 + NU))
    phi = 12 * E * INERTIA / (KAPPA * g * AREA * h**2)
    kb = E * INERTIA / ((1 + phi) * h**3) * np.array([
        [12, 6 * h, -12, 6 * h], [6 * h, (4 + phi) * h**2, -6 * h, (2 - phi) * h**2],
        [-12, -6 * h, 12, -6 * h], [6 * h, (2 - phi) * h**2, -6 * h, (4 + phi) * h**2]])
    mt = RHO * AREA * h / 420 * np.array([
        [156, 22 * h, 54, -13 * h], [22 * h, 4 * h**2, 13 * h, -3 * h**2],
        [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h**2, -22 * h, 4 * h**2]])
    mr = RHO * INERTIA / (30 * h) * np.array([
        [36, 3 * h, -36, 3 * h], [3 * h, 4 * h**2, -3 * h, -h**2],
        [-36, -3 * h, 36, -3 * h], [3 * h, -h**2, -3 * h, 4 * h**2]])
    k, m = np.zeros((6, 6)), np.zeros((6, 6))
    axial, bend = [0, 3], [1, 2, 4, 5]
    k[np.ix_(axial, axial)] = E * AREA / h * np.array([[1, -1], [-1, 1]])
    m[np.ix_(axial, axial)] = RHO * AREA * h / 6 * np.array([[2, 1], [1, 2]])
    k[np.ix_(bend, bend)], m[np.ix_(bend, bend)] = kb, mt + mr
    return k, m


def matrices(n_elements: int = 40, beta: float = 2e-5
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """(K, C, M) on the free DOFs (u, w, θ per node from x = h on) and the positions of the
    transverse DOFs at x = 0.1 … 1.0 m."""
    h = LENGTH / n_elements
    n = 3 * (n_elements + 1)
    K, M = np.zeros((n, n)), np.zeros((n, n))
    k, m = element(h)
    for e in range(n_elements):
        idx = np.arange(3 * e, 3 * e + 6)
        K[np.ix_(idx, idx)] += k
        M[np.ix_(idx, idx)] += m
    K, M = K[3:, 3:], M[3:, 3:]  # clamped at x = 0
    sensors = [3 * (round(j * n_elements / 10) - 1) + 1 for j in range(1, 11)]
    return K, beta * K, M, sensors


def modes(n_elements: int = 40, beta: float = 2e-5, n_modes: int = 4
          ) -> tuple[np.ndarray, np.ndarray]:
    """(eigenvalues, shapes at x = 0.1 … 1.0 m, transverse) of the lowest bending modes."""
    K, C, M, sensors = matrices(n_elements, beta)
    size = K.shape[0]
    z = np.zeros((size, size))
    lam, vec = sl.eig(np.block([[z, np.eye(size)],
                                [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]]))
    keep = lam.imag > 0
    lam, phi = lam[keep], vec[:size, keep]
    w, u = phi[1::3], phi[0::3]
    bending = np.linalg.norm(w, axis=0) > np.linalg.norm(u, axis=0)
    lam, phi = lam[bending], phi[:, bending]
    order = np.argsort(np.abs(lam))[:n_modes]
    return lam[order], phi[sensors][:, order]
