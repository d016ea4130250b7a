"""The whole chain from recordings, as a user runs it: ``shm simulate-recordings`` →
``shm identify --publish`` → the service → alarms, for an interior and a tip element.

One service watches two structures on the paper beam's model, each fed its own records: 30 s
at 4 kHz on the 10 transverse sensors (white forces at n1, n4, n7, n10; 2 % sensor noise;
light element damping), healthy records that learn the charts and then records with e7 (an
interior element) or e10 (the tip) stiffer by a loss well above each chart's detectable one.
``benchmarks/bench_chain.py`` measures the same chain on an independent numpy beam with the
issue's numbers of records.
"""

from __future__ import annotations

import contextlib
import io
import time

import pytest
from monitor_support import running, service_config

from shm.cli import main
from shm.monitor.store import open_store
from shm.site.transport import free_port

SENSORS = [f"n{k}.uy" for k in range(1, 11)]
FORCES = ["n1.uy", "n4.uy", "n7.uy", "n10.uy"]
GAMMA = [f"--gamma=e{k}=0.005" for k in range(1, 11)]  # ζ ≈ 0.07 % … 2.2 % on modes 1–4
LEARN, HEALTHY, DAMAGED = 6, 2, 5
CASES = {"paper-beam": ("e7", -0.25), "beam-tip": ("e10", -0.45)}  # interior, tip


def cli(*args: str) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(list(args))


@pytest.mark.slow
def test_recordings_identified_and_published_raise_the_alarm_of_the_damaged_element(tmp_path):
    port = free_port()
    cfg = service_config(tmp_path, port, structures={
        name: {"model": "paper-beam", "detection": {"baseline_estimates": LEARN}}
        for name in CASES}, advisories={"process": False})
    endpoint = f"tcp/127.0.0.1:{port}"
    total = LEARN + HEALTHY + DAMAGED
    with running(tmp_path, cfg) as (service, _client, cfg):
        for name, (element, loss) in CASES.items():
            for k in range(total):
                path = tmp_path / f"{name}-{k}.npz"
                damage = [f"--alpha={element}={loss}"] if k >= LEARN + HEALTHY else []
                assert cli("simulate-recordings", "paper-beam", "-o", str(path), "--duration",
                           "30", "--sample-rate", "4000", "--dofs", *SENSORS, "--excite",
                           *FORCES, "--noise", "2", "--seed", str(k + 100 * len(name)),
                           *GAMMA, *damage) == 0
                assert cli("identify", str(path), "--bootstrap", "10", "--publish",
                           "--connect", endpoint, "--structure", name, "--sequence", str(k),
                           "--start-time", f"2026-01-01T{k:02d}:00:00Z") == 0
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(
                service.state(n)["counters"].get("accepted", 0) < total for n in CASES):
            time.sleep(0.2)
        states = {n: service.state(n) for n in CASES}
    store = open_store(str(tmp_path / "store.sqlite"), readonly=True)
    for name, (element, _loss) in CASES.items():
        s = states[name]
        counters = s["counters"]
        why = [(r["sequence"], r["detection"]["note"]) for r in store.records(name)
               if not r["detection"]["charted"]]
        assert counters["accepted"] == total and counters["charted"] == total, (counters, why)
        # every record charted: the learning period charts only estimates of all four modes
        alarms = {(a["element"], a["parameter"]) for a in s["active_alarms"]}
        assert alarms == {(element, "alpha")}, (name, s["active_alarms"])
