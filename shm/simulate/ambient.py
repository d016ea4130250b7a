"""Simulated ambient vibration: what an accelerometer installation records of a model.

A structure M ẍ + C ẋ + K x = B f is driven by broadband random forces f at chosen DOFs
(optionally coloured by a low-pass) and seen by accelerometers at chosen DOFs. The first-order
model is discretized exactly for inputs held over each sample (zero-order hold: the matrix
exponential of the augmented matrix), so its poles are e^{λ·dt} with λ the structure's
eigenvalues, without numerical damping. Records are produced in chunks by an explicit state
recursion vectorised over blocks, from a stationary initial state (discrete Lyapunov equation),
so a record has no start-up transient.

The acquisition is physical by default (:class:`AntiAlias`): an ideal sampler of accelerations
folds every mode above the Nyquist frequency into the band, and the finite-element modes of a
structure reach far above it. As in a sigma-delta converter, the accelerations are sampled
``oversample`` times faster than recorded behind an analog Butterworth low-pass, then a
linear-phase FIR low-pass (flat to ``passband``·fs, ``attenuation_db`` down from
``stopband``·fs) removes what would alias before every ``oversample``-th sample is kept. The
analog filter is the same scalar filter on every channel, so it is applied to the forces
(where it takes fewer states; identical scalar filters commute with the structure). The FIR has
no poles, so it adds none to the records. ``anti_alias=None`` is the ideal sampler, whose
records are exactly those of a finite-order discrete model.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy import signal

from shm.errors import ShmError
from shm.identify.record import Recording, channel_indices
from shm.identify.recordings import UFF_SUFFIXES, write_csv, write_recording

CHUNK_SAMPLES = 65_536  # internal samples held in memory at once
MAX_POWERS_ELEMENTS = 4_000_000  # bound on the cached powers of A in the block recursion


@dataclass(frozen=True)
class AntiAlias:
    """Anti-alias chain of the acquisition; frequencies are fractions of the recorded rate."""

    oversample: int = 4
    passband: float = 0.4  # flat (ripple 10^(-attenuation_db/20)) up to here
    stopband: float = 0.5  # attenuated by attenuation_db from here: nothing aliases in-band
    attenuation_db: float = 100.0
    analog_order: int = 8
    analog_cutoff: float = 0.8  # Butterworth −3 dB point, fraction of the recorded rate

    def __post_init__(self) -> None:
        if self.oversample < 2:
            raise ShmError(f"oversampling must be at least 2, got {self.oversample}")
        if not 0 < self.passband < self.stopband <= 0.5:
            raise ShmError(f"need 0 < passband < stopband ≤ 0.5 (fractions of the sample "
                           f"rate), got {self.passband:g} and {self.stopband:g}")
        if not self.passband < self.analog_cutoff < self.oversample / 2:
            raise ShmError(f"analog cut-off {self.analog_cutoff:g} × fs must lie between the "
                           f"passband and the internal Nyquist frequency")

    def fir(self) -> np.ndarray:
        """Kaiser-window FIR taps at the internal rate; (taps − 1) is a multiple of oversample."""
        nyq = self.oversample / 2  # internal Nyquist, in units of the recorded rate
        numtaps, beta = signal.kaiserord(self.attenuation_db,
                                         (self.stopband - self.passband) / nyq)
        numtaps = self.oversample * math.ceil((numtaps - 1) / self.oversample) + 1
        cutoff = (self.passband + self.stopband) / 2 / nyq
        return signal.firwin(numtaps, cutoff, window=("kaiser", beta))

    def analog(self, sample_rate: float) -> tuple:
        """Continuous state space (A, B, C, D) of the analog Butterworth low-pass."""
        return butterworth_ss(self.analog_cutoff * sample_rate, self.analog_order)


def butterworth_ss(cutoff_hz: float, order: int) -> tuple:
    """Analog Butterworth low-pass (unit DC gain) as a well-scaled continuous state space."""
    a, b, c, d = signal.zpk2ss(*signal.buttap(order))
    omega = 2 * math.pi * cutoff_hz
    return a * omega, b * omega, c, d


@dataclass(frozen=True)
class AmbientModel:
    """Discrete model of the accelerations under white unit-variance inputs e.

    s_{k+1} = A s_k + B e_k,  y_k = C s_k + D e_k at the internal rate ``sample_rate ×
    decimation``; the record is y filtered by ``fir`` and decimated (ideal sampling when
    ``fir`` is None). The state holds displacements and velocities, then the filter states.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    sample_rate: float  # of the record
    channels: tuple[str, ...]
    inputs: tuple[str, ...]
    n_structural: int  # number of states that belong to the structure (2 × DOFs)
    decimation: int = 1
    fir: np.ndarray | None = field(default=None, repr=False)

    @property
    def internal_rate(self) -> float:
        return self.sample_rate * self.decimation

    def state_covariance(self) -> np.ndarray:
        """Stationary state covariance Σ = A Σ Aᵀ + B Bᵀ."""
        return stationary_covariance(self.A, self.B @ self.B.T)

    def internal_covariances(self, max_lag: int) -> np.ndarray:
        """Exact E[y_{k+i} y_kᵀ] at the internal rate, i = 0..max_lag."""
        sigma = self.state_covariance()
        g = self.A @ sigma @ self.C.T + self.B @ self.D.T
        out = np.empty((max_lag + 1, len(self.channels), len(self.channels)))
        out[0] = self.C @ sigma @ self.C.T + self.D @ self.D.T
        ca = self.C
        for i in range(1, max_lag + 1):
            out[i] = ca @ g
            ca = ca @ self.A
        return out

    def output_covariances(self, max_lag: int) -> np.ndarray:
        """Exact R_i = E[y_{k+i} y_kᵀ] of the record, i = 0..max_lag: (lags, ch, ch).

        With the FIR h: R_i = Σ_d w_d R^int_{r·i+d}, w the autocorrelation of h.
        """
        if self.fir is None:
            return self.internal_covariances(max_lag)
        h, r = self.fir, self.decimation
        half = len(h) - 1
        inner = self.internal_covariances(r * max_lag + half)
        both = np.concatenate([inner[:0:-1].transpose(0, 2, 1), inner])  # lags −L..L
        w = np.correlate(h, h, mode="full")  # w[half + d] = Σ_a h_a h_{a+d}
        lags = r * np.arange(max_lag + 1)[:, None] + np.arange(-half, half + 1)[None, :]
        return np.einsum("d,iduv->iuv", w, both[lags + len(inner) - 1])

    def output_rms(self) -> np.ndarray:
        """Stationary RMS of each recorded channel (noise-free)."""
        return np.sqrt(np.clip(np.diag(self.output_covariances(0)[0]), 0, None))

    def poles(self) -> np.ndarray:
        """Continuous-time eigenvalues of the structure, λ = ln(μ)·rate (all of them)."""
        mu = sla.eigvals(self.A[: self.n_structural, : self.n_structural])
        return np.log(mu.astype(complex)) * self.internal_rate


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
    """(A, B, C_out, D) of ẋ = A x + B f, acceleration y = C_out x + D f.

    Forces enter at DOFs ``inputs``; accelerations are observed at DOFs ``outputs``. The state
    is x = [Ω q; q̇] in the undamped modal coordinates u = Φ q (Φᵀ M Φ = I, Φᵀ K Φ = Ω²): an
    exact change of variables (non-proportional damping couples the modes through Φᵀ C Φ)
    whose matrix has norm ~ω_max rather than the ω_max² of [u; u̇]. In [u; u̇] the round-off
    of a stiff, lightly damped mode far above the band is amplified by ω_max² in the
    accelerations and shows up as a spurious (aliased) mode.
    """
    k, c, m = _dense(K, "K"), _dense(C, "C"), _dense(M, "M")
    n = k.shape[0]
    if c.shape != (n, n) or m.shape != (n, n):
        raise ShmError(f"K, C and M must have the same shape, got {k.shape}, {c.shape}, {m.shape}")
    try:
        w2, phi = sla.eigh(k, m)
    except np.linalg.LinAlgError:
        raise ShmError("is not positive definite (condense massless DOFs first)", "M") from None
    omega = np.sqrt(np.clip(w2, 0.0, None))
    scale = np.where(omega > 1e-9 * max(omega.max(), 1e-300), omega, 1.0)  # state: scale·q
    c_modal = phi.T @ c @ phi
    a = np.block([[np.zeros((n, n)), np.diag(scale)], [-np.diag(w2 / scale), -c_modal]])
    b_modal = phi.T[:, list(inputs)]
    b = np.vstack([np.zeros((n, len(inputs))), b_modal])
    phi_out = phi[list(outputs)]
    return a, b, phi_out @ a[n:], phi_out @ b_modal


