"""Service commands: ``shm run``, ``shm simulate``, ``shm demo``, ``shm history`` (the site's
commands are in :mod:`shm.commands.site`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from shm.commands.site import client_zenoh, endpoints, load_monitor_config, tls_arguments
from shm.errors import ShmError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the monitoring service (zenoh in, alarms out)",
                       description="Watch the configured structures until SIGTERM/SIGINT.")
    p.add_argument("--config", default="config/monitor.yaml", help="monitor YAML file")
    p.add_argument("--rrd", help="Rerun file for this run (overrides rerun.file)")
    p.add_argument("--member", help="run as this fleet member (overrides fleet.member)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("simulate", help="publish simulated modal estimates over zenoh",
                       description="Estimates of a truth model with scripted damage, noise, "
                       "missing/spurious modes and malformed messages on request.")
    p.add_argument("--connect", action="append", default=[],
                   help="zenoh endpoint of the service (repeatable; default from --config)")
    p.add_argument("--config", help="take the endpoints and key prefix of this monitor config")
    p.add_argument("--mode", default="peer", choices=("peer", "client"),
                   help="zenoh session mode of the publisher")
    p.add_argument("--prefix", default=None, help="key prefix (default: the config's, else shm)")
    p.add_argument("--structure", default="paper-beam",
                   help="structure named in the estimates and their key")
    p.add_argument("--model", default=None, help="truth model (default: the structure name)")
    p.add_argument("--count", type=int, default=1000, help="number of estimates")
    p.add_argument("--interval-hours", type=float, default=2.0, help="simulated hours apart")
    p.add_argument("--rate", type=float, default=100.0, help="messages per second (0: max)")
    p.add_argument("--damage", action="append", default=None, metavar="DAY:EL:ALPHA[:GAMMA]",
                   help="a damage step (repeatable); default: e4 losing 5/10/25 %%")
    p.add_argument("--healthy", action="store_true", help="no damage at all")
    p.add_argument("--modes", type=int, default=4, help="truth modes per estimate")
    p.add_argument("--dofs", default="ux,uy",
                   help="measured DOFs: 'ux,uy' (translations, the default), 'all' (rotations "
                        "too), a DOF type such as 'uy', or a list of names")
    p.add_argument("--noise-frequency", type=float, default=5e-4,
                   help="relative std of each mode's frequency")
    p.add_argument("--noise-damping", type=float, default=0.02,
                   help="relative std of each mode's damping ratio")
    p.add_argument("--noise-shape", type=float, default=2e-3,
                   help="relative std of each shape entry")
    p.add_argument("--missing", type=float, default=0.0, help="probability a mode is missing")
    p.add_argument("--spurious", type=float, default=0.0,
                   help="probability of a spurious mode per estimate")
    p.add_argument("--bad-every", type=int, default=0,
                   help="a malformed message after every N estimates (all kinds in turn)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the noise and defects")
    p.add_argument("--start", metavar="ISO8601",
                   help="time of the first estimate (default: the history ends now, so that "
                        "the service charts every estimate after what it already has)")
    p.add_argument("--first-sequence", type=int, default=None,
                   help="sequence of the first estimate (default: its time in intervals since "
                        "1970, so that a run repeating a time repeats its sequence)")
    p.add_argument("--cache", type=int, default=10_000,
                   help="estimates kept for the service to recover after an outage (0: none)")
    p.add_argument("--linger", type=float, default=0.0,
                   help="seconds to keep the cache after the last estimate")
    p.add_argument("--wait", type=float, default=5.0, help="seconds to wait for a subscriber")
    p.add_argument("--source", default="modes", choices=("modes", "recordings"),
                   help="modes: perturbed exact modes; recordings: identified by SSI-COV from "
                   "simulated ambient records of the truth (seconds each)")
    p.add_argument("--record-seconds", type=float, default=120.0,
                   help="recordings: length of each ambient record")
    p.add_argument("--record-noise", type=float, default=2.0,
                   help="recordings: sensor noise, %% of each channel's RMS")
    p.add_argument("--hidden", action="append", default=[],
                   metavar="DAY:EFFECT:LOCATION[.DOF]:VALUE",
                   help="physics the model leaves out from DAY on, e.g. "
                   "12:support-spring:n0.rz:2e6 (repeatable)")
    p.add_argument("--temperature-swing", type=float, default=None, metavar="PERCENT",
                   help="a seasonal temperature series (environment.temperature_c) making "
                   "every element's stiffness swing by ±PERCENT")
    p.add_argument("--season-days", type=float, default=365.0,
                   help="period of the seasonal temperature cycle")
    tls_arguments(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("demo", help="service + simulator on loopback: damage found on the beam",
                       description="Runs a damage scenario on the paper's beam over simulated "
                       "months in under a minute; prints a summary and writes demo.rrd.")
    p.add_argument("--rrd", default=None, help="Rerun file to write ('' for none; default "
                   "demo.rrd, or concealed.rrd with --concealed)")
    p.add_argument("--concealed", action="store_true",
                   help="the beam's clamp loosens (physics the model lacks): naive update, "
                   "diagnosis, advisory, fit before and after")
    p.add_argument("--no-adopt", action="store_true",
                   help="--concealed: do not adopt the augmented model")
    p.add_argument("--store", help="keep the history in this SQLite file (default: temporary)")
    p.add_argument("--days", type=float, default=140.0,
                   help="simulated days (default: 140; --concealed: 30)")
    p.add_argument("--rate", type=float, default=400.0, help="estimates per second")
    p.add_argument("--dofs", default="ux,uy",
                   help="measured DOFs (see simulate; default the translations, 'all' for "
                        "rotations too)")
    p.add_argument("--seed", type=int, default=1, help="random seed of the scenario")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("history", help="export the stored history (CSV, JSON) or rebuild .rrd",
                       description="Read the service's SQLite store.")
    p.add_argument("--store", help="store file (default: the one in --config)")
    p.add_argument("--config", help="monitor YAML file (for the store and the models)")
    p.add_argument("--structure", help="only this structure")
    p.add_argument("--format", choices=("csv", "json"), default="csv",
                   help="format of the export")
    p.add_argument("--output", "-o", help="write the export here (default: stdout)")
    p.add_argument("--rrd", help="rebuild a Rerun recording of the history into this file")
    p.set_defaults(func=cmd_history)


def cmd_run(args: argparse.Namespace) -> int:
    from shm.monitor.store import redact
    from shm.site.service import run_forever

    cfg = load_monitor_config(args.config)
    if args.rrd:
        cfg = cfg.with_(rerun=cfg.rerun.__class__(file=args.rrd, connect=cfg.rerun.connect,
                                                  history=cfg.rerun.history))
    if args.member:
        from shm.monitor.config import KEY_CHUNK

        if not KEY_CHUNK.match(args.member) or "." in args.member:
            raise ShmError(f"{args.member!r} is not one zenoh key chunk", "--member")
        cfg = cfg.with_(fleet=dataclasses.replace(cfg.fleet, member=args.member))

    def ready(service) -> None:
        print(f"shm run: watching {', '.join(service.structures)} on "
              f"{cfg.key_prefix}/*/modal; store {redact(cfg.store)}; recording "
              f"{service.rrd or '-'}", file=sys.stderr, flush=True)

    return run_forever(cfg, ready=ready)


def cmd_simulate(args: argparse.Namespace) -> int:
    from shm.engine.model import load_model
    from shm.estimates import parse_time
    from shm.simulate.estimates import (
        NoiseLevels,
        Scenario,
        beam_damage,
        parse_damage,
        publish,
        subset_dofs,
    )
    from shm.simulate.truth import Temperature, parse_hidden
    from shm.site.transport import open_session

    connect, cfg_prefix = endpoints(args)
    prefix = args.prefix or cfg_prefix
    for name in ("count", "modes"):
        if getattr(args, name) < 1:
            raise ShmError("must be ≥ 1", f"--{name}")
    model = args.model or args.structure
    damage = () if args.healthy else tuple(parse_damage(d) for d in args.damage) \
        if args.damage else beam_damage()
    dofs = None if args.dofs == "all" else subset_dofs(load_model(model).dofs, args.dofs)
    for name in ("record_seconds", "season_days"):
        if getattr(args, name) <= 0:
            raise ShmError("must be > 0", f"--{name.replace('_', '-')}")
    if args.interval_hours <= 0:
        raise ShmError("must be > 0", "--interval-hours")
    step = args.interval_hours * 3600.0
    if args.start is None:  # the last estimate in the current interval: nothing in the future
        start = datetime.fromtimestamp((math.floor(time.time() / step) - args.count + 1) * step,
                                       UTC)
    else:
        start = parse_time(args.start, "--start")
    first = args.first_sequence if args.first_sequence is not None else \
        math.floor(start.timestamp() / step)
    temperature = None if args.temperature_swing is None else \
        Temperature.swing(args.temperature_swing, period_days=args.season_days)
    scenario = Scenario(structure=args.structure, model=model, modes=args.modes,
                        interval=timedelta(hours=args.interval_hours), count=args.count,
                        damage=damage, dofs=dofs, p_missing=args.missing,
                        p_spurious=args.spurious, bad_every=args.bad_every, seed=args.seed,
                        first_sequence=first, start=start,
                        noise=NoiseLevels(args.noise_frequency, args.noise_damping,
                                       args.noise_shape),
                        hidden=tuple(parse_hidden(h) for h in args.hidden),
                        temperature=temperature, source=args.source,
                        record_seconds=args.record_seconds, record_noise=args.record_noise)
    session = open_session(client_zenoh(args, connect))
    try:
        counts = publish(session, scenario, prefix or "shm", rate=args.rate, cache=args.cache,
                         linger=args.linger, wait=args.wait)
    finally:
        session.close()
    print(json.dumps({"published": counts}))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    import logging

    from shm.engine.model import load_model
    from shm.simulate.demo import demo_scenario, run_demo, summary_table
    from shm.simulate.estimates import subset_dofs

    if not args.verbose:  # the summary table reports the alarms
        for name in ("shm.monitor.pipeline", "shm.monitor.deliver"):
            logging.getLogger(name).setLevel(logging.ERROR)
    if args.concealed:
        return _demo_concealed(args)
    rrd = "demo.rrd" if args.rrd is None else args.rrd
    dofs = None if args.dofs == "all" else subset_dofs(load_model("paper-beam").dofs, args.dofs)
    scenario = demo_scenario(days=args.days, seed=args.seed, dofs=dofs)
    result = run_demo(rrd=rrd or None, store=args.store, rate=args.rate,
                      scenario=scenario)
    if args.json:
        print(json.dumps(result.to_dict(), indent=1))
    else:
        print(summary_table(result))
    return 0


def _demo_concealed(args: argparse.Namespace) -> int:
    from shm.simulate.concealed import concealed_scenario, run_concealed, story

    rrd = "concealed.rrd" if args.rrd is None else args.rrd
    days = 30.0 if args.days == 140.0 else args.days  # the damage demo's default is long
    if days <= 13:
        raise ShmError("the clamp loosens on day 12: give more days", "--days")
    result = run_concealed(rrd=rrd or None, rate=min(args.rate, 100.0),
                           adopt=not args.no_adopt, store=args.store,
                           scenario=concealed_scenario(days, args.seed + 2))
    if args.json:
        print(json.dumps(result.to_dict(), indent=1))
    else:
        print(story(result))
    return 0


def cmd_history(args: argparse.Namespace) -> int:
    from shm.monitor.history import export_csv, export_json, rebuild_rrd
    from shm.monitor.store import open_store

    cfg = load_monitor_config(args.config) if args.config else None
    path = args.store or (cfg.store if cfg else None)
    if not path:
        raise ShmError("give --store FILE or --config", "history")
    store = open_store(path, readonly=True)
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
        store.close()
    return 0
