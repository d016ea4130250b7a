"""Recordings as Universal File Format dataset 58 (function at nodal DOF: time responses).

UFF 58 is what most acquisition and modal-testing software exchanges, so `shm identify` reads
it and `shm simulate-recordings` writes it. The format's fixed-width records are handled by
`pyuff <https://github.com/ladisk/pyuff>`_ (an optional dependency: ``pip install 'shm[uff]'``).

One dataset per channel, ASCII, double precision: function type 1 (time response), ordinate
type 12 (acceleration, m/s²), abscissa type 17 (time, s), even spacing. UFF names a DOF by an
integer node and a direction (1–6 = X, Y, Z, RX, RY, RZ, negative for the opposite sense); the
``shm`` DOF name ``<node>.<dof>`` travels in ID line 1 and wins when it is there. Reading also
takes other writers' files: channels named ``<node>.<dof>`` from the node number and direction
(a negative direction flips the sign), accelerations in g converted to m/s².
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from shm.errors import ShmError
from shm.identify.record import UNITS, Recording

DIRECTIONS = {"ux": 1, "uy": 2, "uz": 3, "rx": 4, "ry": 5, "rz": 6}
NAMES = {v: k for k, v in DIRECTIONS.items()}
TIME_RESPONSE, ACCELERATION, TIME = 1, 12, 17
STANDARD_GRAVITY = 9.80665  # m/s² per g
DOF_NAME = re.compile(r"^[^\s.]+\.[a-z]+$")


def _pyuff(path: str):
    try:
        import pyuff
    except ImportError:
        raise ShmError("UFF files need pyuff: pip install 'shm[uff]'", path) from None
    return pyuff


def _node_numbers(channels: tuple[str, ...]) -> list[int]:
    """UFF node numbers: the digits of each node's name when they tell the nodes apart (n4 → 4),
    else the nodes in order of appearance (1, 2, …)."""
    nodes = list(dict.fromkeys(c.split(".")[0] for c in channels))
    digits = [re.sub(r"\D", "", n) for n in nodes]
    if all(digits) and len(set(digits)) == len(nodes):
        number = {n: int(d) for n, d in zip(nodes, digits, strict=True)}
    else:
        number = {n: k + 1 for k, n in enumerate(nodes)}
    return [number[c.split(".")[0]] for c in channels]


def write_uff(path: str | Path, recording: Recording) -> None:
    """Write every channel as an ASCII UFF 58 time response (overwrites ``path``)."""
    path = Path(path)
    pyuff = _pyuff(str(path))
    n = recording.data.shape[0]
    dt = 1.0 / recording.sample_rate
    t = np.arange(n) * dt
    sets = []
    for channel, node, column in zip(recording.channels, _node_numbers(recording.channels),
                                     recording.data.T, strict=True):
        dof = channel.split(".")[-1] if "." in channel else ""
        sets.append(pyuff.prepare_58(
            binary=0, id1=channel, id2="shm recording",
            id3="" if recording.start is None else recording.start.isoformat(), id4="", id5="",
            func_type=TIME_RESPONSE, rsp_node=node, rsp_dir=DIRECTIONS.get(dof, 0),
            ref_node=0, ref_dir=0, abscissa_spacing=1, abscissa_min=0.0, abscissa_inc=dt,
            abscissa_spec_data_type=TIME, abscissa_axis_units_lab="s",
            ordinate_spec_data_type=ACCELERATION, ordinate_axis_units_lab=UNITS,
            orddenom_spec_data_type=0, z_axis_spec_data_type=0,
            data=np.ascontiguousarray(column, dtype=float), x=t))
    try:
        if path.exists():
            path.unlink()
        pyuff.UFF(str(path)).write_sets(sets, mode="overwrite")
    except OSError as exc:
        raise ShmError(f"cannot be written ({exc.strerror})", str(path)) from None


def read_uff(path: str | Path) -> Recording:
    """Read the time-response datasets (type 58, function type 1) of a UFF file."""
    path = Path(path)
    where = str(path)
    pyuff = _pyuff(where)
    if not path.is_file():
        raise ShmError("cannot be read (no such file)", where)
    try:
        uff = pyuff.UFF(where)
        kinds = list(uff.get_set_types())
        sets = uff.read_sets([k for k, kind in enumerate(kinds) if kind == 58]) \
            if 58 in kinds else []
    except Exception as exc:  # pyuff raises bare Exceptions on malformed files
        raise ShmError(f"is not a readable UFF file ({exc})", where) from None
    if isinstance(sets, dict):
        sets = [sets]
    series = [s for s in sets if int(s.get("func_type", 0)) == TIME_RESPONSE]
    if not series:
        raise ShmError("has no time-response dataset (UFF 58 with function type 1)", where)
    names, columns, steps = [], [], []
    for k, s in enumerate(series):
        at = f"{where}: dataset {k + 1} ({s.get('id1', '').strip() or 'no id'})"
        if int(s.get("abscissa_spacing", 1)) != 1:
            raise ShmError("is unevenly sampled (abscissa spacing 0); expected even spacing",
                           at)
        data = np.asarray(s["data"])
        if np.iscomplexobj(data):
            raise ShmError("holds complex data; a time response must be real", at)
        name, sign = _channel(s)
        columns.append(sign * _to_si(data.astype(float), s))
        names.append(name)
        steps.append(float(s["abscissa_inc"]))
    lengths = {len(c) for c in columns}
    if len(lengths) > 1:
        raise ShmError(f"channels have different lengths ({sorted(lengths)} samples)", where)
    if max(steps) - min(steps) > 1e-9 * max(steps) or not min(steps) > 0:
        raise ShmError(f"channels have different or invalid sample steps ({sorted(set(steps))}"
                       " s)", where)
    return Recording(tuple(names), 1.0 / steps[0], np.column_stack(columns), source=where,
                     start=_start(series[0]))


def _start(s: dict) -> datetime | None:
    """The record's start from ID line 3, where writers put the date and time (ISO 8601 or
    'DD-Mon-YY HH:MM:SS'; UTC unless it says otherwise), else None."""
    text = str(s.get("id3", "")).strip()
    for parse in (datetime.fromisoformat,
                  lambda v: datetime.strptime(v, "%d-%b-%y %H:%M:%S")):
        try:
            when = parse(text)
        except ValueError:
            continue
        return when if when.tzinfo else when.replace(tzinfo=UTC)
    return None


def _channel(s: dict) -> tuple[str, float]:
    """The channel's DOF name and the sign that turns a negative UFF direction positive."""
    id1 = str(s.get("id1", "")).strip()
    if DOF_NAME.match(id1):
        return id1, 1.0
    direction = int(s.get("rsp_dir", 0))
    dof = NAMES.get(abs(direction), f"d{abs(direction)}")
    return f"{int(s.get('rsp_node', 0))}.{dof}", -1.0 if direction < 0 else 1.0


def _to_si(data: np.ndarray, s: dict) -> np.ndarray:
    label = str(s.get("ordinate_axis_units_lab", "")).strip().lower()
    return data * STANDARD_GRAVITY if label in {"g", "gs", "g's"} else data
