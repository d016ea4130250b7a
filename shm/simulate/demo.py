"""``shm demo``: the service and the simulator in one process on loopback, a damage scenario on
the paper's beam over simulated months, a summary table and ``demo.rrd``.

Nothing to set up: a free 127.0.0.1 port, multicast scouting off, a fresh store in a temporary
folder (unless one is given). The beam's element e4 loses 5 %, 10 % and 25 % of its stiffness
four weeks apart while its damping rises; estimates come every two simulated hours with noise,
occasional missing and spurious modes, and a malformed message now and then.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

from shm.engine.model import load_model
from shm.monitor.config import DetectionConfig, MonitorConfig, RerunConfig, StructureConfig
from shm.simulate.estimates import (
    TRANSLATIONS,
    Scenario,
    beam_damage,
    describe,
    first_index_after,
    publish,
    subset_dofs,
)
from shm.site.service import Service
from shm.site.transport import free_port, loopback, open_session


def demo_scenario(days: float = 140.0, interval_hours: float = 2.0, seed: int = 1,
                  bad_every: int = 97, p_missing: float = 0.02, p_spurious: float = 0.05,
                  dofs: tuple[str, ...] | str | None = TRANSLATIONS) -> Scenario:
    """The paper beam's e4 losing stiffness (:func:`beam_damage`), measured at ``dofs`` (a
    spec like 'ux,uy' — the translations accelerometers measure, the default —, names, or
    None for every DOF, rotations included)."""
    if isinstance(dofs, str):
        dofs = subset_dofs(load_model("paper-beam").dofs, dofs)
    interval = timedelta(hours=interval_hours)
    return Scenario(count=int(days * 24 / interval_hours), interval=interval,
                    damage=beam_damage(), seed=seed, bad_every=bad_every, p_missing=p_missing,
                    p_spurious=p_spurious, dofs=dofs)


def demo_config(port: int, store: str, rrd: str | None, expansion: str = "auto"
                ) -> MonitorConfig:
    beam = StructureConfig(name="paper-beam", model="paper-beam", expansion=expansion,
                           detection=DetectionConfig())
    return MonitorConfig(structures={"paper-beam": beam}, zenoh=loopback(port), store=store,
                         queue_size=8192, rerun=RerunConfig(file=rrd, history=False))

log = logging.getLogger(__name__)


@dataclass
class DemoResult:
    scenario: Scenario
    alerts: list[dict[str, Any]]
    rejected: int
    state: dict[str, Any]
    published: dict[str, int]
    seconds: float
    rrd: str | None
    damage_index: list[int] = field(default_factory=list)

    def delay(self, alert: dict[str, Any]) -> int | None:
        """Estimates from the onset of the damage step in force to this alert."""
        starts = [i for i in self.damage_index if i <= alert["sequence"]]
        return alert["sequence"] - starts[-1] if starts else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "structure": self.scenario.structure,
            "estimates": self.scenario.count,
            "simulated_days": self.scenario.count * self.scenario.interval.total_seconds()
            / 86400,
            "damage": describe(self.scenario),
            "dofs": list(self.scenario.dofs) if self.scenario.dofs else "all",
            "latest": self.state.get("latest"),
            "published": self.published,
            "counters": self.state.get("counters", {}),
            "dropped": self.state.get("dropped", 0),
            "rejected_published": self.rejected,
            "alerts": [{"element": a["element"], "parameter": a["parameter"],
                        "kind": a["kind"], "severity": a["severity"], "state": a["state"],
                        "time": a["time"], "sequence": a["sequence"],
                        "value": a["value"], "threshold": a["threshold"],
                        "estimates_after_onset": self.delay(a)} for a in self.alerts],
            "seconds": round(self.seconds, 2),
            "rrd": self.rrd,
        }


def run_demo(rrd: str | None = "demo.rrd", store: str | None = None, rate: float = 400.0,
             scenario: Scenario | None = None, expansion: str = "auto") -> DemoResult:
    """Run the whole demo; the store lives in a temporary folder unless ``store`` is given."""
    scenario = scenario or demo_scenario()
    tmp = None
    if store is None:
        tmp = tempfile.mkdtemp(prefix="shm-demo-")
        store = str(Path(tmp) / "demo.sqlite")
    port = free_port()
    cfg = demo_config(port, store, rrd, expansion)
    start = time.perf_counter()
    try:
        run = serve_scenario(cfg, port, scenario, rate, ("alerts", "rejected"))
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    alerts = run.got["alerts"]
    days = [d.day for d in sorted(scenario.damage, key=lambda d: d.day)]
    index = [scenario.first_sequence + first_index_after(scenario, d) for d in days]
    alerts.sort(key=lambda a: (a["time"], a["sequence"]))
    return DemoResult(scenario, alerts, len(run.got["rejected"]), run.state, run.published,
                      time.perf_counter() - start, rrd, index)


@dataclass
class LoopbackRun:
    """What a scenario run through a service on loopback left: the JSON messages received on
    each subscribed leaf, the structure's final state and the number of estimates published."""

    got: dict[str, list[dict[str, Any]]]
    state: dict[str, Any]
    published: int


