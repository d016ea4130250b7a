"""Acceleration recordings: simulated ambient vibration and the files they travel in.

A structure M ẍ + C ẋ + K x = B f is driven by broadband random forces f at chosen DOFs
(optionally low-pass filtered) and seen by accelerometers at chosen DOFs. The first-order model
is discretized exactly for forces held over each sample (zero-order hold: the matrix exponential
of the augmented matrix), so the poles of the simulated records are e^{λ·dt} with λ the
structure's eigenvalues, without numerical damping. Records are produced in chunks by an explicit
state recursion vectorised over blocks; the initial state is drawn from the stationary
distribution (discrete Lyapunov equation), so a record has no start-up transient.

Files: CSV with a header ``time,<dof>,...`` (seconds, m/s²), NPZ (``channels``, ``sample_rate``,
``data``) and the whitespace-separated ``.asc`` columns of the Heritage Court Tower records.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy import signal

from shm.errors import ShmError

UNITS = "m/s^2"
CHUNK_SAMPLES = 65_536
MAX_POWERS_ELEMENTS = 4_000_000  # bound on the cached powers of A in the block recursion


@dataclass(frozen=True)
class Recording:
    """Synchronous samples of named channels: ``data`` is (n_samples, n_channels)."""

    channels: tuple[str, ...]
    sample_rate: float
    data: np.ndarray
    units: str = UNITS
    source: str | None = None

    def __post_init__(self) -> None:
        where = self.source or "recording"
        data = np.asarray(self.data, dtype=float)
        if data.ndim != 2:
            raise ShmError(f"data must be 2-D (samples, channels), got {data.ndim}-D", where)
        if data.shape[1] != len(self.channels):
            raise ShmError(f"{data.shape[1]} data columns but {len(self.channels)} channel names",
                           where)
        if len(set(self.channels)) != len(self.channels):
            dup = next(c for c in self.channels if self.channels.count(c) > 1)
            raise ShmError(f"channel {dup!r} appears more than once", where)
        if not (math.isfinite(self.sample_rate) and self.sample_rate > 0):
            raise ShmError(f"sample rate must be a positive number, got {self.sample_rate!r}",
                           where)
        if not np.all(np.isfinite(data)):
            row = int(np.argwhere(~np.isfinite(data))[0, 0])
            raise ShmError(f"sample {row} is not a finite number", where)
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "sample_rate", float(self.sample_rate))
        object.__setattr__(self, "data", data)

    @property
    def dt(self) -> float:
        return 1.0 / self.sample_rate

    @property
    def n_samples(self) -> int:
        return self.data.shape[0]

    @property
    def duration(self) -> float:
        return self.n_samples / self.sample_rate

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.n_samples) / self.sample_rate

    def select(self, channels: Sequence[str]) -> Recording:
        """The same recording restricted to ``channels`` (in that order)."""
        index = channel_indices(self.channels, channels, self.source or "recording")
        return Recording(tuple(channels), self.sample_rate, self.data[:, index], self.units,
                         self.source)


def channel_indices(available: Sequence[str], wanted: Sequence[str], source: str) -> list[int]:
    """Column index of each wanted channel; an unknown name is a :class:`ShmError`."""
    lookup = {name: k for k, name in enumerate(available)}
    missing = [name for name in wanted if name not in lookup]
    if missing:
        raise ShmError(f"no channel {missing[0]!r} (channels: {', '.join(available)})", source)
    return [lookup[name] for name in wanted]


# ---------------------------------------------------------------- state-space model


@dataclass(frozen=True)
class AmbientModel:
    """Discrete-time model of the recorded accelerations under white unit-variance inputs e.

    s_{k+1} = A s_k + B e_k,  y_k = C s_k + D e_k. The state s holds displacements, velocities
    and, for coloured excitation, the states of the force filters.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sample_rate: float
    channels: tuple[str, ...]
    inputs: tuple[str, ...]
    n_structural: int  # number of states that belong to the structure (2 × DOFs)

    def state_covariance(self) -> np.ndarray:
        """Stationary state covariance Σ = A Σ Aᵀ + B Bᵀ."""
        return stationary_covariance(self.A, self.B @ self.B.T)

    def output_covariances(self, max_lag: int) -> np.ndarray:
        """Exact R_i = E[y_{k+i} y_kᵀ] for i = 0..max_lag: (max_lag+1, channels, channels)."""
        sigma = self.state_covariance()
        g = self.A @ sigma @ self.C.T + self.B @ self.D.T
        out = np.empty((max_lag + 1, len(self.channels), len(self.channels)))
        out[0] = self.C @ sigma @ self.C.T + self.D @ self.D.T
        ca = self.C
        for i in range(1, max_lag + 1):
            out[i] = ca @ g
            ca = ca @ self.A
        return out

    def output_rms(self) -> np.ndarray:
        """Stationary RMS of each channel (noise-free)."""
        return np.sqrt(np.clip(np.diag(self.output_covariances(0)[0]), 0, None))

    def poles(self) -> np.ndarray:
        """Continuous-time eigenvalues of the structure, λ = ln(μ)·fs (all of them)."""
        mu = sla.eigvals(self.A[: self.n_structural, : self.n_structural])
        return np.log(mu.astype(complex)) * self.sample_rate


