"""Multi-setup surveys: one set of mode shapes from setups that share reference channels.

Each setup is identified on its own (:func:`shm.identify.identify`); channels carry the same name
in every setup where they measure the same DOF (the references), the others rove.

1. *Matching.* Setups are taken in turn (the base first). Each mode of a setup joins the survey
   mode whose frequency is within ``frequency_tol`` and whose shapes, on the channels this setup
   shares with the setups already in it (at least two), have MAC ≥ ``mac_min`` — an optimal
   one-to-one assignment. A mode that matches none starts a survey mode of its own, so a mode
   missed in the base setup is still found in the others.
2. *Scaling.* A survey mode is merged over the setups where it is seen, in a chain: starting from
   the base (or the first setup that has it), every setup that shares channels with the setups
   merged so far is scaled onto them by complex least squares on those channels,
   α = φ_sᴴφ / φ_sᴴφ_s, and added (shared channels averaged). A setup without such a link
   stays out of the shape.
3. *Result.* Each :class:`MergedMode` reports the DOFs its shape covers. Modes covering every
   channel of the survey form ``result`` (the survey's estimate); :meth:`MergeResult.covering`
   gives the modes on any subset of DOFs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import signal
from scipy.optimize import linear_sum_assignment

from shm.engine.modal import mac, mpc, normalize_largest
from shm.errors import ShmError
from shm.estimates import eigenvalue_from
from shm.identify.core import IdentificationResult, IdentifiedMode
from shm.identify.record import Recording

MIN_SHARED = 2  # channels two setups must share to compare shapes (MAC on one is always 1)
NO_MATCH = 1e6  # assignment cost of a pair that does not match


@dataclass(frozen=True)
class MergedMode:
    """One mode of the survey, merged over the linked setups where it was seen."""

    mode: IdentifiedMode  # shape on ``channels``, normalised to its largest entry
    channels: tuple[str, ...]  # the DOFs the merged shape covers
    setups: tuple[int, ...]  # setups merged into the shape, in chaining order
    seen_in: tuple[int, ...]  # setups where the mode was identified (ascending)
    frequencies: np.ndarray  # per setup of seen_in, Hz
    damping_ratios: np.ndarray  # per setup of seen_in
    scales: np.ndarray = field(repr=False)  # per setup of ``setups``: complex α applied
    link_mac: np.ndarray = field(repr=False)  # per setup of ``setups``: MAC on the shared DOFs
    link_residual: np.ndarray = field(repr=False)  # |φ − αφ_s| / |φ| on the shared DOFs

    @property
    def frequency_hz(self) -> float:
        return self.mode.frequency_hz


@dataclass(frozen=True)
class MergeResult:
    """Every mode of the survey (``modes``) and those covering all its channels (``result``)."""

    result: IdentificationResult
    references: tuple[str, ...]  # channels common to every setup
    modes: tuple[MergedMode, ...]  # ascending frequency
    n_setups: int

    @property
    def complete(self) -> tuple[MergedMode, ...]:
        """The modes whose merged shape covers every channel of the survey."""
        return tuple(m for m in self.modes if len(m.channels) == len(self.result.channels))

    @property
    def partial(self) -> tuple[tuple[float, tuple[int, ...]], ...]:
        """(frequency, setups where seen) of the modes not seen in every setup."""
        return tuple((m.frequency_hz, m.seen_in) for m in self.modes
                     if len(m.seen_in) < self.n_setups)

    def _per_setup(self, name: str) -> np.ndarray:
        """(complete modes, setups) array of a per-setup diagnostic, in setup order."""
        rows = []
        for m in self.complete:
            values = getattr(m, name)
            order = m.seen_in if name in ("frequencies", "damping_ratios") else m.setups
            row = np.empty(self.n_setups, dtype=values.dtype)
            row[list(order)] = values
            rows.append(row)
        return np.array(rows).reshape(len(rows), self.n_setups)

    @property
    def frequencies(self) -> np.ndarray:
        return self._per_setup("frequencies")

    @property
    def damping_ratios(self) -> np.ndarray:
        return self._per_setup("damping_ratios")

    @property
    def scales(self) -> np.ndarray:
        return self._per_setup("scales")

    @property
    def reference_mac(self) -> np.ndarray:
        return self._per_setup("link_mac")

    @property
    def reference_residual(self) -> np.ndarray:
        return self._per_setup("link_residual")

    def covering(self, channels: Sequence[str]) -> IdentificationResult:
        """The modes whose merged shape covers ``channels``, with shapes on those channels."""
        channels = tuple(channels)
        chosen = [m for m in self.modes if set(channels) <= set(m.channels)]
        modes = []
        for m in chosen:
            shape = normalize_largest(m.mode.shape[[m.channels.index(c) for c in channels]])
            modes.append(_with_shape(m.mode, shape))
        return IdentificationResult(channels, tuple(r for r in self.references if r in channels),
                                    self.result.sample_rate, self.result.duration, tuple(modes),
                                    settings=dict(self.result.settings))


def merge_setups(setups: Sequence[IdentificationResult], references: Sequence[str] | None = None,
                 base: int = 0, frequency_tol: float = 0.03, mac_min: float = 0.8) -> MergeResult:
    """Merge single-setup identifications sharing channels (see the module docstring).

    ``references`` default to the channels common to all setups; given, every setup must have
    them. Shapes are compared and scaled on whatever channels the setups share.
    """
    if len(setups) < 2:
        raise ShmError("merging needs at least two setups")
    refs = tuple(references) if references is not None else _common_channels(setups)
    for k, s in enumerate(setups):
        missing = [r for r in refs if r not in s.channels]
        if missing:
            raise ShmError(f"setup {k + 1} has no reference channel {missing[0]!r}")
    if not refs and not _linked(setups):
        raise ShmError("the setups share no channel, so their shapes cannot be scaled together")
    order = [base, *(k for k in range(len(setups)) if k != base)]
    groups = group_modes(setups, order, frequency_tol, mac_min)
    channels = _merged_channels(setups, refs, order)
    merged = sorted((merge_group(setups, g, order, channels) for g in groups),
                    key=lambda m: m.frequency_hz)
    complete = [m.mode for m in merged if len(m.channels) == len(channels)]
    result = IdentificationResult(
        channels=channels, references=refs, sample_rate=setups[base].sample_rate,
        duration=float(sum(s.duration for s in setups)), modes=tuple(complete),
        settings={"merged_setups": len(setups), "base": base, "frequency_tol": frequency_tol,
                  "mac_min": mac_min})
    return MergeResult(result, refs, tuple(merged), len(setups))


def _common_channels(setups: Sequence[IdentificationResult]) -> tuple[str, ...]:
    common = set(setups[0].channels).intersection(*(s.channels for s in setups[1:]))
    return tuple(c for c in setups[0].channels if c in common)


def _linked(setups: Sequence[IdentificationResult]) -> bool:
    """Whether any two setups share a channel."""
    return any(set(a.channels) & set(b.channels)
               for i, a in enumerate(setups) for b in setups[i + 1:])


def _merged_channels(setups: Sequence[IdentificationResult], refs: tuple[str, ...],
                     order: Sequence[int]) -> tuple[str, ...]:
    """References first, then every setup's other channels in order (each name once)."""
    out = list(refs)
    for k in order:
        out.extend(c for c in setups[k].channels if c not in out)
    return tuple(out)


