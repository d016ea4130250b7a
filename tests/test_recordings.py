"""Simulated recordings (exact ZOH, anti-alias chain, chunked recursion, stationarity) and files."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
from chain_model import DOFS, chain, exact_modes
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from shm.errors import ShmError
from shm.identify import identify_covariances, mac
from shm.identify.recordings import (
    Recording,
    read_asc,
    read_csv,
    read_npz,
    read_recording,
    write_recording,
)
from shm.simulate.ambient import (
    AntiAlias,
    ambient_model,
    continuous_model,
    propagate,
    propagate_outputs,
    simulate,
    simulate_to_file,
    stationary_covariance,
    zoh,
)

# ------------------------------------------------------------------ discretization


def sdof_step_acceleration(t: np.ndarray, m: float, k: float, c: float) -> np.ndarray:
    """Analytical acceleration of an SDOF system at rest after a unit force step at t = 0."""
    omega = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    wd = omega * math.sqrt(1 - zeta**2)
    return np.exp(-zeta * omega * t) * (np.cos(wd * t) - zeta * omega / wd * np.sin(wd * t)) / m


def test_zoh_matches_analytical_sdof_response_to_held_forces():
    m, k, c, fs = 2.0, 800.0, 1.2, 50.0
    a, b, c_out, d = continuous_model(np.array([[k]]), np.array([[c]]), np.array([[m]]), [0],
                                      [0])
    ad, bd = zoh(a, b, 1 / fs)
    force = np.random.default_rng(1).standard_normal((400, 1))
    states, _ = propagate(ad, bd, np.zeros(2), force)
    simulated = states @ c_out.T + force @ d.T
    # superposition of the analytical step responses of the force increments
    t = np.arange(400) / fs
    steps = np.diff(force[:, 0], prepend=0.0)
    analytical = np.array([steps[: i + 1] @ sdof_step_acceleration(t[i] - t[: i + 1], m, k, c)
                           for i in range(400)])
    np.testing.assert_allclose(simulated[:, 0], analytical, rtol=0,
                               atol=1e-10 * np.abs(analytical).max())


def test_zoh_matches_scipy_cont2discrete():
    K, C, M = chain()
    a, b, c_out, d = continuous_model(K, C, M, [0, 2, 4], range(5))
    ad, bd = zoh(a, b, 0.02)
    ref = signal.cont2discrete((a, b, c_out, d), 0.02, method="zoh")
    np.testing.assert_allclose(ad, ref[0], atol=1e-13)
    np.testing.assert_allclose(bd, ref[1], atol=1e-13)


def test_discrete_poles_are_the_structures_eigenvalues_no_numerical_damping():
    K, C, M = chain()
    model = ambient_model(sp.csr_array(K), sp.csr_array(C), sp.csr_array(M), DOFS, 50.0)
    lam, _ = exact_modes(K, C, M)
    poles = model.poles()
    poles = np.sort_complex(poles[poles.imag > 0])
    np.testing.assert_allclose(np.sort_complex(lam), poles, rtol=1e-10)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 300), st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_block_recursion_equals_plain_recursion(n_samples, block, seed):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((4, 4))
    a *= 0.95 / max(abs(np.linalg.eigvals(a)))
    b = rng.standard_normal((4, 2))
    x0 = rng.standard_normal(4)
    e = rng.standard_normal((n_samples, 2))
    states, last = propagate(a, b, x0, e, block=block)
    x, ref = x0.copy(), []
    for k in range(n_samples):
        ref.append(x)
        x = a @ x + b @ e[k]
    np.testing.assert_allclose(states, np.array(ref), atol=1e-12)
    np.testing.assert_allclose(last, x, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 300), st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_block_outputs_equal_plain_recursion(n_samples, block, seed):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((4, 4))
    a *= 0.95 / max(abs(np.linalg.eigvals(a)))
    b, c, d = rng.standard_normal((4, 2)), rng.standard_normal((3, 4)), rng.standard_normal((3, 2))
    x0 = rng.standard_normal(4)
    e = rng.standard_normal((n_samples, 2))
    y, last = propagate_outputs(a, b, c, d, x0, e, block=block)
    states, ref_last = propagate(a, b, x0, e)
    np.testing.assert_allclose(y, states @ c.T + e @ d.T, atol=1e-11)
    np.testing.assert_allclose(last, ref_last, atol=1e-12)


# ------------------------------------------------------------------ anti-alias chain


def test_anti_alias_filters_are_flat_in_band_and_deep_beyond():
    aa = AntiAlias()
    taps = aa.fir()
    assert (len(taps) - 1) % aa.oversample == 0
    f, h = signal.freqz(taps, worN=8192, fs=aa.oversample)  # frequencies in units of fs
    assert np.abs(np.abs(h[f <= aa.passband]) - 1).max() < 2e-5
    assert 20 * np.log10(np.abs(h[f >= aa.stopband]).max()) < -99
    a, b, c, d = aa.analog(1.0)
    g = [abs((c @ np.linalg.solve(2j * np.pi * f * np.eye(len(a)) - a, b) + d).item())
         for f in (aa.passband, aa.oversample - aa.passband)]  # the latter folds onto the band
    assert abs(g[0] - 1) < 1e-4 and 20 * np.log10(g[1]) < -100


def test_modes_above_nyquist_do_not_alias_into_the_band():
    """The chain at 20 Hz: 12.38 and 14.33 Hz lie above Nyquist. An ideal sampler folds them
    to 7.6 and 5.7 Hz; the default acquisition removes them."""
    K, C, M = chain()
    lam, phi = exact_modes(K, C, M)
    ideal, physical = (ambient_model(K, C, M, DOFS, 20.0, inputs=["m1.ux", "m3.ux", "m5.ux"],
                                     **kw) for kw in ({"anti_alias": None}, {}))
    folded = identify_covariances(ideal.output_covariances(80), 20.0, DOFS, max_order=40)
    clean = identify_covariances(physical.output_covariances(80), 20.0, DOFS, max_order=40)
    assert np.min(np.abs(folded.frequencies - (20 - 12.38))) < 0.05
    np.testing.assert_allclose(clean.eigenvalues, lam[:2], rtol=1e-5)
    assert min(mac(m.shape, phi[:, k]) for k, m in enumerate(clean.modes)) > 1 - 1e-8


def test_anti_alias_leaves_the_modes_in_band_intact():
    """At 50 Hz every chain mode is in the passband: exact covariances of the filtered,
    decimated record give the structure's poles and shapes (the FIR adds no poles)."""
    K, C, M = chain()
    lam, phi = exact_modes(K, C, M)
    model = chain_model()
    assert model.decimation == 4 and model.internal_rate == 200.0
    result = identify_covariances(model.output_covariances(80), 50.0, DOFS, max_order=40)
    np.testing.assert_allclose(result.eigenvalues, lam, rtol=1e-5)
    assert min(mac(m.shape, phi[:, k]) for k, m in enumerate(result.modes)) > 1 - 1e-9


