"""Automatic interpretation of the stabilization diagram: which poles are physical modes.

No human in the loop; the stages follow the robust automated OMA of Reynders et al. (2012) and
Magalhães et al. (2009), with a reproducibility test of our own:

1. *Hard criteria and stability.* A pole is kept if its damping ratio is in (0, max_damping],
   its frequency in the band, and an adjacent model order (the previous or the next) has a pole
   within ``frequency_tol`` (relative frequency), ``damping_tol`` (relative damping) and with
   MAC ≥ ``mac_min``: poles whose shape changes from order to order go.
2. *Clustering.* Stable poles are grouped by hierarchical clustering (average linkage) with
   the distance |λᵢ − λⱼ| / max(|λᵢ|, |λⱼ|) + 1 − MAC(φᵢ, φⱼ), which weighs frequency, damping
   (through Re λ) and shape. The cut adapts to the data (``cluster_distance`` None): the mean
   plus two standard deviations of the distances between matched poles of adjacent orders.
3. *Cleaning.* Clusters of one mode that the linkage split (its poles drift with the order)
   are joined when their summaries are within twice the cut and ``frequency_tol``. Each
   cluster keeps one pole per order (nearest its median) and drops the poles whose frequency
   or damping is an outlier (beyond ``outlier_z`` robust standard deviations, from the median
   absolute deviation, and beyond a quarter of ``frequency_tol`` / half of ``damping_tol``) or
   whose MAC with the cluster's representative is below ``mac_min``.
4. *Selection.* A physical mode recurs at (almost) every order above the one where it first
   appears; noise modes come and go. A cluster must hold poles from at least
   ``min_cluster_fraction`` of the orders of the largest cluster (and ``min_cluster_size``).
5. *Reproducibility.* Given diagrams of independent parts of the record (``checks``), a mode
   must reappear in every part (a pole within ``reproduce_distance``) at ``min_reproduced`` of
   its orders. Over-fitted models also fit the estimation errors of the covariances, and those
   "modes" are stable across orders — but they are not the same in another stretch of data.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import squareform
from scipy.stats import median_abs_deviation

from shm.engine.modal import mac, mpc
from shm.identify.ssi import Poles, SsiResult

PASSBAND = 0.8  # default upper frequency, fraction of Nyquist: the flat band of anti-alias filters


@dataclass(frozen=True)
class Criteria:
    """Thresholds of the automatic interpretation (see the module docstring)."""

    frequency_tol: float = 0.01
    damping_tol: float = 0.2
    mac_min: float = 0.98
    max_damping: float = 0.2
    min_frequency_hz: float = 0.0
    max_frequency_hz: float | None = None  # None: PASSBAND × Nyquist
    cluster_distance: float | None = None  # None: adaptive, within cluster_distance_range
    cluster_distance_range: tuple[float, float] = (0.02, 0.06)
    outlier_z: float = 3.0
    min_cluster_fraction: float = 0.5
    min_cluster_size: int = 4
    reproduce_distance: float = 0.05
    min_reproduced: float = 0.5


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
    reproduced: tuple[float, ...] = ()  # per independent part: fraction of orders found again
    rejected_because: str = ""  # empty for accepted modes


@dataclass(frozen=True)
class StabilizationResult:
    """Accepted modes (ascending frequency), rejected clusters and the diagram's stable masks."""

    modes: tuple[ModeCluster, ...]
    rejected: tuple[ModeCluster, ...]
    stable: tuple[np.ndarray, ...]  # per order of the SSI result: which poles are stable
    min_orders: int  # orders a cluster needed to be accepted
    n_poles: int
    n_stable: int
    cluster_distance: float = math.nan  # the cut of the hierarchical clustering


@dataclass(frozen=True)
class _PoleTable:
    """Stable poles of all orders flattened into arrays."""

    order: np.ndarray
    eigenvalue: np.ndarray
    shapes: np.ndarray  # (channels, poles)
    match_distance: np.ndarray  # distance to the best match at an adjacent order


def admissible(poles: Poles, criteria: Criteria, nyquist: float) -> np.ndarray:
    """Hard criteria: positive damping up to max_damping, frequency inside the band."""
    f, z = poles.frequency_hz, poles.damping_ratio
    f_max = criteria.max_frequency_hz if criteria.max_frequency_hz is not None \
        else PASSBAND * nyquist
    return (z > 0) & (z <= criteria.max_damping) & (f >= criteria.min_frequency_hz) & (f <= f_max)


