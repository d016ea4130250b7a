"""What the simulator's structure really is at each estimate: damage, hidden physics and
temperature on top of the monitored model.

- :class:`Temperature`: a seasonal and daily temperature series (``environment.temperature_c``)
  and every element's stiffness depending on it, K(T) = (1 + κ(T − T_ref))·K;
- :class:`Hidden`: physics the monitored model leaves out, switched on from a given day — any
  effect of :mod:`shm.diagnosis.physics` (e.g. a clamp's finite rotational stiffness,
  ``support-spring`` at ``n0.rz``), built into the truth exactly as
  :func:`shm.simulate.scenarios.truth_model` builds it (a released DOF kept, with its mass);
- :class:`Truth`: the truth's modes on the model's DOFs for a state, cached; the temperature
  factor on a grid of ``GRID_C`` and interpolated (the modes are smooth in it: the interpolation
  error is below 1e-6 relative, far below the simulated noise).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from shm.engine.modal import Modes, model_modes, pair_modes
from shm.engine.model import Model
from shm.errors import ShmError

GRID_C = 0.5  # °C between the temperatures whose modes are computed exactly


@dataclass(frozen=True)
class Temperature:
    """T(day) = mean + seasonal·sin(2π(day − phase_day)/period_days) + daily·sin(2π·day)
    + noise·N(0, 1); every element's stiffness × (1 + κ(T − t_ref))."""

    mean: float = 10.0
    seasonal: float = 15.0  # °C amplitude of the seasonal swing
    period_days: float = 365.0
    phase_day: float = 0.0
    daily: float = 4.0  # °C amplitude of the daily cycle
    noise: float = 0.3  # °C
    kappa: float = 0.0  # 1/°C: relative stiffness change per degree
    t_ref: float = 10.0

    def at(self, day: float, rng: np.random.Generator) -> float:
        season = math.sin(2 * math.pi * (day - self.phase_day) / self.period_days)
        return float(self.mean + self.seasonal * season + self.daily * math.sin(2 * math.pi * day)
                     + self.noise * rng.standard_normal())

    def factor(self, t: float) -> float:
        return 1.0 + self.kappa * (t - self.t_ref)

    @classmethod
    def swing(cls, percent: float, seasonal: float = 15.0, **kw) -> Temperature:
        """A seasonal ±``percent`` % stiffness swing (κ = percent/100/seasonal)."""
        return cls(seasonal=seasonal, kappa=percent / 100.0 / seasonal, **kw)


@dataclass(frozen=True)
class Hidden:
    """From ``day`` on, ``effect`` (a :mod:`shm.diagnosis.physics` name) at ``location`` with
    ``value`` in the effect's units — physics the monitored model does not have."""

    day: float
    effect: str
    location: str
    value: float
    dof: str | None = None
    element: str | None = None  # joint-spring: the element whose end is released
    to: str | None = None

    def text(self) -> str:
        where = self.location + (f".{self.dof}" if self.dof else "")
        return f"{self.effect} at {where} = {self.value:g}"


def parse_hidden(text: str) -> Hidden:
    """'DAY:EFFECT:LOCATION[.DOF][@ELEMENT]:VALUE', e.g. '20:support-spring:n0.rz:2e6'."""
    from shm.diagnosis import physics

    parts = text.split(":")
    try:
        if len(parts) != 4:
            raise ValueError
        day, effect, where, value = float(parts[0]), parts[1], parts[2], float(parts[3])
    except ValueError:
        raise ShmError(f"{text!r} is not DAY:EFFECT:LOCATION[.DOF][@ELEMENT]:VALUE",
                       "--hidden") from None
    if effect not in physics.EFFECTS or effect == "temperature-stiffness":
        raise ShmError(f"unknown effect {effect!r} (one of "
                       f"{', '.join(e for e in physics.EFFECTS if e != 'temperature-stiffness')})",
                       "--hidden")
    where, _, element = where.partition("@")
    location, _, dof = where.partition(".")
    return Hidden(day, effect, location, value, dof or None, element or None)


