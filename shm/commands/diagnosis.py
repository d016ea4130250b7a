"""``shm diagnose``: find the physics a model left out (see :mod:`shm.diagnosis.search`)."""

from __future__ import annotations

import argparse
import json

from shm.commands.options import in_range, one_of
from shm.errors import ShmError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("diagnose", help="locate a model-form mismatch, name the left-out "
                       "physics, model it and show the fit improve",
                       epilog="exit status: 0 no mismatch beyond noise, or one explained by the "
                       "named effects; 1 a mismatch left unexplained; 2 bad input")
    p.add_argument("--model", required=True, help="model YAML file or built-in name")
    p.add_argument("--modes", required=True, nargs="+", metavar="EST.json",
                   help="modal estimates (shm.modal/1): one, several of one state (averaged, "
                   "scatter = noise) or a series over environment.temperature_c")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--rrd", metavar="OUT.rrd", help="write a Rerun recording of the result")
    p.add_argument("--effects", help="candidate effects to try, comma separated "
                   "(default: all of support-spring, joint-spring, lumped-mass, "
                   "rotary-inertia, damper, axial-force, mass-proportional-damping)")
    p.add_argument("--test-modes", type=int, help="analytical modes used as test vectors")
    p.add_argument("--family", help="use only analytical modes of this family (bending|axial)")
    p.add_argument("--significance", type=float, default=1e-3,
                   help="p-value below which a misfit is beyond noise (default 1e-3)")
    p.add_argument("--power", type=float, default=0.9,
                   help="detection probability at which the report states the smallest effect "
                   "of each kind the tests would flag (default 0.9)")
    p.add_argument("--max-effects", type=int, default=3, help="at most this many effects")
    p.add_argument("--shape-noise", type=float,
                   help="relative std of a shape entry, when the estimates do not state it")
    p.add_argument("--force", action="store_true",
                   help="use estimates whose structure is not the model's")
    p.set_defaults(func=cmd_diagnose)


def cmd_diagnose(args) -> int:
    from shm.commands.engine import check_structure
    from shm.diagnosis.physics import GENERATORS
    from shm.diagnosis.search import diagnose
    from shm.engine.measurement import check_stated_noise
    from shm.engine.modal import MODE_FAMILIES
    from shm.engine.model import load_model
    from shm.estimates import read_estimate

    in_range(args.significance, "--significance", lo=0, hi=1, open_lo=True, open_hi=True)
    in_range(args.power, "--power", lo=0, hi=1, open_lo=True, open_hi=True)
    in_range(args.max_effects, "--max-effects", lo=0)
    in_range(args.shape_noise, "--shape-noise", lo=0, open_lo=True)
    in_range(args.test_modes, "--test-modes", lo=1)
    one_of(args.family, MODE_FAMILIES, "--family")
    model = load_model(args.model)
    estimates = [read_estimate(path) for path in args.modes]
    for estimate, path in zip(estimates, args.modes, strict=True):
        check_stated_noise(estimate, path)
    check_structure(model, estimates, args.modes, args.force)
    effects = None
    if args.effects:
        effects = [e.strip() for e in args.effects.split(",") if e.strip()]
        bad = [e for e in effects if e not in GENERATORS]
        if bad:
            raise ShmError(f"unknown effect {bad[0]!r} (use {', '.join(GENERATORS)})",
                           "--effects")
    d = diagnose(model, estimates, effects=effects, significance=args.significance,
                 max_effects=args.max_effects, shape_noise=args.shape_noise,
                 n_modes=args.test_modes, family=args.family, power=args.power)
    if args.rrd:
        from shm.diagnosis.report import write_rrd
        try:
            write_rrd(d, model, args.rrd)
        except OSError as exc:
            raise ShmError(f"cannot be written ({exc.strerror or exc})", args.rrd) from None
    if args.json:
        print(json.dumps(d.to_dict(), allow_nan=False))
    else:
        print(d.text())
    return 1 if d.verdict == "unexplained" else 0  # the diagnosis failed to explain the misfit