# ------------------------------------------------------------------ simulation


def chain_model(**kw):
    K, C, M = chain()
    return ambient_model(K, C, M, DOFS, 50.0, inputs=["m1.ux", "m3.ux", "m5.ux"], **kw)


def test_record_does_not_depend_on_chunk_size():
    model = chain_model()
    a = simulate(model, 40.0, 2.0, seed=5, chunk_samples=333).data
    b = simulate(model, 40.0, 2.0, seed=5).data
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(b).max())


@pytest.mark.parametrize("lowpass", [None, 8.0])
def test_simulated_covariances_match_the_exact_ones(lowpass):
    """Stationary from the first sample: sample covariances agree with the Lyapunov solution."""
    model = chain_model(lowpass_hz=lowpass)
    rec = simulate(model, 2000.0, seed=2)
    y = rec.data
    exact = model.output_covariances(3)
    scale = np.abs(exact[0]).max()
    for lag in range(4):
        sample = y[lag:].T @ y[: len(y) - lag] / (len(y) - lag)
        assert np.abs(sample - exact[lag]).max() < 0.05 * scale
    # the first samples already have the stationary variance (no start-up transient)
    starts = np.stack([simulate(model, 0.1, seed=s).data[0] for s in range(300)])
    np.testing.assert_allclose(starts.var(axis=0), np.diag(exact[0]), rtol=0.25)


def test_lowpass_colours_the_excitation():
    white, coloured = chain_model(), chain_model(lowpass_hz=5.0)
    f, p_white = signal.welch(simulate(white, 600.0, seed=1).data[:, 4], fs=50.0, nperseg=1024)
    _, p_col = signal.welch(simulate(coloured, 600.0, seed=1).data[:, 4], fs=50.0, nperseg=1024)
    ratio = p_col / p_white
    assert np.median(ratio[(f > 12) & (f < 16)]) < 0.05 * np.median(ratio[f < 3])


def test_sensor_noise_is_the_requested_percentage_of_rms():
    model = chain_model()
    clean = simulate(model, 500.0, 0.0, seed=9).data
    noisy = simulate(model, 500.0, 10.0, seed=9).data
    ratio = (noisy - clean).std(axis=0) / model.output_rms()
    np.testing.assert_allclose(ratio, 0.10, rtol=0.03)


def test_stationary_covariance_solves_the_discrete_lyapunov_equation():
    model = chain_model()
    q = model.B @ model.B.T
    sigma = stationary_covariance(model.A, q)
    np.testing.assert_allclose(sigma, sla.solve_discrete_lyapunov(model.A, q), rtol=1e-8,
                               atol=1e-12 * np.abs(sigma).max())
    # lightly damped (ζ = 1e-4 at 1 Hz, 1 kHz sampling: |μ| = 0.9999994)
    K, M = np.array([[4 * np.pi**2]]), np.array([[1.0]])
    light = ambient_model(K, 2e-4 * 2 * np.pi * M, M, ["a.ux"], 1000.0)
    s = stationary_covariance(light.A, light.B @ light.B.T)
    resid = light.A @ s @ light.A.T - s + light.B @ light.B.T
    assert np.abs(resid).max() < 1e-9 * np.abs(s).max()


