"""Covariance-driven stochastic subspace identification (SSI-COV).

For a stochastic state-space model x_{k+1} = A x_k + w_k, y_k = C x_k + v_k the output
covariances are R_i = E[y_{k+i} y_kᵀ] = C A^{i-1} G with G = E[x_{k+1} y_kᵀ] (i ≥ 1). Note the
orientation: the *later* sample stands on the left. With the transposed estimate E[y_k y_{k+i}ᵀ]
one identifies (Aᵀ, Gᵀ) instead of (A, C): the poles survive, the complex shapes do not.

The block Hankel matrix H with block (r, c) = R_{r+c+1} factors as O·Γ with the observability
matrix O = [C; CA; ...; CA^{p-1}]. Its SVD truncated at order n gives O = U_n S_n^{1/2}; C is the
first block row and A solves O[:-1] A = O[1:] in the least-squares sense. Continuous-time poles
are λ = ln(μ)·fs for the eigenvalues μ of A, and mode shapes C·ψ for its eigenvectors ψ.

Only references (a subset of the channels, ``references``) are needed on the right of R_i: with r
references H has p·r columns, which is cheaper and often better conditioned.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from shm.errors import ShmError


@dataclass(frozen=True)
class Poles:
    """The poles of one model order: λ (Im λ > 0, ascending frequency) and shapes C·ψ as columns."""

    order: int
    eigenvalues: np.ndarray
    shapes: np.ndarray

    @property
    def frequency_hz(self) -> np.ndarray:
        return np.abs(self.eigenvalues) / (2 * math.pi)

    @property
    def damping_ratio(self) -> np.ndarray:
        return -self.eigenvalues.real / np.abs(self.eigenvalues)


@dataclass(frozen=True)
class SsiResult:
    """The raw stabilization diagram: poles per model order and the Hankel singular values."""

    sample_rate: float
    block_rows: int
    block_cols: int
    singular_values: np.ndarray
    poles: tuple[Poles, ...]

    @property
    def orders(self) -> tuple[int, ...]:
        return tuple(p.order for p in self.poles)


def output_covariances(data: np.ndarray, max_lag: int,
                       references: Sequence[int] | None = None) -> np.ndarray:
    """R_i = E[y_{k+i} y_{k,ref}ᵀ], i = 0..max_lag, as (max_lag+1, channels, references).

    Unbiased estimate Σ_k y_{k+i} y_kᵀ / (N − i) of the data as given (remove the mean first).
    """
    y = np.asarray(data, dtype=float)
    n = y.shape[0]
    if max_lag >= n:
        raise ShmError(f"needs more than {max_lag} samples for {max_lag} lags, got {n}")
    yr = y if references is None else y[:, list(references)]
    out = np.empty((max_lag + 1, y.shape[1], yr.shape[1]))
    for i in range(max_lag + 1):
        out[i] = y[i:].T @ yr[: n - i] / (n - i)
    return out


def segment_covariances(data: np.ndarray, max_lag: int, n_segments: int,
                        references: Sequence[int] | None = None) -> np.ndarray:
    """Output covariances of ``n_segments`` consecutive segments: (segments, lags+1, ch, ref).

    The mean of the whole record is removed first; their average estimates R_i of the record.
    """
    y = np.asarray(data, dtype=float)
    y = y - y.mean(axis=0)
    bounds = np.linspace(0, y.shape[0], n_segments + 1).astype(int)
    if np.min(np.diff(bounds)) <= 4 * max_lag:
        raise ShmError(f"record of {y.shape[0]} samples is too short for {n_segments} segments "
                       f"of more than {4 * max_lag} samples each (use fewer segments or lags)")
    return np.stack([output_covariances(y[a:b], max_lag, references)
                     for a, b in zip(bounds[:-1], bounds[1:], strict=True)])


def block_hankel(covariances: np.ndarray, block_rows: int, block_cols: int | None = None) \
        -> np.ndarray:
    """H with block (r, c) = R_{r+c+1}: (block_rows·channels, block_cols·references)."""
    q = block_rows if block_cols is None else block_cols
    p = block_rows
    if covariances.shape[0] < p + q:
        raise ShmError(f"needs covariances up to lag {p + q - 1}, got {covariances.shape[0] - 1}")
    index = np.arange(p)[:, None] + np.arange(q)[None, :] + 1
    blocks = covariances[index]  # (p, q, channels, references)
    _, _, no, nr = blocks.shape
    return blocks.transpose(0, 2, 1, 3).reshape(p * no, q * nr)


def system_matrices(u: np.ndarray, s: np.ndarray, order: int, n_out: int) \
        -> tuple[np.ndarray, np.ndarray]:
    """(A, C) of ``order`` from the SVD H = U S Vᵀ of the block Hankel matrix."""
    obs = u[:, :order] * np.sqrt(s[:order])
    c = obs[:n_out]
    a = sla.lstsq(obs[:-n_out], obs[n_out:])[0]
    return a, c


def poles_of(a: np.ndarray, c: np.ndarray, sample_rate: float, order: int) -> Poles:
    """Continuous-time poles λ = ln(μ)·fs and shapes C·ψ, one of each complex-conjugate pair."""
    mu, psi = sla.eig(a)
    keep = mu.imag > 0  # real μ are not oscillating modes; conjugates are redundant
    lam = np.log(mu[keep]) * sample_rate
    shapes = c @ psi[:, keep]
    order_index = np.argsort(np.abs(lam))
    return Poles(order, lam[order_index], shapes[:, order_index])


def default_block_rows(max_order: int, n_refs: int) -> int:
    """Block rows p with p·references comfortably above the largest order (and at least 20)."""
    return max(20, math.ceil(1.25 * max_order / n_refs) + 1)


def ssi_cov(covariances: np.ndarray, sample_rate: float, max_order: int,
            block_rows: int | None = None, min_order: int = 2, step: int = 2) -> SsiResult:
    """Poles of every model order min_order, min_order+step, …, max_order from R_0..R_L."""
    _, no, nr = covariances.shape
    p = block_rows or default_block_rows(max_order, nr)
    q = p
    available = covariances.shape[0] - 1
    if available < p + q - 1:
        p = q = max(1, (available + 1) // 2)
    rank_limit = min((p - 1) * no, q * nr)
    if max_order > rank_limit:
        raise ShmError(f"model order {max_order} is too high for a {p}×{q} block Hankel matrix "
                       f"of {no} channels and {nr} references (at most {rank_limit})")
    u, s, _ = sla.svd(block_hankel(covariances, p, q), full_matrices=False)
    poles = []
    for order in range(min_order, max_order + 1, step):
        a, c = system_matrices(u, s, order, no)
        poles.append(poles_of(a, c, sample_rate, order))
    return SsiResult(sample_rate, p, q, s, tuple(poles))


def poles_at(covariances: np.ndarray, sample_rate: float, orders: Sequence[int],
             block_rows: int, block_cols: int) -> dict[int, Poles]:
    """The poles of a few orders only (used for the bootstrap replicates)."""
    no = covariances.shape[1]
    u, s = leading_svd(block_hankel(covariances, block_rows, block_cols), max(orders))
    out = {}
    for order in sorted(set(orders)):
        a, c = system_matrices(u, s, order, no)
        out[order] = poles_of(a, c, sample_rate, order)
    return out


def leading_svd(h: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` leading left singular vectors and values of ``h``, from the eigenvectors of
    the smaller Gram matrix (half the time of a full SVD for a bootstrap's Hankel matrices;
    squaring costs accuracy only far below the leading values, where no order reaches)."""
    rows, cols = h.shape
    n = min(n, rows, cols)
    small = min(rows, cols)
    if n > small // 2:
        u, s, _ = sla.svd(h, full_matrices=False)
        return u[:, :n], s[:n]
    gram = h @ h.T if rows <= cols else h.T @ h
    w, v = sla.eigh(gram, subset_by_index=(small - n, small - 1), driver="evr",
                    check_finite=False)
    s = np.sqrt(np.maximum(w[::-1], 0.0))
    v = v[:, ::-1]
    if rows <= cols:
        return v, s
    return (h @ v) / np.where(s > 0, s, 1.0), s