def stationary_covariance(a: np.ndarray, q: np.ndarray, max_doublings: int = 80) -> np.ndarray:
    """Solution of the discrete Lyapunov equation Σ = A Σ Aᵀ + Q by doubling (Smith's method).

    Σ = Σ_k A^k Q (A^k)ᵀ summed 2^j terms at a time. Accurate also for the lightly damped modes
    of structures (|μ| → 1), where the bilinear transformation behind
    ``scipy.linalg.solve_discrete_lyapunov`` perturbs the problem and can be far off.
    """
    rho = float(np.max(np.abs(sla.eigvals(a)))) if a.size else 0.0
    if rho >= 1 - 1e-13:
        raise ShmError("the model has an undamped or unstable mode, so its response to random "
                       "forces has no stationary state: add damping")
    sigma, power = np.array(q, dtype=float), np.array(a, dtype=float)
    for _ in range(max_doublings):
        step = power @ sigma @ power.T
        sigma += step
        if np.abs(step).max() <= 1e-17 * np.abs(sigma).max():
            break
        power = power @ power
    return (sigma + sigma.T) / 2


def _dense(matrix, name: str) -> np.ndarray:
    array = matrix.toarray() if sp.issparse(matrix) else np.asarray(matrix, dtype=float)
    if array.ndim != 2 or array.shape[0] != array.shape[1]:
        raise ShmError(f"must be a square matrix, got shape {array.shape}", name)
    if not np.all(np.isfinite(array)):
        raise ShmError("has entries that are not finite", name)
    return array.astype(float)


def _dof_index(dofs: Sequence[str], chosen: Sequence[str] | None, what: str) -> list[int]:
    if chosen is None:
        return list(range(len(dofs)))
    if not chosen:
        raise ShmError("must name at least one DOF", what)
    return channel_indices(dofs, chosen, what)


def continuous_model(K, C, M, inputs: Sequence[int], outputs: Sequence[int]) -> tuple:
    """(A, B, C_out, D) of ẋ = A x + B f, acceleration y = C_out x + D f, x = [u; u̇].

    Forces enter at DOFs ``inputs``; accelerations are observed at DOFs ``outputs``.
    """
    k, c, m = _dense(K, "K"), _dense(C, "C"), _dense(M, "M")
    n = k.shape[0]
    if c.shape != (n, n) or m.shape != (n, n):
        raise ShmError(f"K, C and M must have the same shape, got {k.shape}, {c.shape}, {m.shape}")
    try:
        factor = sla.cho_factor(m)
    except np.linalg.LinAlgError:
        raise ShmError("is not positive definite (condense massless DOFs first)", "M") from None
    minv_k, minv_c = sla.cho_solve(factor, k), sla.cho_solve(factor, c)
    minv_b = sla.cho_solve(factor, np.eye(n)[:, list(inputs)])
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-minv_k, -minv_c]])
    b = np.vstack([np.zeros((n, len(inputs))), minv_b])
    out = list(outputs)
    return a, b, a[n:][out], minv_b[out]


def zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization: expm([[A, B], [0, 0]]·dt) = [[A_d, B_d], [0, I]]."""
    n, m = b.shape
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n], augmented[:n, n:] = a, b
    e = sla.expm(augmented * dt)
    return e[:n, :n], e[:n, n:]


def lowpass_filter(cutoff_hz: float, sample_rate: float, order: int = 4) -> tuple:
    """Discrete Butterworth low-pass as a state-space (A, B, C, D) with unit DC gain."""
    if not 0 < cutoff_hz < sample_rate / 2:
        raise ShmError(f"low-pass cut-off must be in (0, {sample_rate / 2:g}) Hz, "
                       f"got {cutoff_hz:g}")
    z, p, k = signal.butter(order, cutoff_hz, fs=sample_rate, output="zpk")
    return signal.zpk2ss(z, p, k)


def ambient_model(K, C, M, dofs: Sequence[str], sample_rate: float,
                  inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                  force_std: float | Sequence[float] = 1.0, lowpass_hz: float | None = None,
                  lowpass_order: int = 4) -> AmbientModel:
    """Discrete model of accelerations at ``outputs`` under random forces at ``inputs``.

    Forces are white with standard deviation ``force_std`` (N) per sample, held over each sample;
    with ``lowpass_hz`` they are white noise passed through a Butterworth low-pass first.
    """
    dofs = tuple(dofs)
    n = _dense(K, "K").shape[0]
    if len(dofs) != n:
        raise ShmError(f"{len(dofs)} DOF names for matrices of size {n}")
    if not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ShmError(f"sample rate must be positive, got {sample_rate!r}")
    i_in = _dof_index(dofs, inputs, "excitation DOFs")
    i_out = _dof_index(dofs, outputs, "recorded DOFs")
    std = np.broadcast_to(np.asarray(force_std, dtype=float), (len(i_in),))
    if np.any(std < 0) or not np.all(np.isfinite(std)):
        raise ShmError("force standard deviation must be finite and ≥ 0")
    a, b, c_out, d = continuous_model(K, C, M, i_in, i_out)
    ad, bd = zoh(a, b, 1.0 / sample_rate)
    if np.max(np.abs(sla.eigvals(ad))) >= 1 - 1e-13:
        raise ShmError("the model has an undamped mode (no stationary response to random "
                       "forces): add damping, e.g. a damping correction")
    bd, d = bd * std, d * std
    if lowpass_hz is not None:
        ad, bd, c_out, d = _with_filter(ad, bd, c_out, d, lowpass_filter(
            lowpass_hz, sample_rate, lowpass_order))
    return AmbientModel(ad, bd, c_out, d, float(sample_rate), tuple(dofs[i] for i in i_out),
                        tuple(dofs[i] for i in i_in), 2 * n)


def _with_filter(ad, bd, c_out, d, filt) -> tuple:
    """Cascade one copy of the SISO filter per force channel in front of the structure."""
    fa, fb, fc, fd = (np.atleast_2d(x) for x in filt)
    m = bd.shape[1]
    eye = np.eye(m)
    fa, fb, fc, fd = np.kron(eye, fa), np.kron(eye, fb), np.kron(eye, fc), np.kron(eye, fd)
    n, nf = ad.shape[0], fa.shape[0]
    a = np.block([[ad, bd @ fc], [np.zeros((nf, n)), fa]])
    b = np.vstack([bd @ fd, fb])
    return a, b, np.hstack([c_out, d @ fc]), d @ fd


# ---------------------------------------------------------------- simulation


def propagate(a: np.ndarray, b: np.ndarray, x0: np.ndarray, inputs: np.ndarray,
              block: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """States x_0..x_{N-1} of x_{k+1} = A x_k + B e_k (rows), and x_N.

    The N samples are cut into blocks of L: the forced response inside every block is run for
    all blocks at once (L vectorised steps), the block-boundary states are chained (N/L steps),
    and the free response A^j x_boundary is added with cached powers of A. Exact, no
    approximation; about 2·N·n² flops with only L + N/L Python iterations.
    """
    n_samples, nx = inputs.shape[0], a.shape[0]
    if n_samples == 0:
        return np.empty((0, nx)), x0.copy()
    if block is None:
        block = int(min(max(16, math.isqrt(n_samples)), max(1, MAX_POWERS_ELEMENTS // nx**2)))
    n_blocks = -(-n_samples // block)
    e = np.zeros((n_blocks * block, inputs.shape[1]))
    e[:n_samples] = inputs
    e = e.reshape(n_blocks, block, -1)
    forced = np.empty((block + 1, n_blocks, nx))
    forced[0] = 0.0
    for j in range(block):
        forced[j + 1] = forced[j] @ a.T + e[:, j] @ b.T
    powers = np.empty((block + 1, nx, nx))
    powers[0] = np.eye(nx)
    for j in range(block):
        powers[j + 1] = a @ powers[j]
    boundary = np.empty((n_blocks + 1, nx))
    boundary[0] = x0
    for m in range(n_blocks):
        boundary[m + 1] = powers[block] @ boundary[m] + forced[block, m]
    free = powers[:block] @ boundary[:-1].T  # (block, nx, n_blocks)
    states = (free.transpose(2, 0, 1) + forced[:block].transpose(1, 0, 2)).reshape(-1, nx)
    last = boundary[-1] if n_samples == n_blocks * block else states[n_samples]
    return states[:n_samples], last


def stationary_state(model: AmbientModel, rng: np.random.Generator) -> np.ndarray:
    """A draw from the stationary state distribution N(0, Σ)."""
    w, v = np.linalg.eigh(model.state_covariance())
    return v @ (np.sqrt(np.clip(w, 0, None)) * rng.standard_normal(len(w)))


def simulate_chunks(model: AmbientModel, n_samples: int, noise_percent: float = 0.0,
                    seed: int | np.random.Generator | None = None,
                    chunk_samples: int = CHUNK_SAMPLES) -> Iterator[np.ndarray]:
    """Yield the accelerations in chunks of at most ``chunk_samples`` rows (bounded memory).

    Sensor noise is white Gaussian with standard deviation ``noise_percent`` % of each
    channel's exact stationary RMS. Initial state, forces and noise have independent random
    streams, so the record does not depend on the chunk size.
    """
    if n_samples < 0 or chunk_samples < 1:
        raise ShmError("number of samples must be ≥ 0 and chunks ≥ 1 sample")
    if not (math.isfinite(noise_percent) and noise_percent >= 0):
        raise ShmError(f"noise must be a percentage ≥ 0, got {noise_percent!r}")
    rng_state, rng_force, rng_noise = np.random.default_rng(seed).spawn(3)
    noise_std = noise_percent / 100 * model.output_rms()
    x = stationary_state(model, rng_state)
    done = 0
    while done < n_samples:
        count = min(chunk_samples, n_samples - done)
        e = rng_force.standard_normal((count, model.B.shape[1]))
        states, x = propagate(model.A, model.B, x, e)
        y = states @ model.C.T + e @ model.D.T
        if noise_percent:
            y += rng_noise.standard_normal(y.shape) * noise_std
        done += count
        yield y


def simulate(model: AmbientModel, duration: float, noise_percent: float = 0.0,
             seed: int | np.random.Generator | None = None,
             chunk_samples: int = CHUNK_SAMPLES) -> Recording:
    """A recording of ``duration`` seconds of the model's accelerations (see simulate_chunks)."""
    n_samples = _sample_count(duration, model.sample_rate)
    chunks = list(simulate_chunks(model, n_samples, noise_percent, seed, chunk_samples))
    data = np.vstack(chunks) if chunks else np.empty((0, len(model.channels)))
    return Recording(model.channels, model.sample_rate, data, source="simulation")