def zoh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization: expm([[A, B], [0, 0]]·dt) = [[A_d, B_d], [0, I]]."""
    n, m = b.shape
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n], augmented[:n, n:] = a, b
    e = sla.expm(augmented * dt)
    return e[:n, :n], e[:n, n:]


def with_input_filter(system: tuple, filt: tuple) -> tuple:
    """Cascade one copy of a SISO filter in front of every input of a state-space system.

    Works for continuous and discrete systems alike; the system's states come first.
    """
    a, b, c, d = system
    fa, fb, fc, fd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in filt)
    eye = np.eye(b.shape[1])
    fa, fb, fc, fd = np.kron(eye, fa), np.kron(eye, fb), np.kron(eye, fc), np.kron(eye, fd)
    n, nf = a.shape[0], fa.shape[0]
    return (np.block([[a, b @ fc], [np.zeros((nf, n)), fa]]), np.vstack([b @ fd, fb]),
            np.hstack([c, d @ fc]), d @ fd)


def ambient_model(K, C, M, dofs: Sequence[str], sample_rate: float,
                  inputs: Sequence[str] | None = None, outputs: Sequence[str] | None = None,
                  force_std: float | Sequence[float] = 1.0, lowpass_hz: float | None = None,
                  lowpass_order: int = 4, anti_alias: AntiAlias | None = AntiAlias()) \
        -> AmbientModel:
    """Model of the accelerations recorded at ``outputs`` under random forces at ``inputs``.

    Forces are white, with the spectral density of a force of standard deviation ``force_std``
    (N) held over each recorded sample; with ``lowpass_hz`` they pass through an analog
    Butterworth low-pass first. ``anti_alias``: the acquisition's filters (None: ideal sampler).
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
    if lowpass_hz is not None and not 0 < lowpass_hz < sample_rate / 2:
        raise ShmError(f"low-pass cut-off must be in (0, {sample_rate / 2:g}) Hz, "
                       f"got {lowpass_hz:g}")
    system = continuous_model(K, C, M, i_in, i_out)
    if lowpass_hz is not None:
        system = with_input_filter(system, butterworth_ss(lowpass_hz, lowpass_order))
    r = 1 if anti_alias is None else anti_alias.oversample
    if anti_alias is not None:
        system = with_input_filter(system, anti_alias.analog(sample_rate))
    a, b, c_out, d = system
    ad, bd = zoh(a, b, 1.0 / (r * sample_rate))
    if np.max(np.abs(sla.eigvals(ad[: 2 * n, : 2 * n]))) >= 1 - 1e-13:
        raise ShmError("the model has an undamped mode (no stationary response to random "
                       "forces): add damping, e.g. a damping correction")
    scale = std * math.sqrt(r)  # same in-band force spectrum whatever the internal rate
    return AmbientModel(ad, bd * scale, c_out, d * scale, float(sample_rate),
                        tuple(dofs[i] for i in i_out), tuple(dofs[i] for i in i_in), 2 * n,
                        r, None if anti_alias is None else anti_alias.fir())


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


