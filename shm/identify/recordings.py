"""Acceleration recordings and the files they travel in.

Files: CSV with a header ``time,<dof>,...`` (seconds, m/s²), NPZ (``channels``, ``sample_rate``,
``data``), UFF 58 time responses (``.uff``/``.unv``, :mod:`~shm.identify.uff`) and the
whitespace-separated ``.asc`` columns of the Heritage Court Tower records.
The :class:`~shm.identify.record.Recording` type is re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from shm.errors import ShmError
from shm.identify.record import UNITS, Recording
from shm.identify.uff import read_uff, write_uff

UFF_SUFFIXES = (".uff", ".unv")


# ---------------------------------------------------------------- files


def write_csv(path: str | Path, channels: Sequence[str], sample_rate: float,
              chunks: Iterable[np.ndarray], start_time: datetime | None = None) -> int:
    """Write ``time,<channel>,...`` rows chunk by chunk; returns the number of samples. The time
    is in seconds from the start, or since 1970 (µs) when ``start_time`` is known."""
    path = Path(path)
    start = 0
    epoch = 0.0 if start_time is None else start_time.timestamp()
    fmt = "%.10g" if start_time is None else "%.6f"
    try:
        with path.open("w", encoding="utf-8", newline="\n") as out:
            out.write(",".join(["time", *channels]) + "\n")
            for chunk in chunks:
                t = epoch + (start + np.arange(len(chunk))) / sample_rate
                np.savetxt(out, np.column_stack([t, chunk]), delimiter=",",
                           fmt=[fmt] + ["%.9e"] * len(channels))
                start += len(chunk)
    except OSError as exc:
        raise ShmError(f"cannot be written ({exc.strerror})", str(path)) from None
    return start


def read_csv(path: str | Path, sample_rate: float | None = None) -> Recording:
    """Read a ``time,<channel>,...`` CSV: the sample rate from the whole time column (which may
    be rounded, or seconds since 1970: then it also gives the start), or ``sample_rate`` —
    required when the header has no time column (``<channel>,...``)."""
    path = Path(path)
    header = _first_line(path)
    names = [h.strip() for h in header.split(",")]
    timed = names[0].lower() == "time"
    if not timed and sample_rate is None:
        raise ShmError("has no time column (header 'time,<channel>,...'): give its sample rate "
                       "(--sample-rate)", str(path), "line 1")
    if len(names) < 1 + timed:
        raise ShmError("header must name the channels: 'time,<channel>,...'", str(path),
                       "line 1")
    if any(not n for n in names[timed:]):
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
    start = None
    if timed:
        rate = rate_from_time(table[:, 0], str(path), first_line=2)
        start = epoch_start(table[0, 0])
    rate = sample_rate or rate
    return Recording(tuple(names[timed:]), rate, table[:, timed:], source=str(path), start=start)


def _first_line(path: Path) -> str:
    try:
        with path.open("r", encoding="utf-8") as handle:
            return handle.readline().strip()
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    except UnicodeDecodeError:
        raise ShmError("is not a UTF-8 text file", str(path)) from None


def rate_from_time(t: np.ndarray, source: str, first_line: int = 1) -> float:
    """The sample rate of a time column (its least-squares step), when every sample lies
    within half a step of that uniform grid (a column rounded to a few digits passes, a gap or a
    repeated time does not: the error names the line of the first sample off the grid —
    ``first_line`` is the file line of ``t[0]``)."""
    n = len(t)
    dt = (t[-1] - t[0]) / (n - 1)
    steps = np.diff(t)
    typical = float(np.median(steps))  # what a gap does not move
    if not (dt > 0 and typical > 0):
        raise ShmError("time column must increase", source)
    off = np.abs(steps - typical) > 0.5 * typical
    drift = np.abs(t - (t[0] + dt * np.arange(n))) > 0.5 * dt
    if off.any() or drift.any():
        k = int(np.argmax(off)) + 1 if off.any() else int(np.argmax(drift))
        step = t[k] - t[k - 1]
        raise ShmError(f"time column is not uniformly sampled: line {first_line + k} "
                       f"(t = {t[k]:.16g} s) comes {step:.6g} s after the one before, the "
                       f"record's step is {typical:.6g} s" + (" (a gap)" if step > typical
                                                              else ""),
                       source)
    k = np.arange(n) - (n - 1) / 2  # least squares over the whole column: rounding averages
    return 1.0 / float(k @ (t - t.mean()) / (k @ k))


def epoch_start(t0: float) -> datetime | None:
    """The first sample's time when the column counts seconds since 1970 (after 1973)."""
    if t0 > 1e8:
        return datetime.fromtimestamp(float(t0), UTC)
    return None


