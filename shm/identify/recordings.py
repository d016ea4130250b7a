"""Acceleration recordings and the files they travel in.

Files: CSV with a header ``time,<dof>,...`` (seconds, m/s²), NPZ (``channels``, ``sample_rate``,
``data``), UFF 58 time responses (``.uff``/``.unv``, :mod:`~shm.identify.uff`) and the
whitespace-separated ``.asc`` columns of the Heritage Court Tower records.
The :class:`~shm.identify.record.Recording` type is re-exported here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from shm.errors import ShmError
from shm.identify.record import UNITS, Recording
from shm.identify.uff import read_uff, write_uff

UFF_SUFFIXES = (".uff", ".unv")


# ---------------------------------------------------------------- files


def write_csv(path: str | Path, channels: Sequence[str], sample_rate: float,
              chunks: Iterable[np.ndarray]) -> int:
    """Write ``time,<channel>,...`` rows chunk by chunk; returns the number of samples."""
    path = Path(path)
    start = 0
    try:
        with path.open("w", encoding="utf-8", newline="\n") as out:
            out.write(",".join(["time", *channels]) + "\n")
            for chunk in chunks:
                t = (start + np.arange(len(chunk))) / sample_rate
                np.savetxt(out, np.column_stack([t, chunk]), delimiter=",",
                           fmt=["%.10g"] + ["%.9e"] * len(channels))
                start += len(chunk)
    except OSError as exc:
        raise ShmError(f"cannot be written ({exc.strerror})", str(path)) from None
    return start


def read_csv(path: str | Path) -> Recording:
    """Read a ``time,<channel>,...`` CSV; the sample rate comes from the (uniform) time column."""
    path = Path(path)
    header = _first_line(path)
    names = [h.strip() for h in header.split(",")]
    if len(names) < 2 or names[0].lower() != "time":
        raise ShmError("header must be 'time,<channel>,...'", str(path), "line 1")
    if any(not n for n in names[1:]):
        raise ShmError("header has an empty channel name", str(path), "line 1")
    try:
        table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, encoding="utf-8")
    except ValueError as exc:
        raise ShmError(f"has a row that is not {len(names)} numbers ({exc})", str(path)) from None
    if table.shape[0] < 2:
        raise ShmError("needs at least two samples", str(path))
    if table.shape[1] != len(names):
        raise ShmError(f"rows have {table.shape[1]} columns but the header has {len(names)}",
                       str(path))
    return Recording(tuple(names[1:]), _rate_from_time(table[:, 0], str(path)), table[:, 1:],
                     source=str(path))


def _first_line(path: Path) -> str:
    try:
        with path.open("r", encoding="utf-8") as handle:
            return handle.readline().strip()
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    except UnicodeDecodeError:
        raise ShmError("is not a UTF-8 text file", str(path)) from None


def _rate_from_time(t: np.ndarray, source: str) -> float:
    steps = np.diff(t)
    dt = (t[-1] - t[0]) / (len(t) - 1)
    if not dt > 0:
        raise ShmError("time column must increase", source)
    bad = np.abs(steps - dt) > 1e-3 * dt + 1e-9 * abs(t[-1])
    if np.any(bad):
        row = int(np.argmax(bad)) + 2
        raise ShmError(f"time column is not uniformly sampled (step {steps[row - 2]:g} s "
                       f"after row {row}, expected {dt:g} s)", source)
    return 1.0 / dt


def write_npz(path: str | Path, recording: Recording) -> None:
    """Write ``channels``, ``sample_rate``, ``data`` and ``units`` (compressed NPZ)."""
    try:
        with Path(path).open("wb") as out:
            np.savez_compressed(out, channels=np.array(recording.channels, dtype=str),
                                sample_rate=np.float64(recording.sample_rate),
                                data=recording.data, units=np.array(recording.units))
    except OSError as exc:
        raise ShmError(f"cannot be written ({exc.strerror})", str(path)) from None


def read_npz(path: str | Path) -> Recording:
    """Read an NPZ written by :func:`write_npz` (no pickles are loaded)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            missing = [k for k in ("channels", "sample_rate", "data") if k not in archive.files]
            if missing:
                raise ShmError(f"has no array {missing[0]!r}", str(path))
            channels = tuple(str(c) for c in np.atleast_1d(archive["channels"]))
            rate = float(np.asarray(archive["sample_rate"]).reshape(-1)[0])
            data = np.asarray(archive["data"], dtype=float)
            units = str(archive["units"]) if "units" in archive.files else UNITS
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror or 'not an NPZ archive'})",
                       str(path)) from None
    except ValueError as exc:
        raise ShmError(f"is not a valid NPZ recording ({exc})", str(path)) from None
    return Recording(channels, rate, data, units, str(path))


def read_asc(path: str | Path, channels: Sequence[str] | None = None,
             sample_rate: float = 40.0, units: str = "unknown") -> Recording:
    """Whitespace-separated columns, one sample per line (Heritage Court Tower, 40 Hz).

    Channels are named by the caller or ``ch1`` … ``chN``.
    """
    path = Path(path)
    try:
        table = np.loadtxt(path, ndmin=2)
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ShmError(f"is not whitespace-separated columns of numbers ({exc})",
                       str(path)) from None
    if table.shape[0] < 2:
        raise ShmError("needs at least two samples", str(path))
    names = tuple(channels) if channels is not None else tuple(
        f"ch{k + 1}" for k in range(table.shape[1]))
    if len(names) != table.shape[1]:
        raise ShmError(f"has {table.shape[1]} columns but {len(names)} channel names were given",
                       str(path))
    return Recording(names, sample_rate, table, units, str(path))


def read_recording(path: str | Path, channels: Sequence[str] | None = None,
                   sample_rate: float | None = None) -> Recording:
    """Read a ``.csv``, ``.npz``, ``.uff``/``.unv`` or ``.asc`` recording (by suffix)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".asc":
        return read_asc(path, channels, sample_rate or 40.0)
    if channels is not None or sample_rate is not None:
        raise ShmError("channel names and sample rate come from the file itself", str(path))
    if suffix == ".csv":
        return read_csv(path)
    if suffix == ".npz":
        return read_npz(path)
    if suffix in UFF_SUFFIXES:
        return read_uff(path)
    raise ShmError("unknown recording format (expected .csv, .npz, .uff or .asc)", str(path))


def write_recording(path: str | Path, recording: Recording) -> None:
    """Write a recording as ``.csv``, ``.npz`` or ``.uff``/``.unv`` (by suffix)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        write_csv(path, recording.channels, recording.sample_rate, [recording.data])
    elif suffix == ".npz":
        write_npz(path, recording)
    elif suffix in UFF_SUFFIXES:
        write_uff(path, recording)
    else:
        raise ShmError("unknown recording format (expected .csv, .npz or .uff)", str(path))