def _sample_count(duration: float, sample_rate: float) -> int:
    if not (math.isfinite(duration) and duration > 0):
        raise ShmError(f"duration must be positive, got {duration!r}")
    return int(round(duration * sample_rate))


# ---------------------------------------------------------------- files


def write_csv(path: str | Path, channels: Sequence[str], sample_rate: float,
              chunks: Iterable[np.ndarray]) -> int:
    """Write ``time,<channel>,...`` rows chunk by chunk; returns the number of samples."""
    path = Path(path)
    start = 0
    try:
        with path.open("w", encoding="utf-8", newline="\n") as out:
            out.write(",".join(["time", *channels]) + "\n")
            for chunk in chunks:
                t = (start + np.arange(len(chunk))) / sample_rate
                np.savetxt(out, np.column_stack([t, chunk]), delimiter=",",
                           fmt=["%.10g"] + ["%.9e"] * len(channels))
                start += len(chunk)
    except OSError as exc:
        raise ShmError(f"cannot be written ({exc.strerror})", str(path)) from None
    return start


def read_csv(path: str | Path) -> Recording:
    """Read a ``time,<channel>,...`` CSV; the sample rate comes from the (uniform) time column."""
    path = Path(path)
    header = _first_line(path)
    names = [h.strip() for h in header.split(",")]
    if len(names) < 2 or names[0].lower() != "time":
        raise ShmError("header must be 'time,<channel>,...'", str(path), "line 1")
    if any(not n for n in names[1:]):
        raise ShmError("header has an empty channel name", str(path), "line 1")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, encoding="utf-8")
    except ValueError as exc:
        raise ShmError(f"has a row that is not {len(names)} numbers ({exc})", str(path)) from None
    if table.shape[0] < 2:
        raise ShmError("needs at least two samples", str(path))
    if table.shape[1] != len(names):
        raise ShmError(f"rows have {table.shape[1]} columns but the header has {len(names)}",
                       str(path))
    return Recording(tuple(names[1:]), _rate_from_time(table[:, 0], str(path)), table[:, 1:],
                     source=str(path))


