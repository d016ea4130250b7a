"""The per-estimate stages before detection: decode → validate → pair → update (→ fit).

Each stage is a small function; a bad message raises :class:`Rejected` with its reason, and an
estimate that cannot be used (too few modes paired, rank deficient) comes back as an
:class:`UpdateOutcome` with ``status == "unusable"`` and the reason.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shm.engine.cmcm import Baseline, Measurement, prepare
from shm.engine.modal import DENSE_LIMIT, Modes, mac, model_modes, pair_modes, real_modes
from shm.engine.model import Model, load_model
from shm.engine.update import UpdateResult, update
from shm.errors import ShmError
from shm.estimates import NO_BUDGET, Budget, ModalEstimate, OverBudget, parse_estimate
from shm.monitor.config import StructureConfig

log = logging.getLogger(__name__)


FREQUENCY_FACTOR = 10.0  # how far beyond the model's modes an estimate's frequency may lie


class Rejected(Exception):
    """A message the service refuses; ``reason`` is one line naming what is wrong, ``counter``
    the structure's counter it also counts in besides ``rejected`` (None: none)."""

    def __init__(self, reason: str, counter: str | None = None):
        super().__init__(reason)
        self.reason = reason
        self.counter = counter


OVER_BUDGET = "over_budget"  # the counter of messages slower to check than max_decode_seconds


@dataclass(frozen=True)
class Monitored:
    """A structure under watch: its settings, model, CMCM baseline and reference modes."""

    cfg: StructureConfig
    model: Model
    baseline: Baseline
    reference: Modes  # the analytical modes estimates are paired with (cfg.modes)

    @property
    def name(self) -> str:
        return self.cfg.name

    @property
    def frequency_range(self) -> tuple[float, float]:
        """Frequencies (Hz) an estimate of this structure may hold: ``FREQUENCY_FACTOR`` below
        the model's first reference mode to that factor above its last test mode."""
        test = np.sqrt(np.maximum(self.baseline.omega2, 0.0)) / (2 * np.pi)
        ref = self.reference.frequency_hz
        return (float(ref.min()) / FREQUENCY_FACTOR,
                float(max(ref.max(), test.max(initial=0.0))) * FREQUENCY_FACTOR)

    @property
    def elements(self) -> tuple[str, ...]:
        """Elements with both a stiffness and a damping coefficient, in model order."""
        both = set(self.model.stiffness.names) & set(self.model.damping.names)
        return tuple(e for e in self.model.stiffness.names if e in both)

    @classmethod
    def build(cls, cfg: StructureConfig, source: str = "config") -> Monitored:
        """Load the model and precompute what every update needs (errors name the field)."""
        where = f"structures.{cfg.name}"
        try:
            model = load_model(cfg.model)
            baseline = prepare(model, n_modes=cfg.test_modes, family=cfg.family)
            modes = model_modes(model, cfg.test_modes, family=cfg.family)
        except ShmError as exc:
            raise ShmError(str(exc), source, f"{where}.model") from None
        if len(modes) < max(cfg.modes):
            raise ShmError(f"model {model.name!r} has only {len(modes)} "
                           f"{cfg.family + ' ' if cfg.family else ''}modes, fewer than mode "
                           f"{max(cfg.modes)}", source, f"{where}.modes")
        reference = modes.select([m - 1 for m in cfg.modes])
        return cls(cfg, model, baseline, reference)


# ----------------------------------------------------------------------------- decode

def structure_of_key(key: str, prefix: str) -> str | None:
    """``<prefix>/<structure>/modal`` → structure (None for any other key)."""
    head, sep, rest = key.partition(prefix + "/")
    if head or not sep:
        return None
    parts = rest.split("/")
    return parts[0] if len(parts) == 2 and parts[1] == "modal" and parts[0] else None


def decode(payload: bytes, source: str, max_bytes: int, budget: Budget = NO_BUDGET
           ) -> ModalEstimate:
    """Bytes → a format-valid estimate (size first, then ``shm.modal/1`` within ``budget``)."""
    if len(payload) > max_bytes:
        raise Rejected(f"oversized: {len(payload)} bytes, more than the limit of {max_bytes}")
    try:
        return parse_estimate(payload, source, budget)
    except OverBudget as exc:
        raise Rejected(str(exc), OVER_BUDGET) from None
    except ShmError as exc:
        raise Rejected(str(exc)) from None


def check_budget(budget: Budget, source: str, stage: str) -> None:
    """:meth:`Budget.check` as a rejection counted ``over_budget``."""
    try:
        budget.check(source, stage)
    except OverBudget as exc:
        raise Rejected(str(exc), OVER_BUDGET) from None


