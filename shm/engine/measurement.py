"""Measured modes on model DOFs, as every solve takes them: eigenvalues, unit-norm shapes (their
largest entry real and positive), the DOFs they are measured at, and their noise.

A :class:`Noise` holds, per measured mode, the std of its frequency and damping ratio and of
every shape entry (on unit-norm shapes). :func:`stated_noise` reads it from an estimate
(``std_frequency_hz``, ``std_damping_ratio`` and an optional top-level ``std_shape``: the
relative std of a complex shape entry, one number or one per mode); what an estimate does not
state is assumed at default levels and flagged 'assumed'. A stated std must leave the mode
measured (:func:`check_stated_noise`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from shm.engine.model import Model
from shm.errors import ShmError
from shm.estimates import ModalEstimate


@dataclass(frozen=True)
class Measurement:
    """Measured modes on model DOFs: eigenvalues (Nⱼ), shapes (m, Nⱼ) with unit norm."""

    eigenvalues: np.ndarray
    shapes: np.ndarray
    dof_index: np.ndarray
    std_eigenvalue: np.ndarray | None = None  # |δλ| per mode, when the estimate states it
    noise: Noise | None = field(default=None, compare=False)  # None: not known (assumed)

    @classmethod
    def from_estimate(cls, model: Model, estimate: ModalEstimate, source: str = "estimate",
                      shape_noise: float | None = None) -> Measurement:
        """The estimate on ``model``'s DOFs, with the noise it states (:func:`stated_noise`;
        ``shape_noise`` overrides its ``std_shape``)."""
        index = model.dof_indices(estimate.dofs, f"{source}: dofs")
        check_stated_noise(estimate, source)
        lam = estimate.eigenvalues
        std = None
        if all(m.std_frequency_hz is not None for m in estimate.modes):
            zeta = np.array([m.damping_ratio for m in estimate.modes])
            omega = np.abs(lam)
            sf = np.array([m.std_frequency_hz for m in estimate.modes])
            sz = np.array([m.std_damping_ratio or 0.0 for m in estimate.modes])
            std = np.hypot(2 * np.pi * sf, omega * sz / np.sqrt(np.maximum(1 - zeta**2, 1e-6)))
        out = cls.of(lam, estimate.shapes, index, std)
        return replace(out, noise=stated_noise(estimate, out, shape_noise))

    @classmethod
    def of(cls, eigenvalues, shapes, dof_index, std_eigenvalue=None) -> Measurement:
        """Normalize each shape to unit norm with its largest entry real and positive.

        This makes every result invariant to a complex factor on a measured shape.
        """
        shapes = np.asarray(shapes, complex).reshape(len(dof_index), -1)
        big = shapes[np.argmax(np.abs(shapes), axis=0), np.arange(shapes.shape[1])]
        shapes = shapes * (np.abs(big) / big) / np.linalg.norm(shapes, axis=0)
        return cls(np.asarray(eigenvalues, complex), shapes, np.asarray(dof_index, int),
                   None if std_eigenvalue is None else np.asarray(std_eigenvalue, float))

    @property
    def n(self) -> int:
        return len(self.eigenvalues)

    def complete(self, ndof: int) -> bool:
        return len(self.dof_index) >= ndof and bool(np.bincount(self.dof_index, minlength=ndof)
                                                    [:ndof].all())

    def placed(self, ndof: int) -> np.ndarray:
        """Shapes on all DOFs (zeros where unmeasured)."""
        full = np.zeros((ndof, self.n), complex)
        full[self.dof_index] = self.shapes
        return full

    def select(self, modes: Sequence[int]) -> Measurement:
        modes = list(modes)
        std = None if self.std_eigenvalue is None else self.std_eigenvalue[modes]
        noise = None if self.noise is None else self.noise.select(modes)
        return Measurement(self.eigenvalues[modes], self.shapes[:, modes], self.dof_index, std,
                           noise)

    def noise_or_assumed(self) -> Noise:
        """The measurement's noise, or the default levels (flagged 'assumed')."""
        return self.noise if self.noise is not None else assumed_noise(self)


DEFAULT_SHAPE_NOISE = 2e-3  # relative std of a shape entry when nothing says otherwise
DEFAULT_FREQUENCY_NOISE = 1e-3  # relative std of a frequency, likewise
DEFAULT_DAMPING_NOISE = 0.05  # relative std of a damping ratio, likewise
# An assumed shape std never falls below this fraction of the mode's largest entry's: a
# sensor's noise does not vanish at a node. (Purely relative, a shape's exact zeros carried
# no data, and a uniform chain's two modes then determined 19 of its 20 coefficients.)
ASSUMED_SHAPE_FLOOR = 0.01


