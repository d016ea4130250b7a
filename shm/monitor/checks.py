"""The advisories' computations, off the service's worker thread: misfit checks and diagnoses.

- :class:`MisfitCheck`: the diagnosis's *detect* step on one estimate — the model's own
  stiffness+damping fit (masses fixed, the service's CMCM test vectors), its weighted misfit T
  against what the estimate's stated noise explains (:func:`shm.diagnosis.misfit.fit`): a p-value
  and the ratio T/E[T] (about 1 under noise alone). 7 ms on the paper's beam with complete shapes.
- :func:`run_diagnosis`: :func:`shm.diagnosis.search.diagnose` on a window of recent estimates.
- :func:`start_workers`: where they run (:mod:`~shm.monitor.workers`, :mod:`~shm.monitor.offload`).
- :func:`augmented`: the structure with an advisory's effects built into its model (adoption).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shm.diagnosis import physics
from shm.diagnosis.adopt import ADOPTABLE, augmented_model
from shm.diagnosis.misfit import fit
from shm.diagnosis.report import Diagnosis, Effect
from shm.engine.cmcm import prepare
from shm.engine.modal import model_modes
from shm.engine.model import FAMILIES
from shm.engine.noise import combine
from shm.errors import ShmError
from shm.estimates import ModalEstimate
from shm.monitor.offload import ProcessWorker
from shm.monitor.stages import Monitored
from shm.monitor.workers import IdleWorker, Worker

log = logging.getLogger(__name__)


class MisfitCheck:
    """Is one estimate's misfit with the model's own parameterization beyond its noise?"""

    def __init__(self, monitored: Monitored, shape_noise: float | None = None):
        self.model = monitored.model
        self.base_model = physics.restrict(monitored.model, ("stiffness", "damping"))
        self.baseline = prepare(self.base_model, test_vectors=monitored.baseline.test_vectors)
        self.own = {f: set(self.base_model.family(f).names) for f in FAMILIES}
        self.shape_noise = shape_noise

    def run(self, estimate: ModalEstimate) -> tuple[float, float]:
        """(p-value, T/E[T]) of the fit to ``estimate``."""
        meas, noise, _ = combine(self.model, [estimate], self.shape_noise)
        f = fit(self.base_model, self.baseline, meas, noise, tuple(FAMILIES), self.own)
        return float(f.misfit.p_value), float(f.misfit.ratio)


@dataclass(frozen=True)
class CheckJob:
    structure: str
    generation: int  # the structure's model generation: results of an older one are stale
    sequence: int
    estimate: ModalEstimate
    check: MisfitCheck
    inline: bool = False  # computed at once on the worker thread (an alarm waits for it)


@dataclass(frozen=True)
class CheckResult:
    structure: str
    generation: int
    sequence: int
    p_value: float
    ratio: float | None  # T/E[T]; None when the check could not run (JSON has no NaN)
    seconds: float
    error: str | None = None
    inline: bool = False


def run_check(job: CheckJob) -> CheckResult:
    start = time.perf_counter()
    try:
        p, ratio = job.check.run(job.estimate)
        error = None
    except Exception as exc:  # a check that cannot run says nothing: within noise
        p, ratio, error = 1.0, None, f"{type(exc).__name__}: {exc}"
    return CheckResult(job.structure, job.generation, job.sequence, p, ratio,
                       time.perf_counter() - start, error, job.inline)


@dataclass(frozen=True)
class DiagnosisJob:
    structure: str
    generation: int
    id: int
    trigger: str  # misfit | alarm | commissioning | periodic
    estimates: tuple[ModalEstimate, ...]
    monitored: Monitored  # as watched now
    original: Monitored  # as configured (an augmented model is built on it)
    adopted: tuple[dict, ...]  # effects adopted so far
    significance: float
    shape_noise: float | None
    charted: int  # the structure's charted estimates when it was submitted
    submitted: float  # time.monotonic()

    @property
    def sequences(self) -> list[int]:
        return [-1 if e.sequence is None else e.sequence for e in self.estimates]


@dataclass(frozen=True)
class DiagnosisResult:
    job: DiagnosisJob
    diagnosis: Diagnosis | None
    error: str | None
    seconds: float
    augmented: Monitored | None = None  # explained: the structure with the effects built in
    delta: dict[str, dict[str, float]] | None = None  # the service's α, γ: own − augmented
    delta_std: dict[str, dict[str, float]] | None = None  # their standard errors


def run_diagnosis(job: DiagnosisJob) -> DiagnosisResult:
    """Diagnose the window; when explained, also build the augmented structure and measure
    what the effects put on each element's α and γ *as the service updates them* (the
    diagnosis's own fit weights the equations by their noise and carries a prior, so its
    element coefficients differ from the service's under a misfit)."""
    from shm.diagnosis.search import diagnose

    start = time.perf_counter()
    aug = delta = delta_std = None
    try:
        m = job.monitored
        d = diagnose(m.model, list(job.estimates), baseline=m.baseline,
                     significance=job.significance, shape_noise=job.shape_noise)
        error = None
        effects = [e.to_dict() for e in d.effects if e.effect in ADOPTABLE]
        if d.explained and effects:
            aug = augmented(job.original, [*job.adopted, *effects])
            delta, delta_std = coefficient_change(m, aug, job.estimates)
    except Exception as exc:
        log.exception("diagnosis of %s failed", job.structure)
        d, error = None, f"{type(exc).__name__}: {exc}"
    return DiagnosisResult(job, d, error, time.perf_counter() - start, aug, delta, delta_std)


