"""Soak: a long stream through zenoh into one ``shm run`` process — its memory, its store, its
log — every ``--every`` estimates.

One service process (the shipped ``config/monitor.yaml`` on a free port, the store and the Rerun
file in a temporary directory) receives ``--count`` estimates of the paper beam at the
translations (5 % of the messages hostile: malformed, oversized, non-finite, unknown DOF, …) from
a publisher in this process, as fast as the service takes them (BLOCK congestion control). Prints
per block: estimates processed, the service's RSS (from /proc), the store's size, estimates/s,
the log lines written so far and the slowest state query of a dashboard's own session; at the end
what was lost (published − accepted − rejected − duplicates). ``--publisher-block-wait 5`` gives
the publisher zenoh's default patience, to see what it costs a publisher flat out;
``--policy spool|drop-oldest`` another queue policy than the shipped ``block``.

Run: ``python benchmarks/bench_soak.py [--count 200000] [--every 20000] [--policy P]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from datetime import timedelta
from pathlib import Path

import yaml

import shm  # noqa: F401
from shm.simulate.estimates import Scenario, publish
from shm.site import transport
from shm.site.transport import free_port, loopback, open_session

ROOT = Path(__file__).resolve().parents[1]


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def store_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.parent.glob(path.name + "*")) / 1e6


def state(session, key: str) -> dict:
    import json

    for reply in session.get(key, timeout=10.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return {}


def shipped_config(tmp: Path, port: int, rrd: str | None = None,
                   policy: str | None = None) -> Path:
    """``config/monitor.yaml`` as shipped, listening on ``port``, its store in ``tmp``, the
    paper beam's model built in, written to ``tmp/monitor.yaml``."""
    cfg = yaml.safe_load((ROOT / "config" / "monitor.yaml").read_text())
    cfg["zenoh"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    cfg["store"]["path"] = str(tmp / "store.sqlite")
    cfg["rerun"]["file"] = rrd
    cfg["structures"]["paper-beam"]["model"] = "paper-beam"
    if policy:
        cfg["queue"]["policy"] = policy
    path = tmp / "monitor.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def start_service(config: Path, log: Path) -> subprocess.Popen:
    """``shm run --config config``, its output appended to ``log``."""
    with log.open("ab") as out:
        return subprocess.Popen([sys.executable, "-m", "shm.cli", "run", "--config",
                                 str(config)], stdout=out, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONPATH=str(ROOT)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=200_000)
    parser.add_argument("--every", type=int, default=20_000)
    parser.add_argument("--rerun", action="store_true", help="keep the Rerun file sink on")
    parser.add_argument("--rate", type=float, default=0.0,
                        help="estimates/s offered (default 0: as fast as the service takes them)")
    parser.add_argument("--cache", type=int, default=10_000,
                        help="the publisher's cache, as shm simulate's (0: a plain publisher)")
    parser.add_argument("--publisher-block-wait", type=float, metavar="S",
                        help="s a blocked put of the publisher waits before zenoh takes its link "
                             "down (default: our sessions' 60; zenoh's own default is 5)")
    parser.add_argument("--policy", choices=("block", "drop-oldest", "spool"),
                        help="the service's queue.policy (default: the shipped config's)")
    args = parser.parse_args()
    if args.publisher_block_wait is not None:
        transport.BLOCK_BEFORE_CLOSE_US = int(args.publisher_block_wait * 1e6)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        port = free_port()
        path = shipped_config(tmp, port, rrd=str(tmp / "run-{run}.rrd") if args.rerun else None,
                              policy=args.policy)
        log = tmp / "service.log"
        proc = start_service(path, log)
        session = open_session(loopback(port, listen=False))  # the publisher's
        dashboard = open_session(loopback(port, listen=False))  # asks the state, as shm state
        key = "shm/paper-beam/state"
        try:
            deadline = time.monotonic() + 60
            while not state(dashboard, key) and time.monotonic() < deadline:
                time.sleep(0.5)
            scenario = Scenario(count=args.count, seed=7, interval=timedelta(minutes=5),
                                dofs=tuple(f"n{k}.{d}" for k in range(1, 11)
                                           for d in ("ux", "uy")), bad_every=19)
            sent: dict = {}
            sender = threading.Thread(target=lambda: sent.update(
                publish(session, scenario, rate=args.rate, cache=args.cache, linger=30)))
            t0 = time.perf_counter()
            sender.start()
            print(f"{'estimates':>10} {'RSS (MB)':>9} {'store (MB)':>10} {'per s':>7} "
                  f"{'log lines':>9} {'state (ms)':>10}", flush=True)
            mark, last_t, last_n, slowest = args.every, t0, 0, 0.0

            def expected() -> int:  # the messages on paper-beam's key (unidentified: none)
                return sum(v for k, v in sent.items()
                           if k not in ("unidentified", "unknown-structure"))

            while True:
                asked = time.perf_counter()
                now_state = state(dashboard, key)
                c = now_state.get("counters", {})
                slowest = max(slowest, time.perf_counter() - asked)
                done = c.get("accepted", 0) + c.get("rejected", 0) + now_state.get("dropped", 0)
                finished = not sender.is_alive() and done >= expected()
                if done >= mark or finished:
                    now = time.perf_counter()
                    lines = log.read_text(errors="replace").count("\n")
                    print(f"{done:10d} {rss_mb(proc.pid):9.1f} "
                          f"{store_mb(tmp / 'store.sqlite'):10.1f} "
                          f"{(done - last_n) / (now - last_t):7.0f} {lines:9d} "
                          f"{1e3 * slowest:10.0f}", flush=True)
                    mark, last_t, last_n, slowest = mark + args.every, now, done, 0.0
                    if finished:
                        break
                time.sleep(1.0)
            sender.join()
            c = state(dashboard, key)
            counters = c.get("counters", {})
            lost = expected() - counters.get("accepted", 0) - counters.get("rejected", 0) - \
                counters.get("duplicates", 0)
            print(f"published {expected()} ({sent}); accepted {counters.get('accepted')}, "
                  f"rejected {counters.get('rejected')}, dropped {c.get('dropped')}, missed "
                  f"{c.get('missed')}; lost {lost}; {time.perf_counter() - t0:.0f} s; "
                  "state (ms): the slowest state query of a dashboard's own session per block")
        finally:
            dashboard.close()
            session.close()
            proc.terminate()
            proc.wait(30)


if __name__ == "__main__":
    main()
