"""Detection quality of the default charts on the paper beam (no zenoh: the pipeline itself).

    python benchmarks/bench_detection.py [--seeds 5] [--healthy 2000]

- false alarms: alerts over ``--healthy`` noisy healthy estimates per seed (2 % of modes
  missing, 5 % of estimates with a spurious mode), all 20 charts;
- detection delay: in the demo's damage scenario (e4: 5 %, 10 %, 25 % stiffness loss, damping
  up), estimates from the step at which the truth passes each limit to the alarm, and whether
  any other element raised one.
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
from shm.monitor.demo import demo_scenario  # noqa: E402
from shm.monitor.pipeline import Accepted, Message, Pipeline  # noqa: E402
from shm.monitor.simulate import Scenario, Simulator, first_index_after  # noqa: E402
from shm.monitor.stages import Monitored  # noqa: E402


def run(scenario: Scenario, monitored: dict, cfg) -> tuple[list, int]:
    pipe = Pipeline(cfg, monitored, lambda *a: False)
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