def write_npz(path: str | Path, recording: Recording) -> None:
    """Write ``channels``, ``sample_rate``, ``data``, ``units`` and ``start`` (ISO 8601, or
    empty), compressed."""
    try:
        with Path(path).open("wb") as out:
            np.savez_compressed(out, channels=np.array(recording.channels, dtype=str),
                                sample_rate=np.float64(recording.sample_rate),
                                data=recording.data, units=np.array(recording.units),
                                start=np.array("" if recording.start is None
                                               else recording.start.isoformat()))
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
            start = str(archive["start"]) if "start" in archive.files else ""
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror or 'not an NPZ archive'})",
                       str(path)) from None
    except ValueError as exc:
        raise ShmError(f"is not a valid NPZ recording ({exc})", str(path)) from None
    try:
        when = datetime.fromisoformat(start) if start else None
    except ValueError:
        raise ShmError(f"has a start that is not an ISO 8601 time ({start!r})", str(path)) \
            from None
    return Recording(channels, rate, data, units, str(path),
                     when if when is None or when.tzinfo else when.replace(tzinfo=UTC))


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
    recording = Recording(tuple(f"ch{k + 1}" for k in range(table.shape[1])), sample_rate,
                          table, units, str(path))
    return recording if channels is None else recording.renamed(list(channels))


def read_recording(path: str | Path, channels: Sequence[str] | None = None,
                   sample_rate: float | None = None) -> Recording:
    """Read a ``.csv``, ``.npz``, ``.uff``/``.unv`` or ``.asc`` recording (by suffix).

    ``channels``: new names, either one per column in order or ``NAME=DOF`` items renaming the
    file's channels (``.asc`` columns are ``ch1`` … ``chN``); ``sample_rate`` (Hz) replaces the
    file's (required for ``.asc`` without it, 40 Hz; and for a CSV without a time column).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if sample_rate is not None and not (math.isfinite(sample_rate) and sample_rate > 0):
        raise ShmError(f"must be a positive number of Hz, got {sample_rate!r}", "--sample-rate")
    if suffix == ".asc":
        recording = read_asc(path, None, sample_rate or 40.0)
    elif suffix == ".csv":
        recording = read_csv(path, sample_rate)
    elif suffix == ".npz":
        recording = read_npz(path)
    elif suffix in UFF_SUFFIXES:
        recording = read_uff(path)
    else:
        raise ShmError("unknown recording format (expected .csv, .npz, .uff or .asc)", str(path))
    if sample_rate is not None and suffix not in (".asc", ".csv"):
        recording = replace(recording, sample_rate=float(sample_rate))
    if channels:
        recording = recording.renamed(channel_names(channels))
    return recording


def channel_names(items: Sequence[str]) -> dict[str, str] | list[str]:
    """``--channels`` items: all ``NAME=DOF`` (a renaming) or all plain names (in order)."""
    pairs = [item.partition("=") for item in items]
    if all(sep for _, sep, _ in pairs):
        out = {a.strip(): b.strip() for a, _, b in pairs}
        if any(not a or not b for a, b in out.items()):
            raise ShmError("each item must be NAME=DOF with both names", "--channels")
        return out
    if any(sep for _, sep, _ in pairs):
        raise ShmError("give either NAME=DOF items or plain names in column order, not both",
                       "--channels")
    return list(items)


def write_recording(path: str | Path, recording: Recording) -> None:
    """Write a recording as ``.csv``, ``.npz`` or ``.uff``/``.unv`` (by suffix)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".csv":
        write_csv(path, recording.channels, recording.sample_rate, [recording.data],
                  recording.start)
    elif suffix == ".npz":
        write_npz(path, recording)
    elif suffix in UFF_SUFFIXES:
        write_uff(path, recording)
    else:
        raise ShmError("unknown recording format (expected .csv, .npz or .uff)", str(path))