def _on(result: IdentificationResult, mode: int, channels: Sequence[str]) -> np.ndarray:
    """Shape of one mode of a setup on the given channels."""
    return result.modes[mode].shape[[result.channels.index(c) for c in channels]]


def group_modes(setups: Sequence[IdentificationResult], order: Sequence[int],
                frequency_tol: float, mac_min: float) -> list[dict[int, int]]:
    """Survey modes as {setup: mode index}, built setup by setup (stage 1)."""
    groups: list[dict[int, int]] = []
    for s in order:
        setup = setups[s]
        if not setup.modes:
            continue
        if groups:
            cost = np.array([[_match_cost(setups, g, s, j, frequency_tol, mac_min)
                              for j in range(len(setup.modes))] for g in groups])
            rows, cols = linear_sum_assignment(cost)
            taken = set()
            for g, j in zip(rows, cols, strict=True):
                if cost[g, j] < NO_MATCH:
                    groups[g][s] = int(j)
                    taken.add(int(j))
        else:
            taken = set()
        groups.extend({s: j} for j in range(len(setup.modes)) if j not in taken)
    return groups


def _match_cost(setups, group: dict[int, int], s: int, j: int, frequency_tol: float,
                mac_min: float) -> float:
    """Cost of adding mode j of setup s to a survey mode (NO_MATCH if it does not match)."""
    f = np.mean([setups[t].modes[i].frequency_hz for t, i in group.items()])
    df = abs(setups[s].modes[j].frequency_hz / f - 1)
    macs = []
    for t, i in group.items():
        shared = [c for c in setups[s].channels if c in setups[t].channels]
        if len(shared) >= MIN_SHARED:
            macs.append(float(mac(_on(setups[s], j, shared), _on(setups[t], i, shared))))
    if df > frequency_tol or not macs or np.mean(macs) < mac_min:
        return NO_MATCH
    return df / frequency_tol + 1 - float(np.mean(macs))


