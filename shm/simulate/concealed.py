"""``shm demo --concealed``: physics the model leaves out, found by the service.

The paper's beam is watched as in ``shm demo`` (service and simulator on loopback, estimates
every two simulated hours); on day 12 its clamp at n0 loosens to a rotational spring of
2·10⁶ N·m/rad — the ``beam-clamp-rz`` case of :mod:`shm.simulate.scenarios`, physics the model does
not have. The story, from what the service recorded and published:

1. the naive update: every estimate's stiffness+damping update blames the elements (e1 about
   −37 %) and their charts raise alarms — false alarms;
2. the misfit checks find the model's own fit far beyond the estimates' noise, and hold them;
3. the diagnosis locates the mismatch, names the effect (``support-spring`` at ``n0.rz``) and
   models it (its value and uncertainty; the fit before and after);
4. the advisory goes out instead of the alarms, which are recorded as explained;
5. (``adopt``) the augmented model becomes the baseline and the misfit is back to noise.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shm.monitor.config import MonitorConfig, config_from_dict
from shm.monitor.store import open_store
from shm.simulate.demo import serve_scenario
from shm.simulate.estimates import Scenario, first_index_after
from shm.simulate.truth import Hidden
from shm.site.transport import free_port

CLAMP = Hidden(12.0, "support-spring", "n0", 2e6, "rz")


def concealed_scenario(days: float = 30.0, seed: int = 3) -> Scenario:
    return Scenario(count=int(days * 12), seed=seed, hidden=(CLAMP,))


def concealed_config(port: int, store: str, rrd: str | None, adopt: bool) -> MonitorConfig:
    return config_from_dict({
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]},
        "structures": {"paper-beam": {"model": "paper-beam"}},
        "store": {"path": store, "synchronous": "normal"},
        "queue": {"size": 8192}, "advisories": {"adopt": adopt},
        "rerun": {"file": rrd, "history": False}}, "shm demo --concealed")


@dataclass
class ConcealedResult:
    scenario: Scenario
    onset: int  # sequence of the first estimate with the loose clamp
    alerts: list[dict[str, Any]]  # published
    advisories: list[dict[str, Any]]  # published
    records: list[dict[str, Any]]
    stored_alerts: list[dict[str, Any]]
    state: dict[str, Any]
    seconds: float
    rrd: str | None
    diagnosis_rrd: str | None = None

    def naive(self) -> dict[str, Any]:
        """What the plain update says after the onset: mean α, and the alarms it raised."""
        after = [r for r in self.records if r["sequence"] >= self.onset and
                 r["status"] == "updated" and r["sequence"] < self._adopted_at()]
        alpha = {e: sum(r["alpha"][e] for r in after) / len(after)
                 for e in after[0]["alpha"]} if after else {}
        raised = [a for a in self.stored_alerts if a["state"] == "held"]
        return {"estimates": len(after), "alpha": alpha,
                "alarms": [{k: a[k] for k in ("element", "parameter", "kind", "sequence")}
                           for a in raised]}

    def _adopted_at(self) -> int:
        adv = self.advisory()
        if adv and adv.get("adopted"):
            return adv["sequence"][1] + adv.get("latency_estimates", 0)
        return 10**12

    def advisory(self) -> dict[str, Any] | None:
        return next((v for v in self.advisories if v.get("verdict") == "explained"), None)

    def after_adoption(self) -> dict[str, Any] | None:
        adv = self.advisory()
        if not adv or not adv.get("adopted"):
            return None
        misfit = self.state.get("advisories", {}).get("misfit", {})
        return {"misfit_p_value": misfit.get("p_value"), "misfit_ratio": misfit.get("ratio"),
                "learning": self.state.get("learning"),
                "estimates_charted": self.state.get("estimates_charted")}

    def to_dict(self) -> dict[str, Any]:
        adv = self.advisory()
        effect = (adv or {}).get("effects", [None])[0] if adv and adv.get("effects") else None
        truth = {"effect": CLAMP.effect, "location": CLAMP.location, "dof": CLAMP.dof,
                 "value": CLAMP.value, "units": "N·m/rad", "day": CLAMP.day,
                 "first_sequence": self.onset}
        return {
            "structure": self.scenario.structure, "estimates": self.scenario.count,
            "truth": truth, "naive": self.naive(), "advisory": adv,
            "effect_error": None if effect is None else
            (effect["value"] - CLAMP.value) / CLAMP.value,
            "advisory_latency_estimates": None if adv is None else
            adv["sequence"][1] + adv.get("latency_estimates", 0) - self.onset,
            "advisory_diagnosed_estimates": None if adv is None else
            adv["sequence"][1] - self.onset + 1,
            "published_alerts": self.alerts, "published_advisories": len(self.advisories),
            "after_adoption": self.after_adoption(),
            "counters": self.state.get("counters", {}),
            "advisory_counters": self.state.get("advisories", {}).get("counters", {}),
            "seconds": round(self.seconds, 2), "rrd": self.rrd,
            "diagnosis_rrd": self.diagnosis_rrd,
        }


def run_concealed(rrd: str | None = "concealed.rrd", rate: float = 100.0, adopt: bool = True,
                  scenario: Scenario | None = None, store: str | None = None
                  ) -> ConcealedResult:
    """Run the scenario through a service on loopback; its store in a temporary folder."""
    scenario = scenario or concealed_scenario()
    tmp = tempfile.mkdtemp(prefix="shm-concealed-")
    store = store or str(Path(tmp) / "store.sqlite")
    port = free_port()
    cfg = concealed_config(port, store, rrd, adopt)
    start = time.perf_counter()
    run = serve_scenario(cfg, port, scenario, rate, ("alerts", "advisories"), lockstep=True)
    got, state = run.got, run.state
    db = open_store(store, readonly=True)
    try:
        records, stored = list(db.records(scenario.structure)), db.alerts(scenario.structure)
        onset = scenario.first_sequence + first_index_after(scenario, CLAMP.day)
        out = ConcealedResult(scenario, onset, got["alerts"], got["advisories"], records,
                              stored, state, time.perf_counter() - start, rrd)
        adv = out.advisory()
        if rrd and adv:
            out.diagnosis_rrd = _diagnosis_pictures(
                db.payloads(scenario.structure, *adv["sequence"]), rrd)
    finally:
        db.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _diagnosis_pictures(payloads: list[str], rrd: str) -> str:
    """The advisory's diagnosis again, on its window, drawn by :func:`write_rrd`."""
    from shm.diagnosis.report import write_rrd
    from shm.diagnosis.search import diagnose
    from shm.engine.model import load_model
    from shm.estimates import parse_estimate

    beam = load_model("paper-beam")
    path = str(Path(rrd).with_name(Path(rrd).stem + "-diagnosis.rrd"))
    write_rrd(diagnose(beam, [parse_estimate(p) for p in payloads]), beam, path)
    return path


