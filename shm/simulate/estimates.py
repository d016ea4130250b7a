"""Simulated identification: ``shm.modal/1`` estimates of a truth model that changes over time.

The truth is the structure's model with every element's damping coefficient at ``healthy_gamma``
and scripted damage steps (an element's α and γ from a given day on), optionally with physics the
model leaves out switched on from a given day (``hidden``, e.g. a clamp's finite rotational
stiffness) and every element's stiffness following a seasonal temperature series
(``temperature``, reported in ``environment.temperature_c``); see :mod:`shm.simulate.truth`.
With ``source='modes'`` each estimate is the truth's complex modes with noise on frequencies,
damping ratios and shapes (stated as ``std_frequency_hz``, ``std_damping_ratio``, ``std_shape``),
optionally on a subset of DOFs, with modes missing or spurious ones added at random; with
``source='recordings'`` it is identified by SSI-COV from simulated ambient records of the truth
(:func:`shm.simulate.identified.identified_estimate`, seconds each). Malformed messages of every
kind the service must reject come when asked. Simulated time runs at ``interval`` per estimate, as
fast as the publisher sends.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta

import numpy as np

from shm.engine.modal import Modes
from shm.engine.model import load_model
from shm.errors import ShmError
from shm.estimates import ModalEstimate, eigenvalue_from, make_estimate
from shm.simulate.truth import Hidden, Temperature, Truth
from shm.site.intake import PUBLISHER_CACHE, estimate_publisher, wait_for_subscriber

SOURCES = ("modes", "recordings")

log = logging.getLogger(__name__)
BAD_KINDS = ("not-json", "not-utf8", "wrong-schema", "missing-field", "non-finite",
             "oversized", "unknown-structure", "unknown-dof", "inconsistent-shape",
             "structure-mismatch", "bad-eigenvalue", "bad-time")


@dataclass(frozen=True)
class Damage:
    """From ``day`` on, ``element`` has stiffness correction ``alpha`` and damping ``gamma``."""

    day: float
    element: str
    alpha: float
    gamma: float | None = None  # None: unchanged


@dataclass(frozen=True)
class NoiseLevels:
    frequency: float = 5e-4  # relative σ of frequencies
    damping: float = 0.02  # relative σ of damping ratios
    shape: float = 2e-3  # relative σ (complex) of every shape entry


def add_noise(frequency_hz: np.ndarray, damping_ratio: np.ndarray, shapes: np.ndarray,
              noise: NoiseLevels, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured f, ζ and shapes: each × (1 + σ·n), a shape entry × (1 + σ(n₁ + i n₂)/√2)."""
    f = np.asarray(frequency_hz) * (1 + noise.frequency * rng.standard_normal(len(frequency_hz)))
    z = np.asarray(damping_ratio) * (1 + noise.damping * rng.standard_normal(len(damping_ratio)))
    shapes = np.asarray(shapes)
    shapes = shapes * (1 + noise.shape / math.sqrt(2) * (rng.standard_normal(shapes.shape)
                                                       + 1j * rng.standard_normal(shapes.shape)))
    return f, np.clip(z, 0.0, 0.99), shapes


def stated_estimate(structure: str, dofs, frequency_hz: np.ndarray, damping_ratio: np.ndarray,
                    shapes: np.ndarray, noise: NoiseLevels, **kw) -> ModalEstimate:
    """An estimate of these modes stating ``noise`` (std_frequency_hz, std_damping_ratio,
    std_shape) as an identification that knows its errors would."""
    lam = [eigenvalue_from(a, b) for a, b in zip(frequency_hz, damping_ratio, strict=True)]
    est = make_estimate(structure, dofs, lam, shapes,
                        std_frequency_hz=noise.frequency * np.asarray(frequency_hz),
                        std_damping_ratio=noise.damping * np.asarray(damping_ratio), **kw)
    return replace(est, extra={"std_shape": noise.shape})