def propagate_outputs(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                      x0: np.ndarray, inputs: np.ndarray, block: int = 32) \
        -> tuple[np.ndarray, np.ndarray]:
    """Outputs y_k = C x_k + D e_k (k < N, rows) of x_{k+1} = A x_k + B e_k, and x_N.

    Per block of L samples, y = O x_start + T e and x_end = A^L x_start + R e with O = [C; CA;
    …; CA^{L−1}], T the lower block-Toeplitz matrix of D, CB, CAB, … and R = [A^{L−1}B … B]:
    the forced parts of all blocks are single matrix products and only the block-boundary
    states are chained one by one. Exact; about N·(L·m·p + n·(m + p)) multiplications for n
    states, m inputs and p outputs, instead of the 2·N·n² of the state recursion.
    """
    n_samples, nx = inputs.shape[0], a.shape[0]
    m, p = b.shape[1], c.shape[0]
    if n_samples == 0:
        return np.empty((0, p)), x0.copy()
    block = max(1, min(block, n_samples))
    n_blocks = -(-n_samples // block)
    e = np.zeros((n_blocks * block, m))
    e[:n_samples] = inputs
    e = e.reshape(n_blocks, block * m)
    powers = np.empty((block + 1, nx, nx))
    powers[0] = np.eye(nx)
    for j in range(block):
        powers[j + 1] = a @ powers[j]
    obs = c @ powers[:block]  # (L, p, nx): C A^j
    markov = np.concatenate([d[None], obs[:-1] @ b])  # (L, p, m): D, CB, CAB, …
    lag = np.arange(block)[:, None] - np.arange(block)[None, :]
    toeplitz = np.where((lag >= 0)[:, :, None, None], markov[np.clip(lag, 0, None)], 0.0)
    toeplitz = toeplitz.transpose(0, 2, 1, 3).reshape(block * p, block * m)
    reach = (powers[block - 1::-1] @ b).transpose(1, 0, 2).reshape(nx, block * m)
    gained = e @ reach.T  # (blocks, nx): forced part of each block's end state
    boundary = np.empty((n_blocks + 1, nx))
    boundary[0] = x0
    a_block = powers[block]
    for k in range(n_blocks):
        boundary[k + 1] = a_block @ boundary[k] + gained[k]
    y = e @ toeplitz.T + boundary[:-1] @ obs.transpose(2, 0, 1).reshape(nx, block * p)
    y = y.reshape(n_blocks * block, p)
    if n_samples == n_blocks * block:
        return y, boundary[-1]
    rest = n_samples - (n_blocks - 1) * block  # the last block is partial: its true end state
    last = powers[rest] @ boundary[-2] + (powers[rest - 1::-1] @ b).transpose(1, 0, 2) \
        .reshape(nx, rest * m) @ e[-1, : rest * m]
    return y[:n_samples], last


def stationary_state(model: AmbientModel, rng: np.random.Generator) -> np.ndarray:
    """A draw from the stationary state distribution N(0, Σ)."""
    w, v = np.linalg.eigh(model.state_covariance())
    return v @ (np.sqrt(np.clip(w, 0, None)) * rng.standard_normal(len(w)))


def fir_decimate(taps: np.ndarray, factor: int, history: np.ndarray, block: np.ndarray) \
        -> tuple[np.ndarray, np.ndarray]:
    """Every ``factor``-th sample of the FIR-filtered signal, and the history for the next block.

    ``history`` holds the len(taps) − 1 samples before ``block`` (a multiple of ``factor``
    samples long); output m is Σ_a h_a x[factor·m − a], x[0] the first sample of ``block``.
    """
    x = np.concatenate([history, block])
    out = signal.upfirdn(taps, x, down=factor, axis=0)
    first = (len(taps) - 1) // factor
    return out[first: first + len(block) // factor], x[len(x) - len(history):]


def _internal_outputs(model: AmbientModel, x: np.ndarray, rng: np.random.Generator,
                      count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` internal samples of the accelerations from state x, and the next state."""
    e = rng.standard_normal((count, model.B.shape[1]))
    return propagate_outputs(model.A, model.B, model.C, model.D, x, e)


def simulate_chunks(model: AmbientModel, n_samples: int, noise_percent: float = 0.0,
                    seed: int | np.random.Generator | None = None,
                    chunk_samples: int = CHUNK_SAMPLES) -> Iterator[np.ndarray]:
    """Yield the recorded accelerations in chunks (bounded memory: ``chunk_samples`` internal
    samples at a time).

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
    r = model.decimation
    x = stationary_state(model, rng_state)
    history = None
    if model.fir is not None:  # the filter's window is full from the first recorded sample
        history, x = _internal_outputs(model, x, rng_force, len(model.fir) - 1)
    per_chunk = max(1, chunk_samples // r)
    done = 0
    while done < n_samples:
        count = min(per_chunk, n_samples - done)
        y, x = _internal_outputs(model, x, rng_force, count * r)
        if model.fir is not None:
            y, history = fir_decimate(model.fir, r, history, y)
        if noise_percent:
            y = y + rng_noise.standard_normal(y.shape) * noise_std
        done += count
        yield y


def simulate(model: AmbientModel, duration: float, noise_percent: float = 0.0,
             seed: int | np.random.Generator | None = None,
             chunk_samples: int = CHUNK_SAMPLES) -> Recording:
    """A recording of ``duration`` seconds of the model's accelerations (see simulate_chunks)."""
    n_samples = sample_count(duration, model.sample_rate)
    chunks = list(simulate_chunks(model, n_samples, noise_percent, seed, chunk_samples))
    data = np.vstack(chunks) if chunks else np.empty((0, len(model.channels)))
    return Recording(model.channels, model.sample_rate, data, source="simulation")


def sample_count(duration: float, sample_rate: float) -> int:
    """Samples in ``duration`` seconds (a positive duration)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ShmError(f"duration must be positive, got {duration!r}")
    return int(round(duration * sample_rate))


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
    """Simulate straight into a file: CSV is streamed chunk by chunk, NPZ and UFF are written
    at the end."""
    path = Path(path)
    n_samples = sample_count(duration, model.sample_rate)
    chunks = simulate_chunks(model, n_samples, noise_percent, seed)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        write_csv(path, model.channels, model.sample_rate, chunks)
    elif suffix in (".npz", *UFF_SUFFIXES):
        write_recording(path, Recording(model.channels, model.sample_rate,
                                        np.vstack(list(chunks))))
    else:
        raise ShmError("unknown recording format (expected .csv, .npz or .uff)", str(path))
    return SimulationSummary(path, n_samples, model.channels, model.sample_rate,
                             model.output_rms())
