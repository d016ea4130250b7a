"""Timing of the recording simulator and of the identification, per hour of data; accuracy.

A 10-storey shear frame (10 DOFs, non-proportional damping) is recorded at all 10 DOFs at 100 Hz
under random forces at 3 DOFs with 2 % sensor noise. Prints seconds per hour of data for the
simulation and for ``shm.identify.identify`` (with and without the bootstrap uncertainty), and
how well the identified modes match the exact ones. Then the paper beam with a damage
correction at e4 (α = −0.25, γ = 1), 10 transverse sensors at 2.5 kHz, 300 s, 2 % noise: its
modes found, their errors and MAC, and the number of spurious modes — with the default
(anti-aliased) acquisition and with an ideal sampler. The stated shape std is checked against
the true shape error over 12 independent 10-minute records of the frame. Then the settings chosen
from the band (defaults) beside the old fixed lags and hand-tuned ones, on a 7-storey frame
sampled at 256 Hz (179× its first mode) and on the Heritage Court Tower, and the modes found
against record length.
Run: ``python benchmarks/bench_identify.py``.
"""

from __future__ import annotations

import argparse
import math
import time

import shm  # noqa: F401  (single-threaded BLAS before numpy is imported)

# isort: split
import numpy as np
import scipy.linalg as sla

from shm.engine.modal import complex_modes
from shm.engine.model import load_model
from shm.identify import identify, mac
from shm.simulate.ambient import ambient_model, simulate


