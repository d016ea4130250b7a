"""Several estimates of one state: :func:`combine` averages them (paired, phase-aligned) and,
unless they state uncertainties, estimates the noise from their scatter (``../shared/notes/
cmcm-with-noise.md``: average first, then fit). One estimate's own noise is
:mod:`shm.engine.measurement`'s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment, nnls

from shm.engine.measurement import Measurement, Noise, stated_noise
from shm.engine.modal import mac
from shm.engine.model import Model
from shm.errors import ShmError
from shm.estimates import ModalEstimate


def combine(model: Model, estimates: Sequence[ModalEstimate],
            shape_noise: float | None = None) -> tuple[Measurement, Noise, list[str]]:
    """One measurement from several estimates of one state: paired, aligned, averaged.

    Noise comes from the estimates' stated uncertainties (divided by √n) when all state them,
    else from their scatter: per mode, shape variance c·|φ|² + d fitted over the entries, and
    frequency and damping variances shrunk halfway to their pooled relative values.
    """
    notes: list[str] = []
    first = Measurement.from_estimate(model, estimates[0], "estimate 1")
    if len(estimates) == 1:
        return first, stated_noise(estimates[0], first, shape_noise), notes
    dofs = estimates[0].dofs
    lams, shapes = [first.eigenvalues], [first.shapes]
    keep = np.ones(first.n, bool)
    for k, est in enumerate(estimates[1:], start=2):
        if tuple(est.dofs) != tuple(dofs):
            raise ShmError("all estimates must measure the same DOFs to be averaged",
                           f"estimate {k}", "dofs")
        m = Measurement.from_estimate(model, est, f"estimate {k}")
        lam, phi = paired(first, m)
        keep &= ~np.isnan(lam.real)
        lams.append(lam)
        shapes.append(phi)
    if not keep.all():
        notes.append(f"measured modes {list(np.flatnonzero(~keep) + 1)} of the first estimate "
                     "are not in every estimate and were left out")
    lam = np.array(lams)[:, keep]
    phi = _align(np.array(shapes)[:, :, keep], first.shapes[:, keep])
    n = len(estimates)
    mean = Measurement.of(lam.mean(0), phi.mean(0), first.dof_index)
    phi = _align(phi, mean.shapes)
    stated = all(m.std_frequency_hz is not None for e in estimates for m in e.modes)
    f, z = np.abs(lam) / 2 / np.pi, -lam.real / np.abs(lam)
    if stated:
        one = stated_noise(estimates[0], first.select(np.flatnonzero(keep)), shape_noise)
        sf = np.sqrt(np.mean([[m.std_frequency_hz**2 for m in e.modes] for e in estimates],
                             0))[keep]
        sz = np.sqrt(np.mean([[(m.std_damping_ratio or 0.0)**2 for m in e.modes]
                              for e in estimates], 0))[keep]
        noise = Noise(sf / np.sqrt(n), sz / np.sqrt(n), one.std_shape / np.sqrt(n),
                      {**one.source}, n)
        if one.source["shapes"] == "assumed":
            noise = Noise(noise.std_frequency_hz, noise.std_damping_ratio,
                          _scatter_shapes(phi, mean.shapes) / np.sqrt(n),
                          {**one.source, "shapes": "scatter"}, n,
                          2.0 * (n - 1) * len(sf) * one.std_shape.shape[0])
    else:
        sf, sz = _shrunk_std(f), _shrunk_std(z)
        shape_std = (_scatter_shapes(phi, mean.shapes) if shape_noise is None else
                     shape_noise * np.abs(mean.shapes))
        noise = Noise(sf / np.sqrt(n), sz / np.sqrt(n), shape_std / np.sqrt(n),
                      {"eigenvalues": "scatter",
                       "shapes": "scatter" if shape_noise is None else "given"}, n,
                      2.0 * (n - 1) * len(sf))
    return mean, noise, notes


def paired(ref: Measurement, other: Measurement) -> tuple[np.ndarray, np.ndarray]:
    """``other``'s modes in ``ref``'s order (NaN where none pairs)."""
    m = mac(ref.shapes, other.shapes)
    fr, fo = np.abs(ref.eigenvalues), np.abs(other.eigenvalues)
    cost = (1 - m) + np.abs(fr[:, None] - fo[None, :]) / fr[:, None]
    rows, cols = linear_sum_assignment(cost)
    lam = np.full(ref.n, np.nan + 0j)
    phi = np.zeros_like(ref.shapes)
    for r, c in zip(rows, cols, strict=True):
        if m[r, c] > 0.8 and abs(fr[r] - fo[c]) / fr[r] < 0.2:
            lam[r], phi[:, r] = other.eigenvalues[c], other.shapes[:, c]
    return lam, phi


def _align(phi: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Each shape (n, m, Nⱼ) scaled by the complex factor that best matches ``ref``."""
    num = np.einsum("mj,nmj->nj", ref.conj(), phi)
    den = np.einsum("nmj,nmj->nj", phi.conj(), phi).real
    return phi * (num.conj() / den)[:, None, :]


def _scatter_shapes(phi: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Per-entry std of one estimate from the scatter: variance c_j|φ|² + d_j per mode.

    Aligning each shape to the mean removes the noise along the shape, most of it on the
    largest entries: with w = |φ|² (unit norm) the aligned scatter of entry k has expectation
    σ²_k(1 − 2w_k) + w_k Σ w_l σ²_l, which is what c, d are fitted to.
    """
    n = phi.shape[0]
    var = np.sum(np.abs(phi - phi.mean(0)) ** 2, axis=0) / max(n - 1, 1)  # (m, Nⱼ)
    w = np.abs(mean) ** 2 / np.sum(np.abs(mean) ** 2, axis=0)
    regressors = [np.column_stack([wj * (1 - 2 * wj) + wj * np.sum(wj**2), 1 - wj])
                  for wj in w.T]
    coefs = np.array([nnls(a, v)[0] for a, v in zip(regressors, var.T, strict=True)])
    pooled = nnls(np.vstack(regressors), var.T.reshape(-1))[0]
    coefs = 0.5 * coefs + 0.5 * pooled  # per mode, shrunk halfway to the pooled level
    out = coefs[:, 0][None, :] * w + coefs[:, 1][None, :]
    return np.sqrt(np.maximum(out, 1e-300))


def _shrunk_std(values: np.ndarray) -> np.ndarray:
    """Per-mode std shrunk halfway (in variance) to the pooled relative std."""
    mean = values.mean(0)
    var = values.var(0, ddof=1)
    pooled = np.mean(var / np.maximum(mean, 1e-300) ** 2)
    return np.sqrt(0.5 * var + 0.5 * pooled * mean**2)
