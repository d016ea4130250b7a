"""Modal estimates in the one JSON format every part of ``shm`` shares (``shm.modal/1``).

An estimate is what an identification system measured on a structure at one time: complex
eigenvalues and complex mode shapes on a set of named DOFs (``<node>.<dof>``)::

    {"schema": "shm.modal/1", "structure": "paper-beam", "time": "2026-12-12T13:00:00Z",
     "sequence": 17, "dofs": ["n1.uy", ...],
     "modes": [{"eigenvalue": [re, im], "shape": [[re, im], ...],
                "std_frequency_hz": 0.01, "std_damping_ratio": 0.002, "mpc": 0.98}],
     "environment": {"temperature_c": 7.5}}

A mode gives either ``eigenvalue`` (continuous-time λ, Im λ > 0, Re λ ≤ 0) or ``frequency_hz`` and
``damping_ratio``; with ω = 2π·frequency_hz the natural frequency, λ = −ζω + iω√(1−ζ²) (Eq. 4).
Extra fields are kept and ignored. Every violation raises one :class:`ShmError` naming the field.
"""

from __future__ import annotations

import gc
import json
import math
import re
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from itertools import chain, compress, count
from operator import ne
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from shm.errors import ShmError

SCHEMA = "shm.modal/1"
MAX_BYTES = 4_000_000
MAX_DOFS = 100_000
MAX_MODES = 1_000
MAX_CHANNELS = 1_000  # environment channels (temperature, humidity, ...)
MAX_SEQUENCE = 2**63 - 1  # what a store's integer holds
MAX_MAGNITUDE = 1e30  # no eigenvalue (rad/s) or shape entry of a structure comes near this
YEARS = (1970, 2200)  # a measurement's plausible year
# a DOF name; use fullmatch (``$`` alone also matches before a final newline)
DOF_PATTERN = re.compile(r"^[A-Za-z0-9_\-]+\.[A-Za-z][A-Za-z0-9_]*$")
# DOF names, each followed by a newline: one match checks a whole list (none holds a newline)
DOF_LINES = re.compile(r"(?:[A-Za-z0-9_\-]+\.[A-Za-z][A-Za-z0-9_]*\n)*")
NUMBER_TYPES = frozenset({int, float})  # what JSON numbers decode to (bool is not one)
SLOW_CHECK_EVERY = 4096  # entries between budget checks where entries are checked one by one


class OverBudget(ShmError):
    """Decoding and validating one message took longer than its :class:`Budget`."""


@dataclass
class Budget:
    """The time one message may take to decode and validate, checked between stages.

    Every stage is linear in the message's size, so a message overruns by at most one stage;
    a message that is slow to check for a reason nobody foresaw is refused (``OverBudget``)
    instead of holding the worker every other message waits behind. ``seconds=None``: none.
    """

    seconds: float | None
    clock: Callable[[], float] = perf_counter
    start: float = field(init=False)

    def __post_init__(self) -> None:
        self.start = self.clock()

    def check(self, source: str, stage: str) -> None:
        """Raise :class:`OverBudget` naming ``stage`` once the budget is spent."""
        if self.seconds is None:
            return
        spent = self.clock() - self.start
        if spent > self.seconds:
            raise OverBudget(f"took {spent * 1e3:.0f} ms to decode and validate (at {stage}), "
                             f"more than the budget of {self.seconds * 1e3:g} ms "
                             "(max_decode_seconds)", source)


NO_BUDGET = Budget(None)


@dataclass(frozen=True)
class MeasuredMode:
    """One measured complex mode: eigenvalue λ (Im λ > 0) and shape on the estimate's DOFs."""

    eigenvalue: complex
    shape: np.ndarray
    std_frequency_hz: float | None = None
    std_damping_ratio: float | None = None
    mpc: float | None = None

    @property
    def frequency_hz(self) -> float:
        """Natural frequency |λ|/2π."""
        return abs(self.eigenvalue) / (2 * math.pi)

    @property
    def damping_ratio(self) -> float:
        """ζ = −Re λ / |λ|."""
        return -self.eigenvalue.real / abs(self.eigenvalue)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "eigenvalue": [self.eigenvalue.real, self.eigenvalue.imag],
            "shape": [[float(z.real), float(z.imag)] for z in self.shape],
        }
        for name in ("std_frequency_hz", "std_damping_ratio", "mpc"):
            value = getattr(self, name)
            if value is not None:
                out[name] = float(value)
        return out


