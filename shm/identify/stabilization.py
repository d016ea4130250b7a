"""Automatic interpretation of the stabilization diagram: which poles are physical modes.

Three stages, no human in the loop:

1. *Hard criteria and stability.* A pole is kept if its damping ratio is in (0, max_damping], its
   frequency in the band, and the previous model order has a pole within ``frequency_tol``
   (relative frequency), ``damping_tol`` (relative damping) and with MAC ≥ ``mac_min``.
   Mathematical poles of over-fitted models rarely survive this.
2. *Clustering.* Stable poles are grouped by hierarchical clustering (average linkage) with the
   distance |λᵢ − λⱼ| / max(|λᵢ|, |λⱼ|) + 1 − MAC(φᵢ, φⱼ), cut at ``cluster_distance``.
3. *Selection.* A physical mode recurs at (almost) every order above the one where it first
   appears; noise and spurious modes come and go. A cluster is kept if it holds poles from at
   least ``min_cluster_fraction`` of the orders of the largest cluster (and at least
   ``min_cluster_size``). Per kept cluster: median frequency and damping, and the shape of the
   pole nearest to the cluster's median.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform

from shm.identify.ssi import Poles, SsiResult
from shm.modal import mac, mpc


@dataclass(frozen=True)
class Criteria:
    """Thresholds of the automatic interpretation (see the module docstring)."""

    frequency_tol: float = 0.01
    damping_tol: float = 0.2
    mac_min: float = 0.98
    max_damping: float = 0.2
    min_frequency_hz: float = 0.0
    max_frequency_hz: float | None = None  # None: 0.9 × Nyquist
    cluster_distance: float = 0.03
    min_cluster_fraction: float = 0.5
    min_cluster_size: int = 4


@dataclass(frozen=True)
class ModeCluster:
    """One cluster of stable poles, summarised."""

    frequency_hz: float
    damping_ratio: float
    eigenvalue: complex
    shape: np.ndarray  # of the representative pole, not normalised
    mpc: float
    order: int  # model order of the representative pole
    n_orders: int  # number of model orders with a pole in the cluster
    frequency_spread: float  # standard deviation within the cluster (Hz)
    damping_spread: float
    orders: tuple[int, ...] = ()  # the model orders with a pole in the cluster


@dataclass(frozen=True)
class StabilizationResult:
    """Accepted modes (ascending frequency), rejected clusters and the diagram's stable masks."""

    modes: tuple[ModeCluster, ...]
    rejected: tuple[ModeCluster, ...]
    stable: tuple[np.ndarray, ...]  # per order of the SSI result: which poles are stable
    min_orders: int  # orders a cluster needed to be accepted
    n_poles: int
    n_stable: int


@dataclass(frozen=True)
class _PoleTable:
    """Stable poles of all orders flattened into arrays."""

    order: np.ndarray
    eigenvalue: np.ndarray
    shapes: np.ndarray  # (channels, poles)

    @property
    def frequency_hz(self) -> np.ndarray:
        return np.abs(self.eigenvalue) / (2 * math.pi)

    @property
    def damping_ratio(self) -> np.ndarray:
        return -self.eigenvalue.real / np.abs(self.eigenvalue)


def admissible(poles: Poles, criteria: Criteria, nyquist: float) -> np.ndarray:
    """Hard criteria: positive damping up to max_damping, frequency inside the band."""
    f, z = poles.frequency_hz, poles.damping_ratio
    f_max = criteria.max_frequency_hz if criteria.max_frequency_hz is not None else 0.9 * nyquist
    return (z > 0) & (z <= criteria.max_damping) & (f >= criteria.min_frequency_hz) & (f <= f_max)


def stable_mask(poles: Poles, previous: Poles, criteria: Criteria) -> np.ndarray:
    """Poles with a match in the previous order (frequency, damping and MAC all close)."""
    if poles.eigenvalues.size == 0 or previous.eigenvalues.size == 0:
        return np.zeros(poles.eigenvalues.size, dtype=bool)
    f, fp = poles.frequency_hz, previous.frequency_hz
    z, zp = poles.damping_ratio, previous.damping_ratio
    with np.errstate(divide="ignore", invalid="ignore"):
        df = np.abs(f[:, None] - fp[None, :]) / f[:, None]
        dz = np.abs(z[:, None] - zp[None, :]) / np.abs(z[:, None])
    ok = (df <= criteria.frequency_tol) & (dz <= criteria.damping_tol)
    ok &= mac(poles.shapes, previous.shapes) >= criteria.mac_min
    return ok.any(axis=1)


