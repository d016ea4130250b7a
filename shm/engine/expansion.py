"""Incomplete measured shapes: Guyan reduction, SEREP and modal-dynamic-residual expansion.

A measured shape known on ``m`` of the model's DOFs is completed to all DOFs so that the CMCM
cross terms can be formed:

- ``guyan``: static condensation T = [I; −K_ss⁻¹K_sm] of the baseline (the paper's scheme);
- ``serep``: the measured part fitted by analytical modes, Φ_full = Φ (Φ_m⁺ φ_m);
- ``dynamic``: the unmeasured entries chosen to minimize the modal dynamic residual
  ‖(K' + λC' + λ²M') φ‖ over *all* rows with the current model at the measured λ (NOTES.md);
  iterated with the update, it converges to an exact fit on noise-free data.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from shm.engine.modal import DENSE_LIMIT

METHODS = ("complete", "guyan", "serep", "dynamic")


def guyan_transform(K, measured: np.ndarray) -> np.ndarray:
    """T (ndof × m) with x = T x_m from static condensation on the measured DOFs."""
    ndof = K.shape[0]
    other = np.setdiff1d(np.arange(ndof), measured)
    T = np.zeros((ndof, len(measured)))
    T[measured, np.arange(len(measured))] = 1.0
    if len(other):
        Kd = K.tocsc() if sp.issparse(K) else np.asarray(K)
        kss = Kd[other][:, other]
        ksm = Kd[other][:, measured]
        if sp.issparse(Kd):
            T[other] = -spl.splu(sp.csc_array(kss)).solve(ksm.toarray())
        else:
            T[other] = -np.linalg.solve(kss, ksm)
    return T


def serep_expand(basis: np.ndarray, measured: np.ndarray, shapes_m: np.ndarray) -> np.ndarray:
    """Φ (Φ_m⁺ φ_m): measured shapes (m × N) expanded with analytical ``basis`` (ndof × n)."""
    coef = np.linalg.lstsq(basis[measured], shapes_m, rcond=None)[0]
    full = basis @ coef
    full[measured] = shapes_m  # keep what was measured exactly
    return full


def dynamic_expand(K, C, M, measured: np.ndarray, eigenvalues: np.ndarray,
                   shapes_m: np.ndarray) -> np.ndarray:
    """Unmeasured entries minimizing ‖(K + λC + λ²M)φ‖ over all rows, per measured mode."""
    ndof = K.shape[0]
    other = np.setdiff1d(np.arange(ndof), measured)
    full = np.zeros((ndof, shapes_m.shape[1]), complex)
    full[measured] = shapes_m
    if not len(other):
        return full
    sparse = sp.issparse(K) and ndof > DENSE_LIMIT
    if not sparse:
        K, C, M = (x.toarray() if sp.issparse(x) else np.asarray(x) for x in (K, C, M))
    for j, lam in enumerate(eigenvalues):
        Q = K + lam * C + lam**2 * M
        if sparse:
            Q = sp.csc_array(Q)
            a, rhs = Q[:, other], -(Q[:, measured] @ shapes_m[:, j])
            ah = a.conj().T
            full[other, j] = spl.splu(sp.csc_array(ah @ a)).solve(ah @ rhs)
        else:
            Q = np.asarray(Q)
            full[other, j] = np.linalg.lstsq(Q[:, other], -(Q[:, measured] @ shapes_m[:, j]),
                                             rcond=None)[0]
    return full