def _first_line(path: Path) -> str:
    try:
        with path.open("r", encoding="utf-8") as handle:
            return handle.readline().strip()
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    except UnicodeDecodeError:
        raise ShmError("is not a UTF-8 text file", str(path)) from None


def _rate_from_time(t: np.ndarray, source: str) -> float:
    steps = np.diff(t)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    if not dt > 0:
        raise ShmError("time column must increase", source)
    bad = np.abs(steps - dt) > 1e-3 * dt + 1e-9 * abs(t[-1])
    if np.any(bad):
        row = int(np.argmax(bad)) + 2
        raise ShmError(f"time column is not uniformly sampled (step {steps[row - 2]:g} s "
                       f"after row {row}, expected {dt:g} s)", source)
    return 1.0 / dt


def write_npz(path: str | Path, recording: Recording) -> None:
    """Write ``channels``, ``sample_rate``, ``data`` and ``units`` (compressed NPZ)."""
    try:
        with Path(path).open("wb") as out:
            np.savez_compressed(out, channels=np.array(recording.channels, dtype=str),
                                sample_rate=np.float64(recording.sample_rate),
                                data=recording.data, units=np.array(recording.units))
    except OSError as exc:
        raise ShmError(f"cannot be written ({exc.strerror})", str(path)) from None


