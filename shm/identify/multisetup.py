"""Multi-setup surveys: one set of mode shapes from setups that share reference channels.

Each setup is identified on its own (:func:`shm.identify.identify`); channels carry the same name
in every setup where they measure the same DOF (the references), the others rove. Modes are
matched to those of a base setup by frequency and by MAC on the shared channels (an optimal
one-to-one assignment), every setup's shape is scaled onto the base on the shared channels by
complex least squares, α = φ_sᴴφ_0 / φ_sᴴφ_s, and the scaled shapes are merged (shared channels
averaged). Frequencies and damping ratios are averaged over the setups. Only modes found in every
setup get a merged shape; the others are listed in the diagnostics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.optimize import linear_sum_assignment

from shm.errors import ShmError
from shm.estimates import eigenvalue_from
from shm.identify.core import IdentificationResult, IdentifiedMode
from shm.modal import mac, mpc, normalize_largest
from shm.recordings import Recording


@dataclass(frozen=True)
class MergeResult:
    """Merged modes (``result``) and how each setup contributed to them."""

    result: IdentificationResult
    references: tuple[str, ...]
    frequencies: np.ndarray  # (modes, setups), Hz
    damping_ratios: np.ndarray  # (modes, setups)
    scales: np.ndarray  # (modes, setups), complex α applied to each setup's shape
    reference_mac: np.ndarray  # (modes, setups): MAC of each setup's references with the base's
    reference_residual: np.ndarray  # (modes, setups): |φ_0 − αφ_s| / |φ_0| on the references
    partial: tuple[tuple[float, tuple[int, ...]], ...]  # (base frequency, setups that have it)


def merge_setups(setups: Sequence[IdentificationResult], references: Sequence[str] | None = None,
                 base: int = 0, frequency_tol: float = 0.03, mac_min: float = 0.8) -> MergeResult:
    """Merge single-setup identifications sharing the ``references`` channels.

    ``references`` default to the channels common to all setups. A mode of the base setup is
    matched in another setup if the frequencies differ by at most ``frequency_tol`` (relative)
    and the MAC on the references is at least ``mac_min``.
    """
    if len(setups) < 2:
        raise ShmError("merging needs at least two setups")
    refs = tuple(references) if references is not None else _common_channels(setups)
    if not refs:
        raise ShmError("the setups share no channel, so their shapes cannot be scaled together")
    for k, s in enumerate(setups):
        missing = [r for r in refs if r not in s.channels]
        if missing:
            raise ShmError(f"setup {k + 1} has no reference channel {missing[0]!r}")
    ref_index = [[s.channels.index(r) for r in refs] for s in setups]
    matches = [_match_modes(setups[base], ref_index[base], s, idx, frequency_tol, mac_min)
               for s, idx in zip(setups, ref_index, strict=True)]
    complete, partial = [], []
    for i, mode in enumerate(setups[base].modes):
        have = tuple(k for k, m in enumerate(matches) if i in m)
        if len(have) == len(setups):
            complete.append(i)
        else:
            partial.append((mode.frequency_hz, have))
    channels = _merged_channels(setups, refs)
    rows = [_merge_one(setups, ref_index, [m[i] for m in matches], base, channels)
            for i in complete]
    n_set = len(setups)
    result = IdentificationResult(
        channels=channels, references=refs, sample_rate=setups[base].sample_rate,
        duration=float(sum(s.duration for s in setups)),
        modes=tuple(r[0] for r in rows),
        settings={"merged_setups": n_set, "base": base, "frequency_tol": frequency_tol,
                  "mac_min": mac_min})
    per_setup = [np.array([r[key] for r in rows]).reshape(len(rows), n_set) for key in range(1, 6)]
    return MergeResult(result, refs, *per_setup, tuple(partial))


def _common_channels(setups: Sequence[IdentificationResult]) -> tuple[str, ...]:
    common = set(setups[0].channels).intersection(*(s.channels for s in setups[1:]))
    return tuple(c for c in setups[0].channels if c in common)


def _merged_channels(setups: Sequence[IdentificationResult], refs: tuple[str, ...]) \
        -> tuple[str, ...]:
    """References first, then every setup's roving channels in order (each name once)."""
    out = list(refs)
    for s in setups:
        out.extend(c for c in s.channels if c not in out)
    return tuple(out)


