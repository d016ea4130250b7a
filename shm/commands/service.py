"""Service commands: ``shm run``, ``shm simulate``, ``shm demo``, ``shm history``."""

from __future__ import annotations

import argparse
import json
import sys
from datetime import timedelta
from pathlib import Path

from shm.errors import ShmError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the monitoring service (zenoh in, alarms out)",
                       description="Watch the configured structures until SIGTERM/SIGINT.")
    p.add_argument("--config", default="config/monitor.yaml", help="monitor YAML file")
    p.add_argument("--rrd", help="Rerun file for this run (overrides rerun.file)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("simulate", help="publish simulated modal estimates over zenoh",
                       description="Estimates of a truth model with scripted damage, noise, "
                       "missing/spurious modes and malformed messages on request.")
    p.add_argument("--connect", action="append", default=[],
                   help="zenoh endpoint of the service (repeatable; default from --config)")
    p.add_argument("--config", help="take the endpoints and key prefix of this monitor config")
    p.add_argument("--mode", default="peer", choices=("peer", "client"))
    p.add_argument("--prefix", default=None, help="key prefix (default shm)")
    p.add_argument("--structure", default="paper-beam")
    p.add_argument("--model", default=None, help="truth model (default: the structure name)")
    p.add_argument("--count", type=int, default=1000, help="number of estimates")
    p.add_argument("--interval-hours", type=float, default=2.0, help="simulated hours apart")
    p.add_argument("--rate", type=float, default=100.0, help="messages per second (0: max)")
    p.add_argument("--damage", action="append", default=None, metavar="DAY:EL:ALPHA[:GAMMA]",
                   help="a damage step (repeatable); default: e4 losing 5/10/25 %%")
    p.add_argument("--healthy", action="store_true", help="no damage at all")
    p.add_argument("--modes", type=int, default=4, help="truth modes per estimate")
    p.add_argument("--dofs", default="all", help="'all', a DOF type such as 'uy', or a list")
    p.add_argument("--noise-frequency", type=float, default=5e-4)
    p.add_argument("--noise-damping", type=float, default=0.02)
    p.add_argument("--noise-shape", type=float, default=2e-3)
    p.add_argument("--missing", type=float, default=0.0, help="probability a mode is missing")
    p.add_argument("--spurious", type=float, default=0.0,
                   help="probability of a spurious mode per estimate")
    p.add_argument("--bad-every", type=int, default=0,
                   help="a malformed message after every N estimates (all kinds in turn)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--first-sequence", type=int, default=0)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("demo", help="service + simulator on loopback: damage found on the beam",
                       description="Runs a damage scenario on the paper's beam over simulated "
                       "months in under a minute; prints a summary and writes demo.rrd.")
    p.add_argument("--rrd", default="demo.rrd", help="Rerun file to write ('' for none)")
    p.add_argument("--store", help="keep the history in this SQLite file (default: temporary)")
    p.add_argument("--days", type=float, default=140.0)
    p.add_argument("--rate", type=float, default=400.0, help="estimates per second")
    p.add_argument("--dofs", default="all", help="measured DOFs (see simulate); subsets use "
                   "dynamic expansion, which is slow")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("history", help="export the stored history (CSV, JSON) or rebuild .rrd",
                       description="Read the service's SQLite store.")
    p.add_argument("--store", help="store file (default: the one in --config)")
    p.add_argument("--config", help="monitor YAML file (for the store and the models)")
    p.add_argument("--structure", help="only this structure")
    p.add_argument("--format", choices=("csv", "json"), default="csv")
    p.add_argument("--output", "-o", help="write the export here (default: stdout)")
    p.add_argument("--rrd", help="rebuild a Rerun recording of the history into this file")
    p.set_defaults(func=cmd_history)


def _load(path: str):
    from shm.monitor.config import load_config

    return load_config(path)


