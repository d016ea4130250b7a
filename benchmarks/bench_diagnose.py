"""The concealed-physics suite: diagnose every scenario of shm.simulate.scenarios.suite() and score
it.

    python benchmarks/bench_diagnose.py [--only NAME ...] [--dofs xy|all] [--seed-offset N]
                                        [--json out.json] [-v]

Prints one row per scenario (truth, verdict, effects found, value error, held-out score before
→ after, seconds) and the headline numbers the issue asks for: the right effect and place,
values within 10 % where identifiable, effects named on the no-mismatch and out-of-library
scenarios, and whether held-out prediction improved in every accepted explanation.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import shm  # noqa: F401  (limits BLAS threads before numpy loads)
from shm.simulate import scenarios


def truth_text(s: scenarios.Scenario) -> str:
    parts = [f"{e.effect}@{e.location}{'.' + e.dof if e.dof else ''}"
             f"{'~' + e.to if e.to else ''}={e.value:.3g}" for e in s.effects]
    if s.kappa:
        parts.append(f"temperature-stiffness={s.kappa:.3g}/°C")
    return ", ".join(parts) or "none"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="*", help="scenario names (default: the whole suite)")
    p.add_argument("--json", help="write every outcome to this JSON file")
    p.add_argument("--seed-offset", type=int, default=0,
                   help="add this to every scenario's seed (other noise and deviations)")
    p.add_argument("--dofs", choices=("xy", "all"), default="xy",
                   help="what the scenarios that name no DOF set measure: every translation "
                        "(xy, what accelerometers see: the default) or every DOF, rotations "
                        "included (all)")
    p.add_argument("-v", "--verbose", action="store_true", help="print each diagnosis")
    args = p.parse_args(argv)
    cases = [replace(s, seed=s.seed + args.seed_offset,
                     dofs=args.dofs if s.dofs == "all" else s.dofs) for s in scenarios.suite()
             if not args.only or s.name in args.only]
    outcomes = []
    start = time.perf_counter()
    print(f"{'scenario':<28} {'dofs':<6} {'truth':<44} {'verdict':<12} {'ok':<3} "
          f"{'value err':>9} {'held-out before→after':>22} {'s':>5}")
    for s in cases:
        o = scenarios.run(s)
        outcomes.append(o)
        d = o.diagnosis
        err = ",".join(f"{e:+.1%}" for e in o.errors) or "-"
        ho = f"{d.fit_before.held_out_score:.3g}"
        if d.fit_after is not None:
            ho += f"→{d.fit_after.held_out_score:.3g}"
        print(f"{s.name:<28} {s.dofs:<6} {truth_text(s)[:44]:<44} {o.verdict:<12} "
              f"{'yes' if o.right else 'NO':<3} {err:>9} {ho:>22} {o.seconds:>5.1f}")
        if args.verbose or not o.right:
            print("    found:", "; ".join(o.found) or "nothing",
                  "| partial:", "; ".join(e.text() for e in d.partial) or "-")
            if args.verbose:
                print("\n".join("    " + line for line in d.text().splitlines()))
        sys.stdout.flush()
    total = time.perf_counter() - start
    n = len(outcomes)
    right = sum(o.right for o in outcomes)
    checked = [o for o in outcomes if o.values_ok is not None]
    clean = [o for o in outcomes if o.scenario.expected in ("none", "unexplained")]
    false_named = sum(len(o.diagnosis.effects) for o in clean)
    accepted = [o for o in outcomes if o.held_out_better is not None]
    print(f"\nright effect and place (or right 'none'/'unexplained'): {right}/{n} "
          f"= {right / n:.0%}")
    by = {}
    for o in outcomes:
        by.setdefault(o.scenario.expected, []).append(o.right)
    print("  by expected answer: " + ", ".join(f"{k} {sum(v)}/{len(v)}" for k, v in by.items()))
    print(f"values within 10 % where identifiable: {sum(o.values_ok for o in checked)}/"
          f"{len(checked)} scenarios")
    print(f"effects named on no-mismatch and out-of-library scenarios: {false_named} "
          f"(over {len(clean)} scenarios)")
    print(f"held-out prediction better in accepted explanations: "
          f"{sum(o.held_out_better for o in accepted)}/{len(accepted)}")
    print(f"time: {total:.1f} s for {n} scenarios ({total / n:.2f} s each)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{"scenario": o.scenario.name, "expected": o.scenario.expected,
                        "right": o.right, "values_ok": o.values_ok, "errors": o.errors,
                        "diagnosis": o.diagnosis.to_dict()} for o in outcomes], fh)
    return 0 if right / n >= 0.9 else 1


if __name__ == "__main__":
    sys.exit(main())
