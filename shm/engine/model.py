"""Structural models from YAML: nodes, elements, supports, masses, damping, parameters.

A model yields the baseline K, C, M (scipy.sparse) and, per family, the preselected submatrices
Kₙ, Cₙ, Mₙ of Eqs. 7–9 as a :class:`~shm.engine.basis.Family`. DOFs are named ``<node>.<dof>``.

File format (see README for the full reference)::

    name: paper-beam
    nodes: {n0: [0, 0], n1: [0.1, 0], ...}
    materials: {steel: {E: 2.05e11, density: 7860}}
    sections: {bar: {A: 1.25e-3, I: 2.604e-7}}
    elements:
      e1: {type: frame2d, nodes: [n0, n1], material: steel, section: bar}
      s1: {type: spring, nodes: [m1], dof: ux, k: 1.0, c: 0.01}    # one node: to ground
    supports: {n0: fixed}                       # or a list of DOFs, or pinned
    masses: {n5: 1.5}                           # lumped; or {ux: .., uy: .., rz: ..}
    damping: {type: element-proportional, factor: 1.0e-3, baseline: 0}
    dampers: {d1: {nodes: [n10], dof: uy, c: 20.0}}
    parameters: {stiffness: each, damping: each, mass: each}   # or lists / {group: [ids]}

The file is read strictly (:mod:`shm.engine.document`): a key the format does not know at any
level (``suports:``, an element's ``secton:``, ``factor:`` of Rayleigh damping) or a key stated
twice is refused with its path and the closest known key — a typo must not silently give
another structure.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from shm.engine import elements as el
from shm.engine.basis import Block, Family
from shm.engine.document import as_number, check_keys, range_problem, read_yaml
from shm.errors import ShmError

FAMILIES = ("stiffness", "damping", "mass")
COEFFICIENT = {"stiffness": "alpha", "damping": "gamma", "mass": "beta"}
CANONICAL_DOFS = ("ux", "uy", "rz")
ELEMENT_TYPES = ("frame2d", "truss2d", "spring")
DAMPING_TYPES = ("none", "element-proportional", "rayleigh")
# The keys a model file may state, per level (and per element or damping type): anything else
# is a typo (``suports:`` would silently free the beam) and is refused, naming the closest key.
TOP_KEYS = ("name", "nodes", "materials", "sections", "elements", "supports", "masses",
            "damping", "dampers", "parameters")
MATERIAL_KEYS = ("E", "density")
SECTION_KEYS = ("A", "I")
ELEMENT_KEYS = {"frame2d": ("type", "nodes", "material", "section", "mass"),
                "truss2d": ("type", "nodes", "material", "section", "mass"),
                "spring": ("type", "nodes", "dof", "k", "c")}
ELEMENT_MASSES = ("consistent", "lumped")
DAMPER_KEYS = ("nodes", "dof", "c")
DAMPING_KEYS = {"none": ("type",),
                "element-proportional": ("type", "factor", "baseline"),
                "rayleigh": ("type", "mass_factor", "stiffness_factor", "baseline")}


@dataclass(frozen=True)
class Element:
    """What an element is, for drawing and reporting (matrices live in the families)."""

    id: str
    type: str
    nodes: tuple[str, ...]


def remembered(store: dict, key, build: Callable[[], Any], limit: int,
               worth: Callable[[Any], bool] = lambda value: True) -> Any:
    """``store[key]``, built by ``build()`` the first time and kept when ``worth`` it; at most
    ``limit`` kept (a stream of ever new keys starts over). One lookup: another thread may
    clear ``store`` in between."""
    value = store.get(key)
    if value is None:
        value = build()
        if worth(value):
            if len(store) >= limit:
                store.clear()
            store[key] = value
    return value


@dataclass(frozen=True)
class Model:
    """A linear structural model: baseline K, C, M and the families of updating submatrices."""

    name: str
    nodes: Mapping[str, tuple[float, float]]
    dofs: tuple[str, ...]
    elements: Mapping[str, Element]
    stiffness: Family
    damping: Family
    mass: Family
    source: str = "<model>"
    energy: Mapping[str, sp.csr_array] = field(default_factory=dict, repr=False)

    @property
    def ndof(self) -> int:
        return len(self.dofs)

    @cached_property
    def dof_position(self) -> dict[str, int]:
        return {d: k for k, d in enumerate(self.dofs)}

    @cached_property
    def memo(self) -> dict:
        """What is derived from the model once and reused (e.g. its parameterizations)."""
        return {}

    def __getstate__(self) -> dict:
        """Pickled (e.g. into a diagnosis process) without :attr:`memo`: rebuilt there."""
        return {k: v for k, v in self.__dict__.items() if k != "memo"}

    def family(self, name: str) -> Family:
        return {"stiffness": self.stiffness, "damping": self.damping, "mass": self.mass}[name]

    @property
    def K(self) -> sp.csr_array:
        return self.stiffness.baseline()

    @property
    def C(self) -> sp.csr_array:
        return self.damping.baseline()

    @property
    def M(self) -> sp.csr_array:
        return self.mass.baseline()

    def dof_indices(self, names: Sequence[str], source: str = "dofs") -> np.ndarray:
        """Positions of named DOFs; an unknown name raises a ShmError naming it."""
        pos = self.dof_position
        missing = [n for n in names if n not in pos]
        if missing:
            raise ShmError(f"unknown DOF {missing[0]!r} for model {self.name!r}"
                           + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""),
                           source)
        return np.array([pos[n] for n in names], dtype=int)

    def coefficients(self, family: str, values: Mapping[str, float] | None) -> np.ndarray:
        """A {parameter: value} mapping as a vector over ``family``'s parameters."""
        fam = self.family(family)
        vec = np.zeros(fam.n)
        index = {n: k for k, n in enumerate(fam.names)}
        for key, v in (values or {}).items():
            if key not in index:
                raise ShmError(f"unknown {family} parameter {key!r} (known: "
                               f"{', '.join(fam.names) or 'none'})", self.source)
            vec[index[key]] = v
        return vec

    def matrices(self, alpha: Mapping[str, float] | None = None,
                 beta: Mapping[str, float] | None = None,
                 gamma: Mapping[str, float] | None = None
                 ) -> tuple[sp.csr_array, sp.csr_array, sp.csr_array]:
        """K', C', M' = baseline + Σ corrections·submatrices (Eqs. 7–9)."""
        K = self.K + self.stiffness.combine(self.coefficients("stiffness", alpha))
        C = self.C + self.damping.combine(self.coefficients("damping", gamma))
        M = self.M + self.mass.combine(self.coefficients("mass", beta))
        return K, C, M

    def dense_matrices(self, alpha: Mapping[str, float] | None = None,
                       beta: Mapping[str, float] | None = None,
                       gamma: Mapping[str, float] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`matrices` as dense arrays from cached stacks: for many evaluations of a small
        model (a few µs each where sparse assembly takes a millisecond)."""
        return (self.stiffness.dense_combine(self.coefficients("stiffness", alpha)),
                self.damping.dense_combine(self.coefficients("damping", gamma)),
                self.mass.dense_combine(self.coefficients("mass", beta)))

    def node_of(self, dof: str) -> str:
        return dof.rsplit(".", 1)[0]


# ----------------------------------------------------------------------------- loading

def load_model(path_or_name: str | Path) -> Model:
    """Load a model file, or a built-in model by name (``paper-beam``, ``paper-4dof``, …)."""
    path = Path(path_or_name)
    if not path.exists() and not path.suffix:
        builtin = resources.files("shm") / "models" / f"{path_or_name}.yaml"
        if builtin.is_file():
            return model_from_dict(read_yaml(builtin.read_text(), str(path_or_name)),
                                   str(path_or_name))
        raise ShmError(f"no such file, and no built-in model of that name (built-in: "
                       f"{', '.join(builtin_models())})", str(path_or_name))
    try:
        text = path.read_text()
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    return model_from_dict(read_yaml(text, str(path)), str(path))


def builtin_models() -> list[str]:
    folder = resources.files("shm") / "models"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


class _Reader:
    """Typed access to a YAML mapping, raising ShmError with the dotted field name."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, message: str) -> ShmError:
        return ShmError(message, self.source, where)

    def keys(self, obj: Mapping, known: Sequence[str], where: str) -> Mapping:
        """``obj`` when it states only ``known`` keys; else the error naming the first other."""
        check_keys(obj, known, self.source, where)
        return obj

    def mapping(self, obj: Any, where: str, required: bool = True) -> Mapping:
        if obj is None and not required:
            return {}
        if not isinstance(obj, Mapping):
            raise self.fail(where, "must be a mapping" + ("" if obj is not None else
                                                           " (missing)"))
        return obj

    def number(self, obj: Mapping, key: str, where: str, default: float | None = None,
               positive: bool = False, nonnegative: bool = False) -> float:
        value = obj.get(key, default)
        if value is None:
            raise self.fail(f"{where}.{key}", "missing")
        value = as_number(value)
        if value is None:
            raise self.fail(f"{where}.{key}", f"must be a number, got {obj.get(key)!r}")
        value = float(value)
        problem = range_problem(value, lo=0.0 if positive or nonnegative else None,
                                open_lo=positive)
        if problem:
            raise self.fail(f"{where}.{key}", problem)
        return value

    def ref(self, name: Any, table: Mapping, where: str, what: str) -> Any:
        if not isinstance(name, str) or name not in table:
            close = difflib.get_close_matches(str(name), list(map(str, table)), n=1)
            raise self.fail(where, f"unknown {what} {name!r}"
                            + (f" (did you mean {close[0]!r}?)" if close else ""))
        return table[name]


@dataclass
class _Pieces:
    """Element matrices collected per family before parameter groups are known."""

    members: dict[str, list] = field(default_factory=lambda: {f: [] for f in FAMILIES})

    def add(self, family: str, ids: list[str], dofs: np.ndarray, mats: np.ndarray,
            weight: np.ndarray | float = 1.0, size: np.ndarray | float = 0.0) -> None:
        n = len(ids)
        self.members[family].append((list(ids), dofs, mats, np.broadcast_to(weight, (n,)),
                                     np.broadcast_to(size, (n,))))


def model_from_dict(data: Any, source: str = "<model>") -> Model:
    """Build a :class:`Model` from a decoded YAML document (errors name ``source``)."""
    r = _Reader(source)
    data = r.keys(r.mapping(data, "model"), TOP_KEYS, "")
    name = data.get("name") or Path(source).stem
    nodes = _nodes(r, data)
    materials = _table(r, data, "materials", MATERIAL_KEYS)
    sections = _table(r, data, "sections", SECTION_KEYS)
    raw_elements = r.mapping(data.get("elements"), "elements")
    if not raw_elements:
        raise r.fail("elements", "must define at least one element")

    elements, node_dofs = {}, {n: [] for n in nodes}
    for eid, spec in raw_elements.items():
        spec = r.mapping(spec, f"elements.{eid}")
        etype = spec.get("type")
        if etype not in ELEMENT_TYPES:
            raise r.fail(f"elements.{eid}.type", f"must be one of {', '.join(ELEMENT_TYPES)},"
                         f" got {etype!r}")
        r.keys(spec, ELEMENT_KEYS[etype], f"elements.{eid}")
        if spec.get("mass", "consistent") not in ELEMENT_MASSES:
            raise r.fail(f"elements.{eid}.mass", f"must be {' or '.join(ELEMENT_MASSES)}, got "
                         f"{spec['mass']!r}")
        enodes = spec.get("nodes")
        want = (1, 2) if etype == "spring" else (2,)
        if not isinstance(enodes, list) or len(enodes) not in want:
            raise r.fail(f"elements.{eid}.nodes", f"must list {' or '.join(map(str, want))} "
                         "node ids")
        for k, nid in enumerate(enodes):
            r.ref(nid, nodes, f"elements.{eid}.nodes[{k}]", "node")
        if len(set(enodes)) != len(enodes):
            raise r.fail(f"elements.{eid}.nodes", "connects a node to itself")
        elements[str(eid)] = Element(str(eid), etype, tuple(enodes))
        dof_names = ([spec.get("dof", "ux")] if etype == "spring" else
                     el.FRAME_DOFS if etype == "frame2d" else el.TRUSS_DOFS)
        for nid in enodes:
            node_dofs[nid].extend(dof_names)

    dampers = r.mapping(data.get("dampers"), "dampers", required=False)
    for did, spec in dampers.items():
        spec = r.keys(r.mapping(spec, f"dampers.{did}"), DAMPER_KEYS, f"dampers.{did}")
        dn = spec.get("nodes")
        if not isinstance(dn, list) or len(dn) not in (1, 2):
            raise r.fail(f"dampers.{did}.nodes", "must list 1 or 2 node ids")
        for k, nid in enumerate(dn):
            r.ref(nid, nodes, f"dampers.{did}.nodes[{k}]", "node")
            node_dofs[nid].append(spec.get("dof", "ux"))

    masses = r.mapping(data.get("masses"), "masses", required=False)
    for nid in masses:
        r.ref(nid, nodes, f"masses.{nid}", "node")

    fixed = _supports(r, data, node_dofs)
    dofs = tuple(f"{n}.{d}" for n in nodes for d in _ordered(node_dofs[n])
                 if (n, d) not in fixed)
    if not dofs:
        raise r.fail("supports", "leave no free DOF")
    index = {d: k for k, d in enumerate(dofs)}

    def dof_map(node_list: Sequence[str], names: Sequence[str]) -> list[int]:
        return [index.get(f"{n}.{d}", -1) for n in node_list for d in names]

    pieces = _Pieces()
    energy = _element_matrices(r, raw_elements, elements, nodes, materials, sections, data,
                               dof_map, pieces, len(dofs))
    _discrete(r, dampers, masses, node_dofs, dof_map, pieces)

    groups = r.keys(r.mapping(data.get("parameters"), "parameters", required=False), FAMILIES,
                    "parameters")
    fams = {f: _family(r, f, pieces.members[f], groups.get(f, "each"), len(dofs))
            for f in FAMILIES}
    return Model(name=str(name), nodes=nodes, dofs=dofs, elements=elements, source=source,
                 energy=energy, **fams)


def _table(r: _Reader, data: Mapping, name: str, known: Sequence[str]) -> Mapping:
    """``data[name]`` (materials, sections): a mapping of ids to mappings of ``known`` keys,
    each checked whether an element uses it or not (a typo in an unused one is still one)."""
    table = r.mapping(data.get(name), name, required=False)
    for key, spec in table.items():
        r.keys(r.mapping(spec, f"{name}.{key}"), known, f"{name}.{key}")
    return table


def _nodes(r: _Reader, data: Mapping) -> dict[str, tuple[float, float]]:
    raw = r.mapping(data.get("nodes"), "nodes")
    if not raw:
        raise r.fail("nodes", "must define at least one node")
    nodes = {}
    for nid, xy in raw.items():
        coords = [as_number(v) for v in xy] if isinstance(xy, list) else []
        if len(coords) != 2 or None in coords or not np.all(np.isfinite(coords)):
            raise r.fail(f"nodes.{nid}", f"must be [x, y] coordinates, got {xy!r}")
        if "." in str(nid):
            raise r.fail(f"nodes.{nid}", "a node id must not contain '.'")
        nodes[str(nid)] = (float(coords[0]), float(coords[1]))
    return nodes


def _ordered(names: list[str]) -> list[str]:
    unique = set(names)
    return [d for d in CANONICAL_DOFS if d in unique] + sorted(unique - set(CANONICAL_DOFS))


def _supports(r: _Reader, data: Mapping, node_dofs: dict) -> set[tuple[str, str]]:
    fixed = set()
    for nid, spec in r.mapping(data.get("supports"), "supports", required=False).items():
        if nid not in node_dofs:
            raise r.fail(f"supports.{nid}", f"unknown node {nid!r}")
        have = set(node_dofs[nid])
        if spec == "fixed":
            names = list(have)
        elif spec == "pinned":
            names = [d for d in ("ux", "uy") if d in have]
        elif isinstance(spec, list):
            names = spec
            bad = [d for d in names if d not in have]
            if bad:
                raise r.fail(f"supports.{nid}", f"node has no DOF {bad[0]!r} "
                             f"(it has {', '.join(_ordered(node_dofs[nid])) or 'none'})")
        else:
            raise r.fail(f"supports.{nid}", "must be 'fixed', 'pinned' or a list of DOFs")
        fixed.update((nid, d) for d in names)
    return fixed


def _element_matrices(r, raw, elements, nodes, materials, sections, data, dof_map, pieces,
                      ndof) -> dict[str, sp.csr_array]:
    """Vectorized element kernels per type; fills stiffness/mass/damping pieces."""
    damping = r.mapping(data.get("damping"), "damping", required=False)
    dtype = damping.get("type", "none")
    if dtype not in DAMPING_TYPES:
        raise r.fail("damping.type", f"must be one of {', '.join(DAMPING_TYPES)}, got {dtype!r}")
    r.keys(damping, DAMPING_KEYS[dtype], "damping")
    d_weight = r.number(damping, "baseline", "damping", default=1.0, nonnegative=True)
    energy_parts: dict[str, list] = {"axial": [], "bending": []}

    for etype in ("frame2d", "truss2d"):
        ids = [e for e, v in elements.items() if v.type == etype]
        if not ids:
            continue
        mat = [r.ref(raw[e].get("material"), materials, f"elements.{e}.material", "material")
               for e in ids]
        sec = [r.ref(raw[e].get("section"), sections, f"elements.{e}.section", "section")
               for e in ids]
        E = np.array([r.number(m, "E", f"materials.{raw[e]['material']}", positive=True)
                      for e, m in zip(ids, mat, strict=True)])
        rho = np.array([r.number(m, "density", f"materials.{raw[e]['material']}",
                                 nonnegative=True) for e, m in zip(ids, mat, strict=True)])
        A = np.array([r.number(s, "A", f"sections.{raw[e]['section']}", positive=True)
                      for e, s in zip(ids, sec, strict=True)])
        xy1 = np.array([nodes[elements[e].nodes[0]] for e in ids])
        xy2 = np.array([nodes[elements[e].nodes[1]] for e in ids])
        for e, a, b in zip(ids, xy1, xy2, strict=True):
            if np.allclose(a, b):
                raise r.fail(f"elements.{e}.nodes", "has zero length")
        lumped = np.array([raw[e].get("mass", "consistent") == "lumped" for e in ids])
        names = el.FRAME_DOFS if etype == "frame2d" else el.TRUSS_DOFS
        dofs = np.array([dof_map(elements[e].nodes, names) for e in ids])
        if etype == "frame2d":
            I = np.array([r.number(s, "I", f"sections.{raw[e]['section']}", positive=True)
                          for e, s in zip(ids, sec, strict=True)])
            k_ax, k_b = el.frame2d_stiffness(xy1, xy2, E, A, I)
            k = k_ax + k_b
            m = el.frame2d_mass(xy1, xy2, rho, A, lumped)
            energy_parts["axial"].append((dofs, k_ax))
            energy_parts["bending"].append((dofs, k_b))
        else:
            k = el.truss2d_stiffness(xy1, xy2, E, A)
            m = el.truss2d_mass(xy1, xy2, rho, A, lumped)
            energy_parts["axial"].append((dofs, k))
        length = np.hypot(*(xy2 - xy1).T)
        pieces.add("stiffness", ids, dofs, k)
        pieces.add("mass", ids, dofs, m, size=rho * A * length)
        if dtype == "element-proportional":
            factor = r.number(damping, "factor", "damping", positive=True)
            pieces.add("damping", ids, dofs, factor * k, weight=d_weight)
        elif dtype == "rayleigh":
            a = r.number(damping, "mass_factor", "damping", default=0.0, nonnegative=True)
            b = r.number(damping, "stiffness_factor", "damping", default=0.0, nonnegative=True)
            pieces.add("damping", ids, dofs, a * m + b * k, weight=d_weight)

    springs = [e for e, v in elements.items() if v.type == "spring"]
    for nn in (1, 2):
        ids = [e for e in springs if len(elements[e].nodes) == nn]
        if not ids:
            continue
        dofs = np.array([dof_map(elements[e].nodes, [raw[e].get("dof", "ux")]) for e in ids])
        k = np.array([r.number(raw[e], "k", f"elements.{e}", positive=True) for e in ids])
        c = np.array([r.number(raw[e], "c", f"elements.{e}", default=0.0, nonnegative=True)
                      for e in ids])
        unit = el.two_node_spring(np.ones(len(ids)))[:, :nn, :nn]
        pieces.add("stiffness", ids, dofs, k[:, None, None] * unit)
        energy_parts["axial"].append((dofs, k[:, None, None] * unit))
        has_c = c > 0
        if has_c.any():
            pieces.add("damping", [e for e, h in zip(ids, has_c, strict=True) if h],
                       dofs[has_c], (c[:, None, None] * unit)[has_c])
    return {name: Family(("all",), tuple(
        Block(d, m, np.zeros(len(d), int), np.ones(len(d)), np.zeros(len(d)))
        for d, m in parts), ndof).baseline() for name, parts in energy_parts.items() if parts}


def _discrete(r, dampers, masses, node_dofs, dof_map, pieces) -> None:
    for did, spec in dampers.items():
        dn = spec["nodes"]
        c = r.number(spec, "c", f"dampers.{did}", positive=True)
        dofs = np.array([dof_map(dn, [spec.get("dof", "ux")])])
        pieces.add("damping", [str(did)], dofs, c * el.two_node_spring(np.ones(1))[:, :len(dn),
                                                                                  :len(dn)])
    for nid, spec in masses.items():
        names = _ordered(node_dofs[nid])
        if as_number(spec) is not None:
            values = {d: float(as_number(spec)) for d in names if d != "rz"}
        else:
            spec = r.mapping(spec, f"masses.{nid}")
            bad = [d for d in spec if d not in names]
            if bad:
                raise r.fail(f"masses.{nid}.{bad[0]}", f"node {nid!r} has no DOF {bad[0]!r}")
            values = {d: r.number(spec, d, f"masses.{nid}", nonnegative=True) for d in spec}
        if any(v < 0 or not np.isfinite(v) for v in values.values()):
            raise r.fail(f"masses.{nid}", "must be ≥ 0")
        dofs = np.array([dof_map([nid], list(values))])
        mats = np.diag(list(values.values()))[None]
        translational = max([v for d, v in values.items() if d != "rz"] or [0.0])
        pieces.add("mass", [str(nid)], dofs, mats, size=translational)


def _family(r: _Reader, family: str, members: list, spec: Any, ndof: int) -> Family:
    """Resolve parameter groups: 'each', 'none', [ids] (each its own) or {group: [ids]}."""
    all_ids = [i for ids, *_ in members for i in ids]
    where = f"parameters.{family}"
    if spec == "each":
        groups = {i: [i] for i in all_ids}
    elif spec in ("none", None):
        groups = {}
    elif isinstance(spec, list):
        groups = {str(i): [str(i)] for i in spec}
    elif isinstance(spec, Mapping):
        groups = {}
        for g, ids in spec.items():
            if not isinstance(ids, list) or not ids:
                raise r.fail(f"{where}.{g}", "must be a non-empty list of element ids")
            groups[str(g)] = [str(i) for i in ids]
    else:
        raise r.fail(where, "must be 'each', 'none', a list of ids or {group: [ids]}")
    member_group = {}
    for k, (g, ids) in enumerate(groups.items()):
        for i in ids:
            if i not in all_ids:
                raise r.fail(f"{where}.{g}", f"{i!r} has no {family} term to update")
            if i in member_group:
                raise r.fail(f"{where}.{g}", f"{i!r} is already in another group")
            member_group[i] = k
    blocks = tuple(Block(np.asarray(dofs, int), np.asarray(mats, float),
                         np.array([member_group.get(i, -1) for i in ids], int),
                         np.asarray(weight, float), np.asarray(size, float))
                   for ids, dofs, mats, weight, size in members)
    return Family(tuple(groups), blocks, ndof)
