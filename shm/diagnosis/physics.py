"""Candidate physics: named, parameterized families of extra basis terms with physical units.

A candidate is physics an element-wise model leaves out, written so that the same CMCM machinery
estimates its coefficient: extra :class:`~shm.engine.basis.Block` s appended to the stiffness,
damping or mass family (Eqs. 7–9) with their own parameter. Effects and their coefficients:

================================  ==========  ==========================================
effect                            family      coefficient (units)
================================  ==========  ==========================================
support-spring (free DOF)         stiffness   k of a spring to the ground (N/m, N·m/rad)
support-spring (fixed DOF)        stiffness   released DOF, see below (N/m, N·m/rad)
joint-spring                      stiffness   released element-end rotation (N·m/rad)
lumped-mass                       mass        m on the node's translations (kg)
rotary-inertia                    mass        J on the node's rotation (kg·m²)
damper                            damping     c of a dashpot to the ground or between nodes
axial-force                       stiffness   N in the geometric stiffness (N, tension +)
mass-proportional-damping         damping     a in C += a·M (1/s)
temperature-stiffness             stiffness   κ in K(T) = (1 + κ(T − T₀))·K (1/°C)
================================  ==========  ==========================================

A released DOF r (a support's fixed DOF, or an element end's rotation) with a spring k is used in
two exact forms: *condensed* — eliminating r from the stiffness gives K − θ·vvᵀ with v the
column of the attached element stiffness at r and θ = 1/(k_rr + k), linear in θ and equal to the
rigid model at θ = 0 (used to screen); *explicit* — r kept as a DOF of the model (with the
elements' mass and damping on it) and the spring as a baseline k₀ plus a coefficient Δk (used to
estimate k; the measured shapes do not include r, which the joint expansion fills in).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from shm.engine import elements as el
from shm.engine.basis import Block, Family
from shm.engine.model import FAMILIES, Model

EFFECTS = ("support-spring", "joint-spring", "lumped-mass", "rotary-inertia", "damper",
           "axial-force", "mass-proportional-damping", "temperature-stiffness")
TRANSLATIONS = ("ux", "uy")
_SPRING_UNITS = {"ux": "N/m", "uy": "N/m", "rz": "N·m/rad"}
_DAMPER_UNITS = {"ux": "N·s/m", "uy": "N·s/m", "rz": "N·m·s/rad"}


@dataclass(frozen=True)
class Release:
    """A DOF to release: the ends (element id, local DOF position) that move with it."""

    node: str
    dof: str
    ends: tuple[tuple[str, int], ...]
    to_ground: bool  # True: a support's fixed DOF; False: an element end at a free node DOF


@dataclass(frozen=True, eq=False)
class Candidate:
    """One candidate effect at one place: its extra basis term and how to read its value."""

    effect: str
    location: str  # node, element or member id, or 'structure'
    dof: str | None
    family: str
    units: str
    blocks: tuple[Block, ...] = ()  # linear form (group 0, weight 0) on the model's DOFs
    release: Release | None = None
    element: str | None = None  # joint-spring: the element whose end is released
    to: str | None = None  # damper between nodes: the other node
    elements: tuple[str, ...] = ()  # axial-force: the elements carrying N

    @property
    def name(self) -> str:
        where = self.location + (f".{self.dof}" if self.dof else "")
        where += f"~{self.to}" if self.to else ""
        where += f"@{self.element}" if self.element else ""
        return f"{self.effect}:{where}"

    @property
    def nodes(self) -> tuple[str, ...]:
        """Nodes the effect acts at (for matching with a location)."""
        return tuple(n for n in (self.location, self.to) if n)

    def describe(self) -> str:
        where = {"structure": "the whole structure"}.get(self.location, self.location)
        extra = f" ({self.dof})" if self.dof else ""
        if self.to:
            where += f"–{self.to}"
        if self.element:
            extra += f" at the end of {self.element}"
        return f"{self.effect} at {where}{extra}"


# ----------------------------------------------------------------------------- element data

def element_rows(model: Model, family: str) -> dict[str, tuple[int, int]]:
    """(block, row) holding each frame2d/truss2d element's matrix in ``family``.

    Matched by the element's DOF pattern, in model order (as
    :func:`shm.engine.model.model_from_dict` builds them); elements with no matrix in the family are
    absent.
    """
    fam = model.family(family)
    pos = model.dof_position
    used: set[tuple[int, int]] = set()
    out: dict[str, tuple[int, int]] = {}
    for eid, e in model.elements.items():
        names = _local_names(e.type)
        if names is None:
            continue
        want = np.array([pos.get(f"{n}.{d}", -1) for n in e.nodes for d in names])
        for bi, b in enumerate(fam.blocks):
            if b.dofs.shape[1] != len(want):
                continue
            rows = np.flatnonzero((b.dofs == want).all(1))
            row = next((int(r) for r in rows if (bi, int(r)) not in used), None)
            if row is not None:
                used.add((bi, row))
                out[eid] = (bi, row)
                break
    return out


def _local_names(etype: str) -> tuple[str, ...] | None:
    return {"frame2d": el.FRAME_DOFS, "truss2d": el.TRUSS_DOFS}.get(etype)


def local_position(model: Model, element: str, node: str, dof: str) -> int | None:
    e = model.elements[element]
    names = _local_names(e.type)
    if names is None or node not in e.nodes or dof not in names:
        return None
    return e.nodes.index(node) * len(names) + names.index(dof)


def node_dofs(model: Model) -> dict[str, list[str]]:
    """Every DOF name a node has through its frame/truss elements (free or fixed)."""
    out: dict[str, list[str]] = {n: [] for n in model.nodes}
    for e in model.elements.values():
        for n in e.nodes:
            for d in _local_names(e.type) or ():
                if d not in out[n]:
                    out[n].append(d)
    for d in model.dofs:
        n, name = d.rsplit(".", 1)
        if n in out and name not in out[n] and ":" not in name:
            out[n].append(name)
    return out


def _factor(model: Model, family: str, bi: int, row: int,
            coefficients: Mapping[str, float] | None) -> float:
    """weight + coefficient of one element row (its multiplier in the current matrix)."""
    fam = model.family(family)
    b = fam.blocks[bi]
    g = int(b.group[row])
    extra = (coefficients or {}).get(fam.names[g], 0.0) if g >= 0 else 0.0
    return float(b.weight[row] + extra)


def _unit_block(dofs: Sequence[int], mat: np.ndarray) -> Block:
    """One parameter's block: group 0, weight 0 (absent from the baseline)."""
    return Block(np.asarray(dofs, int)[None, :], np.asarray(mat, float)[None], np.zeros(1, int),
                 np.zeros(1), np.zeros(1))