def validate(estimate: ModalEstimate, key_structure: str, monitored: Monitored,
             source: str, budget: Budget = NO_BUDGET) -> Measurement:
    """Check the estimate against the structure: name, DOFs, expansion; → a Measurement.

    ``budget`` is the one :func:`decode` started: checked before and after the linear steps.
    """
    check_budget(budget, source, "validation")
    if estimate.structure != key_structure:
        raise Rejected(f"{source}: structure: {estimate.structure!r} was published on the key "
                       f"of {key_structure!r}")
    model = monitored.model
    limit = max(2 * len(monitored.cfg.modes), len(monitored.cfg.modes) + 10)
    if len(estimate.modes) > limit:
        raise Rejected(f"{source}: modes: {len(estimate.modes)} modes, more than {limit} for "
                       f"a structure paired on {len(monitored.cfg.modes)}")
    f = np.array([abs(m.eigenvalue) / (2 * np.pi) for m in estimate.modes])
    lo, hi = monitored.frequency_range
    outside = np.flatnonzero((f < lo) | (f > hi))
    if len(outside):
        k = int(outside[0])
        raise Rejected(f"{source}: modes[{k}]: {f[k]:.6g} Hz is outside {lo:.3g}–{hi:.3g} Hz, "
                       f"{FREQUENCY_FACTOR:g}× beyond the model's modes")
    try:
        with np.errstate(all="ignore"):
            measurement = Measurement.from_estimate(model, estimate, source)
    except ShmError as exc:
        raise Rejected(str(exc)) from None
    check_budget(budget, source, "validation")
    std = measurement.std_eigenvalue
    if std is not None and not np.all(np.isfinite(std)):
        k = int(np.flatnonzero(~np.isfinite(std))[0])
        raise Rejected(f"{source}: modes[{k}]: damping ratio {estimate.modes[k].damping_ratio:.6g}"
                       " is not that of an oscillatory mode")
    complete = measurement.complete(model.ndof)
    if not complete and monitored.cfg.expansion == "complete":
        raise Rejected(f"{source}: dofs: measures {len(estimate.dofs)} of the model's "
                       f"{model.ndof} DOFs, but the structure's expansion is 'complete'")
    if not complete and len(estimate.dofs) < 2:
        raise Rejected(f"{source}: dofs: one measured DOF cannot be expanded")
    if not np.all(np.isfinite(measurement.shapes)):
        raise Rejected(f"{source}: modes: a shape cannot be normalized (overflow)")
    return measurement


# ----------------------------------------------------------------------------- pair

@dataclass(frozen=True)
class PairOutcome:
    """Measured modes paired with the reference modes, and what did not pair."""

    measured: tuple[int, ...]  # indices of the paired measured modes
    modes: tuple[int, ...]  # the reference mode number (cfg.modes) of each
    mac: tuple[float, ...]
    frequency_error: tuple[float, ...]  # (f_measured − f_model)/f_model
    unpaired: dict[int, str] = field(default_factory=dict)  # measured index → reason
    missing: tuple[int, ...] = ()  # reference mode numbers nothing paired with

    def to_dict(self) -> dict[str, Any]:
        return {"measured": list(self.measured), "modes": list(self.modes),
                "mac": list(self.mac), "frequency_error": list(self.frequency_error),
                "unpaired": {str(k): v for k, v in self.unpaired.items()},
                "missing": list(self.missing)}


def pair(measurement: Measurement, dofs: Sequence[str], monitored: Monitored) -> PairOutcome:
    """One-to-one pairing by MAC and frequency with the structure's reference modes."""
    cfg = monitored.cfg
    p = pair_modes(measurement.eigenvalues, measurement.shapes, monitored.reference, dofs,
                   mac_min=cfg.mac_min, max_frequency_error=cfg.max_frequency_error)
    numbers = tuple(cfg.modes[a] for a in p.analytical)
    missing = tuple(cfg.modes[a] for a in p.unpaired_analytical)
    return PairOutcome(tuple(int(i) for i in p.measured), numbers,
                       tuple(float(m) for m in p.mac),
                       tuple(float(e) for e in p.frequency_error), dict(p.reasons), missing)


# ----------------------------------------------------------------------------- update

@dataclass(frozen=True)
class UpdateOutcome:
    """The CMCM update of one estimate, or why it could not be used."""

    status: str  # updated | unusable
    reason: str | None
    alpha: dict[str, float] = field(default_factory=dict)
    gamma: dict[str, float] = field(default_factory=dict)
    residual: float | None = None
    expansion: str | None = None
    fit: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0
    std: dict[str, dict[str, float]] = field(default_factory=dict)  # 1σ of alpha and gamma
    fit_test: dict[str, Any] = field(default_factory=dict)  # chi2, dof, p_value, ok, noise
    # the engine's result, for the next update to resume from (in memory, never stored)
    resume: UpdateResult | None = field(default=None, repr=False, compare=False)

    @property
    def usable(self) -> bool:
        return self.status == "updated"