def story(result: ConcealedResult) -> str:
    """The printed story."""
    d = result.to_dict()
    t, naive, adv = d["truth"], d["naive"], d["advisory"]
    worst = sorted(naive["alpha"].items(), key=lambda kv: kv[1])[:3]
    lines = [f"shm demo --concealed: {d['structure']}, {d['estimates']} estimates (every 2 h) "
             f"in {d['seconds']:.1f} s",
             f"truth: from day {t['day']:g} (estimate {t['first_sequence']}) the clamp at "
             f"{t['location']} is a rotational spring of {t['value']:.3g} {t['units']} — "
             "physics the model does not have", ""]
    alarms = ", ".join(f"{a['element']} {a['parameter']} {a['kind']} (estimate {a['sequence']})"
                       for a in naive["alarms"][:6]) or "none"
    lines.append("1. naive update: the stiffness+damping update of each estimate reports "
                 + ", ".join(f"{e} {v:+.0%}" for e, v in worst)
                 + f"; the element charts raise {alarms} — false alarms")
    if adv is None:
        lines.append("2. no advisory: the diagnosis did not explain the misfit")
        return "\n".join(lines)
    fb, fa = adv["fit_before"], adv["fit_after"]
    lines.append(f"2. misfit: the model's own fit leaves {fb['misfit_ratio']:.4g}× what the "
                 "estimates' noise explains; the alarms are held for the diagnosis")
    e = adv["effects"][0]
    places = [s["id"] for s in adv["location"] if s["kind"] == "node"][:3]
    lines.append(f"3. diagnosis of estimates {adv['sequence'][0]}–{adv['sequence'][1]} "
                 f"({adv['diagnosis_seconds']:.1f} s): {adv['verdict']} — located at "
                 f"{', '.join(places)}; named {e['effect']} at {e['location']}.{e['dof']}; "
                 f"modelled: {e['value']:.4g} ± {e['std']:.2g} {e['units']} "
                 f"({d['effect_error']:+.1%} from the truth)")
    lines.append("   fit before → after: misfit "
                 f"{fb['misfit_ratio']:.4g}× → {fa['misfit_ratio']:.3g}× noise; "
                 + ", ".join(f"mode {b['mode']} Δf {b['frequency_error']:+.2%} → "
                             f"{a['frequency_error']:+.4%}"
                             for b, a in zip(fb["modes"], fa["modes"], strict=False)))
    moved = adv["attributed"].get("alpha", {})
    lines.append("   α attributed to the effect (diagnosis, before → after): " + ", ".join(
        f"{k} {v['before']:+.1%} → {v['after']:+.1%}"
        for k, v in sorted(moved.items(), key=lambda kv: kv[1]["before"])[:4]))
    explained = ", ".join(f"{a['element']} {a['parameter']} {a['kind']}"
                          for a in adv["suppressed_alarms"]) or "none"
    lines.append(f"4. advisory {adv['id']} published on {d['structure']}/advisories, "
                 f"{d['advisory_latency_estimates']} estimates after the onset; alarms "
                 f"explained and not raised: {explained}; alerts published: "
                 f"{len(d['published_alerts'])}")
    after = d["after_adoption"]
    if after:
        check = "no misfit check yet" if after["misfit_ratio"] is None else \
            (f"last misfit check {after['misfit_ratio']:.2f}× noise "
             f"(p = {after['misfit_p_value']:.2g})")
        lines.append("5. modelled: the augmented model (the clamp's rotation released onto the "
                     "spring) is the baseline now; the charts re-learn "
                     f"({after['estimates_charted']} charted); {check}")
    if d["rrd"]:
        pics = f", {d['diagnosis_rrd']} (frequencies before/after, residual map)" \
            if d["diagnosis_rrd"] else ""
        lines.append(f"recording: {d['rrd']} (service: α, alarms, advisories){pics}")
    return "\n".join(lines)


