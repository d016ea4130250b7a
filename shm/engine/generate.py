"""Model documents for common structures (chains, plane frames, multi-span girders).

Each function returns the same dictionary a model YAML file holds, so a generated structure can be
written out with ``yaml.safe_dump`` and edited by hand, or built with ``model_from_dict``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

STEEL = {"E": 2.1e11, "density": 7850.0}


def chain(masses: Sequence[float], k: Sequence[float], c: Sequence[float] | float = 0.0,
          name: str = "chain", dampers: dict[str, dict] | None = None) -> dict[str, Any]:
    """A spring–dashpot chain like the paper's Fig. 1: element n joins mass n−1 and n."""
    n = len(masses)
    cs = [c] * n if isinstance(c, int | float) else list(c)
    doc: dict[str, Any] = {
        "name": name,
        "nodes": {f"m{i + 1}": [float(i + 1), 0.0] for i in range(n)},
        "elements": {f"e{i + 1}": {"type": "spring", "nodes": ([f"m{i}", f"m{i + 1}"] if i
                                                                 else ["m1"]),
                                   "dof": "ux", "k": float(k[i]), "c": float(cs[i])}
                     for i in range(n)},
        "masses": {f"m{i + 1}": float(m) for i, m in enumerate(masses)},
    }
    if dampers:
        doc["dampers"] = dampers
    return doc


def plane_frame(bays: int, storeys: int, bay_width: float = 6.0, storey_height: float = 3.5,
                divisions: int = 1, column: dict | None = None, beam: dict | None = None,
                group_by: str | None = None, damping: dict | None = None,
                name: str | None = None) -> dict[str, Any]:
    """A multi-bay, multi-storey plane frame with fixed column bases.

    Each member is split into ``divisions`` frame elements. ``group_by='member'`` gives one
    updating parameter per member (all its elements), ``'storey'`` one per storey.
    """
    column = column or {"A": 1.2e-2, "I": 2.0e-4}
    beam = beam or {"A": 8.0e-3, "I": 1.5e-4}
    nodes: dict[str, list[float]] = {}
    elements: dict[str, dict] = {}
    groups: dict[str, list[str]] = {}

    def node(x: float, y: float) -> str:
        key = f"x{round(x * 1000)}y{round(y * 1000)}"
        nodes.setdefault(key, [float(x), float(y)])
        return key

    def member(mid: str, a: tuple[float, float], b: tuple[float, float], section: str,
               group: str) -> None:
        for k in range(divisions):
            t0, t1 = k / divisions, (k + 1) / divisions
            n0 = node(a[0] + t0 * (b[0] - a[0]), a[1] + t0 * (b[1] - a[1]))
            n1 = node(a[0] + t1 * (b[0] - a[0]), a[1] + t1 * (b[1] - a[1]))
            eid = f"{mid}_{k + 1}" if divisions > 1 else mid
            elements[eid] = {"type": "frame2d", "nodes": [n0, n1], "material": "steel",
                             "section": section}
            groups.setdefault(group, []).append(eid)

    for s in range(storeys):
        y0, y1 = s * storey_height, (s + 1) * storey_height
        for c in range(bays + 1):
            x = c * bay_width
            member(f"c{s + 1}_{c + 1}", (x, y0), (x, y1), "column",
                   f"c{s + 1}_{c + 1}" if group_by == "member" else f"storey{s + 1}")
        for b in range(bays):
            member(f"b{s + 1}_{b + 1}", (b * bay_width, y1), ((b + 1) * bay_width, y1), "beam",
                   f"b{s + 1}_{b + 1}" if group_by == "member" else f"storey{s + 1}")
    doc: dict[str, Any] = {
        "name": name or f"frame-{bays}x{storeys}",
        "nodes": nodes,
        "materials": {"steel": dict(STEEL)},
        "sections": {"column": dict(column), "beam": dict(beam)},
        "elements": elements,
        "supports": {node(c * bay_width, 0.0): "fixed" for c in range(bays + 1)},
    }
    if damping:
        doc["damping"] = damping
    if group_by:
        doc["parameters"] = {"stiffness": groups, "damping": groups if damping else "none",
                             "mass": groups}
    return doc


def girder(spans: Sequence[float], elements_per_span: int = 4, section: dict | None = None,
           damping: dict | None = None, name: str = "girder") -> dict[str, Any]:
    """A continuous beam over several spans: pinned at the first support, rollers after."""
    section = section or {"A": 2.0e-2, "I": 4.0e-4}
    xs = [0.0]
    supports = {"g0": "pinned"}
    for span in spans:
        for _ in range(elements_per_span):
            xs.append(xs[-1] + span / elements_per_span)
        supports[f"g{len(xs) - 1}"] = ["uy"]
    doc: dict[str, Any] = {
        "name": name,
        "nodes": {f"g{i}": [round(x, 9), 0.0] for i, x in enumerate(xs)},
        "materials": {"steel": dict(STEEL)},
        "sections": {"deck": dict(section)},
        "elements": {f"e{i + 1}": {"type": "frame2d", "nodes": [f"g{i}", f"g{i + 1}"],
                                   "material": "steel", "section": "deck"}
                     for i in range(len(xs) - 1)},
        "supports": supports,
    }
    if damping:
        doc["damping"] = damping
    return doc
