"""Rerun output: per structure, every element's α and γ with their limits on the
``measurement_time`` timeline, alarms as events, fit quality, input counts, and the structure
drawn with each element coloured by its current α — plus a blueprint for reviewing a whole
history.

Entity paths (``s`` the structure, ``e`` an element)::

    /s/elements/e/alpha, /s/elements/e/gamma   Scalars [estimate, EWMA, control, absolute limit]
    /s/alarms                                   TextLog: one entry per raised/cleared alarm
    /s/fit/mac, /s/fit/frequency_error      Scalars, one per configured mode (NaN: unpaired)
    /s/fit/residual, /s/fit/modes           CMCM relative residual; [paired, unpaired, missing]
    /s/input/counts                  Scalars [accepted, unusable, rejected, duplicates, dropped]
    /s/map                                      LineStrips2D coloured by α (red: stiffness lost)
    /s/advisories                               TextLog: model-form advisories, adoptions
    /s/advisories/misfit                        Scalars [before, after]: diagnosis misfit/noise

The same :class:`RerunSink` draws live batches and rebuilds a recording from the store.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shm.monitor.stages import Monitored

log = logging.getLogger(__name__)
TIMELINE = "measurement_time"
SERIES = ["estimate", "EWMA", "control limit", "absolute limit"]
SERIES_COLORS = {"alpha": [[70, 130, 220], [20, 20, 120], [240, 160, 30], [220, 30, 30]],
                 "gamma": [[60, 170, 110], [10, 90, 40], [240, 160, 30], [220, 30, 30]]}
COUNTS = ["accepted", "unusable", "rejected", "duplicates", "dropped", "charted", "not charted"]
COLUMNS_FROM = 16  # series at least this long are sent as columns
ALPHA_RED = -0.3  # α drawn fully red
ALPHA_AXIS = (-0.4, 0.1)


def blueprint(structures: Mapping[str, Monitored]):
    """Tabs per structure: damage map and alarms on top, α / γ / fit grids below."""
    import rerun.blueprint as rrb

    whole = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.infinite())

    axis = rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                  end=rrb.TimeRangeBoundary.infinite()))

    def series(origin: str, name: str, y: tuple[float, float] | None = None):
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=whole, axis_x=axis,
                                  axis_y=rrb.ScalarAxis(range=y) if y else None,
                                  plot_legend=rrb.PlotLegend(visible=False))

    tabs = []
    for s, m in structures.items():
        alpha = rrb.Grid(*[series(f"/{s}/elements/{e}/alpha", f"{e} α", ALPHA_AXIS)
                           for e in m.elements], name=f"{s}: α (stiffness)")
        gamma = rrb.Grid(*[series(f"/{s}/elements/{e}/gamma", f"{e} γ") for e in m.elements],
                         name=f"{s}: γ (damping)")
        fit = rrb.Grid(series(f"/{s}/fit/mac", "MAC (updated model)"),
                       series(f"/{s}/fit/frequency_error", "frequency error"),
                       series(f"/{s}/fit/residual", "CMCM relative residual"),
                       series(f"/{s}/fit/chi2", "fit χ²/ν (about 1 within noise)"),
                       series(f"/{s}/fit/modes", "modes paired / unpaired / missing"),
                       series(f"/{s}/input", "input counts"), name=f"{s}: fit & input")
        (x0, x1), (y0, y1) = _bounds(m)
        bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[y0, y1])
        top = rrb.Horizontal(rrb.Spatial2DView(origin=f"/{s}/map", name=f"{s}: damage map",
                                               visual_bounds=bounds),
                             rrb.TextLogView(origin=f"/{s}/alarms", name=f"{s}: alarms"),
                             column_shares=[3, 2])
        tabs.append(rrb.Vertical(top, rrb.Tabs(alpha, gamma, fit), row_shares=[2, 3],
                                 name=s))
    root = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
    panel = rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed")
    return rrb.Blueprint(root, panel, collapse_panels=True)


def _bounds(m: Monitored) -> tuple[tuple[float, float], tuple[float, float]]:
    """A view of the structure with a margin (a flat beam gets some height)."""
    xy = np.array(list(m.model.nodes.values()), float)
    lo, hi = xy.min(0), xy.max(0)
    span = max(float(np.max(hi - lo)), 1e-9)
    cx, cy = (lo + hi) / 2
    half_x = max(hi[0] - lo[0], 0.3 * span) / 2 + 0.08 * span
    half_y = max(hi[1] - lo[1], 0.3 * span) / 2 + 0.08 * span
    return (cx - half_x, cx + half_x), (cy - half_y, cy + half_y)


def _nan(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _time64(iso: str) -> np.datetime64:
    return np.datetime64(iso.rstrip("Z"), "ns")


def alpha_color(alpha: float | None) -> list[int]:
    """Green (α ≥ 0) through yellow to red (α ≤ ALPHA_RED); grey when unknown."""
    if alpha is None or not math.isfinite(alpha):
        return [150, 150, 150]
    t = min(max(alpha / ALPHA_RED, 0.0), 1.0)
    return [int(40 + 215 * min(1.0, 2 * t)), int(180 * min(1.0, 2 * (1 - t))), 40]


def viewer_reachable(url: str, timeout: float = 1.0) -> bool:
    """Whether a viewer listens at a rerun+http://host:port/proxy URL (a sink to a viewer
    that is not there stalls the recording for seconds per message)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "http://", 1))
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 9876),
                                      timeout=timeout):
            return True
    except OSError:
        return False