# ----------------------------------------------------------------------------- library

def support_springs(model: Model) -> list[Candidate]:
    """A spring at each DOF of each support node: released where fixed, added where free."""
    pos = model.dof_position
    rows = element_rows(model, "stiffness")
    out = []
    for node, names in node_dofs(model).items():
        if all(f"{node}.{d}" in pos for d in names):
            continue  # not a support
        for d in names:
            units = _SPRING_UNITS.get(d, "N/m")
            if f"{node}.{d}" in pos:
                out.append(Candidate("support-spring", node, d, "stiffness", units,
                                     (_unit_block([pos[f"{node}.{d}"]], [[1.0]]),)))
                continue
            ends = tuple((e, local_position(model, e, node, d)) for e in rows
                         if local_position(model, e, node, d) is not None)
            if ends:
                out.append(Candidate("support-spring", node, d, "stiffness", units,
                                     release=Release(node, d, ends, True)))
    return out


def joint_springs(model: Model) -> list[Candidate]:
    """A rotational spring between a node and each frame element end meeting there.

    Where exactly two elements meet, releasing either end is the same hinge: one candidate.
    """
    pos = model.dof_position
    rows = element_rows(model, "stiffness")
    out = []
    for node in model.nodes:
        if f"{node}.rz" not in pos:
            continue
        ends = [e for e in rows if model.elements[e].type == "frame2d"
                and node in model.elements[e].nodes]
        if len(ends) < 2:
            continue
        for e in ends[-1:] if len(ends) == 2 else ends:
            loc = local_position(model, e, node, "rz")
            out.append(Candidate("joint-spring", node, "rz", "stiffness", "N·m/rad",
                                 release=Release(node, "rz", ((e, loc),), False), element=e))
    return out


