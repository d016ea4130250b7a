"""Missing physics proven from recordings: record → ``shm identify`` → ``shm diagnose``.

Each true structure of ``tests/beam_truths.py`` — the paper beam built in numpy with an effect
the 10-element model leaves out, in a form of its own (a condensed clamp, a short soft element
for a joint, a Winkler foundation, a tuned mass, …), not the library's basis terms — is
recorded as ambient accelerations at the 10 transverse sensors (white forces at n1, n4, n7,
n10; exact ZOH behind an analog anti-alias filter, FIR decimation to ``--rate``; 2 % sensor
noise), identified with the defaults (the band from the model's modes, as ``shm identify
--model``, or with ``--band spectrum`` from the record's spectrum, as plain ``shm identify``;
bootstrap std of every frequency, damping ratio and shape entry), and diagnosed
against ``paper-beam`` (stiffness and damping updated, masses fixed). Scored as the
50-scenario suite is (``shm.simulate.scenarios.judge``): the right effect and place, "no
mismatch" on structures without missing physics, "unexplained" and located for effects outside
the library.

    python benchmarks/bench_diagnose_recordings.py [--draws 3] [--seconds 300] [--only NAME ...]
                                                   [--band model|spectrum]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import shm  # noqa: F401  (limits BLAS threads before numpy loads)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the truths

# isort: split
import numpy as np
from beam_truths import Truth, bending_modes, clamp_rotation, suite

from shm.diagnosis.search import diagnose
from shm.engine.modal import model_modes
from shm.engine.model import load_model
from shm.estimates import make_estimate
from shm.identify import identify
from shm.simulate.ambient import ambient_model, simulate
from shm.simulate.scenarios import Concealed, Scenario, judge

SENSORS = [f"n{k}.uy" for k in range(1, 11)]
FORCES = ["n1.uy", "n4.uy", "n7.uy", "n10.uy"]


def scenario(t: Truth, seed: int) -> Scenario:
    """The truth as the suite's scorer reads it."""
    effects = tuple(Concealed(e, loc, v, dof, around=t.places) for e, loc, v, dof in t.answer)
    return Scenario(t.name, "paper-beam", effects, dofs="uy", seed=seed)


def run_case(t: Truth, seed: int, seconds: float, rate: float, model, model_hz) -> dict:
    b = t.build(seed)
    t0 = time.perf_counter()
    amb = ambient_model(b.K, b.C, b.M, b.dofs, rate, inputs=FORCES, outputs=SENSORS)
    rec = simulate(amb, seconds, 2.0, seed=seed)
    t1 = time.perf_counter()
    result = identify(rec, model_hz=model_hz, seed=seed)
    estimate = result.to_estimate("paper-beam")
    t2 = time.perf_counter()
    d = diagnose(model, [estimate], n_modes=10, family="bending")
    t3 = time.perf_counter()
    o = judge(scenario(t, seed), d)
    values = []
    for e in d.effects:
        truth = next((a for a in t.answer if a[0] == e.effect), None)
        if truth is not None:
            err = (e.value - truth[2]) / abs(truth[2])
            ok = abs(err) <= 0.10 or (np.isfinite(e.std) and e.std <= 0.15 * abs(e.value)
                                      and abs(e.value - truth[2]) <= 2 * e.std)
            values.append((e.effect, e.value, e.std, err, ok))
    shadows = [(m.frequency_hz, why) for m, why in result.refused if why.startswith("a shadow")]
    return {"truth": t, "seed": seed, "outcome": o, "diagnosis": d, "values": values,
            "modes": len(estimate.modes), "shadows": shadows, "record_s": t1 - t0,
            "identify_s": t2 - t1, "diagnose_s": t3 - t2}


def power_line(d, t: Truth) -> str:
    """Where nothing was found: what would have shown — the truth's kind at its place, else
    the power statement of every kind."""
    for effect, where, value, dof in t.answer:
        place = where + (f".{dof}" if dof else "")
        ps = d.power.places.get(effect, []) if t.in_library else []
        p = next((p for p in ps if p.place == place or p.place.startswith(place + "@")), None)
        if p is not None:
            shows = value <= p.value if p.bound == "below" else value >= p.value
            return (f"{d.power.power:.0%} power with {d.power.n_modes} modes: {effect} "
                    f"{p.phrase()} ({p.test} test); the truth's {value:.3g} {p.units} "
                    f"{'would' if shows else 'would not'} show")
    return "power: " + d.power.text()