class RerunSink:
    """One recording for a run (file and/or a viewer), fed with records, alerts and counts."""

    def __init__(self, structures: Mapping[str, Monitored], file: str | None = None,
                 connect: str | None = None, recording_id: str = "shm-monitor",
                 application_id: str = "shm-monitor"):
        import rerun as rr

        self.rr = rr
        self.structures = dict(structures)
        batching = None if connect else rr.ChunkBatcherConfig(
            flush_tick=5.0, flush_num_bytes=8_000_000, flush_num_rows=200_000)
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id,
                                      batcher_config=batching)
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        sinks = []
        if file:
            Path(file).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(file))
        if connect and viewer_reachable(connect):
            sinks.append(rr.GrpcSink(connect))
        elif connect:
            log.warning("Rerun viewer %s cannot be reached; recording to %s only", connect,
                        file or "nothing")
        self.enabled = bool(sinks)
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=blueprint(self.structures))
        self.file = file
        self.pace: Callable[[], None] = lambda: None  # called before each Rerun call
        # short series go through the batcher (which merges them into few chunks);
        # send_columns makes one chunk per call, which pays for long series only
        self.columns_from = COLUMNS_FROM
        self._styles()

    def _styles(self) -> None:
        rr = self.rr
        for s, m in self.structures.items():
            for e in m.elements:
                for p in ("alpha", "gamma"):
                    self.rec.log(f"/{s}/elements/{e}/{p}", rr.SeriesLines(
                        names=[f"{e} {p} {n}" for n in SERIES], colors=SERIES_COLORS[p],
                        widths=[1.0, 2.5, 1.5, 1.5]), static=True)
                    self.rec.log(f"/{s}/elements/{e}/{p}/band", rr.SeriesLines(
                        names=[f"{e} {p} −2σ", f"{e} {p} +2σ"], colors=[[160, 160, 160]] * 2,
                        widths=[0.5, 0.5]), static=True)
            modes = [f"mode {n}" for n in m.cfg.modes]
            self.rec.log(f"/{s}/fit/mac", rr.SeriesLines(names=modes), static=True)
            self.rec.log(f"/{s}/fit/frequency_error", rr.SeriesLines(names=modes), static=True)
            self.rec.log(f"/{s}/fit/modes", rr.SeriesLines(
                names=["paired", "unpaired", "missing"]), static=True)
            self.rec.log(f"/{s}/fit/chi2", rr.SeriesLines(names=["χ²/ν"]), static=True)
            self.rec.log(f"/{s}/input/counts", rr.SeriesLines(names=COUNTS), static=True)

    # -- data -----------------------------------------------------------------------------

    def records(self, records: Sequence[Mapping[str, Any]]) -> None:
        """Draw accepted estimates (in time order) of any structures."""
        if not self.enabled or not records:
            return
        by_structure: dict[str, list[Mapping[str, Any]]] = {}
        for r in records:
            if r["structure"] in self.structures:
                by_structure.setdefault(r["structure"], []).append(r)
        for s, recs in by_structure.items():
            self._structure_records(s, recs)

    def _series(self, entity: str, times: list[np.datetime64], rows: list[list[float]]
                ) -> None:
        rr = self.rr
        if not rows:
            return
        self.pace()
        if len(rows) < self.columns_from:
            for t, row in zip(times, rows, strict=True):
                self.rec.set_time(TIMELINE, timestamp=t)
                self.rec.log(entity, rr.Scalars(row))
            return
        width = len(rows[0])
        values = np.asarray(rows, float).reshape(-1)
        self.rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, timestamp=np.array(
            times))], columns=rr.Scalars.columns(scalars=values).partition([width] * len(rows)))

    def _structure_records(self, s: str, recs: Sequence[Mapping[str, Any]]) -> None:
        m = self.structures[s]
        updated = [r for r in recs if r["status"] == "updated"]
        times = [_time64(r["time"]) for r in updated]
        for e in m.elements:
            for p in ("alpha", "gamma"):
                rows, band = [], []
                for r in updated:
                    chart = r.get("charts", {}).get(e, {}).get(p, [None] * 4)
                    value = _nan(r[p].get(e))
                    rows.append([value, *(_nan(v) for v in chart[1:])])
                    sd = _nan(r.get("std", {}).get(p, {}).get(e))
                    band.append([value - 2 * sd, value + 2 * sd])
                self._series(f"/{s}/elements/{e}/{p}", times, rows)
                self._series(f"/{s}/elements/{e}/{p}/band", times, band)  # ±2σ of the update
        self._fit(s, m, updated, times)
        all_times = [_time64(r["time"]) for r in recs]
        pairing = [r["pairing"] for r in recs]
        self._series(f"/{s}/fit/modes", all_times,
                     [[len(p["modes"]), len(p["unpaired"]), len(p["missing"])]
                      for p in pairing])
        step = 1 if len(recs) < self.columns_from else max(1, len(recs) // 20)
        for k, r in enumerate(recs):
            if k % step == 0 or k == len(recs) - 1 or r.get("alerts"):
                self._map(s, m, r)
            for a in r.get("alerts", []):
                self._alert(a)

    def _fit(self, s: str, m: Monitored, updated: Sequence[Mapping[str, Any]],
             times: list[np.datetime64]) -> None:
        self._series(f"/{s}/fit/residual", times, [[_nan(r["residual"])] for r in updated])
        tests = [r.get("fit_test") or {} for r in updated]
        self._series(f"/{s}/fit/chi2", times, [[_nan(t.get("chi2")) / _nan(t.get("dof"))
                                                 if t.get("dof") else math.nan] for t in tests])
        macs, errors = [], []
        for r in updated:
            by_mode = dict(zip(r["pairing"]["modes"], r.get("fit") or [], strict=False))
            macs.append([_nan(by_mode[n]["mac"]) if n in by_mode else math.nan
                         for n in m.cfg.modes])
            errors.append([_nan(by_mode[n]["frequency_error"]) if n in by_mode else math.nan
                           for n in m.cfg.modes])
        self._series(f"/{s}/fit/mac", times, macs)
        self._series(f"/{s}/fit/frequency_error", times, errors)

    def _map(self, s: str, m: Monitored, r: Mapping[str, Any]) -> None:
        rr = self.rr
        self.pace()
        nodes = m.model.nodes
        strips, colors, labels, radii = [], [], [], []
        active = {(e, p) for e, p, _k in r.get("alarms", [])}
        span = max(1e-9, np.ptp([xy[0] for xy in nodes.values()]),
                   np.ptp([xy[1] for xy in nodes.values()]))
        for e in m.elements:
            el = m.model.elements[e]
            pts = [list(nodes[n]) for n in el.nodes]
            if len(pts) == 1:  # a spring to ground: a short tick
                pts.append([pts[0][0], pts[0][1] - 0.05 * span])
            chart = r.get("charts", {}).get(e, {}).get("alpha", [None, None])
            value = chart[1] if chart[1] is not None else r.get("alpha", {}).get(e)
            strips.append(pts)
            colors.append(alpha_color(value))
            flag = " ALARM" if (e, "alpha") in active or (e, "gamma") in active else ""
            labels.append(f"{e} α={value:+.2f}{flag}" if flag and value is not None else e)
            radii.append(0.014 * span if flag else 0.008 * span)
        self.rec.set_time(TIMELINE, timestamp=_time64(r["time"]))
        self.rec.log(f"/{s}/map", rr.LineStrips2D(strips, colors=colors, labels=labels,
                                                 radii=radii, show_labels=True))

    def _alert(self, a: Mapping[str, Any]) -> None:
        rr = self.rr
        level = {"raised": "ERROR" if a["severity"] == "critical" else "WARN",
                 "cleared": "INFO"}.get(a["state"], "INFO")
        text = (f"{a['element']} {a['parameter']} {a['kind']} alarm {a['state']} "
                f"({a['severity']}): EWMA {a['value']:+.4g}, limit {a['threshold']:+.4g}, "
                f"baseline {a['baseline_mean']:+.4g}, sequence {a['sequence']}")
        if a["state"] == "held":
            text += " (held: the model's misfit is being checked)"
        elif a.get("explained_by") is not None:
            text += f" (explained by advisory {a['explained_by']}: {a.get('effects', '')})"
        elif a.get("held_ms") is not None:
            text += f" (after {a['held_ms']:.0f} ms held)"
        self.rec.set_time(TIMELINE, timestamp=_time64(a["time"]))
        self.rec.log(f"/{a['structure']}/alarms", rr.TextLog(text, level=level))

    def alerts(self, alerts: Sequence[Mapping[str, Any]]) -> None:
        """Alarm decisions made after their estimate was drawn (released or suppressed)."""
        if not self.enabled:
            return
        for a in alerts:
            if a["structure"] in self.structures:
                self._alert(a)

    def advisory(self, body: Mapping[str, Any]) -> None:
        """A published advisory (or its resolution, or an adoption) as an event."""
        s = body["structure"]
        if not self.enabled or s not in self.structures or not body.get("time"):
            return
        rr = self.rr
        self.rec.set_time(TIMELINE, timestamp=_time64(body["time"]))
        self.rec.log(f"/{s}/advisories", rr.TextLog(advisory_text(body), level="WARN"))
        before, after = body.get("fit_before"), body.get("fit_after")
        if before:
            self.rec.log(f"/{s}/advisories/misfit", rr.Scalars(
                [_nan(before.get("misfit_ratio")),
                 _nan((after or {}).get("misfit_ratio"))]))

    def counts(self, structure: str, time: str | None, counters: Mapping[str, int]) -> None:
        """Cumulative input counts of a structure at measurement time ``time``."""
        if not self.enabled or time is None or structure not in self.structures:
            return
        self.rec.set_time(TIMELINE, timestamp=_time64(time))
        values = {**counters, "not charted": sum(v for k, v in counters.items()
                                                 if k.startswith("not_charted_"))}
        self.rec.log(f"/{structure}/input/counts",
                     self.rr.Scalars([float(values.get(k, 0)) for k in COUNTS]))

    def close(self, timeout: float = 10.0) -> None:
        """Flush everything to the sinks and detach them (a viewer that cannot be reached
        gets ``timeout`` seconds, the file sink is flushed regardless)."""
        try:
            self.rec.flush(timeout_sec=timeout)
        except Exception as exc:  # an unreachable viewer
            log.warning("Rerun: %s", exc)
        finally:
            self.rec.disconnect()


def advisory_text(body: Mapping[str, Any]) -> str:
    """One paragraph for an advisory body (see :mod:`shm.monitor.advisor`)."""
    kind, verdict = body.get("kind"), body.get("verdict")
    if kind == "resolved":
        return f"advisory {body.get('previous')} resolved: {body.get('note', '')}"
    if kind == "rebaseline":
        cleared = ", ".join(f"{a['element']} {a['parameter']} {a['kind']}"
                            for a in body.get("cleared_alarms", [])) or "none"
        by = f" by {body['by']}" if body.get("by") else ""
        return (f"rebaseline{by}: {body.get('reason')}; alarms cleared: {cleared}; the charts "
                f"learn again from the next {body.get('baseline_estimates')} estimates")
    seq = body.get("sequence") or ["?", "?"]
    head = (f"advisory {body['id']} ({body.get('trigger')}, estimates {seq[0]}–{seq[-1]}): "
            f"model-form {verdict}")
    parts = [head]
    for e in body.get("effects", []):
        where = e["location"] + (f".{e['dof']}" if e.get("dof") else "")
        parts.append(f"{e['effect']} at {where}: {e['value']:.4g} ± {e['std']:.2g} "
                     f"{e['units']}")
    fb, fa = body.get("fit_before") or {}, body.get("fit_after") or {}
    if fb.get("misfit_ratio") is not None:
        parts.append(f"misfit {fb['misfit_ratio']:.3g}× noise"
                     + (f" → {fa['misfit_ratio']:.3g}×" if fa.get("misfit_ratio") is not None
                        else ""))
    moved = [f"{e} α {v['before']:+.1%}→{v['after']:+.1%}"
             for e, v in (body.get("attributed") or {}).get("alpha", {}).items()
             if v.get("before") is not None and v.get("after") is not None]
    if moved:
        parts.append("attributed: " + ", ".join(moved[:6]))
    if body.get("suppressed_alarms"):
        parts.append("alarms explained (not raised): " + ", ".join(
            f"{a['element']} {a['parameter']} {a['kind']}" for a in body["suppressed_alarms"]))
    if body.get("adopted"):
        parts.append("augmented model adopted: the charts re-learn their baseline")
    return "; ".join(parts)


def rebuild(structures: Mapping[str, Monitored], records: Iterable[Mapping[str, Any]],
            path: str, rejected: Mapping[str, list[tuple[str, dict]]] | None = None,
            chunk: int = 2000, advisories: Iterable[Mapping[str, Any]] = ()) -> int:
    """Write an .rrd of stored records (in time order) and the published advisories
    (rebaselines included); returns how many records were drawn."""
    sink = RerunSink(structures, file=path, recording_id="shm-history")
    n, batch = 0, []
    try:
        for r in records:
            batch.append(r)
            if len(batch) >= chunk:
                sink.records(batch)
                n, batch = n + len(batch), []
        sink.records(batch)
        n += len(batch)
        for s, points in (rejected or {}).items():
            for time, counters in points:
                sink.counts(s, time, counters)
        for body in advisories:
            sink.advisory(body)
    finally:
        sink.close()
    return n