def lumped_masses(model: Model) -> list[Candidate]:
    """A point mass on the free translations of each node."""
    pos = model.dof_position
    out = []
    for node, names in node_dofs(model).items():
        idx = [pos[f"{node}.{d}"] for d in names if d in TRANSLATIONS and f"{node}.{d}" in pos]
        if idx:
            out.append(Candidate("lumped-mass", node, None, "mass", "kg",
                                 (_unit_block(idx, np.eye(len(idx))),)))
    return out


def rotary_inertias(model: Model) -> list[Candidate]:
    pos = model.dof_position
    return [Candidate("rotary-inertia", n, None, "mass", "kg·m²",
                      (_unit_block([pos[f"{n}.rz"]], [[1.0]]),))
            for n in model.nodes if f"{n}.rz" in pos]


def dampers(model: Model, between: bool | None = None) -> list[Candidate]:
    """Dashpots to the ground on every free translation, and (small models) between nodes.

    Between nodes: along a DOF both have, for node pairs no element already joins (a dashpot
    parallel to an element is that element's own damping parameter).
    """
    pos = model.dof_position
    out = []
    for d in model.dofs:
        node, name = d.rsplit(".", 1)
        if name in TRANSLATIONS:
            out.append(Candidate("damper", node, name, "damping", _DAMPER_UNITS[name],
                                 (_unit_block([pos[d]], [[1.0]]),)))
    if between is None:
        between = len(model.nodes) <= 8
    if between:
        joined = {frozenset(e.nodes) for e in model.elements.values()}
        nodes = list(model.nodes)
        for i, a in enumerate(nodes):
            for b in nodes[i + 1:]:
                if frozenset((a, b)) in joined:
                    continue
                for name in TRANSLATIONS:
                    da, db = f"{a}.{name}", f"{b}.{name}"
                    if da in pos and db in pos:
                        out.append(Candidate("damper", a, name, "damping", _DAMPER_UNITS[name],
                                             (_unit_block([pos[da], pos[db]],
                                                          el.two_node_spring(np.ones(1))[0]),),
                                             to=b))
    return out


def members(model: Model) -> dict[str, tuple[str, ...]]:
    """Straight members: chains of collinear frame elements through nodes joining only two."""
    frames = [e for e, v in model.elements.items() if v.type == "frame2d"]
    at: dict[str, list[str]] = {}
    for e in frames:
        for n in model.elements[e].nodes:
            at.setdefault(n, []).append(e)

    def direction(e: str) -> np.ndarray:
        a, b = (np.array(model.nodes[n]) for n in model.elements[e].nodes)
        return (b - a) / np.linalg.norm(b - a)

    seen: set[str] = set()
    out: dict[str, tuple[str, ...]] = {}
    for e in frames:
        if e in seen:
            continue
        group, todo = [e], [e]
        seen.add(e)
        while todo:
            cur = todo.pop()
            for n in model.elements[cur].nodes:
                nxt = [o for o in at[n] if o != cur]
                if len(at[n]) == 2 and nxt[0] not in seen and \
                        abs(abs(direction(cur) @ direction(nxt[0])) - 1) < 1e-9:
                    seen.add(nxt[0])
                    group.append(nxt[0])
                    todo.append(nxt[0])
        order = [x for x in frames if x in group]
        out[order[0] if len(order) == 1 else f"{order[0]}..{order[-1]}"] = tuple(order)
    return out


