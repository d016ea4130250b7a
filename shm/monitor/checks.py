"""The advisories' computations, off the service's worker thread: misfit checks and diagnoses.

- :class:`MisfitCheck`: the diagnosis's *detect* step on one estimate — the model's own
  stiffness+damping fit (masses fixed, the service's CMCM test vectors), its weighted misfit T
  against what the estimate's stated noise explains (:func:`shm.misfit.fit`): a p-value and the
  ratio T/E[T] (about 1 under noise alone). 7 ms on the paper's beam with complete shapes.
- :func:`run_diagnosis`: :func:`shm.diagnose.diagnose` on a window of recent estimates.
- :class:`Worker`: a thread with a bounded queue; ``submit`` never blocks (a full queue drops
  the job, counted); results wait in an outbox the service's worker empties.
- :func:`augmented`: the structure with an advisory's effects built into its model (adoption).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shm import physics
from shm.cmcm import prepare
from shm.diagnosis_report import Diagnosis, Effect
from shm.errors import ShmError
from shm.estimates import ModalEstimate
from shm.misfit import fit
from shm.modal import model_modes
from shm.model import FAMILIES, Model
from shm.monitor.stages import Monitored
from shm.noise import combine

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
    ratio: float
    seconds: float
    error: str | None = None
    inline: bool = False


def run_check(job: CheckJob) -> CheckResult:
    start = time.perf_counter()
    try:
        p, ratio = job.check.run(job.estimate)
        error = None
    except Exception as exc:  # a check that cannot run says nothing: within noise
        p, ratio, error = 1.0, float("nan"), f"{type(exc).__name__}: {exc}"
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
    from shm.diagnose import diagnose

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
    from shm.cmcm import Measurement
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


class Results:
    """Where a worker's finished results wait for the service's worker thread (``take``)."""

    _done: deque

    def take(self) -> list[Any]:
        out = []
        while self._done:
            out.append(self._done.popleft())
        return out


class Worker(Results):
    """One thread working through a bounded queue of jobs; results wait in ``take()``."""

    def __init__(self, name: str, handler: Callable[[Any], Any], size: int):
        self.name, self.handler = name, handler
        self._jobs: queue.Queue = queue.Queue(maxsize=size)
        self._done: deque = deque()
        self._stop = threading.Event()
        self.submitted = self.dropped = self.finished = 0
        self.running = False
        self.on_result: Callable[[], None] = lambda: None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, job: Any) -> bool:
        """Queue ``job``; False (and counted as dropped) when the queue is full or closed."""
        if self._stop.is_set():
            self.dropped += 1
            return False
        try:
            self._jobs.put_nowait(job)
        except queue.Full:
            self.dropped += 1
            return False
        self.submitted += 1
        return True

    @property
    def waiting(self) -> int:
        return self._jobs.qsize()

    @property
    def idle(self) -> bool:
        """Every accepted job finished and its result taken."""
        return self.finished >= self.submitted and not self._done

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                job = self._jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            self.running = True
            try:
                self._done.append(self.handler(job))
            except Exception:
                log.exception("%s: job failed", self.name)
            finally:
                self.running = False
                self.finished += 1
            self.on_result()

    def close(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def counters(self) -> dict[str, int]:
        return {"submitted": self.submitted, "dropped": self.dropped,
                "finished": self.finished, "waiting": self.waiting}


class IdleWorker(Results):
    """Jobs computed on the service's worker thread when no estimate is waiting
    (:meth:`run_idle`), or at once (:meth:`run_now`): routine misfit checks never compete
    with the updates for the interpreter, and never delay a queued estimate."""

    def __init__(self, name: str, handler: Callable[[Any], Any], size: int,
                 max_wait: float = 0.1):
        self.name, self.handler, self.size, self.max_wait = name, handler, size, max_wait
        self._jobs: deque = deque()  # (job, time.monotonic() when submitted)
        self._done: deque = deque()
        self.submitted = self.dropped = self.finished = 0
        self.on_result: Callable[[], None] = lambda: None

    def submit(self, job: Any) -> bool:
        if len(self._jobs) >= self.size:
            self.dropped += 1
            return False
        self._jobs.append((job, time.monotonic()))
        self.submitted += 1
        return True

    def run_now(self, job: Any) -> bool:
        self.submitted += 1
        self._compute(job)
        return True

    def run_idle(self, busy: bool = False) -> bool:
        """Compute the oldest waiting job (True when one ran) — when nothing else waits, or,
        ``busy``, once it has waited ``max_wait`` seconds (so a steady stream cannot starve
        the checks: they then take at most one slot per ``max_wait``)."""
        if not self._jobs or (busy and time.monotonic() - self._jobs[0][1] < self.max_wait):
            return False
        self._compute(self._jobs.popleft()[0])
        return True

    def _compute(self, job: Any) -> None:
        try:
            self._done.append(self.handler(job))
        except Exception:
            log.exception("%s: job failed", self.name)
        finally:
            self.finished += 1

    @property
    def waiting(self) -> int:
        return len(self._jobs)

    @property
    def idle(self) -> bool:
        return not self._jobs and not self._done

    def close(self, timeout: float = 0.0) -> None:
        self._jobs.clear()

    def counters(self) -> dict[str, int]:
        return {"submitted": self.submitted, "dropped": self.dropped,
                "finished": self.finished, "waiting": self.waiting}


class InlineWorker:
    """The :class:`Worker` interface, computing at ``submit`` (a pipeline without threads)."""

    def __init__(self, name: str, handler: Callable[[Any], Any]):
        self.name, self.handler = name, handler
        self._done: list[Any] = []
        self.submitted = self.finished = 0
        self.on_result: Callable[[], None] = lambda: None

    def submit(self, job: Any) -> bool:
        self.submitted += 1
        self._done.append(self.handler(job))
        self.finished += 1
        return True

    def take(self) -> list[Any]:
        out, self._done = self._done, []
        return out

    def run_now(self, job: Any) -> bool:
        return self.submit(job)

    def run_idle(self, busy: bool = False) -> bool:
        return False  # nothing ever waits: every job ran at submit

    @property
    def idle(self) -> bool:
        return not self._done

    def close(self, timeout: float = 0.0) -> None:
        pass

    def counters(self) -> dict[str, int]:
        return {"submitted": self.submitted, "finished": self.finished}


def start_workers(advised: Sequence[Any]) -> tuple[IdleWorker, Any] | None:
    """The checks (on the service's worker thread when it is idle) and the diagnosis worker
    (a child process unless configured not to) for structures with these advisory settings
    (None when none has advisories on)."""
    from shm.monitor.offload import ProcessWorker

    advised = [a for a in advised if a.enabled]
    if not advised:
        return None
    size = max(a.queue for a in advised)
    diagnoses = ProcessWorker("shm-diagnosis", "shm.monitor.checks:run_diagnosis", size,
                              failed_diagnosis) if any(a.process for a in advised) \
        else Worker("shm-diagnosis", run_diagnosis, size)
    return IdleWorker("shm-checks", run_check, 64), diagnoses


# ----------------------------------------------------------------------------- adoption

ADOPTABLE = tuple(e for e in physics.EFFECTS if e != "temperature-stiffness")


def augmented_model(model: Model, effects: Sequence[Effect | dict]) -> Model:
    """``model`` with the named effects built in at their values, each stiffness or damping
    effect also as a parameter of its own — its relative change, named like the diagnosis's
    candidate (``adopted:support-spring:n0.rz``) — which the service's update then estimates
    beside the elements' α and γ (masses stay fixed, as the update leaves them)."""
    from shm.monitor.truth import Hidden, truth_model
    from shm.scenarios import Concealed, _candidate

    hidden = []
    for e in effects:
        d = e.to_dict() if isinstance(e, Effect) else dict(e)
        if d["effect"] not in ADOPTABLE:
            continue
        hidden.append(Hidden(0.0, d["effect"], d["location"], float(d["value"]), d.get("dof"),
                             d.get("element"), d.get("to")))
    out = truth_model(model, tuple(hidden))
    for h in hidden:
        c = _candidate(model, Concealed(h.effect, h.location, h.value, h.dof, h.element, h.to))
        if c.family in ("stiffness", "damping"):
            out = physics.with_parameter(out, c.family, f"adopted:{c.name}",
                                         _relative(out, c, h.value))
    return out


def _relative(model: Model, c: physics.Candidate, value: float) -> list:
    """The effect's term at ``value`` as the blocks of a relative parameter."""
    from shm import elements as el

    if c.release is None:
        return [physics.Block(b.dofs, b.mats * value, b.group, b.weight, b.size)
                for b in c.blocks]
    r = model.dof_position[physics.released_dof(c.release, c.element)]
    if c.release.to_ground:
        return [physics._unit_block([r], [[value]])]
    at = model.dof_position[f"{c.release.node}.{c.release.dof}"]
    return [physics._unit_block([at, r], value * el.two_node_spring(np.ones(1))[0])]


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