def pole_distance(table: _PoleTable) -> np.ndarray:
    """Condensed distance |Δλ|/max|λ| + 1 − MAC between all pairs of stable poles."""
    lam = table.eigenvalue
    scale = np.maximum(np.abs(lam)[:, None], np.abs(lam)[None, :])
    d = np.abs(lam[:, None] - lam[None, :]) / scale + 1.0 - mac(table.shapes, table.shapes)
    d = np.clip((d + d.T) / 2, 0.0, None)
    np.fill_diagonal(d, 0.0)
    return squareform(d, checks=False)


def _summarise(table: _PoleTable, members: np.ndarray) -> ModeCluster:
    """Median frequency and damping; one pole per order (nearest the median); representative."""
    lam = table.eigenvalue[members]
    median = complex(np.median(lam.real), np.median(lam.imag))
    # keep, per order, the pole nearest the median
    nearest: dict[int, int] = {}
    for k, idx in enumerate(members):
        o = int(table.order[idx])
        if o not in nearest or abs(lam[k] - median) < abs(lam[nearest[o]] - median):
            nearest[o] = k
    kept = np.array(sorted(nearest.values()))
    f = np.abs(lam[kept]) / (2 * math.pi)
    z = -lam[kept].real / np.abs(lam[kept])
    f_med, z_med = float(np.median(f)), float(np.median(z))
    omega = 2 * math.pi * f_med
    eigenvalue = complex(-z_med * omega, omega * math.sqrt(max(0.0, 1 - z_med**2)))
    rep = members[kept[np.argmin(np.abs(lam[kept] - eigenvalue))]]
    shape = table.shapes[:, rep]
    return ModeCluster(
        frequency_hz=f_med, damping_ratio=z_med, eigenvalue=eigenvalue, shape=shape,
        mpc=float(mpc(shape)), order=int(table.order[rep]), n_orders=len(kept),
        frequency_spread=float(np.std(f)), damping_spread=float(np.std(z)),
        orders=tuple(sorted(nearest)),
    )


def interpret(ssi: SsiResult, criteria: Criteria | None = None) -> StabilizationResult:
    """Pick the physical modes of an SSI stabilization diagram automatically."""
    criteria = criteria or Criteria()
    nyquist = ssi.sample_rate / 2
    masks = [np.zeros(ssi.poles[0].eigenvalues.size, dtype=bool)] if ssi.poles else []
    for previous, poles in zip(ssi.poles[:-1], ssi.poles[1:], strict=True):
        masks.append(admissible(poles, criteria, nyquist) & stable_mask(poles, previous,
                                                                        criteria))
    table = _stable_table(ssi, masks)
    n_poles = sum(p.eigenvalues.size for p in ssi.poles)
    n_stable = table.eigenvalue.size
    if n_stable == 0:
        return StabilizationResult((), (), tuple(masks), criteria.min_cluster_size, n_poles, 0)
    if n_stable == 1:
        labels = np.array([1])
    else:
        tree = linkage(pole_distance(table), method="average")
        labels = fcluster(tree, t=criteria.cluster_distance, criterion="distance")
    clusters = [_summarise(table, np.flatnonzero(labels == lab)) for lab in np.unique(labels)]
    largest = max(c.n_orders for c in clusters)
    needed = max(criteria.min_cluster_size,
                 math.ceil(criteria.min_cluster_fraction * largest))
    keep = [c for c in clusters if c.n_orders >= needed]
    drop = [c for c in clusters if c.n_orders < needed]
    keep.sort(key=lambda c: c.frequency_hz)
    drop.sort(key=lambda c: c.frequency_hz)
    return StabilizationResult(tuple(keep), tuple(drop), tuple(masks), needed, n_poles, n_stable)


def _stable_table(ssi: SsiResult, masks: list[np.ndarray]) -> _PoleTable:
    orders, lams, shapes = [], [], []
    for poles, mask in zip(ssi.poles, masks, strict=True):
        orders.append(np.full(int(mask.sum()), poles.order))
        lams.append(poles.eigenvalues[mask])
        shapes.append(poles.shapes[:, mask])
    n_out = ssi.poles[0].shapes.shape[0] if ssi.poles else 0
    return _PoleTable(
        np.concatenate(orders) if orders else np.empty(0, int),
        np.concatenate(lams) if lams else np.empty(0, complex),
        np.hstack(shapes) if shapes else np.empty((n_out, 0), complex),
    )