@dataclass(frozen=True)
class ModalEstimate:
    """One ``shm.modal/1`` message: what was measured on ``structure`` at ``time``."""

    structure: str
    time: datetime
    dofs: tuple[str, ...]
    modes: tuple[MeasuredMode, ...]
    sequence: int | None = None
    environment: Mapping[str, float] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.array([m.eigenvalue for m in self.modes], dtype=complex)

    @property
    def shapes(self) -> np.ndarray:
        """Shapes as columns: (number of DOFs, number of modes), complex."""
        return np.column_stack([m.shape for m in self.modes])

    @property
    def std_shape(self) -> np.ndarray | None:
        """The stated relative std of every shape entry (DOFs × modes), or None."""
        value = self.extra.get("std_shape")
        if value is None:
            return None
        shape = (len(self.dofs), len(self.modes))
        if isinstance(value, Sequence) and not isinstance(value, str):
            rows = [np.broadcast_to(np.asarray(v, float), (shape[0],)) for v in value]
            return np.column_stack(rows)
        return np.full(shape, float(value))

    def select(self, indices: Sequence[int]) -> ModalEstimate:
        """The estimate of modes ``indices`` only, their stated shape std with them."""
        extra = dict(self.extra)
        value = extra.get("std_shape")
        if isinstance(value, Sequence) and not isinstance(value, str):
            extra["std_shape"] = [value[i] for i in indices]
        return replace(self, modes=tuple(self.modes[i] for i in indices), extra=extra)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "schema": SCHEMA,
            "structure": self.structure,
            "time": format_time(self.time),
        }
        if self.sequence is not None:
            out["sequence"] = self.sequence
        out["dofs"] = list(self.dofs)
        out["modes"] = [m.to_dict() for m in self.modes]
        if self.environment:
            out["environment"] = dict(self.environment)
        out.update({k: v for k, v in self.extra.items() if k not in out})
        return out

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)


def format_time(t: datetime) -> str:
    """RFC 3339 in UTC with a ``Z`` suffix (microseconds kept only when present)."""
    t = t.astimezone(UTC)
    spec = "seconds" if t.microsecond == 0 else "microseconds"
    return t.replace(tzinfo=None).isoformat(timespec=spec) + "Z"


def parse_time(text: Any, source: str, name: str = "time") -> datetime:
    """Parse an RFC 3339 timestamp with an explicit offset (``Z`` or ``±hh:mm``)."""
    if not isinstance(text, str):
        raise ShmError("must be an RFC 3339 string such as 2026-12-12T13:00:00Z", source, name)
    try:
        t = datetime.fromisoformat(text.replace("z", "Z"))
    except ValueError:
        raise ShmError(f"{text!r} is not an RFC 3339 time", source, name) from None
    if t.tzinfo is None:
        raise ShmError(f"{text!r} has no UTC offset (add Z or +hh:mm)", source, name)
    if not YEARS[0] <= t.year <= YEARS[1]:
        raise ShmError(f"{text!r} is not a plausible time of a measurement (years "
                       f"{YEARS[0]}–{YEARS[1]})", source, name)
    return t.astimezone(UTC)


def eigenvalue_from(frequency_hz: float, damping_ratio: float) -> complex:
    """λ = −ζω + iω√(1−ζ²), ω = 2π f (paper Eq. 4)."""
    omega = 2 * math.pi * frequency_hz
    return complex(-damping_ratio * omega, omega * math.sqrt(1 - damping_ratio**2))


