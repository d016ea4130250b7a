"""Channel health before identification: each channel's RMS, a status and the reason.

Checks, on the record as given (mean and linear trend removed where it matters):

- *dead*: every sample equal (a disconnected or constant channel): no data, always dropped;
- *clipped*: many samples sit exactly at the channel's extreme values (the sensor or the logger
  saturated): at least ``CLIP_COUNT`` and ``CLIP_FRACTION`` of the record, and three times as
  many as at the next value in;
- *spiky*: samples beyond ``SPIKE_Z`` robust standard deviations (median absolute deviation) —
  a Gaussian response passes that once in 10³² samples; the wind-driven Heritage Court Tower
  records reach 9;
- *drifting*: the low-frequency content below half the lowest frequency of interest, or the
  linear trend, carries more than ``DRIFT_FRACTION`` of the channel's power;
- *incoherent*: the multiple coherence of the channel with all the others, averaged over the
  record's spectral peaks, is below ``MIN_COHERENCE``: it does not see the structure's modes
  (a dead sensor's noise, a loose mount, a wrong cable).

Statuses other than ``ok`` and ``drifting`` mark a channel that ``drop_bad`` removes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal as ss

from shm.identify.record import Recording

CLIP_COUNT = 20
CLIP_FRACTION = 1e-4
SPIKE_Z = 12.0
DRIFT_FRACTION = 0.5
MIN_COHERENCE = 0.5
BAD = ("dead", "clipped", "spiky", "incoherent")


@dataclass(frozen=True)
class ChannelReport:
    """One channel's health."""

    name: str
    rms: float
    status: str  # 'ok', 'dead', 'clipped', 'spiky', 'drifting' or 'incoherent'
    reason: str = ""

    @property
    def bad(self) -> bool:
        return self.status in BAD

    def as_dict(self) -> dict:
        return {"name": self.name, "rms": self.rms, "status": self.status, "reason": self.reason}


def check_channels(recording: Recording, lowest_hz: float | None = None,
                   peaks_hz: tuple[float, ...] = (),
                   highpass_hz: float | None = None) -> tuple[ChannelReport, ...]:
    """The health of every channel of ``recording`` (see the module docstring); ``lowest_hz``
    is the lowest frequency of interest, ``peaks_hz`` the record's spectral peaks,
    ``highpass_hz`` the corner of the high-pass the identification applies (if any)."""
    data = recording.data
    flat = np.ptp(data, axis=0) == 0
    detrended = ss.detrend(data, axis=0, type="linear")
    rms = np.sqrt(np.mean(detrended**2, axis=0))
    coherence = _multiple_coherence(detrended, recording.sample_rate, peaks_hz, ~flat)
    reports = []
    for k, name in enumerate(recording.channels):
        x = data[:, k]
        if flat[k]:
            reports.append(ChannelReport(name, 0.0, "dead", f"every sample is {x[0]:g}"))
            continue
        status, reason = _clipped(x) or _spiky(detrended[:, k]) or \
            _drifting(x, detrended[:, k], recording.sample_rate, lowest_hz, highpass_hz) or \
            _incoherent(coherence[k]) or ("ok", "")
        reports.append(ChannelReport(name, float(rms[k]), status, reason))
    return tuple(reports)


def _clipped(x: np.ndarray) -> tuple[str, str] | None:
    """Many samples exactly at an extreme, far more than at the next value in (a flat top;
    a finely or coarsely quantized signal has its fewest samples at the extremes)."""
    for value, inner in ((x.max(), x[x < x.max()]), (x.min(), x[x > x.min()])):
        count = int(np.count_nonzero(x == value))
        if count < max(CLIP_COUNT, CLIP_FRACTION * len(x)) or not len(inner):
            continue
        nxt = inner.max() if value == x.max() else inner.min()
        if count > 3 * np.count_nonzero(x == nxt):
            return "clipped", (f"{count} samples ({100 * count / len(x):.2g} %) sit at "
                               f"{value:g}, its {'largest' if value == x.max() else 'smallest'}"
                               " value (saturated)")
    return None


