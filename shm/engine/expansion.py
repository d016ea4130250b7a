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


def serep_transform(basis: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """T (ndof × m) with φ = T φ_m = Φ (Φ_m⁺ φ_m), the measured entries kept exactly."""
    T = basis @ np.linalg.pinv(basis[measured])
    T[measured] = np.eye(len(measured))
    return T