def read_npz(path: str | Path) -> Recording:
    """Read an NPZ written by :func:`write_npz` (no pickles are loaded)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            missing = [k for k in ("channels", "sample_rate", "data") if k not in archive.files]
            if missing:
                raise ShmError(f"has no array {missing[0]!r}", str(path))
            channels = tuple(str(c) for c in np.atleast_1d(archive["channels"]))
            rate = float(np.asarray(archive["sample_rate"]).reshape(-1)[0])
            data = np.asarray(archive["data"], dtype=float)
            units = str(archive["units"]) if "units" in archive.files else UNITS
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror or 'not an NPZ archive'})",
                       str(path)) from None
    except ValueError as exc:
        raise ShmError(f"is not a valid NPZ recording ({exc})", str(path)) from None
    return Recording(channels, rate, data, units, str(path))


def read_asc(path: str | Path, channels: Sequence[str] | None = None,
             sample_rate: float = 40.0, units: str = "unknown") -> Recording:
    """Whitespace-separated columns, one sample per line (Heritage Court Tower, 40 Hz).

    Channels are named by the caller or ``ch1`` … ``chN``.
    """
    path = Path(path)
    try:
        table = np.loadtxt(path, ndmin=2)
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ShmError(f"is not whitespace-separated columns of numbers ({exc})",
                       str(path)) from None
    if table.shape[0] < 2:
        raise ShmError("needs at least two samples", str(path))
    names = tuple(channels) if channels is not None else tuple(
        f"ch{k + 1}" for k in range(table.shape[1]))
    if len(names) != table.shape[1]:
        raise ShmError(f"has {table.shape[1]} columns but {len(names)} channel names were given",
                       str(path))
    return Recording(names, sample_rate, table, units, str(path))


def read_recording(path: str | Path, channels: Sequence[str] | None = None,
                   sample_rate: float | None = None) -> Recording:
    """Read a ``.csv``, ``.npz`` or ``.asc`` recording (by suffix)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".asc":
        return read_asc(path, channels, sample_rate or 40.0)
    if channels is not None or sample_rate is not None:
        raise ShmError("channel names and sample rate come from the file itself", str(path))
    if suffix == ".csv":
        return read_csv(path)
    if suffix == ".npz":
        return read_npz(path)
    raise ShmError("unknown recording format (expected .csv, .npz or .asc)", str(path))


def write_recording(path: str | Path, recording: Recording) -> None:
    """Write a recording as ``.csv`` or ``.npz`` (by suffix)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        write_csv(path, recording.channels, recording.sample_rate, [recording.data])
    elif suffix == ".npz":
        write_npz(path, recording)
    else:
        raise ShmError("unknown recording format (expected .csv or .npz)", str(path))


@dataclass(frozen=True)
class SimulationSummary:
    """What :func:`simulate_to_file` wrote."""

    path: Path
    n_samples: int
    channels: tuple[str, ...]
    sample_rate: float
    rms: np.ndarray = field(repr=False)


def simulate_to_file(model: AmbientModel, duration: float, path: str | Path,
                     noise_percent: float = 0.0, seed: int | None = None) -> SimulationSummary:
    """Simulate straight into a file: CSV is streamed chunk by chunk, NPZ is written at the end."""
    path = Path(path)
    n_samples = _sample_count(duration, model.sample_rate)
    chunks = simulate_chunks(model, n_samples, noise_percent, seed)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        write_csv(path, model.channels, model.sample_rate, chunks)
    elif suffix == ".npz":
        write_npz(path, Recording(model.channels, model.sample_rate, np.vstack(list(chunks))))
    else:
        raise ShmError("unknown recording format (expected .csv or .npz)", str(path))
    return SimulationSummary(path, n_samples, model.channels, model.sample_rate,
                             model.output_rms())