@dataclass(frozen=True)
class Scenario:
    structure: str = "paper-beam"
    model: str = "paper-beam"
    family: str | None = "bending"
    modes: int = 4
    start: datetime = datetime(2020, 1, 1, tzinfo=UTC)  # a replayed history, in the past
    interval: timedelta = timedelta(hours=2)
    count: int = 1000
    healthy_gamma: float = 0.002
    damage: tuple[Damage, ...] = ()
    noise: NoiseLevels = field(default_factory=NoiseLevels)
    dofs: tuple[str, ...] | None = None  # None: every model DOF
    p_missing: float = 0.0  # per mode
    p_spurious: float = 0.0  # per estimate
    bad_every: int = 0  # a malformed message after every n-th estimate (0: none)
    oversized_bytes: int = 1_100_000
    seed: int = 0
    first_sequence: int = 0
    hidden: tuple[Hidden, ...] = ()  # physics the model leaves out, each from its day on
    temperature: Temperature | None = None  # None: no temperature channel, no dependence
    source: str = "modes"  # modes (perturbed exact modes) | recordings (identified, slow)
    record_seconds: float = 120.0  # recordings: length of each ambient record
    record_noise: float = 2.0  # recordings: sensor noise, % of each channel's RMS

    def with_(self, **changes) -> Scenario:
        return replace(self, **changes)


def beam_damage(element: str = "e4", start_day: float = 42.0, step_days: float = 28.0
                ) -> tuple[Damage, ...]:
    """e4 losing 5 %, 10 %, then 25 % of its stiffness four weeks apart, gaining damping."""
    return (Damage(start_day, element, -0.05, 0.02),
            Damage(start_day + step_days, element, -0.10, 0.05),
            Damage(start_day + 2 * step_days, element, -0.25, 0.2))


def parse_damage(text: str) -> Damage:
    """'DAY:ELEMENT:ALPHA[:GAMMA]', e.g. '42:e4:-0.05:0.2'."""
    parts = text.split(":")
    try:
        if len(parts) not in (3, 4):
            raise ValueError
        return Damage(float(parts[0]), parts[1], float(parts[2]),
                      float(parts[3]) if len(parts) == 4 else None)
    except ValueError:
        from shm.errors import ShmError
        raise ShmError(f"{text!r} is not DAY:ELEMENT:ALPHA[:GAMMA]", "--damage") from None


