"""Identification settings from physics, not samples: the band of interest, the decimation that
suits it and time lags long enough for its lowest mode.

A Hankel matrix of p block rows sees time lags up to about p/fs. For a mode of frequency f the
lags must span a good part of its period, p ≥ c·fs/f, or SSI cannot tell it from noise: 21 block
rows at 256 Hz cover 82 ms, less than one period of anything below 12 Hz. So the settings come
from the band:

1. *Band.* Given (``band``), from a model's modes, or else from the record's spectrum: the
   channels' Welch spectra, each normalised to unit power (groups of sensors whose amplitudes
   differ 100× weigh alike), averaged, and their prominent peaks (``PEAK_PROMINENCE`` decades
   above the surrounding floor). The band runs from the lowest to ``MARGIN`` × the highest.
2. *Decimation.* When the band ends well below Nyquist the record is low-pass filtered (a
   linear-phase Kaiser FIR, flat to ``PASSBAND`` of the new Nyquist, 60 dB down where aliases
   would fold into it) and downsampled by the largest integer factor that keeps the band's top
   inside that flat part. Fewer samples per period also means fewer block rows.
3. *Lags.* Block rows p = ⌈``PERIODS`` · fs′ / f_low⌉ (at least what the model order needs, at
   most ``MAX_HANKEL_ROWS`` Hankel rows), f_low the lowest frequency of interest.
4. *Above the band.* A band whose top comes from the spectrum or a model may miss a mode the
   record resolves: a damped mode's peak can stand less than ``PEAK_PROMINENCE`` above the
   sensor noise (the paper beam's 4th bending mode at 0.35 × the sample rate, ζ ≈ 4 %), and a
   model can be wrong. So the record above such a band, up to the anti-alias edge
   (``PASSBAND`` × Nyquist), is identified too (:func:`band_above`): at the record's rate, lags
   for its lower edge, high-passed below it. A band too wide costs time; one too narrow loses a
   mode. A band the user gives is taken as it is.
5. *Drift and swell.* The mean and a linear trend are removed. Below the lower edge of a band
   that is given (or from a model), a zero-phase 6th-order Butterworth high-pass at
   ``HIGHPASS`` × that edge removes drift and swell (−30 dB a quarter below the corner; its own
   poles are damped beyond any structural mode's and lie outside the band). A band found in the
   spectrum is not high-passed: with lags short of a period a filter near the lowest mode
   shifts it (1.43 → 1.45 Hz at 0.7 periods); drifting channels are reported instead.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.signal as ss

from shm.errors import ShmError
from shm.identify.record import Recording
from shm.identify.ssi import default_block_rows

PASSBAND = 0.8  # flat part of an anti-alias filter, fraction of Nyquist
MARGIN = 1.2  # band top above the highest spectral peak
PEAK_PROMINENCE = 1.0  # decades (10 dB) above the surrounding spectrum
PERIODS = 1.0  # lags span this many periods of the lowest frequency of interest
MAX_HANKEL_ROWS = 800  # block rows × channels: the SVD's size (once per bootstrap replicate)
HIGHPASS = 0.8  # corner of the high-pass, fraction of the band's lower edge
RESOLUTION_HZ = 0.02  # finest spectral resolution sought for the peaks (Welch segments)
ABOVE_WIDTH = 1.1  # the record above a band is identified when its edge is this far above the top


@dataclass(frozen=True)
class Plan:
    """How a record is conditioned and identified, and why (reported in the output)."""

    band_hz: tuple[float, float]
    band_source: str  # 'given', 'model', 'spectrum peaks' or 'whole record'
    sample_rate: float  # of the record as given
    decimation: int  # downsampling factor (1: none)
    block_rows: int
    block_rows_source: str
    lowest_hz: float  # the frequency the lags are sized for
    highpass_hz: float | None  # corner of the high-pass below the band (None: none)
    peaks_hz: tuple[float, ...] = ()  # the spectrum's prominent peaks, when they set the band

    @property
    def rate(self) -> float:
        """Sample rate after decimation."""
        return self.sample_rate / self.decimation

    def as_dict(self) -> dict:
        out = asdict(self)
        out["band_hz"] = [round(v, 6) for v in self.band_hz]
        out["peaks_hz"] = [round(v, 4) for v in self.peaks_hz]
        out["decimated_rate"] = self.rate
        return out


def spectrum_peaks(recording: Recording) -> np.ndarray:
    """Frequencies of the prominent peaks of the channels' unit-power Welch spectra, averaged
    (see the module docstring), up to ``PASSBAND`` × Nyquist."""
    fs = recording.sample_rate
    n = recording.n_samples
    nperseg = int(min(2 ** math.ceil(math.log2(fs / RESOLUTION_HZ)), max(n // 8, 16)))
    if n < 2 * nperseg or nperseg < 16:
        return np.zeros(0)
    freq, psd = ss.welch(recording.data, fs, nperseg=nperseg, axis=0)
    power = psd.sum(axis=0)
    live = (np.ptp(recording.data, axis=0) > 0) & (power > 1e-20 * power.max(initial=0.0))
    if not live.any():  # (a constant channel's spectrum is round-off: no peaks of its own)
        return np.zeros(0)
    mean = np.mean(psd[:, live] / power[live], axis=1)
    keep = (freq > 2 * freq[1]) & (freq <= PASSBAND * fs / 2)  # not the drift at the first bins
    log = np.log10(np.maximum(mean[keep], 1e-300))
    found, _ = ss.find_peaks(log, prominence=PEAK_PROMINENCE)
    return freq[keep][found]


def plan(recording: Recording, band: tuple[float, float] | None = None,
         model_hz: np.ndarray | None = None, block_rows: int | None = None,
         max_order: int = 80, n_references: int | None = None,
         decimate: bool = True) -> Plan:
    """The settings for ``recording`` (see the module docstring). ``band`` (Hz) wins over the
    model's frequencies ``model_hz``, which win over the spectrum; ``block_rows`` fixes p."""
    fs = recording.sample_rate
    nyquist = fs / 2
    peaks: tuple[float, ...] = ()
    if band is not None:
        lo, hi = (float(v) for v in band)
        if not (0 <= lo < hi):
            raise ShmError(f"band {lo:g}:{hi:g} Hz must have 0 ≤ low < high", "--band")
        if lo >= PASSBAND * nyquist:
            raise ShmError(f"band {lo:g}:{hi:g} Hz starts above {PASSBAND:g} × Nyquist "
                           f"({PASSBAND * nyquist:g} Hz) of a record sampled at {fs:g} Hz",
                           "--band")
        source, lowest = "given", lo
    elif model_hz is not None and len(model_hz):
        inside = np.sort(np.asarray(model_hz)[np.asarray(model_hz) < PASSBAND * nyquist])
        if not len(inside):
            raise ShmError(f"no mode of the model lies below {PASSBAND:g} × Nyquist "
                           f"({PASSBAND * nyquist:g} Hz)", "--model")
        lo, hi = 0.7 * inside[0], MARGIN * inside[-1]
        source, lowest = "model", inside[0]
    else:
        found = spectrum_peaks(recording)
        if len(found):
            peaks = tuple(float(f) for f in found)
            lo, hi = 0.5 * found[0], MARGIN * found[-1]
            source, lowest = "spectrum peaks", float(found[0])
        else:
            lo, hi = 0.0, PASSBAND * nyquist
            source, lowest = "whole record", math.nan
    hi = min(hi, PASSBAND * nyquist)
    factor = max(1, int(fs * PASSBAND / (2 * hi))) if decimate else 1
    factor = min(factor, max(1, recording.n_samples // 2000))  # keep enough samples
    if block_rows:
        p, why = int(block_rows), "given"
    else:
        p, why = lags(recording, factor, lowest, max_order, n_references)
    highpass = HIGHPASS * lo if lo > 0 and source in ("given", "model") else None
    return Plan((lo, hi), source, fs, factor, p, why, lowest, highpass, peaks)


def lags(recording: Recording, factor: int, lowest: float, max_order: int = 80,
         n_references: int | None = None) -> tuple[int, str]:
    """Block rows spanning ``PERIODS`` periods of ``lowest`` Hz at the record's rate over
    ``factor`` (at least what ``max_order`` needs, at most the Hankel size and a 40th of the
    record), and why."""
    rate = recording.sample_rate / factor
    channels = recording.data.shape[1]
    floor = default_block_rows(max_order, n_references or channels)
    cap = max(floor, MAX_HANKEL_ROWS // max(channels, 1))
    if not (math.isfinite(lowest) and lowest > 0):
        return floor, "no spectral peak: the model order's need"
    want = math.ceil(PERIODS * rate / lowest)
    p = int(min(max(want, floor), cap, max(floor, recording.n_samples // factor // 40)))
    return p, (f"{PERIODS:g} period of {lowest:.4g} Hz" if p == want else
               f"{PERIODS:g} period of {lowest:.4g} Hz wants {want}, "
               + ("the model order needs more" if p > want else "limited by the record "
                  "or the Hankel size"))


def band_above(recording: Recording, settings: Plan, max_order: int = 80,
               n_references: int | None = None) -> Plan | None:
    """The settings for the record above ``settings``' band, up to the anti-alias edge, when
    that band's top came from the spectrum or a model (module docstring, step 4); None for a
    band given, or one that already reaches the edge."""
    edge = PASSBAND * recording.sample_rate / 2
    lo = settings.band_hz[1]
    if not settings.band_source.startswith(("spectrum", "model")) or edge < ABOVE_WIDTH * lo:
        return None
    p, why = lags(recording, 1, lo, max_order, n_references)
    return Plan((lo, edge), f"above the {settings.band_source} band, to the anti-alias edge",
                recording.sample_rate, 1, p, why, lo, HIGHPASS * lo)


def condition(recording: Recording, settings: Plan) -> Recording:
    """The record as identified: mean and linear trend removed, high-passed below the band,
    decimated (see the module docstring)."""
    data = ss.detrend(recording.data, axis=0, type="linear")
    fs = recording.sample_rate
    if settings.highpass_hz:
        sos = ss.butter(6, settings.highpass_hz, "highpass", fs=fs, output="sos")
        data = ss.sosfiltfilt(sos, data, axis=0)
    q = settings.decimation
    if q > 1:
        data = ss.resample_poly(data, 1, q, axis=0, window=decimation_filter(q))
    return Recording(recording.channels, fs / q, data, recording.units, recording.source)


def decimation_filter(factor: int) -> np.ndarray:
    """Linear-phase low-pass for downsampling by ``factor``: flat to ``PASSBAND`` of the new
    Nyquist, 60 dB down from (2 − ``PASSBAND``) of it, where aliases fold into the flat part."""
    width = 2 * (1 - PASSBAND) / factor  # relative to the original Nyquist
    numtaps, beta = ss.kaiserord(60.0, width)
    numtaps |= 1  # odd: an integer delay, removed by resample_poly
    return ss.firwin(numtaps, 1.0 / factor, window=("kaiser", beta))
