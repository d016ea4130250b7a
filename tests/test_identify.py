"""Identification: exact covariances, simulated chains and beam, Heritage Court Tower, CLI."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
from chain_model import DOFS, chain, exact_modes

from shm.cli import main
from shm.errors import ShmError
from shm.estimates import eigenvalue_from, parse_estimate
from shm.identify import (
    Criteria,
    IdentificationResult,
    IdentifiedMode,
    identify,
    identify_covariances,
    mac,
    merge_setups,
    mpc,
)
from shm.identify.multisetup import spectral_similarity
from shm.identify.recordings import Recording, read_asc, write_recording
from shm.identify.ssi import block_hankel, output_covariances, ssi_cov
from shm.simulate.ambient import ambient_model, simulate

HCT = Path(__file__).parents[1].parent / "shared" / "data" / "heritage-court-tower"

# ------------------------------------------------------------------ exact covariances


def random_discrete_system(seed: int = 7):
    """A (A, C, Q, R) with known poles, 4 outputs; Q = process, R = measurement covariance."""
    rng = np.random.default_rng(seed)
    fs = 100.0
    freq, zeta = np.array([3.0, 7.5, 12.0, 20.0]), np.array([0.01, 0.02, 0.03, 0.015])
    lam = np.array([eigenvalue_from(f, z) for f, z in zip(freq, zeta, strict=True)])
    mu = np.exp(lam / fs)
    blocks = [np.array([[m.real, -m.imag], [m.imag, m.real]]) for m in mu]
    t = rng.standard_normal((8, 8)) + 3 * np.eye(8)
    a = t @ sla.block_diag(*blocks) @ np.linalg.inv(t)
    c = rng.standard_normal((4, 8))
    b = rng.standard_normal((8, 8))
    return a, c, b @ b.T, 0.1 * np.eye(4), fs, lam


def exact_covariances(a, c, q, r, max_lag):
    """R_0 … R_max_lag of x_{k+1} = A x_k + w_k, y_k = C x_k + v_k (discrete Lyapunov)."""
    sigma = sla.solve_discrete_lyapunov(a, q)
    g = a @ sigma @ c.T
    out = [c @ sigma @ c.T + r]
    ca = c
    for _ in range(max_lag):
        out.append(ca @ g)
        ca = ca @ a
    return np.array(out)


@pytest.mark.parametrize("references", [None, [0, 3]])
def test_exact_covariances_give_the_exact_poles(references):
    a, c, q, r, fs, lam = random_discrete_system()
    cov = exact_covariances(a, c, q, r, 40)
    if references is not None:
        cov = cov[:, :, references]
    ssi = ssi_cov(cov, fs, max_order=8, block_rows=10, min_order=8)
    poles = ssi.poles[0].eigenvalues
    np.testing.assert_allclose(poles, lam, rtol=1e-8)
    # and the automatic interpretation picks exactly these four modes, shapes C·ψ
    channels = [f"s{k}.ux" for k in range(4)]
    refs = None if references is None else [channels[k] for k in references]
    result = identify_covariances(cov, fs, channels, refs, max_order=30)
    np.testing.assert_allclose(result.eigenvalues, lam, rtol=1e-8)
    mu, psi = np.linalg.eig(a)
    for mode in result.modes:
        k = np.argmin(np.abs(mu - np.exp(mode.eigenvalue / fs)))
        assert mac(mode.shape, c @ psi[:, k]) > 1 - 1e-10


def test_covariance_orientation_matters_for_complex_shapes():
    """R_i = E[y_{k+i} y_kᵀ] gives the right shapes; the transposed estimate does not."""
    K, C, M = chain()
    lam, phi = exact_modes(K, C, M)
    cov = ambient_model(K, C, M, DOFS, 50.0, inputs=["m1.ux", "m3.ux", "m5.ux"],
                        anti_alias=None).output_covariances(60)
    right = identify_covariances(cov, 50.0, DOFS)
    wrong = identify_covariances(cov.transpose(0, 2, 1), 50.0, DOFS)
    np.testing.assert_allclose(right.eigenvalues, lam, rtol=1e-9)
    np.testing.assert_allclose(wrong.eigenvalues, lam, rtol=1e-9)  # poles survive …
    assert min(mac(m.shape, phi[:, k]) for k, m in enumerate(right.modes)) > 1 - 1e-9
    assert min(mac(m.shape, phi[:, k]) for k, m in enumerate(wrong.modes)) < 0.95  # … shapes not


def test_covariance_estimate_orientation():
    rng = np.random.default_rng(0)
    y = rng.standard_normal((1000, 3))
    cov = output_covariances(y, 2)
    np.testing.assert_allclose(cov[1], y[1:].T @ y[:-1] / 999)
    h = block_hankel(np.arange(5)[:, None, None] * np.ones((5, 2, 1)), 2)
    np.testing.assert_array_equal(h[:, 0], [1, 1, 2, 2])  # block (r, c) = R_{r+c+1}


# ------------------------------------------------------------------ simulated structures


def accuracy(result, lam, phi):
    """Per true mode: (relative frequency error, relative damping error, MAC) or None."""
    f0, z0 = np.abs(lam) / (2 * math.pi), -lam.real / np.abs(lam)
    out = []
    for k in range(len(lam)):
        if not result.modes:
            out.append(None)
            continue
        j = int(np.argmin(np.abs(result.frequencies / f0[k] - 1)))
        m = result.modes[j]
        out.append((m.frequency_hz / f0[k] - 1, m.damping_ratio / z0[k] - 1,
                    float(mac(m.shape, phi[:, k]))))
    return out


@pytest.fixture(scope="module")
def chain_result():
    """30 minutes at 50 Hz, forces at m1, m3, m5, 5 % sensor noise."""
    K, C, M = chain()
    model = ambient_model(K, C, M, DOFS, 50.0, inputs=["m1.ux", "m3.ux", "m5.ux"])
    return identify(simulate(model, 1800.0, 5.0, seed=11)), exact_modes(K, C, M)


def test_chain_modes_from_noisy_records(chain_result):
    result, (lam, phi) = chain_result
    assert len(result.modes) == 5  # every mode, nothing spurious
    for df, dz, m in accuracy(result, lam, phi):
        assert abs(df) < 0.005
        assert abs(dz) < 0.20
        assert m >= 0.99
    assert min(m.mpc for m in result.modes) < 0.95  # the shapes really are complex


def test_chain_uncertainty_and_estimate(chain_result):
    result, (lam, _) = chain_result
    for mode, true in zip(result.modes, lam, strict=True):
        assert 0 < mode.std_frequency_hz < 0.005 * mode.frequency_hz
        assert 0 < mode.std_damping_ratio < 0.3 * mode.damping_ratio
        assert abs(mode.frequency_hz - abs(true) / (2 * math.pi)) < 5 * mode.std_frequency_hz
        assert np.max(np.abs(mode.shape)) == pytest.approx(1.0)
        assert mode.shape[np.argmax(np.abs(mode.shape))] == 1 + 0j
    estimate = parse_estimate(result.to_estimate("chain").to_json())
    assert estimate.dofs == DOFS and len(estimate.modes) == 5
    for got, mode in zip(estimate.modes, result.modes, strict=True):
        assert got.frequency_hz == pytest.approx(mode.frequency_hz, rel=1e-12)
        assert got.damping_ratio == pytest.approx(mode.damping_ratio, rel=1e-9)
        assert got.eigenvalue == pytest.approx(eigenvalue_from(mode.frequency_hz,
                                                               mode.damping_ratio))
        assert got.std_frequency_hz == pytest.approx(mode.std_frequency_hz)


def test_chain_multi_setup_merge():
    """Two setups sharing m2 and m5, roving over the rest; merged shapes match the truth."""
    K, C, M = chain()
    lam, phi = exact_modes(K, C, M)
    setups = [["m1.ux", "m2.ux", "m5.ux"], ["m3.ux", "m4.ux", "m2.ux", "m5.ux"]]
    results = []
    for k, dofs in enumerate(setups):
        model = ambient_model(K, C, M, DOFS, 50.0, inputs=["m1.ux", "m3.ux", "m5.ux"],
                              outputs=dofs)
        results.append(identify(simulate(model, 1800.0, 5.0, seed=20 + k)))
    merged = merge_setups(results)
    assert merged.references == ("m2.ux", "m5.ux")
    assert len(merged.result.modes) == 5
    for df, dz, m in accuracy(merged.result, lam, _on(phi, merged.result.channels)):
        assert abs(df) < 0.005 and abs(dz) < 0.2 and m >= 0.99
    assert merged.reference_mac.min() > 0.98


def exact_setup(channels, skip=(), seed=0) -> IdentificationResult:
    """A setup 'identified' without error: the chain's exact modes on ``channels``, each
    multiplied by a random complex factor, modes ``skip`` missing."""
    K, C, M = chain()
    lam, phi = exact_modes(K, C, M)
    rng = np.random.default_rng(seed)
    modes = []
    for k in range(len(lam)):
        if k in skip:
            continue
        shape = _on(phi, channels)[:, k] * complex(*rng.standard_normal(2))
        f, z = abs(lam[k]) / (2 * math.pi), -lam[k].real / abs(lam[k])
        modes.append(IdentifiedMode(f, z, lam[k], shape, float(mpc(shape))))
    return IdentificationResult(tuple(channels), tuple(channels), 50.0, 600.0, tuple(modes))


def test_merge_chains_setups_and_keeps_modes_missing_in_the_base():
    """No channel is common to all three setups: A–B share m1, m2 and B–C share m3, m4. The
    14.3 Hz mode is missing in the base A, the 6.3 Hz mode in B (so A and C cannot be linked
    for it)."""
    K, C, M = chain()
    lam, phi = exact_modes(K, C, M)
    setups = [exact_setup(["m1.ux", "m2.ux"], skip=(4,), seed=1),
              exact_setup(["m1.ux", "m2.ux", "m3.ux", "m4.ux"], skip=(1,), seed=2),
              exact_setup(["m3.ux", "m4.ux", "m5.ux"], seed=3)]
    merged = merge_setups(setups)
    assert merged.references == () and merged.result.channels == DOFS[:2] + DOFS[2:]
    by_mode: dict[int, list] = {}
    for m in merged.modes:
        k = int(np.argmin(np.abs(np.abs(lam) / (2 * math.pi) - m.frequency_hz)))
        by_mode.setdefault(k, []).append(m)
        assert m.frequency_hz == pytest.approx(abs(lam[k]) / (2 * math.pi))
        assert mac(m.mode.shape, _on(phi, m.channels)[:, k]) > 1 - 1e-12
    assert sorted(by_mode) == [0, 1, 2, 3, 4]
    (late,) = by_mode[4]  # not in the base, yet merged over B and C: all five DOFs
    assert late.seen_in == (1, 2) and late.setups == (1, 2) and late.channels == DOFS
    a_part, c_part = sorted(by_mode[1], key=lambda m: m.channels)  # no link between A and C
    assert a_part.channels == DOFS[:2] and c_part.channels == DOFS[2:]
    assert len(merged.result.modes) == 4  # the modes that cover every DOF
    sub = merged.covering(DOFS[2:])
    assert len(sub.modes) == 5 and sub.channels == DOFS[2:]


def _on(phi: np.ndarray, channels) -> np.ndarray:
    return phi[[DOFS.index(c) for c in channels]]


PAPER_BEAM_TRUTH = {  # Table 1 presets of the paper: alpha, beta, gamma per element
    "e1": (0.0, 0.00726, 0.334), "e2": (0.00251, -0.00588, 0.179),
    "e3": (0.00575, 0.0218, 0.406), "e4": (-0.25, -0.00136, 5.0),
    "e5": (0.0238, 0.00114, 0.215), "e6": (0.0238, 0.0107, 0.314),
    "e7": (-0.000753, 0.000593, 0.398), "e8": (0.00655, -0.000956, 0.36),
    "e9": (0.00349, -0.00832, 0.143), "e10": (-0.00373, 0.00294, 0.0999),
}


def test_paper_beam_at_its_transverse_dofs():
    """The paper's true beam (damaged e4, element damping → complex modes), 10 uy sensors.

    10 minutes at 1 kHz, forces at n1, n4, n7, n10 (uy), 2 % noise. Its first bending mode
    (42.85 Hz, ζ = 7.4 %) is a clear resonance; the second (274 Hz, ζ = 27 %) and all higher
    ones are so damped that they make no peak in the response spectrum (not excited above
    the broadband level), and are not required — but nothing spurious may be reported.
    """
    model_mod = pytest.importorskip("shm.engine.model")
    from shm.engine.modal import complex_modes

    beam = model_mod.load_model("paper-beam")
    K, C, M = beam.matrices(alpha={e: v[0] for e, v in PAPER_BEAM_TRUTH.items()},
                            beta={e: v[1] for e, v in PAPER_BEAM_TRUTH.items()},
                            gamma={e: v[2] for e, v in PAPER_BEAM_TRUTH.items()})
    uy = [d for d in beam.dofs if d.endswith(".uy")]
    modes = complex_modes(K, C, M, beam.dofs)
    lam, phi = modes.eigenvalues[:2], modes.on(uy)[:, :2]
    model = ambient_model(K, C, M, beam.dofs, 1000.0, inputs=uy[::3], outputs=uy)
    result = identify(simulate(model, 600.0, 2.0, seed=3), criteria=Criteria(max_damping=0.4))
    assert 1 <= len(result.modes) <= 2
    acc = accuracy(result, lam, phi)
    df, dz, m = acc[0]
    assert abs(df) < 0.005 and abs(dz) < 0.2 and m >= 0.99
    for mode in result.modes:  # whatever is reported is one of the two physical modes
        assert min(abs(mode.frequency_hz / (abs(lam) / (2 * math.pi)) - 1)) < 0.01


@pytest.fixture(scope="module")
def damaged_beam():
    """The paper beam with a moderate damage correction at e4 (stiffness −25 %, damping ×2):
    40.8, 268, 794 Hz in the band of a 2.5 kHz acquisition, 1380 (axial) and 1433 Hz just above
    its Nyquist frequency, and modes up to 70 kHz beyond."""
    model_mod = pytest.importorskip("shm.engine.model")
    from shm.engine.modal import complex_modes

    beam = model_mod.load_model("paper-beam")
    K, C, M = beam.matrices(alpha={"e4": -0.25}, gamma={"e4": 1.0})
    uy = [d for d in beam.dofs if d.endswith(".uy")]
    modes = complex_modes(K, C, M, beam.dofs)
    return K, C, M, beam.dofs, uy, modes.eigenvalues, modes.on(uy)


def test_damaged_beam_exactly_its_modes_in_band(damaged_beam):
    """10 transverse sensors, forces at n1, n4, n7, n10, 300 s at 2.5 kHz, 2 % noise: the three
    modes in the band and nothing else — no mode above Nyquist folded into the band."""
    K, C, M, dofs, uy, lam, phi = damaged_beam
    model = ambient_model(K, C, M, dofs, 2500.0, inputs=uy[::3], outputs=uy)
    result = identify(simulate(model, 300.0, 2.0, seed=3), n_bootstrap=0)
    in_band = np.abs(lam) / (2 * math.pi) < 1000.0
    assert in_band.sum() == 3 and len(result.modes) == 3
    for df, dz, m in accuracy(result, lam[in_band], phi[:, in_band]):
        assert abs(df) < 0.005 and abs(dz) < 0.2 and m >= 0.99
    assert min(m.mpc for m in result.modes) < 0.999  # the damage makes the modes complex


def test_one_mac_and_mpc():
    import shm.identify as ident
    import shm.identify.stabilization as stab
    from shm.engine import modal

    assert ident.mpc is modal.mpc and ident.mac is modal.mac and stab.mpc is modal.mpc


def test_identify_errors():
    rec = Recording(DOFS[:2], 50.0, np.random.default_rng(0).standard_normal((100, 2)),
                    source="short.csv")
    with pytest.raises(ShmError, match="short.csv"):
        identify(rec)
    with pytest.raises(ShmError, match="no channel 'x.uy'"):
        identify(rec, dofs=["x.uy"])
    empty = identify_covariances(np.zeros((60, 2, 2)), 50.0, DOFS[:2], max_order=20)
    assert empty.modes == ()
    with pytest.raises(ShmError, match="no mode"):
        empty.to_estimate("x")


# ------------------------------------------------------------------ Heritage Court Tower

TARGETS = (1.23, 1.29, 1.45, 3.86, 4.26, 5.35)
# Setup 4 shows the 1.29 Hz mode only weakly: no peak in the first singular value of its
# spectral matrix, a faint one at 1.31 Hz in the second (−18.6 dB); SSI has a pole there only
# from order 50 up (with max_order=120 it is stable at 30 orders, 1.308 Hz, its reference-channel
# ratio that of the 1.29 Hz mode of setups 1–3) — too weak for the defaults, and 1.4 % off.
VISIBLE = {1: TARGETS, 2: TARGETS, 3: TARGETS, 4: (1.23, 1.45, 3.86, 4.26, 5.35)}


def hct_channels(setup: int) -> list[str]:
    """Roving channels ``s<k>.chN``; the last two columns are the references ``ref.ch1/2``."""
    n = 6 if setup == 1 else 8
    return [f"s{setup}.ch{k + 1}" for k in range(n - 2)] + ["ref.ch1", "ref.ch2"]


@pytest.fixture(scope="module")
def hct():
    if not HCT.is_dir():
        pytest.skip(f"Heritage Court Tower data not found at {HCT}")
    recordings = {s: read_asc(HCT / f"dherita{s}.asc", hct_channels(s)) for s in range(1, 5)}
    return recordings, {s: identify(r) for s, r in recordings.items()}


def test_hct_reference_channels_by_spectral_similarity(hct):
    """The README does not say which channels stay: the spectra do (last two columns)."""
    recordings, _ = hct
    first = recordings[1]
    for s in (2, 3, 4):
        sim = spectral_similarity(first, recordings[s], band=(0.8, 8.0))
        n1, ns = len(first.channels), len(recordings[s].channels)
        assert list(np.argmax(sim[n1 - 2:], axis=1)) == [ns - 2, ns - 1]
        assert list(np.argmax(sim[:, ns - 2:], axis=0)) == [n1 - 2, n1 - 1]
        assert np.diag(sim[n1 - 2:, ns - 2:]).min() > 0.95


@pytest.mark.parametrize("setup", [1, 2, 3, 4])
def test_hct_modes_found_in_each_setup(hct, setup):
    result = hct[1][setup]
    f = result.frequencies
    for target in VISIBLE[setup]:
        assert np.min(np.abs(f / target - 1)) < 0.01, f"{target} Hz not found in setup {setup}"
    for mode in result.modes:
        assert 0 < mode.damping_ratio < 0.05


def test_hct_shapes_consistent_across_setups(hct):
    merged = merge_setups([hct[1][s] for s in range(1, 5)])
    assert merged.references == ("ref.ch1", "ref.ch2")
    f = merged.result.frequencies
    for target in VISIBLE[4]:  # the modes seen in every setup get one merged shape
        assert np.min(np.abs(f / target - 1)) < 0.01
    assert any(abs(freq / 1.29 - 1) < 0.01 and have == (0, 1, 2)
               for freq, have in merged.partial)
    assert merged.reference_mac.min() > 0.95
    estimate = merged.result.to_estimate("heritage-court-tower")
    assert len(estimate.dofs) == 2 + 4 + 3 * 6
    # the 1.29 Hz mode, missing in setup 4, gets one shape over setups 1–3 even from base 4
    for base in (0, 3):
        (mode,) = [m for m in merge_setups([hct[1][s] for s in range(1, 5)], base=base).modes
                   if abs(m.frequency_hz / 1.29 - 1) < 0.01]
        assert mode.setups == (0, 1, 2) and len(mode.channels) == 2 + 4 + 2 * 6
        assert mode.link_mac.min() > 0.95
    seen_1_to_3 = [c for c in merged.result.channels if not c.startswith("s4.")]
    sub = merged.covering(seen_1_to_3)
    assert min(abs(sub.frequencies / 1.29 - 1)) < 0.01
    assert len(sub.to_estimate("heritage-court-tower").modes) >= 6


def _hct1_with(hct, change):
    from dataclasses import replace

    rec = hct[0][1]
    return replace(rec, data=change(rec.data.copy(), np.arange(rec.n_samples) / rec.sample_rate))


def test_hct_a_swell_does_not_hide_the_1_29_hz_mode(hct):
    """A 0.3 Hz swell at 5× RMS on every channel: its spectral peak would size the lags; it is
    no mode, so the lags are sized for the lowest mode found and the swell high-passed."""
    def swell(d, t):
        return d + 5 * d.std(axis=0) * np.sin(2 * np.pi * 0.3 * t)[:, None]

    result = identify(_hct1_with(hct, swell))
    for target in TARGETS:
        assert np.min(np.abs(result.frequencies / target - 1)) < 0.01, target
    assert any("0.293 Hz is no mode" in w for w in result.warnings)
    assert result.settings["plan"].highpass_hz > 0.3


def test_hct_drift_is_reported_and_does_not_inflate_the_damping(hct):
    rng = np.random.default_rng(2)

    def drift(d, t):
        return d + np.cumsum(rng.standard_normal(d.shape), axis=0) * d.std(axis=0) * 0.05

    clean, drifting = hct[1][1], identify(_hct1_with(hct, drift))
    assert any(c.status == "drifting" for c in drifting.health)
    for m in clean.modes[:3]:
        (d,) = [x for x in drifting.modes if abs(x.frequency_hz / m.frequency_hz - 1) < 0.01]
        assert d.damping_ratio == pytest.approx(m.damping_ratio, rel=0.1)


def test_hct_a_dead_channel_is_reported_and_dropped(hct):
    def dead(d, t):
        d[:, 2] = 0.0
        return d

    result = identify(_hct1_with(hct, dead))
    assert "s1.ch3" not in result.channels
    assert "channel s1.ch3 is dead: every sample is 0 — dropped" in result.warnings
    assert len(result.modes) >= 5


def test_hct_five_seconds_give_a_warning_and_no_confident_wrong_mode(hct):
    rec = hct[0][1]
    from dataclasses import replace

    result = identify(replace(rec, data=rec.data[: int(5 * rec.sample_rate)]))
    assert any("periods of" in w for w in result.warnings)
    for m in result.modes:  # published: with a std, and near a mode of the full record
        assert m.std_frequency_hz is not None
        assert np.min(np.abs(hct[1][1].frequencies - m.frequency_hz)) \
            <= 4 * m.std_frequency_hz + 0.01 * m.frequency_hz


# ------------------------------------------------------------------ command line


@pytest.fixture(scope="module")
def chain_csv(tmp_path_factory):
    K, C, M = chain()
    model = ambient_model(K, C, M, DOFS, 50.0, inputs=["m1.ux", "m3.ux", "m5.ux"])
    path = tmp_path_factory.mktemp("rec") / "chain.csv"
    write_recording(path, simulate(model, 900.0, 2.0, seed=1))
    return path


def test_cli_identify_json(chain_csv, capsys, tmp_path):
    out = tmp_path / "estimate.json"
    assert main(["identify", str(chain_csv), "--json", "--structure", "chain", "-o",
                 str(out)]) == 0
    estimate = parse_estimate(capsys.readouterr().out)
    assert estimate.structure == "chain" and len(estimate.modes) == 5
    assert json.loads(out.read_text())["schema"] == "shm.modal/1"
    assert main(["identify", str(chain_csv), "--dofs", "m1.ux", "m2.ux", "m3.ux"]) == 0
    assert "modes from 3 channels" in capsys.readouterr().out


def test_cli_identify_publishes_the_estimate_over_zenoh(chain_csv, capsys):
    import threading

    from shm.site.transport import free_port, loopback, open_session

    port = free_port()
    got, arrived = [], threading.Event()
    with open_session(loopback(port)) as session:
        def keep(sample):
            got.append((str(sample.key_expr), sample.payload.to_bytes()))
            arrived.set()

        session.declare_subscriber("shm/*/modal", keep)
        code = main(["identify", str(chain_csv), "--structure", "chain", "--bootstrap", "0",
                     "--publish", "--connect", f"tcp/127.0.0.1:{port}", "--mode", "peer",
                     "--answer-timeout", "0.5"])
        assert arrived.wait(10)
    # a bare subscriber, not the service: nobody answers, which is not success
    assert code == 1 and "unanswered: chain" in capsys.readouterr().err
    key, payload = got[0]
    estimate = parse_estimate(payload)
    assert key == "shm/chain/modal" and len(estimate.modes) == 5


def test_cli_identify_errors(chain_csv, capsys, tmp_path):
    assert main(["identify", str(chain_csv), "--publish"]) == 2
    assert "--connect" in capsys.readouterr().err
    asc = tmp_path / "x.asc"
    np.savetxt(asc, np.random.default_rng(0).standard_normal((2000, 2)))
    assert main(["identify", str(asc), "--json"]) == 2
    assert "--channels" in capsys.readouterr().err
    assert main(["identify", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz" in capsys.readouterr().err


def test_cli_simulate_recordings(tmp_path, capsys):
    pytest.importorskip("shm.engine.model")
    path = tmp_path / "beam.npz"
    dofs = ["n4.uy", "n7.uy", "n10.uy"]
    assert main(["simulate-recordings", "paper-beam", "-o", str(path), "--duration", "2",
                 "--sample-rate", "1000", "--dofs", *dofs, "--alpha", "e4=-0.25",
                 "--gamma", "e4=5", "--noise", "1", "--seed", "1"]) == 0
    assert "2000 samples × 3 channels" in capsys.readouterr().out
    with np.load(path) as data:
        assert list(data["channels"]) == dofs and data["data"].shape == (2000, 3)
    assert main(["simulate-recordings", "paper-beam", "-o", str(path), "--alpha", "e4"]) == 2
    assert "ID=VALUE" in capsys.readouterr().err


def test_stated_shape_std_matches_the_true_shape_error():
    """The bootstrap's per-entry shape std against the truth over independent records (the
    chain, 10 min each at 50 Hz, 5 % sensor noise): the rms error of every mode within a factor
    1.5 of its stated std; the estimate carries it (relative, per mode and channel)."""
    K, C, M = chain()
    _, phi = exact_modes(K, C, M)
    model = ambient_model(K, C, M, DOFS, 50.0, inputs=["m1.ux", "m3.ux", "m5.ux"])
    errors, stated = [], []
    for seed in range(8):
        result = identify(simulate(model, 600.0, 5.0, seed=100 + seed))
        assert len(result.modes) == 5
        errors.append([np.sqrt(np.mean(np.abs(m.shape - t * (np.vdot(t, m.shape) / np.vdot(t, t)))
                                       ** 2)) for m, t in zip(result.modes, phi.T, strict=True)])
        stated.append([np.sqrt(np.mean(m.std_shape**2)) for m in result.modes])
    ratio = np.sqrt(np.mean(np.array(errors) ** 2, axis=0)) / np.mean(stated, axis=0)
    assert np.all((ratio > 1 / 1.5) & (ratio < 1.5)), ratio
    est = parse_estimate(result.to_estimate("chain").to_json())
    np.testing.assert_allclose(est.std_shape[:, 0] * np.abs(result.modes[0].shape),
                               result.modes[0].std_shape, rtol=1e-9)
    # a near-nodal entry keeps its std too (a floor on |φ| stated it 100× too precise here)
    first = result.modes[0]
    shape = first.shape.copy()
    shape[0] = 1e-5 * np.abs(shape).max()
    nodal = replace(result, modes=(replace(first, shape=shape), *result.modes[1:]))
    est = parse_estimate(nodal.to_estimate("chain").to_json())
    assert est.std_shape[0, 0] * np.abs(shape[0]) == pytest.approx(first.std_shape[0], rel=1e-9)


@pytest.mark.parametrize("shape", [(120, 60), (60, 120)])
def test_leading_svd_of_the_bootstrap_equals_the_svd(shape):
    from shm.identify.ssi import leading_svd

    rng = np.random.default_rng(3)
    h = rng.standard_normal((shape[0], 12)) @ rng.standard_normal((12, shape[1]))
    h += 1e-5 * rng.standard_normal(shape)  # the noise floor beyond a model order of 12
    u, s, _ = sla.svd(h, full_matrices=False)
    u2, s2 = leading_svd(h, 20)
    np.testing.assert_allclose(s2[:12], s[:12], rtol=1e-9)  # the model's order
    np.testing.assert_allclose(s2[12:], s[12:20], rtol=1e-3)  # noise, ~10⁻⁶ of the largest
    np.testing.assert_allclose(np.abs(np.sum(u[:, :12] * u2[:, :12], axis=0)), 1, atol=1e-9)