class Simulator:
    """Generates the messages of a scenario (pure: no I/O)."""

    def __init__(self, scenario: Scenario):
        if scenario.source not in SOURCES:
            raise ShmError(f"must be one of {', '.join(SOURCES)}, got {scenario.source!r}",
                           "--source")
        self.s = scenario
        self.model = load_model(scenario.model)
        self.rng = np.random.default_rng(scenario.seed)
        self._truth = Truth(self.model, scenario.modes, scenario.family)
        self._temperatures: dict[int, float] = {}
        self._t_rng = np.random.default_rng([scenario.seed, 7])  # its own: other draws unchanged
        self.dofs = tuple(scenario.dofs) if scenario.dofs else self.model.dofs
        self.dof_index = self.model.dof_indices(self.dofs, "--dofs")
        self.unidentified = 0  # recordings in which identification found no mode

    def day(self, k: int) -> float:
        return k * self.s.interval.total_seconds() / 86400.0

    def time(self, k: int) -> datetime:
        return self.s.start + k * self.s.interval

    def truth(self, k: int) -> tuple[dict[str, float], dict[str, float]]:
        """(α, γ) of the truth model at estimate ``k``."""
        alpha: dict[str, float] = {}
        gamma = {e: self.s.healthy_gamma for e in self.model.damping.names}
        for d in sorted(self.s.damage, key=lambda d: d.day):
            if self.day(k) >= d.day:
                alpha[d.element] = d.alpha
                if d.gamma is not None:
                    gamma[d.element] = d.gamma
        return alpha, gamma

    def hidden(self, k: int) -> tuple[Hidden, ...]:
        """The hidden effects in force at estimate ``k``."""
        return tuple(h for h in self.s.hidden if self.day(k) >= h.day)

    def temperature(self, k: int) -> float | None:
        """The temperature at estimate ``k`` (°C; None without a temperature scenario)."""
        if self.s.temperature is None:
            return None
        if k not in self._temperatures:  # drawn in order, so a repeated k gets the same value
            for j in range(len(self._temperatures), k + 1):
                self._temperatures[j] = self.s.temperature.at(self.day(j), self._t_rng)
        return self._temperatures[k]

    def stiffness_factor(self, k: int) -> float:
        t = self.temperature(k)
        return 1.0 if t is None else self.s.temperature.factor(t)

    def truth_modes(self, k: int) -> Modes:
        alpha, gamma = self.truth(k)
        return self._truth.modes(alpha, gamma, self.hidden(k), self.stiffness_factor(k),
                                 self.s.temperature)

    def estimate(self, k: int) -> ModalEstimate | None:
        """The noisy estimate number ``k`` (None: identification found no mode in its record)."""
        if self.s.source == "recordings":
            return self.identified(k)
        modes, noise, rng = self.truth_modes(k), self.s.noise, self.rng
        n = len(modes)
        f, z, shapes = add_noise(modes.frequency_hz, modes.damping_ratio,
                                 modes.shapes[self.dof_index], noise, rng)
        w = 2 * np.pi * f
        lam = -z * w + 1j * w * np.sqrt(1 - z**2)
        keep = [j for j in range(n) if rng.random() >= self.s.p_missing] or [0]
        lam, shapes = lam[keep], shapes[:, keep]
        std_f, std_z = noise.frequency * f[keep], noise.damping * z[keep]
        if rng.random() < self.s.p_spurious:
            fs = rng.uniform(0.5, 1.3) * float(modes.frequency_hz[-1])
            zs = rng.uniform(0.01, 0.05)
            ws = 2 * np.pi * fs
            lam = np.append(lam, -zs * ws + 1j * ws * math.sqrt(1 - zs**2))
            shapes = np.column_stack([shapes, rng.standard_normal(len(self.dofs))
                                      + 0.3j * rng.standard_normal(len(self.dofs))])
            std_f, std_z = np.append(std_f, 0.01 * fs), np.append(std_z, 0.2 * zs)
            order = np.argsort(np.abs(lam))
            lam, shapes, std_f, std_z = lam[order], shapes[:, order], std_f[order], std_z[order]
        est = make_estimate(self.s.structure, self.dofs, lam, shapes, time=self.time(k),
                            sequence=self.s.first_sequence + k, environment=self._environment(k),
                            std_frequency_hz=std_f, std_damping_ratio=std_z)
        return replace(est, extra={"std_shape": noise.shape})

    def _environment(self, k: int) -> dict[str, float]:
        t = self.temperature(k)
        return {} if t is None else {"temperature_c": round(t, 3)}

    def identified(self, k: int) -> ModalEstimate | None:
        """Estimate ``k`` identified from a simulated ambient record of the truth."""
        from shm.simulate.identified import RecordingSettings, identified_estimate

        alpha, gamma = self.truth(k)
        f = self.stiffness_factor(k)
        truth = self._truth.model_for(self.hidden(k))
        alpha = {e: (1 + alpha.get(e, 0.0)) * f - 1 for e in truth.stiffness.names}
        settings = RecordingSettings(duration_s=self.s.record_seconds,
                                     noise_percent=self.s.record_noise, modes=self.s.modes,
                                     family=self.s.family)
        try:
            est = identified_estimate(truth, self.dofs, self.s.structure, alpha=alpha,
                                      gamma=gamma, time=self.time(k),
                                      sequence=self.s.first_sequence + k,
                                      seed=self.s.seed * 100_003 + k, settings=settings)
        except ShmError as exc:
            self.unidentified += 1
            log.warning("estimate %d: %s", k, exc)
            return None
        return replace(est, environment=self._environment(k))

    def messages(self) -> Iterator[tuple[str, bytes, str]]:
        """(structure key chunk, payload, kind) — kind 'estimate', 'unidentified' (no
        payload: identification found no mode) or one of BAD_KINDS."""
        bad = 0
        for k in range(self.s.count):
            est = self.estimate(k)
            if est is None:
                yield self.s.structure, b"", "unidentified"
                continue
            yield self.s.structure, est.to_json().encode(), "estimate"
            if self.s.bad_every and (k + 1) % self.s.bad_every == 0:
                kind = BAD_KINDS[bad % len(BAD_KINDS)]
                bad += 1
                yield (*self.malformed(kind, k), kind)

    def malformed(self, kind: str, k: int = 0) -> tuple[str, bytes]:
        """A message of ``kind`` (one of BAD_KINDS) derived from estimate ``k``."""
        est = self.estimate(k)
        if est is None:  # an unidentified record: derive the bad message from the exact modes
            est = Simulator(self.s.with_(source="modes")).estimate(k)
        good = est.to_dict()
        good["sequence"] = 10**9 + k  # never collides with a real estimate
        name = self.s.structure
        if kind == "not-json":
            return name, b'{"schema": "shm.modal/1", "structure": '
        if kind == "not-utf8":
            return name, b"\xff\xfe" + json.dumps(good).encode()
        if kind == "wrong-schema":
            good["schema"] = "shm.modal/0"
        elif kind == "missing-field":
            del good["modes"]
        elif kind == "non-finite":
            text = json.dumps(good)
            head, _, tail = text.partition('"eigenvalue": [')
            return name, (head + '"eigenvalue": [NaN, ' + tail.split(",", 1)[1]).encode()
        elif kind == "oversized":
            good["padding"] = "x" * self.s.oversized_bytes
        elif kind == "unknown-structure":
            good["structure"] = "no-such-structure"
            return "no-such-structure", json.dumps(good).encode()
        elif kind == "unknown-dof":
            good["dofs"] = ["n99.uy"] + list(good["dofs"][1:])
        elif kind == "inconsistent-shape":
            good["modes"][0]["shape"] = good["modes"][0]["shape"][:-1]
        elif kind == "structure-mismatch":
            good["structure"] = name + "-other"
        elif kind == "bad-eigenvalue":
            good["modes"][0]["eigenvalue"] = [-1.0, -5.0]
        elif kind == "bad-time":
            good["time"] = "yesterday"
        else:
            raise ValueError(f"unknown kind {kind!r}")
        return name, json.dumps(good).encode()


