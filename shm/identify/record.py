"""A recording: synchronous samples of named acceleration channels, validated once."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import datetime

import numpy as np

from shm.errors import ShmError

UNITS = "m/s^2"


@dataclass(frozen=True)
class Recording:
    """Synchronous samples of named channels: ``data`` is (n_samples, n_channels)."""

    channels: tuple[str, ...]
    sample_rate: float
    data: np.ndarray
    units: str = UNITS
    source: str | None = None
    start: datetime | None = None  # when the first sample was taken (UTC), if the file says

    def __post_init__(self) -> None:
        where = self.source or "recording"
        data = np.asarray(self.data, dtype=float)
        if data.ndim != 2:
            raise ShmError(f"data must be 2-D (samples, channels), got {data.ndim}-D", where)
        if data.shape[1] != len(self.channels):
            raise ShmError(f"{data.shape[1]} data columns but {len(self.channels)} channel names",
                           where)
        if len(set(self.channels)) != len(self.channels):
            dup = next(c for c in self.channels if self.channels.count(c) > 1)
            raise ShmError(f"channel {dup!r} appears more than once", where)
        if not (math.isfinite(self.sample_rate) and self.sample_rate > 0):
            raise ShmError(f"sample rate must be a positive number, got {self.sample_rate!r}",
                           where)
        if not np.all(np.isfinite(data)):
            row = int(np.argwhere(~np.isfinite(data))[0, 0])
            raise ShmError(f"sample {row} is not a finite number", where)
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "sample_rate", float(self.sample_rate))
        object.__setattr__(self, "data", data)

    @property
    def dt(self) -> float:
        return 1.0 / self.sample_rate

    @property
    def n_samples(self) -> int:
        return self.data.shape[0]

    @property
    def duration(self) -> float:
        return self.n_samples / self.sample_rate

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.n_samples) / self.sample_rate

    def select(self, channels: Sequence[str]) -> Recording:
        """The same recording restricted to ``channels`` (in that order)."""
        index = channel_indices(self.channels, channels, self.source or "recording")
        return replace(self, channels=tuple(channels), data=self.data[:, index])

    def renamed(self, names: dict[str, str] | list[str], what: str = "--channels") -> Recording:
        """The channels renamed: by a mapping {name in the file: new name}, or a list of new
        names, one per column in order."""
        where = self.source or "recording"
        if isinstance(names, dict):
            unknown = [n for n in names if n not in self.channels]
            if unknown:
                raise ShmError(f"{what}: no channel {unknown[0]!r} in this recording (channels: "
                               f"{', '.join(self.channels)})", where)
            return replace(self, channels=tuple(names.get(c, c) for c in self.channels))
        if len(names) != len(self.channels):
            raise ShmError(f"{what}: {len(names)} names for {len(self.channels)} channels",
                           where)
        return replace(self, channels=tuple(names))


def channel_indices(available: Sequence[str], wanted: Sequence[str], source: str) -> list[int]:
    """Column index of each wanted channel; an unknown name is a :class:`ShmError`."""
    lookup = {name: k for k, name in enumerate(available)}
    missing = [name for name in wanted if name not in lookup]
    if missing:
        raise ShmError(f"no channel {missing[0]!r} (channels: {', '.join(available)})", source)
    return [lookup[name] for name in wanted]
