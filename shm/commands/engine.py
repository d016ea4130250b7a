"""``shm paper``, ``shm update`` and ``shm modes``."""

from __future__ import annotations

import argparse
import json

from shm.commands.options import in_range, one_of
from shm.errors import ShmError

# the exit statuses of ``shm update`` (its result's ``success``: see shm.engine.update)
UPDATE_EXIT = ("exit status: 0 the update succeeded (converged, fits the measured modes within "
               "their noise, every free coefficient determined); 1 it failed (the message says "
               "why; the best point found is printed); 2 bad input")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("paper", help="reproduce every numerical study of the CMCM paper")
    p.add_argument("--draws", type=int, default=200, help="noise draws for Fig. 8 (default 200)")
    p.add_argument("--only", nargs="*", choices=["fig2", "table1", "fig5", "fig6", "fig7",
                                                  "fig8"], help="run only these studies")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_paper)

    p = sub.add_parser("update", help="one CMCM update of a model from a modal estimate",
                       description="One CMCM update of a model from a modal estimate, refined "
                       "to maximum likelihood by default.", epilog=UPDATE_EXIT)
    p.add_argument("--model", required=True, help="model YAML file or built-in name")
    p.add_argument("--modes", required=True, help="modal estimate JSON (shm.modal/1)")
    p.add_argument("--update", default="stiffness,damping",
                   help="families to update: stiffness,damping,mass (default stiffness,damping)")
    p.add_argument("--fix", action="append", default=[], metavar="ID.COEF=VALUE",
                   help="fix a coefficient exactly, e.g. e1.alpha=0 (repeatable)")
    p.add_argument("--total-mass-change", type=float, help="known Σβₙmₙ (kg), exact")
    p.add_argument("--expansion", default="auto",
                   choices=["auto", "complete", "guyan", "serep", "dynamic"],
                   help="how measured shapes are expanded to the model's DOFs (auto: "
                        "complete when every DOF is measured, else dynamic)")
    p.add_argument("--estimator", default="ml", choices=["ml", "cmcm"],
                   help="ml: the CMCM answer refined to maximum likelihood (default); cmcm: the "
                        "CMCM answer itself")
    p.add_argument("--weighting", default="sensitivity", choices=["sensitivity", "none"],
                   help="weighting of the CMCM cross equations (default sensitivity)")
    p.add_argument("--shape-noise", type=float,
                   help="relative std of a shape entry, when the estimate states none")
    p.add_argument("--significance", type=float, default=1e-3,
                   help="level of the χ² test of the fit (default 1e-3; 0: no test)")
    p.add_argument("--covariance", action="store_true",
                   help="with --json: the coefficients' covariance matrix too")
    p.add_argument("--test-modes", type=int, help="analytical modes used (default: all ≤ 40)")
    p.add_argument("--family", help="use only analytical modes of this family (bending|axial)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--force", action="store_true",
                   help="use an estimate whose structure is not the model's")
    p.set_defaults(func=cmd_update)

    p = sub.add_parser("modes", help="print a model's complex modes")
    p.add_argument("--model", required=True, help="model YAML file or built-in name")
    p.add_argument("-n", type=int, help="number of modes (default all ≤ 20)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_modes)


def cmd_paper(args) -> int:
    from shm.engine import paper

    in_range(args.draws, "--draws", lo=1)
    wanted = args.only or ["fig2", "table1", "fig5", "fig6", "fig7", "fig8"]
    studies = []
    for name in wanted:
        if name == "fig2":
            studies.append(paper.fig2())
        elif name == "table1":
            studies.append(paper.table1())
        elif name == "fig8":
            studies.append(paper.fig8(args.draws))
        else:
            studies.append(paper.incomplete(name))
    if args.json:
        print(json.dumps({s.name: s.to_dict() for s in studies}, default=_json_default))
    else:
        print("\n\n".join(s.text() for s in studies))
    return 0


def _json_default(o):
    if isinstance(o, complex):
        return [o.real, o.imag]
    if hasattr(o, "item"):
        return o.item()
    raise TypeError(type(o).__name__)


def parse_fix(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[key.strip()] = float(value)
        except ValueError:
            raise ShmError(f"{item!r} is not ID.COEF=VALUE (e.g. e1.alpha=0)", "--fix") from None
    return out


def check_structure(model, estimates, paths, force: bool) -> None:
    """An estimate of another structure than the model's is refused (``--force`` takes it)."""
    for estimate, path in zip(estimates, paths, strict=True):
        if estimate.structure != model.name and not force:
            raise ShmError(f"is an estimate of {estimate.structure!r}, not of the model's "
                           f"structure {model.name!r} (--force updates with it anyway; "
                           f"shm identify --structure names it)", str(path), "structure")


def cmd_update(args) -> int:
    from shm.engine.cmcm import prepare
    from shm.engine.measurement import Measurement
    from shm.engine.modal import MODE_FAMILIES
    from shm.engine.model import load_model
    from shm.engine.update import update
    from shm.estimates import read_estimate

    check_update_options(args, MODE_FAMILIES)
    model = load_model(args.model)
    estimate = read_estimate(args.modes)
    check_structure(model, [estimate], [args.modes], args.force)
    measured = Measurement.from_estimate(model, estimate, args.modes, args.shape_noise)
    families = tuple(f.strip() for f in args.update.split(",") if f.strip())
    baseline = prepare(model, n_modes=args.test_modes, family=args.family)
    result = update(baseline, measured, families=families, fix=parse_fix(args.fix),
                    total_mass_change=args.total_mass_change, expansion=args.expansion,
                    estimator=args.estimator, weighting=args.weighting,
                    significance=args.significance)
    status = 0 if result.success else 1  # a failed update is an answer, not bad input
    if args.json:
        print(json.dumps(result.to_dict(covariance=args.covariance), default=_json_default))
        return status
    print(f"model {model.name}: {len(estimate.modes)} measured modes on {len(estimate.dofs)} "
          f"of {model.ndof} DOFs, {baseline.n_test} analytical modes; CMCM start with "
          f"expansion {result.expansion}, estimate {result.estimator}")
    ids = list(dict.fromkeys([*result.alpha, *result.gamma, *result.beta]))
    print(f"{'parameter':>10} {'alpha ± 1σ':>22} {'gamma ± 1σ':>22} {'beta ± 1σ':>22}")
    for k in ids:
        cells = [(getattr(result, s).get(k), result.std[s].get(k))
                 for s in ("alpha", "gamma", "beta")]
        print(f"{k:>10} " + " ".join(f"{'':>22}" if v is None else f"{v:>+11.5g} ± {s:<8.2g}"
                                     for v, s in cells))
    print("noise: " + ", ".join(f"{k} {v}" for k, v in sorted(result.noise_source.items())))
    print("fit of the updated model:")
    for f in result.fit:
        print(f"  mode {f.measured + 1}: f {f.frequency_hz:.5g} Hz (model "
              f"{f.predicted_frequency_hz:.5g}, {f.frequency_error:+.2e}), "
              f"ζ {f.damping_ratio:.4g} (model {f.predicted_damping_ratio:.4g}), "
              f"MAC {f.mac:.6f}")
    d = result.diagnostics()
    print(f"rank {d['rank']}/{d['free_unknowns']}, {d['equations']} equations, condition "
          f"{d['condition']:.3g}, relative residual {d['relative_residual']:.3g}")
    if result.undetermined:
        print("not determined by these modes: " + "; ".join(result.undetermined))
    print(("" if result.success else "FAILED: ") + result.message)
    return status


def check_update_options(args, families: tuple[str, ...]) -> None:
    """The numeric options of ``shm update`` within their ranges, before any work: the ML
    update needs a positive shape std and a test level in [0, 1) (0: none); a count of test
    modes is ≥ 1; a known mass change is finite."""
    in_range(args.shape_noise, "--shape-noise", lo=0, open_lo=True)
    in_range(args.significance, "--significance", lo=0, hi=1, open_hi=True)
    in_range(args.test_modes, "--test-modes", lo=1)
    in_range(args.total_mass_change, "--total-mass-change")
    one_of(args.family, families, "--family")


def cmd_modes(args) -> int:
    from shm.engine.modal import baseline_modes
    from shm.engine.model import load_model

    in_range(args.n, "-n", lo=1)
    model = load_model(args.model)
    n = args.n or min(model.ndof, 20)
    modes = baseline_modes(model, n)
    if args.json:
        print(json.dumps({
            "model": model.name, "dofs": list(model.dofs),
            "modes": [{"eigenvalue": [lam.real, lam.imag], "frequency_hz": f,
                       "damping_ratio": z, "family": fam,
                       "shape": [[c.real, c.imag] for c in modes.shapes[:, k]],
                       "residual": r}
                      for k, (lam, f, z, fam, r) in enumerate(zip(
                          modes.eigenvalues, modes.frequency_hz, modes.damping_ratio,
                          modes.families or [None] * len(modes), modes.residuals,
                          strict=True))]}))
        return 0
    print(f"model {model.name}: {model.ndof} DOFs, {len(modes)} modes")
    print(f"{'#':>3} {'Re λ':>13} {'Im λ':>13} {'f (Hz)':>11} {'ζ':>9} {'family':>8} "
          f"{'residual':>9}")
    for k, lam in enumerate(modes.eigenvalues):
        fam = modes.families[k] if modes.families else ""
        print(f"{k + 1:>3} {lam.real:>13.6g} {lam.imag:>13.6g} {modes.frequency_hz[k]:>11.6g} "
              f"{modes.damping_ratio[k]:>9.4g} {fam:>8} {modes.residuals[k]:>9.1e}")
    if modes.n_nonoscillatory:
        print(f"({modes.n_nonoscillatory} non-oscillatory roots not shown)")
    return 0
