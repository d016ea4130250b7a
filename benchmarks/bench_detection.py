"""Detection quality of the default charts on the paper beam (no zenoh: the pipeline itself).

    python benchmarks/bench_detection.py [--seeds 5] [--healthy 2000] [--dofs ux,uy|all]

Measured at the translations (``ux``, ``uy``: what accelerometers see) unless ``--dofs`` says
otherwise.

- false alarms: alerts over ``--healthy`` noisy healthy estimates per seed (2 % of modes
  missing, 5 % of estimates with a spurious mode), all 20 charts;
- detection delay: in the demo's damage scenario (e4: 5 %, 10 %, 25 % stiffness loss, damping
  up), estimates from the step at which the truth passes each limit to the alarm, and whether
  any other element raised one;
- mode dropout: e4 losing 10 % on day 80 with 10 % and 25 % of the modes missing, charting the
  estimates one mode short (``detection.partial_estimates``) or not — estimates charted and
  the delay of e4's α alarm (``--no-dropout`` to skip);
- the smallest detectable loss: per element, the smallest stiffness loss raising its α alarm
  within 10 estimates of the onset (``--no-minimum`` to skip).
"""

from __future__ import annotations

import argparse
import copy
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
from shm.simulate.estimates import (  # noqa: E402
    Damage,
    Scenario,
    Simulator,
    first_index_after,
    subset_dofs,
)


def run(scenario: Scenario, monitored: dict, cfg, pipe: Pipeline | None = None,
        first: int = 0, last: int | None = None) -> tuple[list, int]:
    """Scenario estimates ``first``…``last`` through ``pipe``: (alerts, estimates charted)."""
    pipe = pipe or Pipeline(cfg, monitored, lambda *a: False)
    alerts, charted = [], 0
    estimates = (m for m in Simulator(scenario).messages() if m[2] == "estimate")
    for k, (name, payload, _kind) in enumerate(estimates):
        if k < first:
            continue
        if last is not None and k > last:
            break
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
    ap.add_argument("--dofs", default="ux,uy",
                    help="measured DOFs: 'ux,uy' (translations, the default), 'all', 'uy', …")
    ap.add_argument("--no-minimum", action="store_true",
                    help="skip the smallest detectable loss per element")
    args = ap.parse_args()
    logging.getLogger("shm.monitor.pipeline").setLevel(logging.ERROR)
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}}})
    monitored = {"paper-beam": Monitored.build(cfg.structures["paper-beam"])}
    baseline = cfg.structures["paper-beam"].detection.baseline_estimates
    dofs = None if args.dofs == "all" else subset_dofs(monitored["paper-beam"].model.dofs,
                                                        args.dofs)
    print(f"measured DOFs: {args.dofs} ({len(dofs or monitored['paper-beam'].model.dofs)})")
    false, watched = 0, 0
    for seed in range(args.seeds):
        sc = Scenario(count=args.healthy, seed=100 + seed, p_missing=0.02, p_spurious=0.05,
                      dofs=dofs)
        alerts, charted = run(sc, monitored, cfg)
        false += len(alerts)
        watched += charted - baseline
    print(f"healthy: {false} alerts over {watched} charted estimates after the baseline "
          f"({args.seeds} seeds × {args.healthy}; 20 charts each)")
    tip(cfg, monitored, dofs)
    delays: dict[tuple[str, str], list[int]] = {}
    others = Counter()
    for seed in range(args.seeds):
        sc = demo_scenario(seed=seed + 1, dofs=dofs)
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
    if not args.no_minimum:
        minimum_detectable(cfg, monitored, dofs)
    if not args.no_dropout:
        dropout(dofs=dofs)
    return 0


LOSSES = (0.02, 0.03, 0.04, 0.05, 0.075, 0.10, 0.15, 0.20, 0.30, 0.50)


def minimum_detectable(cfg, monitored: dict, dofs, within: int = 10, onset: int = 130,
                       seeds: tuple[int, ...] = (200, 201)) -> None:
    """Per element: the smallest stiffness loss (of ``LOSSES``) that raises its α alarm within
    ``within`` estimates of the onset, in every one of ``seeds`` (the healthy runs above give
    the false-alarm rate at the same settings)."""
    model = monitored["paper-beam"].model
    day = onset * 2 / 24  # the scenarios' 2 h interval
    found: dict[str, list[float | None]] = {e: [] for e in model.stiffness.names}
    tty = sys.stderr.isatty()
    for seed in seeds:
        healthy = Scenario(count=onset + within + 1, seed=seed, dofs=dofs)
        start = Pipeline(cfg, monitored, lambda *a: False)
        run(healthy, monitored, cfg, start, last=onset - 1)
        for e in model.stiffness.names:
            hit = None
            for loss in LOSSES:
                if tty:
                    print(f"\r  seed {seed} {e}: {loss:.1%}   ", end="", file=sys.stderr)
                sc = healthy.with_(damage=(Damage(day, e, -loss),))
                alerts, _ = run(sc, monitored, cfg, copy.deepcopy(start), first=onset,
                                last=onset + within - 1)
                if any(a.element == e and a.parameter == "alpha" and a.state == "raised"
                       for a in alerts):
                    hit = loss
                    break
            found[e].append(hit)
    if tty:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr)
    print(f"\nsmallest stiffness loss flagged within {within} estimates ({len(seeds)} seeds; "
          f"each flagged in every seed):")
    print("| element | " + " | ".join(found) + " |\n|---|" + "---|" * len(found))
    worst = {e: None if None in v else max(v) for e, v in found.items()}
    print("| loss | " + " | ".join("> 50 %" if v is None else f"{v:.1%}"
                                   for v in worst.values()) + " |")


def tip(cfg, monitored: dict, dofs) -> None:
    """The free end's α as the baseline period learned it, and what leaving each mode out
    does to it (healthy, seed 100)."""
    pipe = Pipeline(cfg, monitored, lambda *a: False)
    run(Scenario(count=300, seed=100, p_missing=0.02, p_spurious=0.05, dofs=dofs), monitored,
        cfg, pipe)
    chart = pipe.detectors["paper-beam"].charts[("e10", "alpha")]
    shifts = ", ".join(f"mode {k}: {r.mean:+.3f} ± {r.std:.3f}" for k, per in
                       sorted(pipe.partial["paper-beam"].stats.items())
                       for e, r in per["alpha"].items() if e == "e10")
    print(f"e10 α on the healthy beam: {chart.mean:+.3f} ± {chart.sigma:.3f} (baseline period);"
          f" left out, shifted by {shifts}")


def dropout(seeds: tuple[int, ...] = (4, 5), dofs=None) -> None:
    """Estimates charted and e4's α alarm delay, with and without partial estimates."""
    print("\n| modes missing | seed | partial estimates | charted | e4 α alarm after onset |"
          " other alarms |\n|---|---|---|---|---|---|")
    for p_missing in (0.1, 0.25):
        for seed in seeds:
            sc = Scenario(count=1400, seed=seed, p_missing=p_missing,
                          damage=(Damage(80.0, "e4", -0.1, 0.02),), dofs=dofs)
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
