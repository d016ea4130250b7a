"""``shm check-config CONFIG``: validate a monitor config and its models without starting
anything — the same reading and model preparation ``shm run`` does before it opens the store
and zenoh, so that a config that passes here fails ``shm run`` only for what only a running
service meets (a port in use, a store it cannot write, a router it cannot reach)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check-config", help="validate a monitor config and its models",
                       description="Reads the config as shm run does (every field, the TLS "
                       "files) and builds each structure's model, baseline and paired modes; "
                       "opens no store, no zenoh session. Prints one line for the service and "
                       "one per structure; exit status 0 when valid, 2 with the error.")
    p.add_argument("config", metavar="CONFIG", help="monitor YAML file")
    p.set_defaults(func=cmd_check_config)


def cmd_check_config(args: argparse.Namespace) -> int:
    from shm.monitor.config import load_config
    from shm.monitor.stages import Monitored
    from shm.monitor.store import redact

    cfg = load_config(args.config)
    built = {name: Monitored.build(s, cfg.source) for name, s in cfg.structures.items()}
    z = cfg.zenoh  # every check passed: now the summary
    where = ", ".join([*(f"listen {e}" for e in z.listen), *(f"connect {e}" for e in z.connect)])
    print(f"{args.config}: ok: zenoh {z.mode} ({where or 'no endpoints: scouting only'}), keys "
          f"{cfg.key_prefix}/<structure>/modal, store {redact(cfg.store)}"
          + (f", fleet member {cfg.fleet.member}" if cfg.fleet.member else ""))
    for name, m in built.items():
        s = m.cfg
        hz = ", ".join(f"{f:.4g}" for f in m.reference.frequency_hz)
        print(f"{name}: model {m.model.name} ({m.model.ndof} DOFs, "
              f"{len(m.model.elements)} elements), pairs {s.family or 'all'} modes "
              f"{', '.join(map(str, s.modes))} ({hz} Hz), charts learn from "
              f"{s.detection.baseline_estimates} estimates")
    return 0
