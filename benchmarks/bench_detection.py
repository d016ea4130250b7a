"""Detection quality of the default charts on the paper beam (no zenoh: the pipeline itself).

    python benchmarks/bench_detection.py [--seeds 5] [--healthy 2000]

- false alarms: alerts over ``--healthy`` noisy healthy estimates per seed (2 % of modes
  missing, 5 % of estimates with a spurious mode), all 20 charts;
- detection delay: in the demo's damage scenario (e4: 5 %, 10 %, 25 % stiffness loss, damping
  up), estimates from the step at which the truth passes each limit to the alarm, and whether
  any other element raised one;
- mode dropout: e4 losing 10 % on day 80 with 10 % and 25 % of the modes missing, charting the
  estimates one mode short (``detection.partial_estimates``) or not — estimates charted and
  the delay of e4's α alarm (``--no-dropout`` to skip).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shm.monitor.config import config_from_dict  # noqa: E402
from shm.monitor.pipeline import Accepted, Message, Pipeline  # noqa: E402
from shm.monitor.stages import Monitored  # noqa: E402
from shm.simulate.demo import demo_scenario  # noqa: E402
from shm.simulate.estimates import Damage, Scenario, Simulator, first_index_after  # noqa: E402


def run(scenario: Scenario, monitored: dict, cfg, pipe: Pipeline | None = None
        ) -> tuple[list, int]:
    pipe = pipe or Pipeline(cfg, monitored, lambda *a: False)
    alerts, charted = [], 0
    for name, payload, kind in Simulator(scenario).messages():
        if kind != "estimate":
            continue
        out = pipe.process(Message(f"shm/{name}/modal", payload, time.time()))
        pipe.committed()
        if isinstance(out, Accepted):
            alerts += out.alerts
            charted += out.record["detection"]["charted"]
    return alerts, charted


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--healthy", type=int, default=2000)
    ap.add_argument("--no-dropout", action="store_true", help="skip the mode-dropout runs")
    args = ap.parse_args()
    logging.getLogger("shm.monitor.pipeline").setLevel(logging.ERROR)
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}}})
    monitored = {"paper-beam": Monitored.build(cfg.structures["paper-beam"])}
    baseline = cfg.structures["paper-beam"].detection.baseline_estimates
    false, watched = 0, 0
    for seed in range(args.seeds):
        sc = Scenario(count=args.healthy, seed=100 + seed, p_missing=0.02, p_spurious=0.05)
        alerts, charted = run(sc, monitored, cfg)
        false += len(alerts)
        watched += charted - baseline
    print(f"healthy: {false} alerts over {watched} charted estimates after the baseline "
          f"({args.seeds} seeds × {args.healthy}; 20 charts each)")
    tip(cfg, monitored)
    delays: dict[tuple[str, str], list[int]] = {}
    others = Counter()
    for seed in range(args.seeds):
        sc = demo_scenario(seed=seed + 1)
        onset = [first_index_after(sc, d.day) for d in sorted(sc.damage, key=lambda d: d.day)]
        alerts, _ = run(sc, monitored, cfg)
        for a in alerts:
            if a.element != "e4":
                others[a.element] += 1
                continue
            if a.state != "raised":
                continue
            step = onset[0] if a.kind == "statistical" else onset[2]
            delays.setdefault((a.parameter, a.kind), []).append(a.sequence - step)
    for (p, k), d in sorted(delays.items()):
        print(f"e4 {p} {k}: raised {len(d)}/{args.seeds} runs, {min(d)}–{max(d)} estimates "
              "after the truth passed the limit")
    print(f"alerts on other elements: {sum(others.values())}")
    if not args.no_dropout:
        dropout()
    return 0


def tip(cfg, monitored: dict) -> None:
    """The free end's α as the baseline period learned it, and what leaving each mode out
    does to it (healthy, seed 100)."""
    pipe = Pipeline(cfg, monitored, lambda *a: False)
    run(Scenario(count=300, seed=100, p_missing=0.02, p_spurious=0.05), monitored, cfg, pipe)
    chart = pipe.detectors["paper-beam"].charts[("e10", "alpha")]
    shifts = ", ".join(f"mode {k}: {r.mean:+.3f} ± {r.std:.3f}" for k, per in
                       sorted(pipe.partial["paper-beam"].stats.items())
                       for e, r in per["alpha"].items() if e == "e10")
    print(f"e10 α on the healthy beam: {chart.mean:+.3f} ± {chart.sigma:.3f} (baseline period);"
          f" left out, shifted by {shifts}")


def dropout(seeds: tuple[int, ...] = (4, 5)) -> None:
    """Estimates charted and e4's α alarm delay, with and without partial estimates."""
    print("\n| modes missing | seed | partial estimates | charted | e4 α alarm after onset |"
          " other alarms |\n|---|---|---|---|---|---|")
    for p_missing in (0.1, 0.25):
        for seed in seeds:
            sc = Scenario(count=1400, seed=seed, p_missing=p_missing,
                          damage=(Damage(80.0, "e4", -0.1, 0.02),))
            onset = first_index_after(sc, 80.0)
            for partial in (False, True):
                cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}},
                                        "detection": {"partial_estimates": partial}})
                monitored = {"paper-beam": Monitored.build(cfg.structures["paper-beam"])}
                alerts, charted = run(sc, monitored, cfg)
                raised = [a for a in alerts if a.state == "raised"]
                e4 = [a.sequence - onset for a in raised
                      if (a.element, a.parameter) == ("e4", "alpha")]
                others = sum(a.element != "e4" for a in raised)
                print(f"| {p_missing:.0%} | {seed} | {'yes' if partial else 'no'} | {charted} |"
                      f" {min(e4) if e4 else '-'} | {others} |")


if __name__ == "__main__":
    raise SystemExit(main())