def axial_forces(model: Model, per: str = "member") -> list[Candidate]:
    """Geometric stiffness with a coefficient N (N, tension positive).

    ``per``: 'member' (one N along each straight member, plus one for the whole structure when
    it has several members), 'element' (one N per element) or 'structure'.
    """
    frames = [e for e, v in model.elements.items() if v.type == "frame2d"]
    if not frames:
        return []
    groups = {"element": {e: (e,) for e in frames}, "structure": {"structure": tuple(frames)},
              "member": members(model)}[per]
    if per == "member" and len(groups) > 1:
        groups = {**groups, "structure": tuple(frames)}
    pos = model.dof_position
    out = []
    for where, ids in groups.items():
        xy1 = np.array([model.nodes[model.elements[e].nodes[0]] for e in ids])
        xy2 = np.array([model.nodes[model.elements[e].nodes[1]] for e in ids])
        kg = el.frame2d_geometric_stiffness(xy1, xy2, np.ones(len(ids)))
        dofs = np.array([[pos.get(f"{n}.{d}", -1) for n in model.elements[e].nodes
                          for d in el.FRAME_DOFS] for e in ids])
        block = Block(dofs, kg, np.zeros(len(ids), int), np.zeros(len(ids)), np.zeros(len(ids)))
        out.append(Candidate("axial-force", where, None, "stiffness", "N", (block,),
                             elements=ids))
    return out


def mass_proportional_damping(model: Model) -> list[Candidate]:
    blocks = tuple(Block(b.dofs, b.mats, np.zeros(len(b.group), int), np.zeros(len(b.group)),
                         np.zeros(len(b.group))) for b in model.mass.blocks)
    return [Candidate("mass-proportional-damping", "structure", None, "damping", "1/s", blocks)]


GENERATORS = {"support-spring": support_springs, "joint-spring": joint_springs,
              "lumped-mass": lumped_masses, "rotary-inertia": rotary_inertias,
              "damper": dampers, "axial-force": axial_forces,
              "mass-proportional-damping": mass_proportional_damping}


def library(model: Model, effects: Sequence[str] | None = None) -> list[Candidate]:
    """Every candidate of ``effects`` (default all but temperature) at every place."""
    chosen = effects or tuple(GENERATORS)
    return [c for name in chosen if name in GENERATORS for c in GENERATORS[name](model)]


# ----------------------------------------------------------------------------- releases

def condensed_block(model: Model, release: Release,
                    alpha: Mapping[str, float] | None = None) -> tuple[Block, float]:
    """−vvᵀ (the θ term of the condensed release) at the current α, and k_rr.

    The released stiffness is K − θ·vvᵀ with θ = 1/(k_rr + k) (exact static condensation).
    """
    rows = element_rows(model, "stiffness")
    pos = model.dof_position
    v = np.zeros(model.ndof)
    k_rr = 0.0
    at = pos.get(f"{release.node}.{release.dof}", -1)
    for eid, loc in release.ends:
        bi, row = rows[eid]
        b = model.stiffness.blocks[bi]
        s = _factor(model, "stiffness", bi, row, alpha)
        col = s * b.mats[row][:, loc]
        dofs = b.dofs[row].copy()
        if not release.to_ground:
            dofs[loc] = at
        keep = dofs >= 0
        np.add.at(v, dofs[keep], col[keep])
        k_rr += s * b.mats[row][loc, loc]
    idx = np.flatnonzero(v)
    return _unit_block(idx, -np.outer(v[idx], v[idx])), k_rr


def released_dof(release: Release, element: str | None) -> str:
    if release.to_ground:
        return f"{release.node}.{release.dof}"
    return f"{release.node}.{release.dof}:{element}"


