"""Complex mode-shape measures: MAC, modal phase collinearity, normalisation."""

from __future__ import annotations

import numpy as np


def mac(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Modal assurance criterion |aᴴb|² / (aᴴa · bᴴb) between the columns of ``a`` and ``b``.

    Vectors give a scalar; (n, p) and (n, q) arrays give a (p, q) matrix.
    """
    a2, b2 = np.atleast_2d(a.T).T, np.atleast_2d(b.T).T
    cross = np.abs(a2.conj().T @ b2) ** 2
    norms = np.outer(np.sum(np.abs(a2) ** 2, axis=0), np.sum(np.abs(b2) ** 2, axis=0))
    out = np.divide(cross, norms, out=np.zeros_like(cross), where=norms > 0)
    return out[0, 0] if a.ndim == 1 and b.ndim == 1 else out


def mpc(shape: np.ndarray) -> np.ndarray:
    """Modal phase collinearity |Σφ²|² / (Σ|φ|²)² ∈ [0, 1] (1: all entries in phase).

    Equal to ((s₁ − s₂)/(s₁ + s₂))² with s₁, s₂ the eigenvalues of the covariance of the real
    and imaginary parts; invariant to complex scaling. Columns of a 2-D array are shapes.
    """
    num = np.abs(np.sum(shape**2, axis=0)) ** 2
    den = np.sum(np.abs(shape) ** 2, axis=0) ** 2
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0)


def normalise(shape: np.ndarray) -> np.ndarray:
    """Shape(s) scaled so that the entry of largest modulus is 1 + 0j (columns of 2-D arrays)."""
    if shape.ndim == 1:
        k = np.argmax(np.abs(shape))
        out = shape / shape[k]
        out[k] = 1.0
        return out
    index = np.argmax(np.abs(shape), axis=0)
    cols = np.arange(shape.shape[1])
    out = shape / shape[index, cols]
    out[index, cols] = 1.0
    return out
