"""One quantity for every channel: shapes of displacement and velocity channels as acceleration.

A mode x(t) = φ e^{λt} is seen by a displacement sensor as φ, by a velocity sensor as λφ and by an
accelerometer as λ²φ. SSI identifies each channel's row as its sensor sees it, so a record that
mixes sensor types gives shapes whose entries differ by powers of λ (|λ|² = ω², 80 at 1.4 Hz):
meaningless to compare, to merge across setups or to update a model with. Multiplying each entry
by λ^(2 − p) (p = 0, 1, 2 for displacement, velocity, acceleration) puts every channel in
acceleration, per mode, exactly; the entry's std scales by |λ|^(2 − p).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from shm.engine.modal import mpc
from shm.errors import ShmError

POWER = {"displacement": 0, "velocity": 1, "acceleration": 2}


def check_quantities(quantities: Mapping[str, str], channels: tuple[str, ...],
                     where: str = "--quantity") -> dict[str, int]:
    """{channel: power of λ} for a mapping {channel: quantity}; a channel '*' gives every other
    channel its quantity. Unknown channels or quantities are a :class:`ShmError`."""
    out = {}
    default = quantities.get("*")
    for name, quantity in quantities.items():
        if quantity not in POWER:
            raise ShmError(f"unknown quantity {quantity!r} for {name} (use "
                           f"{', '.join(POWER)})", where)
        if name != "*" and name not in channels:
            raise ShmError(f"no channel {name!r} in this recording", where)
    for name in channels:
        q = quantities.get(name, default)
        if q is not None:
            out[name] = POWER[q]
    return out


def as_acceleration(modes, channels: tuple[str, ...], powers: Mapping[str, int]):
    """``modes`` (IdentifiedMode) with every channel's shape entry in acceleration (see the
    module docstring), each shape normalised again to its largest entry, its MPC recomputed."""
    p = np.array([powers.get(c, 2) for c in channels])
    if np.all(p == 2):
        return tuple(modes)
    out = []
    for m in modes:
        factor = m.eigenvalue ** (2 - p)
        shape = m.shape * factor
        k = int(np.argmax(np.abs(shape)))
        scale = shape[k]
        std = None if m.std_shape is None else m.std_shape * np.abs(factor) / abs(scale)
        out.append(replace(m, shape=shape / scale, std_shape=std, mpc=float(mpc(shape))))
    return tuple(out)