def _finite(value: Any, source: str, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ShmError(f"must be a number, got {type(value).__name__}", source, name)
    try:
        value = float(value)
    except OverflowError:  # an integer of hundreds of digits
        raise ShmError("is out of range", source, name) from None
    if not math.isfinite(value):
        raise ShmError("must be finite", source, name)
    return value


def _optional_nonnegative(obj: Mapping, key: str, source: str, where: str) -> float | None:
    if obj.get(key) is None:
        return None
    value = _finite(obj[key], source, f"{where}.{key}")
    if value < 0:
        raise ShmError("must be ≥ 0", source, f"{where}.{key}")
    return value


def _complex_pair(value: Any, source: str, name: str) -> complex:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ShmError("must be a pair [re, im]", source, name)
    return complex(_finite(value[0], source, name), _finite(value[1], source, name))


def _fast_shape(shape_obj: Sequence) -> np.ndarray | None:
    """The shape as complex numbers when every entry is a pair of finite JSON numbers (None
    otherwise), in C: one array conversion and one pass over the entries' types (numpy alone
    would read a bool, or a string such as "0.5", as a number)."""
    try:
        with np.errstate(all="ignore"):
            pairs = np.array(shape_obj, dtype=float)
    except (TypeError, ValueError, OverflowError):  # not pairs, not numbers, a huge integer
        return None
    if pairs.shape != (len(shape_obj), 2) or not np.isfinite(pairs).all():
        return None
    if not set(map(type, chain.from_iterable(shape_obj))) <= NUMBER_TYPES:
        return None
    return pairs[:, 0] + 1j * pairs[:, 1]


def _fast_shapes(modes: Sequence, n_dofs: int) -> np.ndarray | None:
    """Every mode's shape at once (modes × DOFs, complex) when each mode's ``shape`` is a list
    of ``n_dofs`` pairs of finite JSON numbers; None otherwise (each mode is then checked on its
    own, and what is wrong named). One conversion for all: numpy's fixed cost per call is
    much of a small estimate's."""
    try:
        shapes = [m["shape"] for m in modes]
    except (TypeError, KeyError, IndexError):  # a mode not an object, or without a shape
        return None
    if not all(type(v) is list and len(v) == n_dofs for v in shapes):
        return None
    try:
        with np.errstate(all="ignore"):
            pairs = np.array(shapes, dtype=float)
    except (TypeError, ValueError, OverflowError):  # not pairs, not numbers, a huge integer
        return None
    if pairs.shape != (len(shapes), n_dofs, 2) or not np.isfinite(pairs).all():
        return None
    if not set(map(type, chain.from_iterable(chain.from_iterable(shapes)))) <= NUMBER_TYPES:
        return None
    return pairs[..., 0] + 1j * pairs[..., 1]


def _first_odd_pair(shape_obj: Sequence) -> int | None:
    """The index of the first entry that is not a list of two JSON numbers (None: none), with
    the cheapest test per entry (no number converted)."""
    for k, v in enumerate(shape_obj):
        if type(v) is not list or len(v) != 2 or type(v[0]) not in NUMBER_TYPES \
                or type(v[1]) not in NUMBER_TYPES:
            return k
    return None


def _slow_shape(shape_obj: Sequence, source: str, where: str, budget: Budget) -> np.ndarray:
    """The shape entry by entry, naming a bad one (the budget checked as it goes).

    The first entry of the wrong form (not a list of two numbers) is looked for first, cheaply,
    and named when it is bad (a Python caller's tuple is not); else every entry is converted
    and the first bad one named — a number too large or not finite.
    """
    k = _first_odd_pair(shape_obj)
    if k is not None:
        _complex_pair(shape_obj[k], source, f"{where}.shape[{k}]")
    budget.check(source, f"{where}.shape")
    out = np.empty(len(shape_obj), complex)
    for k, v in enumerate(shape_obj):
        if k % SLOW_CHECK_EVERY == 0:
            budget.check(source, f"{where}.shape[{k}]")
        out[k] = _complex_pair(v, source, f"{where}.shape[{k}]")
    return out


def _shape(shape_obj: Any, n_dofs: int, source: str, where: str, budget: Budget
           ) -> np.ndarray:
    """One mode's shape: ``n_dofs`` pairs [re, im] of finite numbers."""
    if not isinstance(shape_obj, Sequence) or isinstance(shape_obj, str):
        raise ShmError("missing or not a list of [re, im] pairs", source, f"{where}.shape")
    if len(shape_obj) != n_dofs:
        raise ShmError(f"has {len(shape_obj)} entries but 'dofs' has {n_dofs}", source,
                       f"{where}.shape")
    shape = _fast_shape(shape_obj)
    if shape is None:  # something is wrong: find it, entry by entry, and name it
        shape = _slow_shape(shape_obj, source, where, budget)
    return shape


def _eigenvalue(value: Any, source: str, name: str) -> complex:
    """λ of a mode of a passive structure: Im λ > 0 (one of its conjugate pair) and Re λ ≤ 0.

    Re λ > 0 is a response growing without bound (ζ < 0): an identification artefact, never
    a structure's mode — refused like ``damping_ratio < 0``.
    """
    lam = _complex_pair(value, source, name)
    if lam.imag <= 0:
        raise ShmError(f"imaginary part must be > 0, got {lam.imag:g}", source, name)
    if lam.real > 0:
        raise ShmError(f"real part {lam.real:+.3g} > 0 means negative damping "
                       f"(ζ = {-lam.real / abs(lam):.3g}), not a mode of a structure", source,
                       name)
    return lam


def _parse_mode(obj: Any, n_dofs: int, source: str, where: str,
                budget: Budget = NO_BUDGET, shape: np.ndarray | None = None) -> MeasuredMode:
    """One mode; ``shape``: its shape already converted and checked (:func:`_fast_shapes`)."""
    if not isinstance(obj, Mapping):
        raise ShmError("must be an object", source, where)
    if "eigenvalue" in obj:
        lam = _eigenvalue(obj["eigenvalue"], source, f"{where}.eigenvalue")
    elif "frequency_hz" in obj and "damping_ratio" in obj:
        f = _finite(obj["frequency_hz"], source, f"{where}.frequency_hz")
        zeta = _finite(obj["damping_ratio"], source, f"{where}.damping_ratio")
        if f <= 0:
            raise ShmError(f"must be > 0, got {f:g}", source, f"{where}.frequency_hz")
        if not 0 <= zeta < 1:
            raise ShmError(f"must be in [0, 1), got {zeta:g}", source, f"{where}.damping_ratio")
        lam = eigenvalue_from(f, zeta)
    else:
        raise ShmError("needs 'eigenvalue' or both 'frequency_hz' and 'damping_ratio'",
                       source, where)
    if abs(lam) > MAX_MAGNITUDE:
        raise ShmError(f"|λ| = {abs(lam):.3g} rad/s is out of range (> {MAX_MAGNITUDE:g})",
                       source, where)
    if shape is None:
        shape = _shape(obj.get("shape"), n_dofs, source, where, budget)
    if not shape.any():
        raise ShmError("is all zeros", source, f"{where}.shape")
    if np.abs(shape).max() > MAX_MAGNITUDE:
        k = int(np.argmax(np.abs(shape)))
        raise ShmError(f"|entry| = {abs(shape[k]):.3g} is out of range (> {MAX_MAGNITUDE:g})",
                       source, f"{where}.shape[{k}]")
    mpc = _optional_nonnegative(obj, "mpc", source, where)
    if mpc is not None and mpc > 1 + 1e-9:
        raise ShmError(f"must be in [0, 1], got {mpc:g}", source, f"{where}.mpc")
    return MeasuredMode(
        eigenvalue=lam,
        shape=shape,
        std_frequency_hz=_optional_nonnegative(obj, "std_frequency_hz", source, where),
        std_damping_ratio=_optional_nonnegative(obj, "std_damping_ratio", source, where),
        mpc=mpc,
    )


KNOWN_FIELDS = {"schema", "structure", "time", "sequence", "dofs", "modes", "environment"}


def _first_bad_dof(dofs: Sequence) -> int | None:
    """The index of the first entry that is not a DOF name ``<node>.<dof>`` (None: none).

    One regular-expression match over the names joined by newlines, whose end tells which name
    stopped it; one name at a time only when a name holds a newline itself.
    """
    if set(map(type, dofs)) <= {str}:
        text = "\n".join(dofs) + "\n"
        if text.count("\n") == len(dofs):  # no name holds a newline: line k is name k
            end = DOF_LINES.match(text).end()
            return None if end == len(text) else text.count("\n", 0, end)
    return next((k for k, name in enumerate(dofs)
                 if not isinstance(name, str) or not DOF_PATTERN.fullmatch(name)), None)


def _check_dofs(dofs: Sequence, source: str) -> None:
    """Every entry a DOF name, none twice — in time linear in their number, in C: one match,
    one dict and one comparison (counting each name's occurrences, as this once did, is
    quadratic: a minute and a half for 85,000 names)."""
    k = _first_bad_dof(dofs)
    if k is not None:
        raise ShmError(f"{dofs[k]!r} is not a DOF name '<node>.<dof>'", source, f"dofs[{k}]")
    unique = list(dict.fromkeys(dofs))  # each name once, in the order first seen
    if len(unique) == len(dofs):
        return
    # before the first repeat both lists agree; at it, `unique` holds the next new name
    k = next(compress(count(), map(ne, dofs, unique)), len(unique))
    raise ShmError(f"{dofs[k]!r} appears more than once (first as dofs[{dofs.index(dofs[k])}])",
                   source, f"dofs[{k}]")


def estimate_from_dict(obj: Any, source: str = "estimate",
                       budget: Budget = NO_BUDGET) -> ModalEstimate:
    """Validate a decoded JSON object as ``shm.modal/1`` (within ``budget``)."""
    if not isinstance(obj, Mapping):
        raise ShmError("must be a JSON object", source)
    for key in ("schema", "structure", "time", "dofs", "modes"):
        if key not in obj:
            raise ShmError("missing", source, key)
    if obj["schema"] != SCHEMA:
        raise ShmError(f"must be {SCHEMA!r}, got {obj['schema']!r}", source, "schema")
    structure = obj["structure"]
    if not isinstance(structure, str) or not structure.strip():
        raise ShmError("must be a non-empty string", source, "structure")
    time = parse_time(obj["time"], source)
    sequence = obj.get("sequence")
    if sequence is not None and (isinstance(sequence, bool) or not isinstance(sequence, int)
                                 or not 0 <= sequence <= MAX_SEQUENCE):
        raise ShmError("must be an integer from 0 to 2⁶³ − 1", source, "sequence")
    dofs = obj["dofs"]
    if not isinstance(dofs, Sequence) or isinstance(dofs, str) or not dofs:
        raise ShmError("must be a non-empty list of DOF names", source, "dofs")
    if len(dofs) > MAX_DOFS:
        raise ShmError(f"has {len(dofs)} entries, more than {MAX_DOFS}", source, "dofs")
    budget.check(source, "dofs")
    _check_dofs(dofs, source)
    budget.check(source, "modes")
    modes = obj["modes"]
    if not isinstance(modes, Sequence) or isinstance(modes, str) or not modes:
        raise ShmError("must be a non-empty list", source, "modes")
    if len(modes) > MAX_MODES:
        raise ShmError(f"has {len(modes)} modes, more than {MAX_MODES}", source, "modes")
    shapes = _fast_shapes(modes, len(dofs))
    parsed = []
    for k, m in enumerate(modes):
        budget.check(source, f"modes[{k}]")
        parsed.append(_parse_mode(m, len(dofs), source, f"modes[{k}]", budget,
                                  None if shapes is None else shapes[k]))
    if obj.get("std_shape") is not None:
        budget.check(source, "std_shape")
        _check_std_shape(obj["std_shape"], len(parsed), len(dofs), source, budget)
    env = obj.get("environment") or {}
    if not isinstance(env, Mapping):
        raise ShmError("must be an object of numbers", source, "environment")
    if len(env) > MAX_CHANNELS:
        raise ShmError(f"has {len(env)} channels, more than {MAX_CHANNELS}", source,
                       "environment")
    environment = {str(k): _finite(v, source, f"environment.{k}") for k, v in env.items()}
    return ModalEstimate(
        structure=structure,
        time=time,
        dofs=tuple(dofs),
        modes=tuple(parsed),
        sequence=sequence,
        environment=environment,
        extra={k: v for k, v in obj.items() if k not in KNOWN_FIELDS},
    )


def _numbers(values: Sequence) -> np.ndarray | None:
    """``values`` as floats when each is a finite JSON number (None otherwise), in C."""
    if not set(map(type, values)) <= NUMBER_TYPES:
        return None
    try:
        out = np.array(values, dtype=float)
    except OverflowError:  # an integer of hundreds of digits
        return None
    return out if np.isfinite(out).all() else None


def _check_std_shape(value: Any, n_modes: int, n_dofs: int, source: str,
                     budget: Budget = NO_BUDGET) -> None:
    """``std_shape``: the relative std of a complex shape entry — one number, one per mode, or
    one per mode and DOF (``[[...], ...]``, modes × dofs); each finite and ≥ 0. A mode's list
    is checked at once (numpy); entry by entry only to name a bad one."""
    def number(v: Any, where: str) -> None:
        if _finite(v, source, where) < 0:
            raise ShmError("must be ≥ 0", source, where)

    if not isinstance(value, Sequence) or isinstance(value, str):
        number(value, "std_shape")
        return
    if len(value) != n_modes:
        raise ShmError(f"has {len(value)} entries but there are {n_modes} modes", source,
                       "std_shape")
    if all(type(v) is list and len(v) == n_dofs for v in value):  # all at once when all fine
        flat = _numbers(list(chain.from_iterable(value)))
        if flat is not None and not (flat < 0).any():
            return
    for k, v in enumerate(value):
        if isinstance(v, Sequence) and not isinstance(v, str):
            if len(v) != n_dofs:
                raise ShmError(f"has {len(v)} entries but 'dofs' has {n_dofs}", source,
                               f"std_shape[{k}]")
            values = _numbers(v)
            if values is not None:
                negative = np.flatnonzero(values < 0)
                if len(negative):
                    raise ShmError("must be ≥ 0", source, f"std_shape[{k}][{negative[0]}]")
                continue
            for i, w in enumerate(v):
                if i % SLOW_CHECK_EVERY == 0:
                    budget.check(source, f"std_shape[{k}][{i}]")
                number(w, f"std_shape[{k}][{i}]")
        else:
            number(v, f"std_shape[{k}]")


_pause_lock = threading.Lock()
_pauses = [0, False]  # parses under way; whether the collector was enabled before the first


@contextmanager
def collector_paused() -> Iterator[None]:
    """The cyclic garbage collector off while a message is decoded and validated.

    Decoding allocates a container per JSON list (one per shape entry); those allocations set
    off collections that walk the whole heap of a long-running process (tenths of a second)
    for objects that hold no cycles and are freed by their reference counts. Counted, so
    parses in several threads leave the collector as they found it.
    """
    with _pause_lock:
        if _pauses[0] == 0:
            _pauses[1] = gc.isenabled()
            gc.disable()
        _pauses[0] += 1
    try:
        yield
    finally:
        with _pause_lock:
            _pauses[0] -= 1
            if _pauses[0] == 0 and _pauses[1]:
                gc.enable()


def parse_estimate(data: bytes | str, source: str = "message",
                   budget: Budget = NO_BUDGET) -> ModalEstimate:
    """Decode and validate JSON bytes or text (at most ``MAX_BYTES``, within ``budget``)."""
    if len(data) > MAX_BYTES:
        raise ShmError(f"is {len(data)} bytes, more than the limit of {MAX_BYTES}", source)
    with collector_paused():
        return _parse(data, source, budget)


def _parse(data: bytes | str, source: str, budget: Budget) -> ModalEstimate:
    if isinstance(data, bytes | bytearray | memoryview):
        try:
            data = bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ShmError(f"is not UTF-8 ({exc.reason} at byte {exc.start})", source) from None
    try:
        obj = json.loads(data, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise ShmError(f"is not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})",
                       source) from None
    except ValueError as exc:
        raise ShmError(str(exc), source) from None
    except RecursionError:
        raise ShmError("is nested too deeply", source) from None
    budget.check(source, "JSON decoding")
    return estimate_from_dict(obj, source, budget)


def _reject_constant(name: str) -> float:
    raise ValueError(f"contains {name}, which is not a finite number")


def read_estimate(path: str | Path) -> ModalEstimate:
    """Read one estimate from a JSON file; errors name the file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    return parse_estimate(data, str(path))


def write_estimate(estimate: ModalEstimate, path: str | Path) -> None:
    Path(path).write_text(estimate.to_json(indent=1) + "\n")


def make_estimate(structure: str, dofs: Sequence[str], eigenvalues: Sequence[complex],
                  shapes: np.ndarray, time: datetime | None = None, sequence: int | None = None,
                  environment: Mapping[str, float] | None = None, **per_mode: Sequence) -> \
        ModalEstimate:
    """Build an estimate from arrays: ``shapes`` is (len(dofs), len(eigenvalues)).

    ``per_mode`` may hold ``std_frequency_hz``, ``std_damping_ratio`` or ``mpc`` sequences.
    """
    shapes = np.asarray(shapes, dtype=complex).reshape(len(dofs), -1)
    modes = []
    for k, lam in enumerate(eigenvalues):
        extras = {name: (None if values[k] is None else float(values[k]))
                  for name, values in per_mode.items()}
        modes.append(MeasuredMode(complex(lam), shapes[:, k].copy(), **extras))
    return ModalEstimate(
        structure=structure,
        time=time or datetime.now(UTC),
        dofs=tuple(dofs),
        modes=tuple(modes),
        sequence=sequence,
        environment=dict(environment or {}),
    )
