"""Outages of the service: ``shm run`` (the shipped ``config/monitor.yaml`` on a free port) is
killed with -9 while a cached publisher (``shm simulate``'s: 10,000 estimates) keeps sending,
left down ``--outage`` s, restarted; ``--cycles`` times. Prints per cycle the estimates stored so
far, and at the end what was published, stored once, stored twice, and lost, with the state's
``dropped`` and ``missed``.

Run: ``python benchmarks/bench_outage.py [--count 4000] [--rate 60] [--outage 45] [--cycles 1]``
(issue 12's case; ``--count 4000 --rate 20 --outage 2 --cycles 20`` for twenty kill cycles within
the stream).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_soak import shipped_config, start_service  # noqa: E402

from shm.monitor.store import open_store  # noqa: E402
from shm.simulate.estimates import Scenario, publish  # noqa: E402
from shm.site.transport import free_port, loopback, open_session  # noqa: E402


def stored(path: Path) -> list[int]:
    if not path.exists():
        return []
    return [s for s, _t in open_store(path, readonly=True).keys("paper-beam")]


def alive(session, key: str) -> bool:
    return any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5))


def wait_alive(session, key: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not alive(session, key):
        if time.monotonic() > deadline:
            raise SystemExit(f"no {key} after {timeout:.0f} s")
        time.sleep(0.1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=4000)
    parser.add_argument("--rate", type=float, default=60.0)
    parser.add_argument("--outage", type=float, default=45.0, help="s the service stays down")
    parser.add_argument("--cycles", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        port = free_port()
        cfg = shipped_config(tmp, port)
        log = tmp / "service.log"

        def start() -> subprocess.Popen:
            return start_service(cfg, log)

        db = tmp / "store.sqlite"
        proc = start()
        session = open_session(loopback(port, listen=False))
        stop = threading.Event()
        sender = threading.Thread(target=publish, args=(session, Scenario(count=args.count,
                                                                          seed=9)),
                                  kwargs={"rate": args.rate, "stop": stop, "linger": 600,
                                          "cache": 10_000})
        t0 = time.perf_counter()
        try:
            wait_alive(session, "shm/paper-beam/service", 60)
            sender.start()
            span = args.count / args.rate
            print(f"{'cycle':>5} {'t (s)':>7} {'stored':>7}", flush=True)
            for k in range(args.cycles):  # kill evenly through the stream
                time.sleep(max(span / (args.cycles + 1) - (args.outage if k else 0), 0.5))
                proc.send_signal(signal.SIGKILL)
                proc.wait(10)
                print(f"{k + 1:5d} {time.perf_counter() - t0:7.1f} {len(stored(db)):7d}",
                      flush=True)
                time.sleep(args.outage)
                proc = start()
                wait_alive(session, "shm/paper-beam/service", 60)
            deadline = time.monotonic() + 600
            while len(set(stored(db))) < args.count and time.monotonic() < deadline:
                time.sleep(1.0)
            state = {}
            for reply in session.get("shm/paper-beam/state", timeout=10.0):
                if reply.ok is not None:
                    state = json.loads(reply.ok.payload.to_bytes())
            proc.send_signal(signal.SIGTERM)
            proc.wait(60)
        finally:
            stop.set()
            sender.join(10)
            session.close()
            if proc.poll() is None:
                proc.kill()
        keys = stored(db)
        twice = sum(1 for n in Counter(keys).values() if n > 1)
        lost = args.count - len(set(keys))
        print(f"published {args.count} at {args.rate:g}/s, {args.cycles} kill -9 cycle(s) of "
              f"{args.outage:g} s: stored {len(set(keys))} once, {twice} twice, lost {lost}; "
              f"dropped {state.get('dropped')}, missed {state.get('missed')}; "
              f"{time.perf_counter() - t0:.0f} s; tracebacks in the log: "
              f"{log.read_text(errors='replace').count('Traceback')}")


if __name__ == "__main__":
    main()
