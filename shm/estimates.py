"""Modal estimates in the one JSON format every part of ``shm`` shares (``shm.modal/1``).

An estimate is what an identification system measured on a structure at one time: complex
eigenvalues and complex mode shapes on a set of named DOFs (``<node>.<dof>``)::

    {"schema": "shm.modal/1", "structure": "paper-beam", "time": "2026-12-12T13:00:00Z",
     "sequence": 17, "dofs": ["n1.uy", ...],
     "modes": [{"eigenvalue": [re, im], "shape": [[re, im], ...],
                "std_frequency_hz": 0.01, "std_damping_ratio": 0.002, "mpc": 0.98}],
     "environment": {"temperature_c": 7.5}}

A mode gives either ``eigenvalue`` (continuous-time λ, Im λ > 0) or ``frequency_hz`` and
``damping_ratio``; with ω = 2π·frequency_hz the natural frequency, λ = −ζω + iω√(1−ζ²) (Eq. 4).
Extra fields are kept and ignored. Every violation raises one :class:`ShmError` naming the field.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from shm.errors import ShmError

SCHEMA = "shm.modal/1"
MAX_BYTES = 4_000_000
MAX_DOFS = 100_000
MAX_MODES = 1_000
MAX_SEQUENCE = 2**63 - 1  # what a store's integer holds
MAX_MAGNITUDE = 1e30  # no eigenvalue (rad/s) or shape entry of a structure comes near this
YEARS = (1970, 2200)  # a measurement's plausible year
DOF_PATTERN = re.compile(r"^[A-Za-z0-9_\-]+\.[A-Za-z][A-Za-z0-9_]*$")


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
    """The shape as complex numbers when every entry is a pair of finite numbers (None
    otherwise), without a function call per entry."""
    try:
        with np.errstate(all="ignore"):
            pairs = np.array(shape_obj, dtype=float)
    except (TypeError, ValueError):
        return None
    if pairs.shape != (len(shape_obj), 2) or not np.all(np.isfinite(pairs)) or any(
            type(v) is bool for pair in shape_obj for v in pair):
        return None
    return pairs[:, 0] + 1j * pairs[:, 1]


def _parse_mode(obj: Any, n_dofs: int, source: str, where: str) -> MeasuredMode:
    if not isinstance(obj, Mapping):
        raise ShmError("must be an object", source, where)
    if "eigenvalue" in obj:
        lam = _complex_pair(obj["eigenvalue"], source, f"{where}.eigenvalue")
        if lam.imag <= 0:
            raise ShmError(f"imaginary part must be > 0, got {lam.imag:g}", source,
                           f"{where}.eigenvalue")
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
    shape_obj = obj.get("shape")
    if not isinstance(shape_obj, Sequence) or isinstance(shape_obj, str):
        raise ShmError("missing or not a list of [re, im] pairs", source, f"{where}.shape")
    if len(shape_obj) != n_dofs:
        raise ShmError(f"has {len(shape_obj)} entries but 'dofs' has {n_dofs}", source,
                       f"{where}.shape")
    shape = _fast_shape(shape_obj)
    if shape is None:  # something is wrong: find it, entry by entry, and name it
        shape = np.array([_complex_pair(v, source, f"{where}.shape[{k}]")
                          for k, v in enumerate(shape_obj)], dtype=complex)
    if not np.any(shape):
        raise ShmError("is all zeros", source, f"{where}.shape")
    if np.max(np.abs(shape)) > MAX_MAGNITUDE:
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


def estimate_from_dict(obj: Any, source: str = "estimate") -> ModalEstimate:
    """Validate a decoded JSON object as ``shm.modal/1``."""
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
    for k, name in enumerate(dofs):
        if not isinstance(name, str) or not DOF_PATTERN.match(name):
            raise ShmError(f"{name!r} is not a DOF name '<node>.<dof>'", source, f"dofs[{k}]")
    if len(set(dofs)) != len(dofs):
        dup = next(d for d in dofs if dofs.count(d) > 1)
        raise ShmError(f"{dup!r} appears more than once", source, "dofs")
    modes = obj["modes"]
    if not isinstance(modes, Sequence) or isinstance(modes, str) or not modes:
        raise ShmError("must be a non-empty list", source, "modes")
    if len(modes) > MAX_MODES:
        raise ShmError(f"has {len(modes)} modes, more than {MAX_MODES}", source, "modes")
    parsed = tuple(_parse_mode(m, len(dofs), source, f"modes[{k}]") for k, m in enumerate(modes))
    if obj.get("std_shape") is not None:
        _check_std_shape(obj["std_shape"], len(parsed), len(dofs), source)
    env = obj.get("environment") or {}
    if not isinstance(env, Mapping):
        raise ShmError("must be an object of numbers", source, "environment")
    environment = {str(k): _finite(v, source, f"environment.{k}") for k, v in env.items()}
    return ModalEstimate(
        structure=structure,
        time=time,
        dofs=tuple(dofs),
        modes=parsed,
        sequence=sequence,
        environment=environment,
        extra={k: v for k, v in obj.items() if k not in KNOWN_FIELDS},
    )


def _check_std_shape(value: Any, n_modes: int, n_dofs: int, source: str) -> None:
    """``std_shape``: the relative std of a complex shape entry — one number, one per mode, or
    one per mode and DOF (``[[...], ...]``, modes × dofs); each finite and ≥ 0."""
    def number(v: Any, where: str) -> None:
        if _finite(v, source, where) < 0:
            raise ShmError("must be ≥ 0", source, where)

    if not isinstance(value, Sequence) or isinstance(value, str):
        number(value, "std_shape")
        return
    if len(value) != n_modes:
        raise ShmError(f"has {len(value)} entries but there are {n_modes} modes", source,
                       "std_shape")
    for k, v in enumerate(value):
        if isinstance(v, Sequence) and not isinstance(v, str):
            if len(v) != n_dofs:
                raise ShmError(f"has {len(v)} entries but 'dofs' has {n_dofs}", source,
                               f"std_shape[{k}]")
            for i, w in enumerate(v):
                number(w, f"std_shape[{k}][{i}]")
        else:
            number(v, f"std_shape[{k}]")


def parse_estimate(data: bytes | str, source: str = "message") -> ModalEstimate:
    """Decode and validate JSON bytes or text (at most ``MAX_BYTES``)."""
    if len(data) > MAX_BYTES:
        raise ShmError(f"is {len(data)} bytes, more than the limit of {MAX_BYTES}", source)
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
    return estimate_from_dict(obj, source)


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