def shear_frame(n: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, C, M) of an n-storey shear frame: Rayleigh damping plus two storey dashpots."""
    k = np.linspace(2.0e6, 1.0e6, n)
    m = np.full(n, 1.0e3)
    K = np.zeros((n, n))
    for e in range(n):
        K[e, e] += k[e]
        if e:
            K[e - 1, e - 1] += k[e]
            K[e - 1, e] -= k[e]
            K[e, e - 1] -= k[e]
    M = np.diag(m)
    C = 0.05 * M + 2e-4 * K
    C[0, 0] += 2e3  # base dashpot
    C[[6, 7], [6, 7]] += 1.5e3
    C[6, 7] -= 1.5e3
    C[7, 6] -= 1.5e3
    return K, C, M


def exact_modes(K, C, M):
    n = len(K)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam, vec = sla.eig(a)
    keep = lam.imag > 0
    order = np.argsort(np.abs(lam[keep]))
    return lam[keep][order], vec[:n, keep][:, order]


def print_accuracy(result, lam: np.ndarray, phi: np.ndarray) -> None:
    """One line per identified mode against the nearest exact mode; spurious ones flagged."""
    f0, z0 = np.abs(lam) / (2 * math.pi), -lam.real / np.abs(lam)
    print("  f exact   f ident  err %   zeta exact  zeta ident  err %    MAC      MPC")
    spurious = 0
    for m in result.modes:
        macs = np.atleast_1d(mac(phi, m.shape[:, None]).ravel())
        k = int(np.argmin(np.abs(f0 - m.frequency_hz)))
        ef, ez = m.frequency_hz / f0[k] - 1, m.damping_ratio / z0[k] - 1
        bad = abs(ef) > 0.02 or macs[k] < 0.9
        spurious += bad
        best = int(np.argmax(macs))
        flag = f"  SPURIOUS (MAC {macs[best]:.3f} with the {f0[best]:.1f} Hz mode)" if bad else ""
        print(f"  {f0[k]:7.3f}  {m.frequency_hz:7.3f}  {100 * ef:+6.3f}   {z0[k]:9.4f}"
              f"   {m.damping_ratio:9.4f}  {100 * ez:+6.1f}  {macs[k]:.5f}  {m.mpc:.3f}{flag}")
    print(f"  {spurious} spurious")


def beam_case() -> None:
    """The damaged paper beam seen at its 10 transverse DOFs (see the module docstring)."""
    beam = load_model("paper-beam")
    K, C, M = beam.matrices(alpha={"e4": -0.25}, gamma={"e4": 1.0})
    uy = [d for d in beam.dofs if d.endswith(".uy")]
    modes = complex_modes(K, C, M, beam.dofs)
    lam, phi = modes.eigenvalues, modes.on(uy)
    in_band = np.abs(lam) / (2 * math.pi) < 1000.0
    for label, kwargs in (("anti-aliased acquisition (default)", {}),
                          ("ideal sampler", {"anti_alias": None})):
        model = ambient_model(K, C, M, beam.dofs, 2500.0, inputs=uy[::3], outputs=uy, **kwargs)
        t0 = time.perf_counter()
        rec = simulate(model, 300.0, 2.0, seed=3)
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = identify(rec, n_bootstrap=0)
        t_id = time.perf_counter() - t0
        print(f"\ndamaged paper beam, {label}: 300 s x 10 channels at 2500 Hz, 2 % noise; "
              f"simulation {t_sim:.1f} s, identification {t_id:.1f} s")
        print(f"{len(result.modes)} modes identified, {int(in_band.sum())} exact in the "
              f"band (< 1000 Hz)")
        print_accuracy(result, lam, phi)


def file_times(rec, per_hour: float) -> None:
    """Write and read the record in each file format (UFF needs pyuff)."""
    import importlib.util
    import tempfile
    from pathlib import Path

    from shm.identify.recordings import read_recording, write_recording

    formats = ["csv", "npz"] + (["uff"] if importlib.util.find_spec("pyuff") else [])
    with tempfile.TemporaryDirectory() as tmp:
        for fmt in formats:
            path = Path(tmp) / f"rec.{fmt}"
            t0 = time.perf_counter()
            write_recording(path, rec)
            t_w = time.perf_counter() - t0
            t0 = time.perf_counter()
            read_recording(path)
            t_r = time.perf_counter() - t0
            print(f"{fmt.upper():4s} file: write {t_w * per_hour:6.2f} s, read "
                  f"{t_r * per_hour:6.2f} s per hour of data; "
                  f"{path.stat().st_size * per_hour / 1e6:6.1f} MB per hour")


def shape_std_check(model, lam: np.ndarray, phi: np.ndarray, records: int = 12,
                    minutes: float = 10.0) -> None:
    """The bootstrap's stated shape std against the true shape error, per mode, over
    independent records: rms |φ_identified − φ_exact| (best complex scale) / mean stated std."""
    errors, stated = [], []
    for seed in range(records):
        result = identify(simulate(model, 60.0 * minutes, 2.0, seed=100 + seed))
        f0 = np.abs(lam) / (2 * math.pi)
        pick = [int(np.argmin(np.abs(f0 - m.frequency_hz))) for m in result.modes]
        for m, k in zip(result.modes, pick, strict=True):
            t = phi[:, k] * (np.vdot(phi[:, k], m.shape) / np.vdot(phi[:, k], phi[:, k]))
            errors.append((k, np.sqrt(np.mean(np.abs(m.shape - t) ** 2))))
            stated.append((k, np.sqrt(np.mean(m.std_shape**2))))
    print(f"shape std, {records} records of {minutes:g} min: per mode, true rms error / stated")
    ratios = []
    for k in sorted({k for k, _ in errors}):
        e = np.array([v for j, v in errors if j == k])
        sd = np.array([v for j, v in stated if j == k])
        ratios.append(np.sqrt(np.mean(e**2)) / sd.mean())
        print(f"  mode {k + 1}: {ratios[-1]:.2f} (stated {sd.mean():.2e}, {len(e)} records)")
    print(f"  range {min(ratios):.2f}–{max(ratios):.2f}")


def oversampled_frame(seed: int = 1, seconds: float = 300.0):
    """A 7-storey shear frame (1.43–13.4 Hz) at 256 Hz: (record, exact frequencies)."""
    import scipy.signal as ss

    from shm.identify.record import Recording

    n, m, w1 = 7, 1e3, 2 * math.pi * 1.43
    k = m * (w1 / (2 * math.sin(math.pi / (2 * (2 * n + 1))))) ** 2
    K = np.diag(np.r_[np.full(n - 1, 2 * k), k]) - k * (np.eye(n, k=1) + np.eye(n, k=-1))
    M = np.eye(n) * m
    C = 0.1 * M + 2e-4 * K
    dofs = [f"n{i}.ux" for i in range(1, n + 1)]
    amb = ambient_model(K, C, M, dofs, 256.0, inputs=dofs[::2], outputs=dofs)
    rec = simulate(amb, seconds, 1.0, seed=seed)
    data = rec.data.copy()
    data[:, :3] *= 100.0  # another sensor type, 100× the amplitudes
    data[:, 3:] = ss.resample_poly(ss.resample_poly(data[:, 3:], 1, 4, axis=0), 4, 1,
                                   axis=0)[: len(data)]  # a 64 Hz sensor
    f0 = np.sqrt(np.linalg.eigvalsh(K / m)) / (2 * math.pi)
    return Recording(rec.channels, 256.0, data), f0


def settings_side_by_side() -> None:
    """Defaults against the old fixed lags (21 block rows, no decimation) and hand-tuned
    ones (128 block rows) on the oversampled frame and, when ../shared has it, the Heritage
    Court Tower; then modes found against record length (what MIN_PERIODS rests on)."""
    rec, f0 = oversampled_frame()

    def score(result, exact):
        f = result.frequencies
        hit = sum(bool(len(f)) and np.min(np.abs(f / x - 1)) < 0.01 for x in exact)
        wrong = sum(np.min(np.abs(exact / x - 1)) >= 0.01 for x in f)
        return hit, wrong

    print("\noversampled frame, 300 s × 7 channels at 256 Hz (f₁ = 1.43 Hz, 179× below fs; "
          "channel groups 100× apart, one at 64 Hz):")
    print("  settings                       modes of 7  spurious  block rows  rate (Hz)  time")
    for label, kwargs in (("defaults", {}), ("21 block rows (old default)", {"block_rows": 21}),
                          ("128 block rows (tuned)", {"block_rows": 128})):
        t0 = time.perf_counter()
        r = identify(rec, **kwargs)
        dt = time.perf_counter() - t0
        hit, wrong = score(r, f0)
        plan = r.settings["plan"]
        print(f"  {label:<30} {hit:10d}  {wrong:8d}  {plan.block_rows:10d}  {plan.rate:9.4g}"
              f"  {dt:5.1f} s")
    hct_side_by_side()
    print("\nrecord length (the frame, 3 records each): modes of 7 found, all with a std")
    for seconds in (10, 20, 40, 80, 160):
        counts = [int(score(identify(oversampled_frame(seed, seconds)[0]), f0)[0])
                  for seed in range(3)]
        print(f"  {seconds:4d} s = {seconds * 1.43:5.0f} periods of f₁: {counts}")


def hct_side_by_side() -> None:
    from pathlib import Path

    from shm.identify.recordings import read_asc

    root = Path(__file__).resolve().parents[2] / "shared" / "data" / "heritage-court-tower"
    if not root.is_dir():
        print("\nHeritage Court Tower: not found beside the checkout, skipped")
        return
    targets = np.array([1.23, 1.29, 1.45, 3.86, 4.26, 5.35])
    print("\nHeritage Court Tower (40 Hz, 328 s per setup): of its 6 modes below 5.5 Hz")
    print("  setup  defaults  21 block rows  defaults' plan")
    for s in range(1, 5):
        n = 6 if s == 1 else 8
        names = [f"s{s}.ch{k + 1}" for k in range(n - 2)] + ["ref.ch1", "ref.ch2"]
        rec = read_asc(root / f"dherita{s}.asc", names)
        row = []
        for kwargs in ({}, {"block_rows": 21}):
            f = identify(rec, **kwargs).frequencies
            row.append(sum(bool(len(f)) and np.min(np.abs(f / x - 1)) < 0.01 for x in targets))
        plan = identify(rec, n_bootstrap=0).settings["plan"]
        print(f"  {s:5d}  {row[0]:8d}  {row[1]:13d}  decimated {plan.decimation}×, "
              f"{plan.block_rows} rows ({plan.block_rows_source})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0, help="record length (default 1 h)")
    parser.add_argument("--no-beam", action="store_true", help="skip the paper-beam case")
    args = parser.parse_args()
    K, C, M = shear_frame()
    dofs = [f"f{i + 1}.ux" for i in range(10)]
    model = ambient_model(K, C, M, dofs, 100.0, inputs=[dofs[0], dofs[4], dofs[9]])
    duration = 3600.0 * args.hours

    t0 = time.perf_counter()
    rec = simulate(model, duration, 2.0, seed=1)
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = identify(rec, n_bootstrap=0)
    t_id = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = identify(rec)
    t_boot = time.perf_counter() - t0

    per_hour = 3600.0 / duration
    print(f"record: {rec.n_samples} samples x {len(rec.channels)} channels at "
          f"{rec.sample_rate:g} Hz ({duration / 3600:g} h)")
    print(f"simulation:                       {t_sim * per_hour:7.2f} s per hour of data")
    print(f"identification (no uncertainty):  {t_id * per_hour:7.2f} s per hour of data")
    print(f"identification (40 bootstraps):   {t_boot * per_hour:7.2f} s per hour of data")
    file_times(rec, per_hour)
    lam, phi = exact_modes(K, C, M)
    f0 = np.abs(lam) / (2 * math.pi)
    print(f"{len(result.modes)} modes identified, {len(lam)} exist "
          f"({int(np.sum(f0 < 40))} below 0.8 x Nyquist)")
    print_accuracy(result, lam, phi)
    shape_std_check(model, lam, phi)
    settings_side_by_side()
    if not args.no_beam:
        beam_case()

if __name__ == "__main__":
    main()
