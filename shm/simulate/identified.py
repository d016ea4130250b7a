"""Modal estimates as an installation delivers them: ambient records of a truth model, identified.

Where :mod:`shm.simulate.estimates` perturbs exact modes, :func:`identified_estimate` goes the
long way — random forces, accelerations with the acquisition's anti-alias filter and sensor
noise, SSI-COV with automatic interpretation — so the estimate carries identification's real
errors: biased damping, noisy complex shapes, missing modes and, rarely, spurious ones.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime

from shm.engine.modal import model_modes
from shm.engine.model import Model
from shm.errors import ShmError
from shm.estimates import ModalEstimate
from shm.identify.core import identify
from shm.identify.stabilization import Criteria
from shm.simulate.ambient import ambient_model, simulate


@dataclass(frozen=True)
class RecordingSettings:
    """How the records behind an identified estimate are taken."""

    duration_s: float = 120.0
    noise_percent: float = 2.0  # sensor noise, % of each channel's RMS
    modes: int = 3  # the record is sampled fast enough for this many modes (of ``family``)
    family: str | None = "bending"
    excite_every: int = 3  # forces at every n-th recorded DOF
    bootstrap: int = 0  # bootstrap replicates for the uncertainties (0: none, faster)


def sample_rate_for(model: Model, settings: RecordingSettings,
                    alpha: Mapping[str, float] | None = None,
                    gamma: Mapping[str, float] | None = None) -> float:
    """A rate that puts the wanted modes inside the identification band (0.8 × Nyquist)."""
    modes = model_modes(model, settings.modes, alpha=alpha, gamma=gamma,
                        family=settings.family)
    if not len(modes):
        raise ShmError(f"model {model.name!r} has no {settings.family or ''} modes", model.source)
    return math.ceil(1.1 * 2 * float(modes.frequency_hz.max()) / 0.8)


def identified_estimate(model: Model, dofs: Sequence[str], structure: str,
                        alpha: Mapping[str, float] | None = None,
                        beta: Mapping[str, float] | None = None,
                        gamma: Mapping[str, float] | None = None, *,
                        time: datetime | None = None, sequence: int | None = None,
                        seed: int = 0, settings: RecordingSettings = RecordingSettings(),
                        sample_rate: float | None = None) -> ModalEstimate:
    """Simulate ambient records of the corrected model at ``dofs`` and identify its modes."""
    K, C, M = model.matrices(alpha, beta, gamma)
    fs = sample_rate or sample_rate_for(model, settings, alpha, gamma)
    excite = list(dofs)[:: max(1, settings.excite_every)]
    ambient = ambient_model(K, C, M, model.dofs, fs, inputs=excite, outputs=list(dofs))
    record = simulate(ambient, settings.duration_s, settings.noise_percent, seed=seed)
    result = identify(record, criteria=Criteria(), n_bootstrap=settings.bootstrap, seed=seed)
    return result.to_estimate(structure, time=time, sequence=sequence)