def merge_group(setups: Sequence[IdentificationResult], group: dict[int, int],
                order: Sequence[int], survey_channels: tuple[str, ...]) -> MergedMode:
    """Chain-scale one survey mode over its linked setups (stage 2)."""
    seen = sorted(group)
    pending = [k for k in order if k in group]
    root = pending.pop(0)
    total = dict(zip(setups[root].channels, setups[root].modes[group[root]].shape, strict=True))
    count = dict.fromkeys(total, 1)
    chain, scales, link_mac, resid = [root], [1.0 + 0j], [1.0], [0.0]
    while True:
        nxt = next((k for k in pending if any(c in total for c in setups[k].channels)), None)
        if nxt is None:
            break
        pending.remove(nxt)
        mode = setups[nxt].modes[group[nxt]]
        shared = [c for c in setups[nxt].channels if c in total]
        target = np.array([total[c] / count[c] for c in shared])
        phi = _on(setups[nxt], group[nxt], shared)
        alpha = np.vdot(phi, target) / np.vdot(phi, phi)
        chain.append(nxt)
        scales.append(complex(alpha))
        link_mac.append(float(mac(target, phi)) if len(shared) >= MIN_SHARED else math.nan)
        resid.append(float(np.linalg.norm(target - alpha * phi) / np.linalg.norm(target)))
        for c, value in zip(setups[nxt].channels, alpha * mode.shape, strict=True):
            total[c] = total.get(c, 0) + value
            count[c] = count.get(c, 0) + 1
    channels = tuple(c for c in survey_channels if c in total)
    shape = normalize_largest(np.array([total[c] / count[c] for c in channels]))
    modes = [setups[k].modes[group[k]] for k in seen]
    f = np.array([m.frequency_hz for m in modes])
    z = np.array([m.damping_ratio for m in modes])
    merged = IdentifiedMode(
        frequency_hz=float(f.mean()), damping_ratio=float(z.mean()),
        eigenvalue=eigenvalue_from(float(f.mean()), float(z.mean())), shape=shape,
        mpc=float(mpc(shape)),
        std_frequency_hz=_mean_std([m.std_frequency_hz for m in modes]),
        std_damping_ratio=_mean_std([m.std_damping_ratio for m in modes]),
        order=setups[root].modes[group[root]].order, n_orders=min(m.n_orders for m in modes))
    return MergedMode(merged, channels, tuple(chain), tuple(seen), f, z, np.array(scales),
                      np.array(link_mac), np.array(resid))


def _with_shape(mode: IdentifiedMode, shape: np.ndarray) -> IdentifiedMode:
    return IdentifiedMode(mode.frequency_hz, mode.damping_ratio, mode.eigenvalue, shape,
                          float(mpc(shape)), mode.std_frequency_hz, mode.std_damping_ratio,
                          mode.order, mode.n_orders, mode.orders)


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
