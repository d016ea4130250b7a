"""Throughput and publish→alarm latency of one ``shm run`` process (paper beam, zenoh, loopback).

    python benchmarks/bench_service.py [--estimates 3000] [--alarm-estimates 2000] [--no-rerun]

1. *Sustained rate*: N estimates (shapes at the translations unless ``--dofs all``) published
   as fast as zenoh takes them (BLOCK congestion control); rate = N / (time from the first
   publish to the last update received).
2. *Latency*: estimates at a steady rate (default 100/s) of a beam whose e4 is damaged and
   repaired every 20 estimates, so alarms are raised and cleared over and over; for each alert,
   the time from publishing the estimate that triggered it to receiving the alert. Also the
   publish→update latency of every estimate.

Targets (issue 3): ≥ 200 estimates/s, p99 publish→alarm ≤ 50 ms on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from datetime import timedelta
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shm.engine.model import load_model  # noqa: E402
from shm.simulate.estimates import (  # noqa: E402
    TRANSLATIONS,
    Damage,
    Scenario,
    Simulator,
    subset_dofs,
)
from shm.site.transport import free_port, loopback, open_session  # noqa: E402


def start_service(tmp: Path, port: int, baseline: int, advisories: bool = True,
                  rerun: bool = True) -> subprocess.Popen:
    cfg = {"zenoh": {"listen": [f"tcp/127.0.0.1:{port}"]},
           "structures": {"paper-beam": {"model": "paper-beam"}},
           "detection": {"baseline_estimates": baseline},
           "advisories": {"enabled": advisories},
           "store": {"path": "store.sqlite", "synchronous": "full"},
           "queue": {"size": 16384},
           "rerun": {"file": "bench.rrd", "history": False} if rerun else {}}
    (tmp / "monitor.yaml").write_text(yaml.safe_dump(cfg))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "shm.cli", "run", "--config",
                             str(tmp / "monitor.yaml")], cwd=tmp, env=env,
                            stdout=(tmp / "service.log").open("w"), stderr=subprocess.STDOUT)


class Timings:
    """Receive time of every update and alert, by sequence."""

    def __init__(self, session):
        self.updates: dict[int, float] = {}
        self.alerts: list[tuple[int, float, str]] = []
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber("shm/paper-beam/updates", self._update),
                     session.declare_subscriber("shm/paper-beam/alerts", self._alert)]

    def _update(self, sample) -> None:
        t = time.perf_counter()
        seq = json.loads(sample.payload.to_bytes())["sequence"]
        with self.lock:
            self.updates[seq] = t

    def _alert(self, sample) -> None:
        t = time.perf_counter()
        a = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.alerts.append((a["sequence"], t, a["state"]))

    def wait_updates(self, sequences: set[int], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if sequences <= self.updates.keys():
                    return True
            time.sleep(0.01)
        return False


def wait_alive(session, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get("shm/paper-beam/service",
                                                                   timeout=0.5)):
            return
        time.sleep(0.1)
    raise SystemExit("the service did not come up")


def publish(session, payloads: list[bytes], rate: float) -> list[float]:
    import zenoh

    pub = session.declare_publisher("shm/paper-beam/modal",
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    sent = []
    t0 = time.perf_counter()
    for k, p in enumerate(payloads):
        if rate > 0:
            delay = t0 + k / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        sent.append(time.perf_counter())
        pub.put(p)
    pub.undeclare()
    return sent


def toggling(count: int, first: int, baseline: int, dofs, period: int = 40) -> Scenario:
    """e4 damaged (α −0.1, γ 0.02) and healed every period/2 estimates after the baseline."""
    per_day = 12  # two-hour interval
    steps = []
    for start in range(baseline + 10, count, period):
        steps.append(Damage(start / per_day, "e4", -0.1, 0.02))
        steps.append(Damage((start + period // 2) / per_day, "e4", 0.0, 0.002))
    return Scenario(count=count, interval=timedelta(hours=2), damage=tuple(steps), seed=3,
                    first_sequence=first, dofs=dofs)


def percentiles(ms: list[float]) -> str:
    a = np.array(ms)
    return (f"p50 {np.percentile(a, 50):.1f} ms, p99 {np.percentile(a, 99):.1f} ms, "
            f"max {a.max():.1f} ms (n={len(a)})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--estimates", type=int, default=3000, help="for the sustained rate")
    ap.add_argument("--alarm-estimates", type=int, default=2000, help="for the latency run")
    ap.add_argument("--rate", type=float, default=100.0, help="latency run: estimates/s")
    ap.add_argument("--no-advisories", action="store_true",
                    help="without the misfit checks (an alarm then waits for no check)")
    ap.add_argument("--no-rerun", action="store_true",
                    help="without the Rerun recording (what drawing costs the rate)")
    ap.add_argument("--dofs", default=TRANSLATIONS,
                    help="measured DOFs: 'ux,uy' (translations, the default) or 'all'")
    args = ap.parse_args()
    dofs = None if args.dofs == "all" else subset_dofs(load_model("paper-beam").dofs, args.dofs)
    baseline = 50
    tmp = Path(tempfile.mkdtemp(prefix="shm-bench-"))
    port = free_port()
    proc = start_service(tmp, port, baseline, not args.no_advisories, not args.no_rerun)
    session = open_session(loopback(port, listen=False))
    try:
        wait_alive(session)
        timings = Timings(session)
        # 2. latency (first, so the charts learn their baseline on healthy data)
        warm = baseline + 10  # the baseline period (also learning what each mode's absence
        sc = toggling(warm + args.alarm_estimates, 0, warm, dofs)  # does) costs 5–10× more:
        sim = Simulator(sc)  # it is published and processed first, not timed
        payloads = [sim.estimate(k).to_json().encode() for k in range(sc.count)]
        publish(session, payloads[:warm], args.rate)
        if not timings.wait_updates(set(range(warm)), 60):
            raise SystemExit("latency run: baseline updates missing")
        sent = [0.0] * warm + publish(session, payloads[warm:], args.rate)
        if not timings.wait_updates(set(range(sc.count)), 60):
            raise SystemExit("latency run: updates missing")
        time.sleep(0.2)
        update_ms = [(timings.updates[k] - sent[k]) * 1e3 for k in range(warm, sc.count)]
        alert_ms = [(t - sent[seq]) * 1e3 for seq, t, _state in timings.alerts if seq >= warm]
        states = [s for q, _t, s in timings.alerts if q >= warm]
        # 1. sustained rate
        first = 10**6
        sim = Simulator(Scenario(count=args.estimates, seed=4, first_sequence=first, dofs=dofs))
        payloads = [sim.estimate(k).to_json().encode() for k in range(args.estimates)]
        t0 = time.perf_counter()
        publish(session, payloads, 0)
        t_pub = time.perf_counter() - t0
        if not timings.wait_updates(set(range(first, first + args.estimates)), 120):
            raise SystemExit("throughput run: updates missing (dropped?)")
        t_all = max(timings.updates[first + k] for k in range(args.estimates)) - t0
        state = next(r.ok for r in session.get("shm/paper-beam/state", timeout=5) if r.ok)
        dropped = json.loads(state.payload.to_bytes())["dropped"]
    finally:
        session.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
    sink = "no Rerun sink" if args.no_rerun else "Rerun file sink"
    print(f"shm service benchmark (paper beam, 4 modes at {args.dofs} DOFs, {os.cpu_count()} cores,"
          f" one service process, SQLite synchronous=full, {sink}, advisories "
          f"{'off' if args.no_advisories else 'on'})")
    print(f"sustained: {args.estimates} estimates in {t_all:.2f} s = "
          f"{args.estimates / t_all:.0f} estimates/s through zenoh into updates "
          f"(published in {t_pub:.2f} s; dropped {dropped})")
    print(f"publish→alarm at {args.rate:.0f}/s: {percentiles(alert_ms)}; "
          f"{states.count('raised')} raised, {states.count('cleared')} cleared")
    print(f"publish→update at {args.rate:.0f}/s: {percentiles(update_ms)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
