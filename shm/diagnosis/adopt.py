"""Effects built into a model: a library effect at its value as part of the baseline, and the
model a service adopts after an advisory (each effect also a parameter of its own)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from shm.diagnosis import physics
from shm.diagnosis.report import Effect
from shm.engine import elements as el
from shm.engine.model import FAMILIES, Model
from shm.errors import ShmError

ADOPTABLE = tuple(e for e in physics.EFFECTS if e != "temperature-stiffness")


def find_candidate(model: Model, effect: str, location: str, dof: str | None = None,
                   element: str | None = None, to: str | None = None) -> physics.Candidate:
    """The library candidate ``effect`` at ``location`` (and ``dof``, ``element``, ``to``)."""
    found = [c for c in physics.library(model, [effect]) if c.location == location
             and (dof is None or c.dof == dof) and (element is None or c.element == element)
             and c.to == to]
    if not found:
        raise KeyError(f"no {effect} candidate at {location}")
    return found[0]


def with_effect(model: Model, candidate: physics.Candidate, value: float,
                rows: Mapping[str, Mapping[str, tuple[int, int]]]) -> Model:
    """``model`` with ``candidate`` built in at ``value`` as baseline (no new parameter).

    ``rows``: :func:`shm.diagnosis.physics.element_rows` of the model the candidate was found in.
    """
    if candidate.release is not None:
        return physics.release_model(model, rows, candidate.release, value, None,
                                     candidate.element)
    return physics.with_fixed(model, candidate.family, candidate.blocks, value)


def augmented_model(model: Model, effects: Sequence[Effect | dict]) -> Model:
    """``model`` with the named effects built in at their values, each stiffness or damping
    effect also as a parameter of its own — its relative change, named like the diagnosis's
    candidate (``adopted:support-spring:n0.rz``) — which the service's update then estimates
    beside the elements' α and γ (masses stay fixed, as the update leaves them)."""
    rows = {f: physics.element_rows(model, f) for f in FAMILIES}
    out, built = model, []
    for e in effects:
        d = e.to_dict() if isinstance(e, Effect) else dict(e)
        if d["effect"] not in ADOPTABLE:
            continue
        try:
            c = find_candidate(model, d["effect"], d["location"], d.get("dof"),
                               d.get("element"), d.get("to"))
        except KeyError as exc:
            raise ShmError(f"no such place for the effect: {exc.args[0]}", model.source) \
                from None
        out = with_effect(out, c, float(d["value"]), rows)
        built.append((c, float(d["value"])))
    for c, value in built:
        if c.family in ("stiffness", "damping"):
            out = physics.with_parameter(out, c.family, f"adopted:{c.name}",
                                         _relative(out, c, value))
    return out


def _relative(model: Model, c: physics.Candidate, value: float) -> list:
    """The effect's term at ``value`` as the blocks of a relative parameter."""
    if c.release is None:
        return [physics.Block(b.dofs, b.mats * value, b.group, b.weight, b.size)
                for b in c.blocks]
    r = model.dof_position[physics.released_dof(c.release, c.element)]
    if c.release.to_ground:
        return [physics._unit_block([r], [[value]])]
    at = model.dof_position[f"{c.release.node}.{c.release.dof}"]
    return [physics._unit_block([at, r], value * el.two_node_spring(np.ones(1))[0])]