def exact_clamp(model) -> None:
    """The condensed clamp from its exact first 3 bending modes (no noise; assumed noise)."""
    b = clamp_rotation(100)
    for label, dofs in (("every DOF", list(model.dofs)), ("10 uy", SENSORS)):
        lam, shapes = bending_modes(b, dofs, 3)
        d = diagnose(model, [make_estimate("paper-beam", dofs, lam, shapes)], n_modes=10,
                     family="bending")
        found = "; ".join(f"{e.text()} ({e.value / 2e6 - 1:+.1%})" for e in d.effects)
        print(f"  {label:<10} {d.verdict}: {found or '-'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=3, help="noise draws per structure (seeds)")
    p.add_argument("--seconds", type=float, default=300.0, help="record length (s)")
    p.add_argument("--rate", type=float, default=4000.0, help="sample rate (Hz)")
    p.add_argument("--only", nargs="*", help="structure names (default: all)")
    p.add_argument("--band", choices=("model", "spectrum"), default="model",
                   help="identification band from the model's modes (shm identify --model) "
                        "or from the record's spectrum (shm identify's default)")
    p.add_argument("-v", "--verbose", action="store_true", help="print each diagnosis")
    args = p.parse_args(argv)
    model = load_model("paper-beam")
    model_hz = model_modes(model, 4, family="bending").frequency_hz \
        if args.band == "model" else None
    cases = [t for t in suite() if not args.only or t.name in args.only]
    rows = []
    print(f"{'structure':<22} {'seed':>4} {'modes':>5} {'verdict':<26} {'ok':<3} "
          f"{'found':<52} {'rec s':>5} {'id s':>5} {'dx s':>5}")
    for t in cases:
        for k in range(args.draws):
            r = run_case(t, 100 + k, args.seconds, args.rate, model, model_hz)
            rows.append(r)
            o, d = r["outcome"], r["diagnosis"]
            found = "; ".join(f"{e}={v:.3g}±{s:.2g} ({err:+.1%})" for e, v, s, err, _ in
                              r["values"]) or "; ".join(o.found) or (
                "partial: " + "; ".join(e.text() for e in d.partial)[:44] if d.partial else "-")
            print(f"{t.name:<22} {r['seed']:>4} {r['modes']:>5} {o.verdict:<26} "
                  f"{'yes' if o.right else 'NO':<3} {found[:52]:<52} {r['record_s']:>5.1f} "
                  f"{r['identify_s']:>5.1f} {r['diagnose_s']:>5.1f}")
            kinds = [f"{k.id} {k.share:.0%}" for k in d.location if k.kind == "kind"]
            if kinds:
                print(f"    kind of misfit: {', '.join(kinds)}")
            if not d.mismatch and d.power is not None:
                print("    " + power_line(d, t))
            for f, why in r["shadows"]:
                print(f"    not published: {f:.1f} Hz, {why}")
            if args.verbose:
                print("\n".join("    " + line for line in d.text().splitlines()))
            sys.stdout.flush()
    n = len(rows)
    right = sum(r["outcome"].right for r in rows)
    clean = [r for r in rows if not r["truth"].answer]
    named = sum(len(r["diagnosis"].effects) for r in clean)
    out_lib = [r for r in rows if not r["truth"].in_library]
    values = [v for r in rows for v in r["values"]]
    print(f"\nright effect and place (or right 'no mismatch' / 'unexplained'): {right}/{n} "
          f"case-draws = {right / n:.0%}")
    by: dict[str, list[bool]] = {}
    for r in rows:
        by.setdefault(r["truth"].name, []).append(r["outcome"].right)
    print("  per structure: " + ", ".join(f"{k} {sum(v)}/{len(v)}" for k, v in by.items()))
    print(f"values within 10 % (or 2 std where std ≤ 15 %): {sum(v[4] for v in values)}/"
          f"{len(values)}")
    print(f"effects named on records without missing physics: {named} (over {len(clean)} "
          f"records); on out-of-library effects: "
          f"{sum(len(r['diagnosis'].effects) for r in out_lib)} (over {len(out_lib)})")
    print(f"shadows of a mode not published: {sum(len(r['shadows']) for r in rows)} in "
          f"{sum(bool(r['shadows']) for r in rows)} of {n} records")
    for key in ("record_s", "identify_s", "diagnose_s"):
        v = [r[key] for r in rows]
        print(f"{key[:-2]:>9}: median {np.median(v):.1f} s, max {max(v):.1f} s per case")
    print("\nthe condensed clamp (2 MN·m/rad) from exact modes, no noise stated:")
    exact_clamp(model)
    return 0


if __name__ == "__main__":
    sys.exit(main())