@dataclass(frozen=True)
class Noise:
    """First-order noise of one measurement: std per mode (f, ζ) and per shape entry."""

    std_frequency_hz: np.ndarray
    std_damping_ratio: np.ndarray
    std_shape: np.ndarray  # (m, Nⱼ), absolute, on unit-norm shapes (E|δφ|² = std²)
    source: dict[str, str] = field(default_factory=dict)  # what each part came from
    n_estimates: int = 1
    dof: float = np.inf  # degrees of freedom of the noise level itself (scatter: finite)

    def select(self, modes: Sequence[int]) -> Noise:
        modes = list(modes)
        return Noise(self.std_frequency_hz[modes], self.std_damping_ratio[modes],
                     self.std_shape[:, modes], self.source, self.n_estimates, self.dof)

    def std_eigenvalue(self, eigenvalues: np.ndarray) -> np.ndarray:
        """|δλ| per mode (what :func:`shm.engine.cmcm.equation_weights` expects)."""
        c = eigenvalue_covariance(eigenvalues, self)
        return np.sqrt(c[:, 0, 0] + c[:, 1, 1])

    @property
    def shape_level(self) -> float:
        """One typical shape noise for the weights (rms over entries of unit-norm shapes)."""
        return float(np.sqrt(np.mean(np.sum(self.std_shape**2, axis=0))))


def eigenvalue_covariance(eigenvalues: np.ndarray, noise: Noise) -> np.ndarray:
    """2×2 covariance of (Re λ, Im λ) per mode from independent δf and δζ, (Nⱼ, 2, 2)."""
    d = eigenvalue_derivatives(eigenvalues)  # (Nⱼ, 2 [f, ζ]) complex
    s = np.stack([noise.std_frequency_hz, noise.std_damping_ratio], axis=1)
    g = np.stack([d.real, d.imag], axis=1) * s[:, None, :]  # (Nⱼ, 2 [re, im], 2)
    return np.einsum("jak,jbk->jab", g, g)


def eigenvalue_derivatives(eigenvalues: np.ndarray) -> np.ndarray:
    """∂λ/∂f and ∂λ/∂ζ of λ = −ζω + iω√(1−ζ²), ω = 2πf (Eq. 4), (Nⱼ, 2)."""
    lam = np.asarray(eigenvalues)
    omega = np.abs(lam)
    zeta = -lam.real / omega
    out = np.empty((len(lam), 2), complex)
    out[:, 0] = (2 * np.pi) * lam / omega
    out[:, 1] = -omega * (1 + 1j * zeta / np.sqrt(1 - zeta**2))
    return out


# ----------------------------------------------------------------------------- measurements

def check_stated_noise(estimate: ModalEstimate, source: str = "estimate") -> None:
    """Refuse a stated std that says the mode was not measured: a frequency std not below the
    frequency itself, or a damping-ratio std above 1. Such a std is a mistake (e.g. 1e308 for
    'unknown'), and its weight 1/σ² underflows to zero: every misfit and its expectation would
    be 0, and their ratio undefined."""
    for k, mode in enumerate(estimate.modes):
        sf, sz = mode.std_frequency_hz, mode.std_damping_ratio
        if sf is not None and not sf < mode.frequency_hz:
            raise ShmError(f"{sf:g} Hz is not below the mode's frequency "
                           f"({mode.frequency_hz:.6g} Hz): a mode known that poorly is not "
                           "measured", source, f"modes[{k}].std_frequency_hz")
        if sz is not None and not sz <= 1:
            raise ShmError(f"{sz:g} is above 1: a damping ratio known that poorly is not "
                           "measured", source, f"modes[{k}].std_damping_ratio")


def stated_noise(estimate: ModalEstimate, measurement: Measurement,
                 shape_noise: float | None = None) -> Noise:
    """Noise from the estimate's own uncertainties; defaults (flagged 'assumed') otherwise.

    Shape noise: ``shape_noise`` if given, else the estimate's top-level ``std_shape`` (relative
    std of a complex shape entry: one number, one per mode, or one per mode and DOF), else the
    default.
    """
    lam = measurement.eigenvalues
    f = np.abs(lam) / 2 / np.pi
    zeta = -lam.real / np.abs(lam)
    have = all(m.std_frequency_hz is not None for m in estimate.modes)
    sf = np.array([m.std_frequency_hz for m in estimate.modes]) if have else \
        DEFAULT_FREQUENCY_NOISE * f
    sz = np.array([m.std_damping_ratio or 0.0 for m in estimate.modes]) if have else \
        DEFAULT_DAMPING_NOISE * zeta
    stated = estimate.std_shape
    source = {"eigenvalues": "stated" if have else "assumed",
              "shapes": "given" if shape_noise is not None else
              "stated" if stated is not None else "assumed"}
    if shape_noise is None and stated is None:
        return Noise(sf, sz, _assumed_shape_std(measurement.shapes), source)
    rel = stated if shape_noise is None else shape_noise
    return Noise(sf, sz, rel * np.abs(measurement.shapes), source)


def _assumed_shape_std(shapes: np.ndarray) -> np.ndarray:
    """The default shape std: relative, floored at :data:`ASSUMED_SHAPE_FLOOR` of each mode's
    largest entry."""
    size = np.abs(shapes)
    floor = ASSUMED_SHAPE_FLOOR * size.max(axis=0, keepdims=True, initial=0.0)
    return DEFAULT_SHAPE_NOISE * np.sqrt(size**2 + floor**2)


def assumed_noise(measurement: Measurement) -> Noise:
    """The default noise levels, flagged 'assumed', for modes that state none."""
    lam = measurement.eigenvalues
    f, zeta = np.abs(lam) / 2 / np.pi, -lam.real / np.abs(lam)
    return Noise(DEFAULT_FREQUENCY_NOISE * f, DEFAULT_DAMPING_NOISE * zeta,
                 _assumed_shape_std(measurement.shapes),
                 {"eigenvalues": "assumed", "shapes": "assumed"})
