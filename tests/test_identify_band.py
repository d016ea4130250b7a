"""The band plan keeps every mode the record resolves up to the anti-alias edge.

The truth is the paper beam built in numpy (``tests/beam_truths.py``, not ``shm``'s model
builder) with Rayleigh damping heavy enough that the 4th bending mode (≈ 1.42 kHz, ζ ≈ 9 %)
stands less than a decade above the sensors' noise in the spectrum — so the spectrum's
prominent peaks stop at the 3rd mode — while SSI still resolves it. Recorded at 10 transverse
sensors (forces at n1, n4, n7, n10, 2 % noise, the acquisition's anti-alias filters) at rates
that put that mode at 0.30–0.39 × the sample rate, in short and long records.
"""

from __future__ import annotations

import numpy as np
import pytest
from beam_truths import bending_modes, plain

from shm.identify import identify
from shm.identify.plan import spectrum_peaks
from shm.simulate.ambient import ambient_model, simulate

SENSORS = [f"n{k}.uy" for k in range(1, 11)]
FORCES = ["n1.uy", "n4.uy", "n7.uy", "n10.uy"]


def damped_beam():
    b = plain(3)
    b.C = b.C + 1.5e-5 * b.K + 0.5 * b.M  # ζ ≈ 0.6 %, 1.4 %, 3.4 %, 6.8 % on modes 1–4
    return b


def bending_hz(b) -> np.ndarray:
    """The lowest four bending frequencies."""
    return np.abs(bending_modes(b, SENSORS)[0]) / (2 * np.pi)


@pytest.mark.parametrize(("share", "seconds"), [(0.30, 30.0), (0.35, 30.0), (0.39, 30.0),
                                                (0.35, 240.0)])
def test_every_bending_mode_up_to_the_anti_alias_edge(share, seconds):
    b = damped_beam()
    f = bending_hz(b)
    rate = round(f[3] / share)
    amb = ambient_model(b.K, b.C, b.M, b.dofs, rate, inputs=FORCES, outputs=SENSORS)
    rec = simulate(amb, seconds, 2.0, seed=int(100 * share + seconds))
    result = identify(rec, seed=1)
    found = [np.min(np.abs(result.frequencies / x - 1)) < 0.01 for x in f]
    assert all(found), result.table()
    plan = result.settings["plan"]
    if plan.band_hz[1] < f[3]:  # the peaks stopped short: the band above found the mode
        assert any(abs(h / f[3] - 1) < 0.01 for h in result.settings["above_hz"])
        assert "identified too" in result.table()
    for h in result.settings.get("above_hz", []):  # the band above adds nothing spurious
        assert abs(h / f[3] - 1) < 0.05, result.table()


def test_the_spectrum_alone_misses_the_damped_mode():
    """The control: the case above is one the spectral peaks alone do not cover."""
    b = damped_beam()
    f = bending_hz(b)
    amb = ambient_model(b.K, b.C, b.M, b.dofs, round(f[3] / 0.35), inputs=FORCES,
                        outputs=SENSORS)
    peaks = spectrum_peaks(simulate(amb, 30.0, 2.0, seed=65))
    assert peaks.max() < 0.8 * f[3]


def test_a_given_band_is_taken_as_it_is():
    b = damped_beam()
    f = bending_hz(b)
    amb = ambient_model(b.K, b.C, b.M, b.dofs, round(f[3] / 0.35), inputs=FORCES,
                        outputs=SENSORS)
    result = identify(simulate(amb, 30.0, 2.0, seed=65), band=(20.0, 0.9 * f[3]),
                      n_bootstrap=0)
    assert "above" not in result.settings and 0 < result.frequencies.max() < 0.9 * f[3]


def test_a_mode_seen_on_both_sides_of_the_edge_is_published_once():
    from shm.identify.core import IdentifiedMode, across_the_edge

    shape = np.array([0.2, 0.6, 1.0 + 0j])
    def mode(f, std, phi=shape):
        return IdentifiedMode(f, 0.01, complex(-0.01 * f, f), phi, 1.0, std_frequency_hz=std)
    low, seam = mode(300.0, 0.1), mode(859.0, 2.0)
    again, other = mode(861.0, 1.0), mode(1400.0, 3.0, np.array([1.0, -0.5, 0.3 + 0j]))
    kept = across_the_edge([low, seam], [again, other])
    assert kept == (low, again, other)  # the seam's better estimate replaces the worse
    assert across_the_edge([low, again], [seam]) == (low, again)