def test_bad_model_inputs_are_shm_errors():
    K, C, M = chain()
    with pytest.raises(ShmError, match="positive definite"):
        ambient_model(K, C, np.zeros((5, 5)), DOFS, 50.0)
    with pytest.raises(ShmError, match="no channel 'x.uy'"):
        ambient_model(K, C, M, DOFS, 50.0, inputs=["x.uy"])
    with pytest.raises(ShmError, match="low-pass"):
        ambient_model(K, C, M, DOFS, 50.0, lowpass_hz=30.0)
    with pytest.raises(ShmError, match="DOF names"):
        ambient_model(K, C, M, DOFS[:3], 50.0)
    with pytest.raises(ShmError, match="undamped"):
        ambient_model(K, np.zeros((5, 5)), M, DOFS, 50.0)


# ------------------------------------------------------------------ files


@pytest.fixture
def recording():
    return simulate(chain_model(), 20.0, 1.0, seed=3)


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_round_trip(tmp_path, recording, suffix):
    path = tmp_path / f"rec{suffix}"
    write_recording(path, recording)
    back = read_recording(path)
    assert back.channels == DOFS
    assert back.sample_rate == pytest.approx(50.0, rel=1e-12)
    assert back.n_samples == recording.n_samples
    np.testing.assert_allclose(back.data, recording.data, rtol=1e-8, atol=0)
    assert back.units == "m/s^2"


def test_csv_header_and_time_column(tmp_path, recording):
    path = tmp_path / "rec.csv"
    write_recording(path, recording)
    lines = path.read_text().splitlines()
    assert lines[0] == "time," + ",".join(DOFS)
    assert float(lines[2].split(",")[0]) == pytest.approx(0.02)


def test_streamed_csv_equals_simulation(tmp_path):
    model = chain_model()
    summary = simulate_to_file(model, 30.0, tmp_path / "s.csv", 1.0, seed=4)
    assert summary.n_samples == 1500
    np.testing.assert_allclose(read_csv(tmp_path / "s.csv").data,
                               simulate(model, 30.0, 1.0, seed=4).data, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize(("text", "message"), [
    ("t,a.ux\n0,1\n1,2\n", "has no time column"),
    ("time,a.ux\n0,1\n", "at least two samples"),
    ("time,a.ux\n0,1\n0.1,2\n0.2,3\n0.4,4\n0.5,5\n", "line 5 .t = 0.4 s. comes 0.2 s after"),
    ("time,a.ux\n0,1\n0.1,x\n", "not 2 numbers"),
    ("time,a.ux,a.ux\n0,1,1\n0.1,2,2\n", "appears more than once"),
    ("time,a.ux\n0,1\n0.1,nan\n", "not a finite number"),
])
def test_bad_csv_names_the_file(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ShmError, match=message) as info:
        read_csv(path)
    assert str(path) in str(info.value)


def test_bad_npz_and_unknown_format(tmp_path):
    path = tmp_path / "bad.npz"
    np.savez(path, data=np.zeros((3, 1)))
    with pytest.raises(ShmError, match="no array 'channels'") as info:
        read_npz(path)
    assert str(path) in str(info.value)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(ShmError, match="garbage.npz"):
        read_npz(garbage)
    with pytest.raises(ShmError, match="unknown recording format"):
        read_recording(tmp_path / "rec.wav")
    with pytest.raises(ShmError, match="cannot be read"):
        read_recording(tmp_path / "missing.csv")


def test_asc_reader(tmp_path):
    path = tmp_path / "setup.asc"
    path.write_text(" 1.0e-001  2.0e-001\n-3.0e-001  4.0e-001\n 5.0e-001 -6.0e-001\n")
    rec = read_asc(path)
    assert rec.channels == ("ch1", "ch2") and rec.sample_rate == 40.0
    np.testing.assert_allclose(rec.data[1], [-0.3, 0.4])
    named = read_recording(path, channels=["a.ux", "b.ux"], sample_rate=20.0)
    assert named.channels == ("a.ux", "b.ux") and named.sample_rate == 20.0
    with pytest.raises(ShmError, match="3 names for 2 channels"):
        read_asc(path, channels=["a", "b", "c"])
    path.write_text("1 2\n3 x\n")
    with pytest.raises(ShmError, match="setup.asc"):
        read_asc(path)


def test_recording_validation_and_selection(recording):
    sub = recording.select(["m5.ux", "m1.ux"])
    np.testing.assert_array_equal(sub.data[:, 0], recording.data[:, 4])
    with pytest.raises(ShmError, match="no channel 'm9.ux'"):
        recording.select(["m9.ux"])
    with pytest.raises(ShmError, match="2 data columns but 1 channel"):
        Recording(("a",), 10.0, np.zeros((4, 2)))
    assert recording.duration == pytest.approx(20.0)