def _match_modes(base: IdentificationResult, base_ref: list[int], other: IdentificationResult,
                 other_ref: list[int], frequency_tol: float, mac_min: float) -> dict[int, int]:
    """Optimal one-to-one assignment {base mode: other mode} within the tolerances."""
    if not base.modes or not other.modes:
        return {}
    fb, fo = base.frequencies, other.frequencies
    df = np.abs(fb[:, None] - fo[None, :]) / fb[:, None]
    m = np.atleast_2d(mac(base.shapes[base_ref], other.shapes[other_ref]))
    feasible = (df <= frequency_tol) & (m >= mac_min)
    cost = np.where(feasible, df / frequency_tol + (1 - m), 1e6)
    rows, cols = linear_sum_assignment(cost)
    return {int(r): int(c) for r, c in zip(rows, cols, strict=True) if feasible[r, c]}


def _merge_one(setups, ref_index, mode_index, base, channels):
    """One merged mode and its per-setup diagnostics."""
    modes = [s.modes[j] for s, j in zip(setups, mode_index, strict=True)]
    phi0 = modes[base].shape[ref_index[base]]
    merged = np.zeros(len(channels), complex)
    count = np.zeros(len(channels))
    scales, ref_mac, resid = [], [], []
    for s, mode, idx in zip(setups, modes, ref_index, strict=True):
        phi_ref = mode.shape[idx]
        alpha = np.vdot(phi_ref, phi0) / np.vdot(phi_ref, phi_ref)
        scales.append(alpha)
        ref_mac.append(float(mac(phi0, phi_ref)))
        resid.append(float(np.linalg.norm(phi0 - alpha * phi_ref) / np.linalg.norm(phi0)))
        pos = [channels.index(c) for c in s.channels]
        merged[pos] += alpha * mode.shape
        count[pos] += 1
    shape = normalize_largest(merged / count)
    f = np.array([m.frequency_hz for m in modes])
    z = np.array([m.damping_ratio for m in modes])
    mode = IdentifiedMode(
        frequency_hz=float(f.mean()), damping_ratio=float(z.mean()),
        eigenvalue=eigenvalue_from(float(f.mean()), float(z.mean())), shape=shape,
        mpc=float(mpc(shape)),
        std_frequency_hz=_mean_std([m.std_frequency_hz for m in modes]),
        std_damping_ratio=_mean_std([m.std_damping_ratio for m in modes]),
        order=modes[base].order, n_orders=min(m.n_orders for m in modes))
    return mode, f, z, np.array(scales), np.array(ref_mac), np.array(resid)


def _mean_std(stds: list[float | None]) -> float | None:
    """Standard deviation of the mean of independent estimates (None if any is unknown)."""
    if any(s is None for s in stds):
        return None
    return math.sqrt(sum(s * s for s in stds)) / len(stds)


def spectral_similarity(a: Recording, b: Recording, band: tuple[float, float],
                        nperseg: int = 1024) -> np.ndarray:
    """Correlation of log power spectra, channel of ``a`` × channel of ``b``, within ``band``.

    Two channels that measure the same DOF in different setups (a reference) have spectra of
    the same shape even though the records are not simultaneous; this finds them.
    """
    if a.sample_rate != b.sample_rate:
        raise ShmError("recordings must have the same sample rate to compare spectra")
    f, pa = signal.welch(a.data - a.data.mean(0), fs=a.sample_rate, nperseg=nperseg, axis=0)
    _, pb = signal.welch(b.data - b.data.mean(0), fs=b.sample_rate, nperseg=nperseg, axis=0)
    sel = (f >= band[0]) & (f <= band[1])
    la, lb = np.log(pa[sel]), np.log(pb[sel])
    la = (la - la.mean(0)) / la.std(0)
    lb = (lb - lb.mean(0)) / lb.std(0)
    return la.T @ lb / sel.sum()
