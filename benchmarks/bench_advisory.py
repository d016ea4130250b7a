"""Model-form advisories and temperature compensation on the paper beam (the pipeline itself,
checks and diagnoses inline, no zenoh: delays are in estimates, not seconds).

    python benchmarks/bench_advisory.py [--seeds 3] [--healthy 2000]

- healthy: advisories published and alarms over ``--healthy`` noisy estimates per seed (2 % of
  modes missing, 5 % of estimates with a spurious mode); misfit checks (of every estimate)
  beyond noise;
- concealed: the clamp loosens to a rotational spring of 2·10⁶ N·m/rad on day 10 — estimates
  from the onset to the advisory, its effect and value, alarms published (the naive charts
  raise some on e1, e3, e5, e7 without it);
- temperature: a seasonal ±8 % stiffness swing, alone and with e4 losing 5 % inside it, with
  and without compensation: alarms published.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import shm  # noqa: E402, F401
from shm.monitor.config import config_from_dict  # noqa: E402
from shm.monitor.pipeline import Accepted, Message, Pipeline  # noqa: E402
from shm.monitor.stages import Monitored  # noqa: E402
from shm.simulate.estimates import Damage, Scenario, Simulator, first_index_after  # noqa: E402
from shm.simulate.truth import Hidden, Temperature  # noqa: E402


def run(scenario: Scenario, **top) -> dict:
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}}, **top})
    monitored = {"paper-beam": Monitored.build(cfg.structures["paper-beam"])}
    pipe = Pipeline(cfg, monitored, lambda *a: False)
    alerts, advisories, first = [], [], None
    start = time.perf_counter()
    for k, (name, payload, kind) in enumerate(Simulator(scenario).messages()):
        if kind != "estimate":
            continue
        out = pipe.process(Message(f"shm/{name}/modal", payload, time.time()))
        pipe.committed()
        if isinstance(out, Accepted):
            alerts += [a for a in out.alerts if a.state == "raised"]
            published = [v for v in out.advisories if v.get("publish")]
            if published and first is None:
                first = k
            advisories += published
    adv = pipe.advisors["paper-beam"]
    return {"alerts": alerts, "advisories": advisories, "first": first,
            "counters": dict(adv.counters), "seconds": time.perf_counter() - start,
            "temperature": pipe.compensators["paper-beam"].relation}


def healthy(seeds: int, n: int) -> None:
    total, advised, beyond, checks, alarms = 0, 0, 0, 0, 0
    for seed in range(seeds):
        r = run(Scenario(count=n, seed=200 + seed, p_missing=0.02, p_spurious=0.05),
                advisories={"check_interval": 0})  # every estimate checked
        total += n
        advised += len(r["advisories"])
        alarms += len(r["alerts"])
        beyond += r["counters"].get("checks_beyond", 0)
        checks += r["counters"].get("checks", 0)
    print(f"healthy: {advised} advisories, {alarms} alarms over {total} estimates "
          f"({seeds} seeds × {n}); misfit checks beyond noise {beyond}/{checks}")


def concealed(seeds: int) -> None:
    clamp = Hidden(10.0, "support-spring", "n0", 2e6, "rz")
    for seed in range(seeds):
        sc = Scenario(count=240, seed=300 + seed, hidden=(clamp,))
        naive = run(sc, advisories={"enabled": False})
        r = run(sc)
        onset = first_index_after(sc, clamp.day)
        v = r["advisories"][0] if r["advisories"] else None
        e = v["effects"][0] if v and v["effects"] else None
        named = f"{e['effect']} at {e['location']}.{e['dof']} = {e['value']:.4g} ± " \
            f"{e['std']:.2g} {e['units']} ({(e['value'] - 2e6) / 2e6:+.1%})" if e else "none"
        print(f"concealed seed {seed}: advisory {r['first'] - onset if v else '-'} estimates "
              f"after the onset, {named}; misfit {v['fit_before']['misfit_ratio']:.3g}× → "
              f"{v['fit_after']['misfit_ratio']:.3g}×; alarms published "
              f"{len(r['alerts'])} (naive: {len(naive['alerts'])}: "
              f"{', '.join(sorted({a.element for a in naive['alerts']}))}); suppressed "
              f"{r['counters'].get('suppressed', 0)}")


def temperature(seeds: int) -> None:
    swing = Temperature.swing(8.0, period_days=50.0)
    for seed in range(seeds):
        for label, damage in (("swing", ()), ("swing + e4 −5 % on day 30",
                                               (Damage(30.0, "e4", -0.05),))):
            sc = Scenario(count=600, seed=400 + seed, temperature=swing, damage=damage)
            on, off = run(sc), run(sc, temperature={"compensate": False})
            onset = first_index_after(sc, 30.0)

            def text(r):
                c = Counter(a.element for a in r["alerts"])
                return ", ".join(f"{e}×{n}" for e, n in sorted(c.items())) or "none"
            delay = [a.sequence - onset for a in on["alerts"] if a.element == "e4"]
            rel = on["temperature"]
            print(f"temperature seed {seed}, {label}: alarms {text(on)}"
                  + (f" (e4 {min(delay)} estimates after the onset)" if delay else "")
                  + f"; κ {rel.kappa * 100:.4f} %/°C (truth {swing.kappa * 100:.4f}); "
                  f"uncompensated: {text(off)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--healthy", type=int, default=2000)
    args = ap.parse_args()
    for name in ("shm.monitor.pipeline", "shm.monitor.deliver"):
        logging.getLogger(name).setLevel(logging.ERROR)
    start = time.perf_counter()
    healthy(args.seeds, args.healthy)
    concealed(args.seeds)
    temperature(args.seeds)
    print(f"({time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