def publish(session, scenario: Scenario, prefix: str = "shm", rate: float = 200.0,
            stop=None, on_sent=None, wait: float = 5.0, cache: int = PUBLISHER_CACHE,
            linger: float = 0.0) -> dict[str, int]:
    """Publish a scenario's messages on ``<prefix>/<structure>/modal`` at ``rate`` per second
    (0: as fast as possible), after waiting up to ``wait`` s for a subscriber;
    ``on_sent(k, kind, t)`` after each. With ``cache`` > 0 the publisher keeps that many
    estimates for the service to recover after an outage (:mod:`shm.site.intake`), for at
    least ``linger`` s after the last one. Returns counts by kind."""
    sim = Simulator(scenario)
    key = f"{prefix}/{scenario.structure}/modal"
    if wait > 0 and not wait_for_subscriber(session, key, wait):
        log.warning("nobody subscribes to %s after %.0f s; publishing anyway", key, wait)
    pubs: dict[str, object] = {scenario.structure: estimate_publisher(session, key, cache)}
    counts: dict[str, int] = {}
    t0 = time.perf_counter()
    try:
        for k, (name, payload, kind) in enumerate(sim.messages()):
            if stop is not None and stop.is_set():
                break
            if name not in pubs:
                pubs[name] = estimate_publisher(session, f"{prefix}/{name}/modal", 0)
            if rate > 0:
                delay = t0 + k / rate - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            if payload:
                pubs[name].put(payload)
            counts[kind] = counts.get(kind, 0) + 1
            if on_sent is not None:
                on_sent(k, kind, time.perf_counter())
        if linger > 0:  # the cache stays until the publisher is undeclared
            (stop.wait if stop is not None else time.sleep)(linger)
    finally:
        for p in pubs.values():
            p.undeclare()
    return counts


def describe(scenario: Scenario) -> list[str]:
    """One line per scripted damage step and hidden effect, with its simulated date, and the
    temperature scenario."""
    def date(day: float) -> str:
        return f"day {day:g} ({(scenario.start + timedelta(days=day)):%Y-%m-%d})"

    steps = [(d.day, f"{date(d.day)}: {d.element} α={d.alpha:+.2f}"
              + ("" if d.gamma is None else f" γ={d.gamma:g}")) for d in scenario.damage]
    steps += [(h.day, f"{date(h.day)}: hidden {h.text()}") for h in scenario.hidden]
    lines = [text for _, text in sorted(steps, key=lambda s: s[0])]
    t = scenario.temperature
    if t is not None:
        lines.append(f"temperature {t.mean:g} ± {t.seasonal:g} °C (period {t.period_days:g} d) "
                     f"± {t.daily:g} °C daily; stiffness {t.kappa * 100:+.3g} %/°C around "
                     f"{t.t_ref:g} °C")
    return lines


def first_index_after(scenario: Scenario, day: float) -> int:
    """Index of the first estimate on or after ``day``."""
    per_day = 86400.0 / scenario.interval.total_seconds()
    return math.ceil(day * per_day - 1e-9)


TRANSLATIONS = "ux,uy"  # what accelerometers measure: the default of the demo and simulator


def subset_dofs(model_dofs: Sequence[str], spec: str) -> tuple[str, ...]:
    """'uy' → every '<node>.uy'; 'n2.uy,n4.uy' → those; 'all' → all."""
    if spec == "all":
        return tuple(model_dofs)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if all("." not in n for n in names):
        return tuple(d for d in model_dofs if d.rsplit(".", 1)[1] in names)
    return tuple(names)
