"""Identification on records as real loggers deliver them: oversampled, mixed sensor groups,
defective channels, short records, rounded or epoch time columns, files without DOF names.

The structure is a 7-storey shear frame (modes 1.43–13.4 Hz) recorded at 256 Hz — 179× its first
mode — with one channel group in other units (100× the amplitudes) and another sampled by a
slower sensor (64 Hz, interpolated to the logger's rate) — what made the fixed 21 block rows miss
the low modes.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from datetime import UTC, datetime

import numpy as np
import pytest
import scipy.signal as ss

from shm.cli import main
from shm.errors import ShmError
from shm.identify import identify, mac
from shm.identify.record import Recording
from shm.identify.recordings import read_csv, read_recording, write_recording
from shm.simulate.ambient import ambient_model, simulate

N = 7
FS = 256.0
DOFS = [f"n{i}.ux" for i in range(1, N + 1)]


def frame():
    m, w1 = 1e3, 2 * math.pi * 1.43
    k = m * (w1 / (2 * math.sin(math.pi / (2 * (2 * N + 1))))) ** 2
    K = np.zeros((N, N))
    for e in range(N):
        K[e, e] += k
        if e + 1 < N:
            K[e, e] += k
            K[e, e + 1] -= k
            K[e + 1, e] -= k
    M = np.eye(N) * m
    C = 0.1 * M + 2e-4 * K
    w2 = np.sort(np.linalg.eigvalsh(K / m))
    return K, C, M, np.sqrt(w2) / (2 * math.pi)


@pytest.fixture(scope="module")
def record():
    K, C, M, f0 = frame()
    amb = ambient_model(K, C, M, DOFS, FS, inputs=DOFS[::2], outputs=DOFS)
    rec = simulate(amb, 300.0, 1.0, seed=1)
    data = rec.data.copy()
    data[:, :3] *= 100.0  # another unit, another sensor type
    slow = ss.resample_poly(data[:, 3:], 1, 4, axis=0)  # a 64 Hz sensor, brought to 256 Hz
    data[:, 3:] = ss.resample_poly(slow, 4, 1, axis=0)[: len(data)]
    return Recording(rec.channels, FS, data, source="frame.csv"), f0


def found(result, f0, tol=0.01):
    """How many of the exact frequencies ``f0`` a result holds (within ``tol``)."""
    f = result.frequencies
    return sum(bool(len(f)) and np.min(np.abs(f / x - 1)) < tol for x in f0)


def test_the_defaults_find_every_mode_of_an_oversampled_frame(record):
    rec, f0 = record
    fixed = identify(rec, block_rows=21, n_bootstrap=0)  # the old default: 82 ms of lags
    result = identify(rec)
    assert found(result, f0) == N, result.table()
    assert found(fixed, f0) < N  # what the defaults fixed
    assert all(found(replace(result, modes=(m,)), f0) for m in result.modes)  # none spurious
    plan = result.settings["plan"]
    assert plan.band_source == "spectrum peaks" and plan.decimation > 1
    assert plan.rate <= 64 and plan.block_rows * 1.43 / plan.rate >= 0.99  # a period of f₁
    assert all(m.std_frequency_hz is not None for m in result.modes)
    doc = result.to_estimate("frame").to_dict()
    assert doc["settings"]["plan"]["decimation"] == plan.decimation
    assert [c["status"] for c in doc["channels"]] == ["ok"] * N


def test_a_given_band_high_passes_a_swell_that_would_set_the_lags(record):
    rec, f0 = record
    t = np.arange(rec.n_samples) / FS
    swell = 5 * rec.data.std(axis=0) * np.sin(2 * np.pi * 0.3 * t)[:, None]
    swollen = replace(rec, data=rec.data + swell)
    result = identify(swollen, band=(1.0, 16.0))
    assert found(result, f0) == N, result.table()
    assert result.settings["plan"].highpass_hz == pytest.approx(0.8)
    assert min(result.frequencies) > 1.0  # nothing outside the band


def test_a_models_modes_set_the_band(record):
    """With the model's frequencies (``--model``) the band runs from 0.7 f₁ to 1.2 fₙ: decimated,
    high-passed below, lags for f₁ — the same modes as from the spectrum."""
    rec, f0 = record
    result = identify(rec, model_hz=f0 * 1.02, n_bootstrap=0)  # a model 2 % stiff
    plan = result.settings["plan"]
    assert plan.band_source == "model" and plan.band_hz[0] == pytest.approx(0.7 * 1.02 * f0[0])
    assert plan.highpass_hz == pytest.approx(0.8 * plan.band_hz[0]) and plan.decimation > 1
    assert found(result, f0) == N


@pytest.mark.parametrize(("defect", "status"), [
    ("dead", "dead"), ("clipped", "clipped"), ("spike", "spiky"), ("drift", "drifting"),
    ("noise", "incoherent")])
def test_each_channel_defect_is_reported_and_no_wrong_mode_published(record, defect, status):
    rec, f0 = record
    rng = np.random.default_rng(5)
    data = rec.data.copy()
    x = data[:, 4]
    if defect == "dead":
        data[:, 4] = 0.25
    elif defect == "clipped":
        data[:, 4] = np.clip(x, -1.5 * x.std(), 1.5 * x.std())
    elif defect == "spike":
        data[1000, 4] += 40 * x.std()
    elif defect == "drift":
        data[:, 4] += np.linspace(0, 20 * x.std(), len(x))
    else:
        data[:, 4] = rng.standard_normal(len(x)) * x.std()
    result = identify(replace(rec, data=data), n_bootstrap=10)
    (report,) = [c for c in result.health if c.name == "n5.ux"]
    assert report.status == status and report.reason
    assert any(w.startswith(f"channel n5.ux is {status}") for w in result.warnings)
    assert all(c.status == "ok" for c in result.health if c.name != "n5.ux")
    assert ("n5.ux" in result.channels) == (defect != "dead")
    assert all(found(replace(result, modes=(m,)), f0, 0.02) for m in result.modes)
    assert found(result, f0) >= N - 1
    dropped = identify(replace(rec, data=data), n_bootstrap=0, drop_bad=True)
    assert ("n5.ux" in dropped.channels) == (status == "drifting")


def test_a_short_record_is_warned_of_and_publishes_no_confident_wrong_mode(record):
    rec, f0 = record
    short = replace(rec, data=rec.data[: int(5 * FS)])
    result = identify(short)
    assert any("periods of" in w for w in result.warnings)
    for m in result.modes:  # what is published states its uncertainty and is a mode
        assert m.std_frequency_hz is not None
        assert abs(m.frequency_hz - f0[np.argmin(abs(f0 - m.frequency_hz))]) \
            <= 4 * m.std_frequency_hz + 0.01 * m.frequency_hz


def _csv(path, rec, times, fmt):
    rows = np.column_stack([times, rec.data])
    header = ",".join(["time", *rec.channels])
    np.savetxt(path, rows, delimiter=",", header=header, comments="",
               fmt=[fmt] + ["%.6e"] * len(rec.channels))


def test_rounded_and_epoch_time_columns_are_read_and_a_gap_names_its_line(record, tmp_path):
    rec, _ = record
    rec = replace(rec, data=rec.data[:20000])
    t = np.arange(rec.n_samples) / FS
    for fmt, offset in (("%.7g", 1000.0), ("%.4f", 0.0), ("%.6f", 1.765e9)):
        path = tmp_path / "r.csv"
        _csv(path, rec, offset + t, fmt)
        got = read_csv(path)
        assert got.sample_rate == pytest.approx(FS, rel=1e-6), fmt
        assert (got.start is not None) == (offset > 1e8)
    assert got.start == datetime.fromtimestamp(1.765e9, UTC)
    gap = np.concatenate([t[:5000], t[5000:] + 1.0])  # one second missing after line 5001
    _csv(tmp_path / "gap.csv", rec, 1.765e9 + gap, "%.6f")
    with pytest.raises(ShmError, match=r"line 5002 .* comes 1.0039\d* s after .* \(a gap\)"):
        read_csv(tmp_path / "gap.csv")


def test_files_as_loggers_write_them(record, tmp_path, capsys):
    rec, f0 = record
    rec = replace(rec, data=rec.data[: int(200 * FS)], channels=tuple(
        f"ch{k + 1}" for k in range(N)), start=datetime(2026, 5, 1, 12, tzinfo=UTC))
    path = tmp_path / "logger.csv"
    write_recording(path, rec)
    assert read_recording(path).start == rec.start
    bare = tmp_path / "bare.csv"  # no time column: the rate is given
    np.savetxt(bare, rec.data, delimiter=",", header=",".join(rec.channels), comments="")
    assert read_recording(bare, sample_rate=FS).sample_rate == FS
    # names that are not DOFs are refused before the computation, with the fix
    assert main(["identify", str(path), "--json"]) == 2
    assert "--channels ch1=" in capsys.readouterr().err
    rename = [f"ch{k + 1}={d}" for k, d in enumerate(DOFS)]
    assert main(["identify", str(path), "--json", "--channels", *rename,
                 "--bootstrap", "10"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["dofs"] == DOFS and doc["time"].startswith("2026-05-01T12:00:00")
    assert doc["sequence"] == int(rec.start.timestamp())  # a replay is recognised as one
    assert main(["identify", str(bare), "--json", "--sample-rate", str(FS), "--channels",
                 *rename, "--start-time", "2026-05-01T13:00:00Z", "--sequence", "7",
                 "--bootstrap", "10"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sequence"] == 7 and doc["time"].startswith("2026-05-01T13:00:00")
    assert doc["settings"]["plan"]["band_source"] == "spectrum peaks"
    assert len(doc["modes"]) >= N - 1


def test_displacement_and_velocity_channels_give_shapes_in_acceleration(record):
    """Channels 1–2 as displacement, 3 as velocity (integrated in the frequency domain): stated,
    the shapes are those of the all-accelerometer record; unstated, they are not. (Checked on
    the two lowest modes: a displacement channel's error at a mode grows as that mode's share of
    its signal shrinks, ∝ 1/ω² — at 11 Hz its entries are 60× less certain than at 1.4 Hz.)"""
    rec, _ = record
    rec = replace(rec, data=rec.data[: int(200 * FS)])
    X = np.fft.rfft(rec.data, axis=0)
    X[0] = 0.0  # no mean
    w = 2 * np.pi * np.fft.rfftfreq(rec.n_samples, 1 / FS)
    w[0] = 1.0
    data = rec.data.copy()
    data[:, :2] = np.fft.irfft(X[:, :2] / -(w[:, None] ** 2), rec.n_samples, axis=0)
    data[:, 2] = np.fft.irfft(X[:, 2] / (1j * w), rec.n_samples, axis=0)
    mixed = replace(rec, data=data)
    kinds = {"n1.ux": "displacement", "n2.ux": "displacement", "n3.ux": "velocity"}
    base = identify(rec, n_bootstrap=0)
    stated = identify(mixed, n_bootstrap=0, quantities=kinds)
    unstated = identify(mixed, n_bootstrap=0)
    for m in base.modes[:2]:
        (s,) = [x for x in stated.modes if abs(x.frequency_hz / m.frequency_hz - 1) < 0.01]
        (u,) = [x for x in unstated.modes if abs(x.frequency_hz / m.frequency_hz - 1) < 0.01]
        assert float(mac(s.shape[:, None], m.shape[:, None])[0, 0]) > 0.98
        assert float(mac(u.shape[:, None], m.shape[:, None])[0, 0]) < 0.9
        assert s.mpc == pytest.approx(m.mpc, abs=0.02)
    assert stated.settings["quantities"] == kinds
    with pytest.raises(ShmError, match="unknown quantity 'strain'"):
        identify(rec, n_bootstrap=0, quantities={"n1.ux": "strain"})


def test_the_stabilization_diagram_is_drawn_and_recorded(record, tmp_path, capsys):
    from monitor_support import column, rrd_entities

    rec, _ = record
    path = tmp_path / "frame.npz"
    write_recording(path, replace(rec, data=rec.data[: int(120 * FS)]))
    png, rrd = tmp_path / "diagram.png", tmp_path / "diagram.rrd"
    assert main(["identify", str(path), "--plot", str(png), "--rerun", str(rrd),
                 "--bootstrap", "0"]) == 0
    table = capsys.readouterr().out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    rows, batches = rrd_entities(rrd)
    modes = [line for line in table.splitlines()[2:] if line.strip()[:1].isdigit()]
    labels = column(batches["/identify/diagram/modes"], "LineStrips2D:labels")
    assert len(labels[0]) == len(modes) >= N - 1
    assert all(label.endswith("%") and " Hz, ζ " in label for label in labels[0])
    assert rows["/identify/diagram/stable"] == 1 and rows["/identify/diagram/poles"] == 1
    points = column(batches["/identify/diagram/stable"], "Points2D:positions")[0]
    assert len(points) > 10 * len(modes)  # each mode stable at many orders


def test_the_bootstrap_reports_its_progress(record):
    rec, _ = record
    lines: list[str] = []
    identify(replace(rec, data=rec.data[: int(120 * FS)]), n_bootstrap=20, progress=lines.append)
    assert lines == ["bootstrap replicate 1 of 20", "bootstrap replicate 11 of 20"]