def release_model(model: Model, rows: Mapping[str, Mapping[str, tuple[int, int]]],
                  release: Release, k0: float, parameter: str | None,
                  element: str | None = None) -> Model:
    """``model`` with the released DOF kept explicitly: a spring k₀ (+ Δk as ``parameter``).

    ``rows`` are :func:`element_rows` of the *original* model per family (block order is kept by
    every augmentation, so they stay valid). The new DOF is appended last, so measured DOF
    indices are unchanged; the elements' stiffness, damping and mass move onto it.
    """
    r = model.ndof
    ndof = r + 1
    at = model.dof_position.get(f"{release.node}.{release.dof}", -1)
    fams = {}
    for f in FAMILIES:
        fam = model.family(f)
        blocks = [Block(b.dofs.copy(), b.mats, b.group, b.weight, b.size) for b in fam.blocks]
        for eid, loc in release.ends:
            if eid in rows.get(f, {}):
                bi, row = rows[f][eid]
                blocks[bi].dofs[row, loc] = r
        fams[f] = Family(fam.names, tuple(blocks), ndof)
    dofs, unit = (([r], [[1.0]]) if release.to_ground else
                  ([at, r], el.two_node_spring(np.ones(1))[0]))
    spring = Block(np.array([dofs]), np.array([unit], float), np.array([-1]), np.array([k0]),
                   np.zeros(1))
    stiff = Family(fams["stiffness"].names, fams["stiffness"].blocks + (spring,), ndof)
    if parameter is not None:
        stiff = stiff.with_blocks((parameter,), (_unit_block(dofs, unit),))
    energy = {k: sp.block_diag([v, sp.csr_array((1, 1))]).tocsr()
              for k, v in model.energy.items()}
    return replace(model, dofs=model.dofs + (released_dof(release, element),),
                   stiffness=stiff, damping=fams["damping"], mass=fams["mass"], energy=energy)


# ----------------------------------------------------------------------------- building models

def restrict(model: Model, families: Sequence[str]) -> Model:
    """``model`` with parameters only in ``families`` (the others kept at their baseline)."""
    fams = {}
    for f in FAMILIES:
        fam = model.family(f)
        if f in families:
            fams[f] = fam
        else:
            fams[f] = Family((), tuple(Block(b.dofs, b.mats, np.full(len(b.group), -1),
                                             b.weight, b.size) for b in fam.blocks), fam.ndof)
    return replace(model, stiffness=fams["stiffness"], damping=fams["damping"],
                   mass=fams["mass"])


def with_parameter(model: Model, family: str, name: str, blocks: Sequence[Block]) -> Model:
    """``model`` with one more parameter ``name`` in ``family`` (blocks' group 0)."""
    fam = model.family(family).with_blocks((name,), tuple(blocks))
    return replace(model, **{family: fam})


def with_fixed(model: Model, family: str, blocks: Sequence[Block], value: float) -> Model:
    """``model`` with ``value``·blocks added to the baseline of ``family`` (no parameter)."""
    fam = model.family(family)
    extra = tuple(Block(b.dofs, b.mats, np.full(len(b.group), -1), np.full(len(b.group), value),
                        b.size) for b in blocks)
    return replace(model, **{family: Family(fam.names, fam.blocks + extra, fam.ndof)})


def families_of(model: Model) -> tuple[str, ...]:
    return tuple(f for f in FAMILIES if model.family(f).n)


@dataclass(frozen=True)
class Applied:
    """A candidate in a model: its parameter name and, for a release, the spring k₀."""

    candidate: Candidate
    parameter: str
    k0: float = 0.0
    k_rr: float = 0.0  # a release: the attached elements' stiffness at the released DOF

    def value(self, coefficient: float) -> float:
        """The physical value from the fitted coefficient (k₀ + Δk for a release)."""
        return self.k0 + coefficient


def augment(model: Model, applied: Sequence[Applied]) -> Model:
    """``model`` (already restricted to the updated families) with candidates as parameters."""
    rows = {f: element_rows(model, f) for f in FAMILIES}
    out = model
    for a in applied:
        c = a.candidate
        if c.release is not None:
            out = release_model(out, rows, c.release, a.k0, a.parameter, c.element)
        else:
            out = with_parameter(out, c.family, a.parameter, c.blocks)
    return out


def plausible(candidate: Candidate, value: float) -> tuple[bool, str]:
    """Sign and size checks of a physical value (stiffness, mass, damping positive)."""
    if not np.isfinite(value):
        return False, "not finite"
    if candidate.effect in ("axial-force", "temperature-stiffness"):
        return True, ""
    if value <= 0:
        return False, f"{candidate.effect} must be positive, got {value:.4g} {candidate.units}"
    return True, ""