def cmd_run(args: argparse.Namespace) -> int:
    from shm.monitor.service import run_forever

    cfg = _load(args.config)
    if args.rrd:
        cfg = cfg.with_(rerun=cfg.rerun.__class__(file=args.rrd, connect=cfg.rerun.connect,
                                                  history=cfg.rerun.history))

    def ready(service) -> None:
        print(f"shm run: watching {', '.join(service.structures)} on "
              f"{cfg.key_prefix}/*/modal; store {cfg.store}; recording {service.rrd or '-'}",
              file=sys.stderr, flush=True)

    return run_forever(cfg, ready=ready)


def cmd_simulate(args: argparse.Namespace) -> int:
    from shm.model import load_model
    from shm.monitor.config import ZenohConfig
    from shm.monitor.simulate import Noise as SimNoise
    from shm.monitor.simulate import Scenario, beam_damage, parse_damage, publish, subset_dofs
    from shm.monitor.transport import open_session

    prefix, connect = args.prefix, list(args.connect)
    if args.config:
        cfg = _load(args.config)
        prefix = prefix or cfg.key_prefix
        if not connect:
            connect = [e.replace("0.0.0.0", "127.0.0.1") for e in cfg.zenoh.listen]
    if not connect:
        raise ShmError("give --connect ENDPOINT (e.g. tcp/127.0.0.1:7447) or --config",
                       "simulate")
    for name in ("count", "modes"):
        if getattr(args, name) < 1:
            raise ShmError("must be ≥ 1", f"--{name}")
    model = args.model or args.structure
    damage = () if args.healthy else tuple(parse_damage(d) for d in args.damage) \
        if args.damage else beam_damage()
    dofs = None if args.dofs == "all" else subset_dofs(load_model(model).dofs, args.dofs)
    scenario = Scenario(structure=args.structure, model=model, modes=args.modes,
                        interval=timedelta(hours=args.interval_hours), count=args.count,
                        damage=damage, dofs=dofs, p_missing=args.missing,
                        p_spurious=args.spurious, bad_every=args.bad_every, seed=args.seed,
                        first_sequence=args.first_sequence,
                        noise=SimNoise(args.noise_frequency, args.noise_damping,
                                       args.noise_shape))
    session = open_session(ZenohConfig(mode=args.mode, connect=tuple(connect)))
    try:
        counts = publish(session, scenario, prefix or "shm", rate=args.rate)
    finally:
        session.close()
    print(json.dumps({"published": counts}))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    import logging

    from shm.model import load_model
    from shm.monitor.demo import demo_scenario, run_demo, summary_table
    from shm.monitor.simulate import subset_dofs

    if not args.verbose:  # the summary table reports the alarms
        logging.getLogger("shm.monitor.pipeline").setLevel(logging.ERROR)
    dofs = None if args.dofs == "all" else subset_dofs(load_model("paper-beam").dofs, args.dofs)
    scenario = demo_scenario(days=args.days, seed=args.seed, dofs=dofs)
    result = run_demo(rrd=args.rrd or None, store=args.store, rate=args.rate,
                      scenario=scenario)
    if args.json:
        print(json.dumps(result.to_dict(), indent=1))
    else:
        print(summary_table(result))
    return 0


def cmd_history(args: argparse.Namespace) -> int:
    from shm.monitor.history import export_csv, export_json, rebuild_rrd
    from shm.monitor.store import Store

    cfg = _load(args.config) if args.config else None
    path = args.store or (cfg.store if cfg else None)
    if not path:
        raise ShmError("give --store FILE or --config", "history")
    store = Store(path, readonly=True)
    try:
        if args.rrd:
            n = rebuild_rrd(store, args.rrd, cfg, args.structure)
            print(f"shm history: {n} estimates drawn into {args.rrd}", file=sys.stderr)
            if not args.output:
                return 0
        text = (export_csv if args.format == "csv" else export_json)(store, args.structure)
        if args.output:
            Path(args.output).write_text(text)
        else:
            sys.stdout.write(text)
    finally:
        store.db.close()
    return 0
