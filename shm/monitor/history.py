"""``shm history``: the stored record as CSV or JSON, and an .rrd rebuilt from it."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping
from typing import Any

from shm.errors import ShmError
from shm.monitor.config import MonitorConfig, StructureConfig
from shm.monitor.jsonsafe import dumps
from shm.monitor.stages import Monitored
from shm.monitor.store import Store
from shm.monitor.viz import COUNTS, rebuild

FIXED = ["structure", "sequence", "time", "received", "status", "reason", "charted",
         "modes_paired", "modes_unpaired", "modes_missing", "residual", "alarms"]


def csv_rows(records: Iterable[Mapping[str, Any]]) -> tuple[list[str], list[list[Any]]]:
    """One row per estimate: fixed columns, then <element>.alpha and <element>.gamma."""
    records = list(records)
    elements: list[str] = []
    for r in records:
        for e in list(r.get("alpha", {})) + list(r.get("gamma", {})):
            if e not in elements:
                elements.append(e)
    header = FIXED + [f"{e}.{p}" for e in elements for p in ("alpha", "gamma")]
    rows = []
    for r in records:
        p = r.get("pairing", {})
        rows.append([
            r["structure"], r["sequence"], r["time"], r["received"], r["status"],
            r.get("reason") or r.get("detection", {}).get("note") or "",
            r.get("detection", {}).get("charted", False),
            " ".join(map(str, p.get("modes", []))), len(p.get("unpaired", {})),
            " ".join(map(str, p.get("missing", []))),
            "" if r.get("residual") is None else r["residual"],
            " ".join(f"{e}.{par}.{k}" for e, par, k in r.get("alarms", [])),
            *(r.get(par, {}).get(e, "") for e in elements for par in ("alpha", "gamma")),
        ])
    return header, rows


def export_csv(store: Store, structure: str | None = None) -> str:
    header, rows = csv_rows(store.records(structure))
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return out.getvalue()


def export_json(store: Store, structure: str | None = None) -> str:
    out = {"estimates": list(store.records(structure)), "alerts": store.alerts(structure),
           "rejected": store.rejected(structure)}
    if store.has_table("advisories"):  # stores written before advisories have none
        out["advisories"] = store.advisories(structure)
    return dumps(out, "the history export", indent=1)


def structures_for(store: Store, cfg: MonitorConfig | None) -> dict[str, Monitored]:
    """The stored structures' models: from the config, else built-in models of that name."""
    out = {}
    for name in store.structures():
        if cfg is not None and name in cfg.structures:
            out[name] = Monitored.build(cfg.structures[name])
            continue
        try:
            out[name] = Monitored.build(StructureConfig(name=name, model=name))
        except ShmError:
            raise ShmError(f"structure {name!r} is not in a config and not a built-in model "
                           "(give --config)", "--rrd") from None
    return out


def count_points(store: Store, structure: str) -> list[tuple[str, dict[str, int]]]:
    """Cumulative input counts at each accepted estimate, in arrival order."""
    events = [(r["received"], "rec", r) for r in store.records(structure)]
    events += [(r["received"], "rej", r) for r in store.rejected(structure)]
    events.sort(key=lambda e: (e[0], e[1]))
    counts = dict.fromkeys(COUNTS, 0)
    points, last_time = [], None
    for _received, kind, r in events:
        if kind == "rej":
            counts["rejected"] += 1
        else:
            counts["accepted"] += 1
            counts["unusable"] += r["status"] == "unusable"
            last_time = r["time"]
        if last_time is not None:
            points.append((last_time, dict(counts)))
    return points


def rebuild_rrd(store: Store, path: str, cfg: MonitorConfig | None = None,
                structure: str | None = None) -> int:
    """Write ``path`` from the store; returns the number of estimates drawn."""
    structures = structures_for(store, cfg)
    if structure:
        if structure not in structures:
            raise ShmError(f"no stored estimates of {structure!r}", "--structure")
        structures = {structure: structures[structure]}
    decided: dict[tuple, list[dict[str, Any]]] = {}  # the alerts table: held, then raised
    for a in store.alerts(structure):                  # (released) or suppressed
        decided.setdefault((a["structure"], a["sequence"], a["time"]), []).append(a)
    records = ({**r, "alerts": decided.get((r["structure"], r["sequence"], r["time"]),
                                           r.get("alerts", []))}
               for r in store.records(structure) if r["structure"] in structures)
    counts = {s: count_points(store, s) for s in structures}
    published = [v for v in (store.advisories(structure, published=True)
                             if store.has_table("advisories") else [])
                 if v["structure"] in structures]
    return rebuild(structures, records, path, counts, advisories=published)
