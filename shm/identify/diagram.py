"""The stabilization diagram to look at: poles by model order, stable ones marked, the chosen
modes labelled — as a PNG (matplotlib, the ``plot`` extra) and in a Rerun recording.

Both draw the same points (:func:`diagram_points`): every pole inside the band, the stable ones
(a pole of the adjacent order matches it, stage 1 of :mod:`.stabilization`), and one vertical
line per published mode at its frequency, labelled with its frequency and damping ratio.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shm.errors import ShmError


@dataclass(frozen=True)
class DiagramPoints:
    """Frequency (Hz) and model order of every pole, whether it is stable, and the modes."""

    frequency_hz: np.ndarray
    order: np.ndarray
    stable: np.ndarray
    modes_hz: np.ndarray
    labels: tuple[str, ...]
    band_hz: tuple[float, float]


def diagram_points(result) -> DiagramPoints:
    """The diagram of an :class:`~shm.identify.core.IdentificationResult` (with its SSI)."""
    if result.ssi is None or result.stabilization is None:
        raise ShmError("this result carries no stabilization diagram (merged setups keep none: "
                       "plot each setup)")
    plan = result.settings.get("plan")
    nyquist = result.sample_rate / 2
    lo, hi = plan.band_hz if plan is not None else (0.0, nyquist)
    freq, order, stable = [], [], []
    for poles, mask in zip(result.ssi.poles, result.stabilization.stable, strict=True):
        f = poles.frequency_hz
        inside = (f >= lo) & (f <= hi)
        freq.append(f[inside])
        order.append(np.full(int(inside.sum()), poles.order))
        stable.append(np.asarray(mask, bool)[inside])  # a mask per order, over its poles
    labels = tuple(f"{m.frequency_hz:.3f} Hz, ζ {100 * m.damping_ratio:.2f} %"
                   for m in result.modes)
    return DiagramPoints(np.concatenate(freq), np.concatenate(order), np.concatenate(stable),
                         np.array([m.frequency_hz for m in result.modes]), labels, (lo, hi))


def plot_diagram(result, path: str | Path, title: str | None = None) -> None:
    """Write the diagram as an image (PNG, or any format matplotlib knows by the suffix)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ShmError("drawing the diagram needs matplotlib: pip install 'shm[plot]'",
                       "--plot") from None
    d = diagram_points(result)
    fig, ax = plt.subplots(figsize=(10, 6), dpi=110)
    ax.scatter(d.frequency_hz[~d.stable], d.order[~d.stable], s=6, c="0.7", marker="o",
               label="pole")
    ax.scatter(d.frequency_hz[d.stable], d.order[d.stable], s=14, c="tab:blue", marker="x",
               label="stable pole")
    top = float(d.order.max(initial=1))
    for f, text in zip(d.modes_hz, d.labels, strict=True):
        ax.axvline(f, color="tab:red", lw=0.8, alpha=0.6, zorder=0)
        ax.text(f, top * 1.02, text, rotation=90, va="bottom", ha="right", fontsize=7,
                color="tab:red")
    ax.set_xlim(*d.band_hz)
    ax.set_ylim(0, top * 1.25)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("model order")
    ax.set_title(title or f"stabilization diagram: {len(d.modes_hz)} modes "
                          f"({result.settings.get('source', 'recording')})", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    try:
        fig.savefig(path)
    except OSError as exc:
        raise ShmError(f"cannot be written ({exc.strerror})", str(path)) from None
    finally:
        plt.close(fig)


def log_diagram(result, path: str | Path, entity: str = "identify/diagram") -> None:
    """Write the diagram to a Rerun recording: ``<entity>/poles``, ``<entity>/stable``
    (Points2D, x frequency in Hz, y model order) and ``<entity>/modes`` (labelled lines)."""
    import rerun as rr

    d = diagram_points(result)
    rec = rr.RecordingStream("shm-identify", recording_id=f"identify-{Path(path).stem}")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rec.set_sinks(rr.FileSink(str(path)))
    xy = np.column_stack([d.frequency_hz, d.order.astype(float)])
    rec.log(f"{entity}/poles", rr.Points2D(xy[~d.stable], colors=[170, 170, 170], radii=0.05),
            static=True)
    rec.log(f"{entity}/stable", rr.Points2D(xy[d.stable], colors=[31, 119, 180], radii=0.08),
            static=True)
    top = float(d.order.max(initial=1))
    strips = [np.array([[f, 0.0], [f, top]]) for f in d.modes_hz]
    rec.log(f"{entity}/modes", rr.LineStrips2D(strips, colors=[214, 39, 40],
                                               labels=list(d.labels)), static=True)
    rec.flush()
    rec.disconnect()