def failed_diagnosis(job: DiagnosisJob, why: str) -> DiagnosisResult:
    return DiagnosisResult(job, None, why, 0.0)


def coefficient_change(own: Monitored, other: Monitored, estimates: Sequence[ModalEstimate]
                       ) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Mean α and γ the service's update gives with ``own`` minus with ``other``, over the
    estimates both can use, and the standard errors of those means (inf from one estimate)."""
    from shm.engine.cmcm import Measurement
    from shm.monitor.stages import pair, run_update

    diffs: dict[str, dict[str, list[float]]] = {"alpha": {}, "gamma": {}}
    last: dict[int, Any] = {}
    for est in estimates:
        results = []
        for k, m in enumerate((own, other)):
            meas = Measurement.from_estimate(m.model, est)
            r = run_update(m, meas, pair(meas, est.dofs, m), False, last.get(k))
            if r.usable:
                last[k] = r
            results.append(r)
        if not all(r.usable for r in results):
            continue
        for p in diffs:
            a, b = getattr(results[0], p), getattr(results[1], p)
            for e in set(a) & set(b):
                diffs[p].setdefault(e, []).append(a[e] - b[e])
    mean = {p: {e: float(np.mean(v)) for e, v in diffs[p].items()} for p in diffs}
    std = {p: {e: float(np.std(v, ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("inf")
               for e, v in diffs[p].items()} for p in diffs}
    return mean, std


def start_workers(advised: Sequence[Any]) -> tuple[IdleWorker, Any] | None:
    """The checks (on the service's worker thread when it is idle) and the diagnosis worker
    (a child process unless configured not to) for structures with these advisory settings
    (None when none has advisories on)."""
    advised = [a for a in advised if a.enabled]
    if not advised:
        return None
    size = max(a.queue for a in advised)
    diagnoses = ProcessWorker("shm-diagnosis", "shm.monitor.checks:run_diagnosis", size,
                              failed_diagnosis) if any(a.process for a in advised) \
        else Worker("shm-diagnosis", run_diagnosis, size)
    return IdleWorker("shm-checks", run_check, 64), diagnoses


def augmented(monitored: Monitored, effects: Sequence[Effect | dict]) -> Monitored:
    """The structure watched with the augmented model: new CMCM baseline and reference modes."""
    cfg = monitored.cfg
    model = augmented_model(monitored.model, effects)
    if model is monitored.model:
        raise ShmError("no effect of the advisory can be built into the model", cfg.name)
    baseline = prepare(model, n_modes=cfg.test_modes, family=cfg.family)
    modes = model_modes(model, cfg.test_modes, family=cfg.family)
    reference = modes.select([m - 1 for m in cfg.modes])
    return Monitored(cfg, model, baseline, reference)