def _spiky(x: np.ndarray) -> tuple[str, str] | None:
    dev = np.abs(x - np.median(x))
    scale = 1.4826 * np.median(dev)
    if scale <= 0:
        return None
    z = dev / scale
    count = int(np.count_nonzero(z > SPIKE_Z))
    if count:
        k = int(np.argmax(z))
        return "spiky", (f"{count} sample{'s' * (count > 1)} beyond {SPIKE_Z:g} robust std "
                         f"(largest {z[k]:.0f} at sample {k})")
    return None


def _drifting(x: np.ndarray, detrended: np.ndarray, fs: float, lowest_hz: float | None,
              highpass_hz: float | None) -> tuple[str, str] | None:
    total = np.mean((x - x.mean()) ** 2)
    trend = total - np.mean(detrended**2)
    if trend > DRIFT_FRACTION * total:
        return "drifting", (f"a linear trend carries {100 * trend / total:.0f} % of the power "
                            "(removed before identification)")
    if not lowest_hz or not math.isfinite(lowest_hz) or len(x) < 64:
        return None
    corner = 0.5 * lowest_hz
    if corner >= 0.5 * fs or corner * len(x) / fs < 2:
        return None
    block = max(1, int(fs / (4 * corner)))  # block means first: a long record stays cheap
    n = len(detrended) // block * block
    means = detrended[:n].reshape(-1, block).mean(axis=1)
    if len(means) < 32:
        return None
    sos = ss.butter(4, corner, "lowpass", fs=fs / block, output="sos")
    slow = np.mean(ss.sosfiltfilt(sos, means) ** 2)
    power = np.mean(detrended**2)
    if slow > DRIFT_FRACTION * power:
        fix = (f"high-passed at {highpass_hz:.3g} Hz" if highpass_hz else
               "give --band to high-pass it")
        return "drifting", (f"{100 * slow / power:.0f} % of the power lies below "
                            f"{corner:.3g} Hz, half the lowest frequency of interest ({fix})")
    return None


def _incoherent(value: float) -> tuple[str, str] | None:
    if math.isfinite(value) and value < MIN_COHERENCE:
        return "incoherent", (f"multiple coherence with the other channels {value:.2f} at the "
                              f"spectral peaks (< {MIN_COHERENCE:g}): it does not see the modes")
    return None


def _multiple_coherence(detrended: np.ndarray, fs: float, peaks_hz: tuple[float, ...],
                        live: np.ndarray) -> np.ndarray:
    """Per channel, 1 − 1/(Sᵢᵢ·[S⁻¹]ᵢᵢ) of the live channels' spectral matrix S, averaged over
    the peak frequencies (NaN where it cannot be told: fewer than 2 live channels, no peaks)."""
    out = np.full(detrended.shape[1], np.nan)
    index = np.flatnonzero(live)
    if len(index) < 2 or not len(peaks_hz):
        return out
    n = detrended.shape[0]
    nperseg = int(min(2 ** math.ceil(math.log2(fs / 0.05)), n // (4 * len(index) + 8)))
    if nperseg < 32:
        return out
    y = detrended[:, index] / np.std(detrended[:, index], axis=0)
    window = ss.get_window("hann", nperseg)
    starts = range(0, n - nperseg + 1, nperseg // 2)  # Welch: half-overlapping segments
    freq = np.fft.rfftfreq(nperseg, 1 / fs)
    bins = np.unique([int(np.argmin(np.abs(freq - f))) for f in peaks_hz])
    X = np.stack([np.fft.rfft(y[a:a + nperseg] * window[:, None], axis=0)[bins]
                  for a in starts])  # (segments, bins, channels)
    spectra = np.einsum("kbi,kbj->bij", X.conj(), X) / len(X)
    values = []
    for S in spectra:
        inv = np.linalg.pinv(S, rtol=1e-10, hermitian=True)
        values.append(1 - 1 / np.maximum(np.real(np.diag(S) * np.diag(inv)), 1.0))
    out[index] = np.mean(values, axis=0)
    return out