def serve_scenario(cfg: MonitorConfig, port: int, scenario: Scenario, rate: float,
                   leaves: tuple[str, ...], lockstep: bool = False) -> LoopbackRun:
    """Start a service with ``cfg`` (listening on loopback ``port``), publish ``scenario`` to
    it at ``rate`` from a client session and collect what arrives on ``<prefix>/*/<leaf>``.
    ``lockstep``: each estimate is published once the service has settled the previous one
    (checks and diagnoses included), as the hours between a site's estimates allow. The
    service is stopped on return."""
    got: dict[str, list[dict[str, Any]]] = {leaf: [] for leaf in leaves}
    lock = threading.Lock()

    def collect(leaf: str):
        def on(sample) -> None:
            with lock:
                got[leaf].append(json.loads(sample.payload.to_bytes()))
        return on

    service = Service(cfg)
    client = None
    try:
        service.start()
        client = open_session(loopback(port, listen=False))
        subs = [client.declare_subscriber(cfg.key("*", leaf), collect(leaf)) for leaf in leaves]
        _wait_connected(client, cfg.key(scenario.structure, "service"))
        sent = [0]

        def pace(_k: int, kind: str, _t: float) -> None:
            sent[0] += kind != "unidentified"
            if lockstep and not service.wait_settled(sent[0], 60.0):
                log.warning("the service did not settle estimate %d within 60 s", sent[0])

        published = publish(client, scenario, cfg.key_prefix, rate=rate, on_sent=pace)
        service.wait_idle(timeout=120)
        if lockstep:
            service.wait_settled(sent[0], 60.0)
        time.sleep(0.2)  # the last messages on their way
        state = service.state(scenario.structure)
        for s in subs:
            s.undeclare()
    finally:
        if client is not None:
            client.close()
        service.stop()
    return LoopbackRun(got, state, published)


def _wait_connected(session, token_key: str, timeout: float = 5.0) -> None:
    """Until the service's liveliness token is visible (so nothing published is lost)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(token_key, timeout=0.5)):
            return
        time.sleep(0.05)


def summary_table(result: DemoResult) -> str:
    """The demo's printed summary."""
    d = result.to_dict()
    c = d["counters"]
    lines = [f"shm demo: {d['structure']}, {d['estimates']} estimates over "
             f"{d['simulated_days']:.0f} simulated days in {d['seconds']:.1f} s",
             "scripted damage:"]
    lines += [f"  {line}" for line in d["damage"]]
    dofs = d["dofs"]
    kinds = ", ".join(sorted({x.rsplit(".", 1)[1] for x in dofs})) if dofs != "all" else ""
    lines.append("measured: " + ("every DOF (rotations too)" if dofs == "all" else
                                 f"{len(dofs)} DOFs ({kinds})"))
    lines.append(f"input: {c.get('accepted', 0)} accepted ({c.get('updated', 0)} updated, "
                 f"{c.get('unusable', 0)} unusable, {c.get('misfit', 0)} beyond noise), "
                 f"{c.get('rejected', 0)} rejected, {c.get('duplicates', 0)} duplicates, "
                 f"{d['dropped']} dropped")
    latest = d.get("latest")
    if latest:
        flagged = sorted({a["element"] for a in d["alerts"]}) or ["e4"]
        lines.append("last update: " + "; ".join(
            f"{e} α {latest['alpha'][e]:+.3f} ± {latest['std']['alpha'][e]:.3f}, "
            f"γ {latest['gamma'][e]:+.4f} ± {latest['std']['gamma'][e]:.4f}" for e in flagged
            if e in latest["alpha"]))
    lines.append("")
    head = ("element", "parameter", "kind", "state", "time", "seq", "EWMA", "limit", "after")
    rows = [(a["element"], a["parameter"], a["kind"], a["state"], a["time"],
             str(a["sequence"]), f"{a['value']:+.4f}", f"{a['threshold']:+.4f}",
             "" if a["estimates_after_onset"] is None else str(a["estimates_after_onset"]))
            for a in d["alerts"]]
    if not rows:
        lines.append("no alarms")
    else:
        widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(head)]
        fmt = "  ".join(f"{{:<{w}}}" for w in widths)
        lines += [fmt.format(*head), fmt.format(*("-" * w for w in widths))]
        lines += [fmt.format(*r) for r in rows]
        lines.append("(after: estimates since the onset of the damage step in force)")
    flagged = sorted({a["element"] for a in d["alerts"] if a["state"] == "raised"})
    lines.append(f"elements flagged: {', '.join(flagged) or 'none'}")
    if d["rrd"]:
        lines.append(f"recording: {d['rrd']} (open with: rerun {d['rrd']})")
    return "\n".join(lines)