def truth_model(model: Model, hidden: Sequence[Hidden]) -> Model:
    """``model`` with the hidden effects built in (see
    :func:`shm.simulate.scenarios.truth_model`)."""
    from shm.simulate.scenarios import Concealed
    from shm.simulate.scenarios import truth_model as build

    if not hidden:
        return model
    try:
        return build(model, [Concealed(h.effect, h.location, h.value, h.dof, h.element, h.to)
                             for h in hidden])
    except KeyError as exc:
        raise ShmError(f"no such place for the hidden effect: {exc.args[0]}", "--hidden") from None


class Truth:
    """Modes of the truth on the monitored model's DOFs, paired with its reference modes."""

    def __init__(self, model: Model, n_modes: int, family: str | None):
        self.model, self.n_modes, self.family = model, n_modes, family
        self.reference = model_modes(model, n_modes, family=family)
        self._models: dict[tuple, Model] = {}
        self._modes: dict[tuple, Modes] = {}

    def model_for(self, hidden: tuple[Hidden, ...]) -> Model:
        if hidden not in self._models:
            self._models[hidden] = truth_model(self.model, hidden)
        return self._models[hidden]

    def modes(self, alpha: Mapping[str, float], gamma: Mapping[str, float],
              hidden: tuple[Hidden, ...] = (), factor: float = 1.0,
              temperature: Temperature | None = None) -> Modes:
        """The truth's modes; ``factor`` scales every element's stiffness (interpolated on the
        temperature grid when ``temperature`` is given)."""
        if temperature is None or temperature.kappa == 0:
            return self._exact(alpha, gamma, hidden, factor)
        step = abs(temperature.kappa) * GRID_C
        lo = math.floor((factor - 1.0) / step)
        a = self._exact(alpha, gamma, hidden, 1.0 + lo * step)
        b = self._exact(alpha, gamma, hidden, 1.0 + (lo + 1) * step)
        w = ((factor - 1.0) / step) - lo
        phase = np.sum(a.shapes.conj() * b.shapes, axis=0)
        aligned = b.shapes * (np.abs(phase) / np.where(phase == 0, 1, phase))
        return Modes((1 - w) * a.eigenvalues + w * b.eigenvalues,
                     (1 - w) * a.shapes + w * aligned, a.dofs, a.residuals)

    def _exact(self, alpha: Mapping[str, float], gamma: Mapping[str, float],
               hidden: tuple[Hidden, ...], factor: float) -> Modes:
        key = (tuple(sorted(alpha.items())), tuple(sorted(gamma.items())), hidden,
               round(factor, 12))
        if key not in self._modes:
            self._modes[key] = self._solve(alpha, gamma, hidden, factor)
        return self._modes[key]

    def _solve(self, alpha: Mapping[str, float], gamma: Mapping[str, float],
               hidden: tuple[Hidden, ...], factor: float) -> Modes:
        truth = self.model_for(hidden)
        scaled = {e: (1 + alpha.get(e, 0.0)) * factor - 1 for e in truth.stiffness.names}
        if not hidden:
            return model_modes(truth, self.n_modes, alpha=scaled, gamma=dict(gamma),
                               family=self.family)
        n = min(truth.ndof, 3 * self.n_modes + 12)
        tm = model_modes(truth, n, alpha=scaled, gamma=dict(gamma))
        idx = [truth.dof_position[d] for d in self.model.dofs]
        on_model = Modes(tm.eigenvalues, tm.shapes[idx], self.model.dofs, tm.residuals)
        p = pair_modes(self.reference.eigenvalues, self.reference.shapes, on_model,
                       self.model.dofs, mac_min=0.3, max_frequency_error=0.6)
        if len(p.measured) < len(self.reference):
            raise ShmError(f"only {len(p.measured)} of the truth's modes pair with the model's "
                           f"{len(self.reference)}", "--hidden")
        order = np.argsort(p.measured)  # p.measured: reference modes, p.analytical: truth's
        return on_model.select(np.asarray(p.analytical)[order])