def run_update(monitored: Monitored, measurement: Measurement, pairing: PairOutcome,
               with_fit: bool = True, previous: UpdateOutcome | None = None) -> UpdateOutcome:
    """Stiffness + damping update (masses fixed) on the paired modes, with the defaults of
    :func:`shm.engine.update.update` (maximum likelihood from the CMCM start, std, χ² test).

    ``previous`` (the structure's last usable outcome) warm-starts it: the state changes slowly
    between estimates. An estimate whose update fails is unusable, with the reason — except one
    whose only failure is its fit while advisories watch the structure: a misfit is what they
    diagnose, so it is charted (its alarms held until explained) and its fit test recorded.
    """
    cfg = monitored.cfg
    start = time.perf_counter()
    n = len(pairing.measured)
    if n < cfg.min_modes:
        why = "; ".join(f"measured mode {k + 1}: {r}" for k, r in pairing.unpaired.items())
        return UpdateOutcome("unusable", f"{n} of the modes {list(cfg.modes)} paired, fewer "
                             f"than min_modes {cfg.min_modes}" + (f" ({why})" if why else ""))
    selected = measurement.select(list(pairing.measured))
    try:
        # the previous update itself when at hand: its refinement resumes from the modes it
        # followed (no start-up solve); else its coefficients (e.g. restored from the store)
        initial = None if previous is None else previous.resume or {
            **{f"{k}.alpha": v for k, v in previous.alpha.items()},
            **{f"{k}.gamma": v for k, v in previous.gamma.items()}}
        result = update(monitored.baseline, selected, families=("stiffness", "damping"),
                        expansion=cfg.expansion, initial=initial)
    except ShmError as exc:
        return UpdateOutcome("unusable", f"update failed: {exc}")
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        return UpdateOutcome("unusable", f"update failed: {type(exc).__name__}: {exc}")
    test = {"chi2": result.chi2, "dof": result.chi2_dof, "p_value": result.p_value,
            "ok": result.fit_ok, "noise": result.noise_source}
    misfit_only = not result.fit_ok and len(result.problems) == 1
    if not result.success and not (misfit_only and cfg.advisories.enabled):
        return UpdateOutcome("unusable", f"not usable with modes {list(pairing.modes)}: "
                             f"{result.message}", fit_test=test)
    if not np.all(np.isfinite(result.x)):
        return UpdateOutcome("unusable", "update gave non-finite coefficients")
    if not with_fit:
        fit = []
    elif result.model_modes is not None:
        fit = [f.to_dict() for f in result.fit]
    else:
        fit = quick_fit(monitored, result.alpha, result.gamma, selected)
    return UpdateOutcome("updated", None if result.success else f"misfit: {result.message}",
                         dict(result.alpha), dict(result.gamma),
                         float(result.solve.relative_residual), result.expansion, fit,
                         time.perf_counter() - start,
                         {p: dict(result.std[p]) for p in ("alpha", "gamma")}, test, result)


def quick_fit(monitored: Monitored, alpha: dict[str, float], gamma: dict[str, float],
              measurement: Measurement) -> list[dict[str, float]]:
    """How the updated model reproduces each measured mode, cheaply.

    Real modes of (K', M') with modal damping ζ = φᵀC'φ/2ω (first order, fine for light
    damping): frequency error, damping error and MAC on the measured DOFs per measured mode.
    """
    model = monitored.model
    small = model.ndof <= DENSE_LIMIT
    K, C, M = (model.dense_matrices if small else model.matrices)(alpha=alpha, gamma=gamma)
    n = min(model.ndof, 2 * measurement.n + 10)
    rm = real_modes(K, M, None if n >= model.ndof - 1 else n)
    keep = rm.omega2 > 0
    omega = np.sqrt(rm.omega2[keep])
    phi = rm.shapes[:, keep]
    zeta = np.einsum("ik,ik->k", phi, C @ phi) / (2 * omega)
    shapes = phi[measurement.dof_index]
    m = mac(measurement.shapes, shapes)
    f_pred = omega / (2 * np.pi)
    fm = np.abs(measurement.eigenvalues) / (2 * np.pi)
    rel = np.abs(fm[:, None] - f_pred[None, :]) / f_pred[None, :]
    out = []
    for j in range(measurement.n):
        a = int(np.argmin((1 - m[j]) + rel[j]))
        zm = float(-measurement.eigenvalues[j].real / abs(measurement.eigenvalues[j]))
        za = float(zeta[a])
        out.append({"frequency_hz": float(fm[j]), "predicted_frequency_hz": float(f_pred[a]),
                    "frequency_error": float((f_pred[a] - fm[j]) / fm[j]),
                    "damping_ratio": zm, "predicted_damping_ratio": za,
                    "damping_error": (za - zm) / zm if zm else za - zm,
                    "mac": float(m[j, a])})
    return out