def pair_distance(lam_a: np.ndarray, shapes_a: np.ndarray, lam_b: np.ndarray,
                  shapes_b: np.ndarray) -> np.ndarray:
    """|λᵢ − λⱼ| / max(|λᵢ|, |λⱼ|) + 1 − MAC(φᵢ, φⱼ), poles of a by poles of b."""
    scale = np.maximum(np.abs(lam_a)[:, None], np.abs(lam_b)[None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(lam_a[:, None] - lam_b[None, :]) / scale
    return np.nan_to_num(rel, nan=0.0) + 1.0 - np.atleast_2d(mac(shapes_a, shapes_b))


def stable_match(poles: Poles, other: Poles, criteria: Criteria) \
        -> tuple[np.ndarray, np.ndarray]:
    """Which poles have a match in ``other`` (frequency, damping and MAC all close), and the
    distance to the nearest match (inf where none)."""
    n = poles.eigenvalues.size
    if n == 0 or other.eigenvalues.size == 0:
        return np.zeros(n, dtype=bool), np.full(n, np.inf)
    f, fo = poles.frequency_hz, other.frequency_hz
    z, zo = poles.damping_ratio, other.damping_ratio
    with np.errstate(divide="ignore", invalid="ignore"):
        df = np.abs(f[:, None] - fo[None, :]) / f[:, None]
        dz = np.abs(z[:, None] - zo[None, :]) / np.abs(z[:, None])
    ok = (df <= criteria.frequency_tol) & (dz <= criteria.damping_tol)
    ok &= np.atleast_2d(mac(poles.shapes, other.shapes)) >= criteria.mac_min
    d = np.where(ok, pair_distance(poles.eigenvalues, poles.shapes, other.eigenvalues,
                                   other.shapes), np.inf)
    return ok.any(axis=1), d.min(axis=1)


def stable_poles(ssi: SsiResult, criteria: Criteria) -> tuple[list[np.ndarray], _PoleTable]:
    """Stage 1: per order, the admissible poles matched at the previous or the next order."""
    nyquist = ssi.sample_rate / 2
    masks, dists = [], []
    for k, poles in enumerate(ssi.poles):
        ok = admissible(poles, criteria, nyquist)
        found = np.zeros(poles.eigenvalues.size, dtype=bool)
        best = np.full(poles.eigenvalues.size, np.inf)
        for j in (k - 1, k + 1):
            if 0 <= j < len(ssi.poles):
                hit, d = stable_match(poles, ssi.poles[j], criteria)
                found |= hit
                best = np.minimum(best, d)
        masks.append(ok & found)
        dists.append(best[ok & found])
    return masks, _flatten(ssi, masks, dists)


def _flatten(ssi: SsiResult, masks: list[np.ndarray], dists: list[np.ndarray]) -> _PoleTable:
    """The stable poles of every order as one table."""
    if not ssi.poles:
        return _PoleTable(np.empty(0, int), np.empty(0, complex), np.empty((0, 0), complex),
                          np.empty(0))
    pairs = list(zip(ssi.poles, masks, strict=True))
    return _PoleTable(np.concatenate([np.full(int(m.sum()), p.order) for p, m in pairs]),
                      np.concatenate([p.eigenvalues[m] for p, m in pairs]),
                      np.hstack([p.shapes[:, m] for p, m in pairs]), np.concatenate(dists))


def cut_distance(table: _PoleTable, criteria: Criteria) -> float:
    """The clustering cut: given, or mean + 2 std of the matched distances, within the range."""
    if criteria.cluster_distance is not None:
        return criteria.cluster_distance
    low, high = criteria.cluster_distance_range
    d = table.match_distance[np.isfinite(table.match_distance)]
    if d.size < 2:
        return low
    return float(np.clip(d.mean() + 2 * d.std(), low, high))


def cluster_labels(table: _PoleTable, cut: float) -> np.ndarray:
    """Stage 2: average-linkage clusters of the stable poles, cut at ``cut``."""
    if table.eigenvalue.size < 2:
        return np.ones(table.eigenvalue.size, dtype=int)
    d = pair_distance(table.eigenvalue, table.shapes, table.eigenvalue, table.shapes)
    d = np.clip((d + d.T) / 2, 0.0, None)
    np.fill_diagonal(d, 0.0)
    return fcluster(linkage(squareform(d, checks=False), method="average"), t=cut,
                    criterion="distance")


def merge_split_clusters(table: _PoleTable, labels: np.ndarray, distance: float,
                         criteria: Criteria) -> np.ndarray:
    """Join clusters of one mode that average linkage split (its poles drift with the order).

    Clusters whose summaries lie within ``distance`` of each other and within
    ``frequency_tol`` in frequency are merged (connected components of that graph).
    """
    names = np.unique(labels)
    if names.size < 2:
        return labels
    reps = [summarise(table, clean_cluster(table, np.flatnonzero(labels == lab), criteria))
            for lab in names]
    lam = np.array([r.eigenvalue for r in reps])
    shapes = np.column_stack([r.shape for r in reps])
    f = np.abs(lam)
    close = pair_distance(lam, shapes, lam, shapes) <= distance
    close &= np.abs(f[:, None] - f[None, :]) <= criteria.frequency_tol * np.minimum.outer(f, f)
    _, component = connected_components(sp.csr_array(close | close.T), directed=False)
    return component[np.searchsorted(names, labels)] + 1


def _robust_inliers(values: np.ndarray, z: float, floor: float) -> np.ndarray:
    """Values within max(z robust standard deviations (scaled MAD), floor) of their median.

    The floor matters: the poles of adjacent orders come from the same data and can agree far
    better than their statistical error, and a tiny spread must not make outliers of them.
    """
    spread = z * median_abs_deviation(values, scale="normal")
    return np.abs(values - np.median(values)) <= max(spread, floor)


def clean_cluster(table: _PoleTable, members: np.ndarray, criteria: Criteria) -> np.ndarray:
    """Stage 3: one pole per order (nearest the median), without outliers. Indices into table."""
    lam = table.eigenvalue[members]
    median = complex(np.median(lam.real), np.median(lam.imag))
    nearest: dict[int, int] = {}
    for k, idx in enumerate(members):
        o = int(table.order[idx])
        if o not in nearest or abs(lam[k] - median) < abs(lam[nearest[o]] - median):
            nearest[o] = k
    kept = members[np.array(sorted(nearest.values()), dtype=int)]
    lam = table.eigenvalue[kept]
    f, z = np.abs(lam), -lam.real / np.abs(lam)
    inlier = _robust_inliers(f, criteria.outlier_z, criteria.frequency_tol / 4 * np.median(f))
    inlier &= _robust_inliers(z, criteria.outlier_z, criteria.damping_tol / 2 * np.median(z))
    rep = kept[_representative(lam)]
    inlier &= np.atleast_1d(mac(table.shapes[:, kept], table.shapes[:, rep]).ravel()) \
        >= criteria.mac_min
    return kept[inlier] if inlier.any() else kept


def _representative(lam: np.ndarray) -> int:
    """Index of the pole nearest the median frequency and damping."""
    f, z = np.abs(lam), -lam.real / np.abs(lam)
    omega, zeta = float(np.median(f)), float(np.median(z))
    target = complex(-zeta * omega, omega * math.sqrt(max(0.0, 1 - zeta**2)))
    return int(np.argmin(np.abs(lam - target)))


def summarise(table: _PoleTable, kept: np.ndarray) -> ModeCluster:
    """Median frequency and damping of the cluster; shape of the representative pole."""
    lam = table.eigenvalue[kept]
    f = np.abs(lam) / (2 * math.pi)
    z = -lam.real / np.abs(lam)
    f_med, z_med = float(np.median(f)), float(np.median(z))
    omega = 2 * math.pi * f_med
    eigenvalue = complex(-z_med * omega, omega * math.sqrt(max(0.0, 1 - z_med**2)))
    rep = kept[_representative(lam)]
    shape = table.shapes[:, rep]
    return ModeCluster(
        frequency_hz=f_med, damping_ratio=z_med, eigenvalue=eigenvalue, shape=shape,
        mpc=float(mpc(shape)), order=int(table.order[rep]), n_orders=len(kept),
        frequency_spread=float(np.std(f)), damping_spread=float(np.std(z)),
        orders=tuple(int(o) for o in table.order[kept]))


def reproduced_fraction(mode: ModeCluster, check: SsiResult, distance: float) -> float:
    """Fraction of the mode's orders at which ``check`` has a pole within ``distance``."""
    by_order = {p.order: p for p in check.poles}
    hits = []
    for o in mode.orders:
        poles = by_order.get(o)
        if poles is None or poles.eigenvalues.size == 0:
            hits.append(False)
            continue
        d = pair_distance(np.array([mode.eigenvalue]), mode.shape[:, None], poles.eigenvalues,
                          poles.shapes)
        hits.append(bool(d.min() <= distance))
    return float(np.mean(hits)) if hits else 0.0


def interpret(ssi: SsiResult, criteria: Criteria | None = None,
              checks: Sequence[SsiResult] = ()) -> StabilizationResult:
    """Pick the physical modes of an SSI stabilization diagram automatically.

    ``checks``: diagrams of independent parts of the same record (same orders), for stage 5.
    """
    criteria = criteria or Criteria()
    masks, table = stable_poles(ssi, criteria)
    n_poles = sum(p.eigenvalues.size for p in ssi.poles)
    n_stable = table.eigenvalue.size
    cut = cut_distance(table, criteria)
    if n_stable == 0:
        return StabilizationResult((), (), tuple(masks), criteria.min_cluster_size, n_poles, 0,
                                   cut)
    labels = merge_split_clusters(table, cluster_labels(table, cut), 2 * cut, criteria)
    clusters = [summarise(table, clean_cluster(table, np.flatnonzero(labels == lab), criteria))
                for lab in np.unique(labels)]
    largest = max(c.n_orders for c in clusters)
    needed = max(criteria.min_cluster_size, math.ceil(criteria.min_cluster_fraction * largest))
    keep, drop = [], []
    for c in clusters:
        if c.n_orders < needed:
            drop.append(replace(c, rejected_because=f"stable at {c.n_orders} orders, "
                                                    f"{needed} needed"))
            continue
        c = replace(c, reproduced=tuple(reproduced_fraction(c, other,
                                                            criteria.reproduce_distance)
                                        for other in checks))
        if c.reproduced and min(c.reproduced) < criteria.min_reproduced:
            drop.append(replace(c, rejected_because="not reproduced in every part of the "
                                                    "record"))
        else:
            keep.append(c)
    keep.sort(key=lambda c: c.frequency_hz)
    drop.sort(key=lambda c: c.frequency_hz)
    return StabilizationResult(tuple(keep), tuple(drop), tuple(masks), needed, n_poles, n_stable,
                               cut)
