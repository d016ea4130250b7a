"""The whole chain from recordings: record → ``shm identify --publish`` → ``shm run`` → alarms.

    python benchmarks/bench_chain.py [--elements e7 e10] [--losses 0.15 0.20] [--learn 30]
                                     [--healthy 30] [--damaged 12] [--seconds 30] [--rate 4000]

For each damaged element: the paper beam built in numpy (``tests/beam_truths.py``: not ``shm``'s
model builder, seeded 1 % element deviations, its own damping), recorded as ambient
accelerations at the 10 transverse sensors (white forces at n1, n4, n7, n10; the acquisition's
anti-alias filters; 2 % sensor noise), ``--learn`` + ``--healthy`` healthy records, then
``--damaged`` records with the element's stiffness (EI and EA) lowered by the loss. Each record
is identified and published by ``shm identify REC --publish --config CFG`` (its defaults: band
from the spectrum, bootstrap std) into ``shm run --config CFG`` (a process of its own), CFG the
shipped ``config/monitor.yaml`` on a free loopback port and a fresh store, with
``detection.baseline_estimates`` = ``--learn`` (the shipped 100 needs 100 records to learn).

Printed per element: modes found per record, the share of estimates charted (and why the others
were not), false alarms (any alarm before the onset, or on another element after it), the
detection delay in damaged records, and the minimum detectable loss the chart's limits imply —
the control limit's width w (α units) for a step seen long enough, and w / (1 − (1 − λ)^n) for
a step flagged within ``--within`` records (n = within − persistence + 1 EWMA steps).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from datetime import UTC, datetime, timedelta
from pathlib import Path

import shm  # noqa: F401  (limits BLAS threads before numpy loads)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the truths

# isort: split
import yaml  # noqa: E402
from beam_truths import beam  # noqa: E402

from shm.cli import main  # noqa: E402
from shm.identify.recordings import write_recording  # noqa: E402
from shm.simulate.ambient import ambient_model, simulate  # noqa: E402
from shm.site.transport import free_port  # noqa: E402

SENSORS = [f"n{k}.uy" for k in range(1, 11)]
FORCES = ["n1.uy", "n4.uy", "n7.uy", "n10.uy"]
STRUCTURE_SEED = 1
START = datetime(2026, 1, 1, tzinfo=UTC)


def truth(element: str | None, loss: float):
    """The numpy beam, healthy (``element`` None) or with ``element``'s stiffness lowered."""
    if element is None:
        return beam(STRUCTURE_SEED)[0]
    centre = (int(element[1:]) - 0.5) / 10
    return beam(STRUCTURE_SEED, stiffness=lambda x: 1 - loss if abs(x - centre) < 0.01
                else 1.0)[0]


def write_config(folder: Path, learn: int) -> tuple[Path, int]:
    """The shipped config on a free loopback port, with a store and recording in ``folder``."""
    cfg = yaml.safe_load((ROOT / "config" / "monitor.yaml").read_text())
    port = free_port()
    cfg["zenoh"].update(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], connect=[])
    cfg["structures"]["paper-beam"]["model"] = str(ROOT / "config" / "paper-beam.yaml")
    cfg["store"]["path"] = str(folder / "store.sqlite")
    cfg["rerun"]["file"] = str(folder / "run.rrd")
    cfg["rerun"]["history"] = False
    cfg["detection"]["baseline_estimates"] = learn
    path = folder / "monitor.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path, port


def cli(*args: str) -> tuple[int, str]:
    """``shm ARGS`` in this process: (exit status, what it printed)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        status = main(list(args))
    return status, out.getvalue()


def state(config: Path) -> dict | None:
    status, text = cli("state", "--config", str(config), "--structure", "paper-beam")
    return json.loads(text) if status == 0 else None


def wait_for(test, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = test()
        if value:
            return value
        time.sleep(0.5)
    raise SystemExit(f"bench_chain: timed out waiting for {what}")


def run_case(element: str, loss: float, args) -> dict:
    folder = Path(tempfile.mkdtemp(prefix=f"bench-chain-{element}-"))
    config, _ = write_config(folder, args.learn)
    service = subprocess.Popen([str(Path(sys.executable).parent / "shm"), "run", "--config",
                                str(config)], stdout=subprocess.DEVNULL,
                               stderr=open(folder / "service.log", "w"))  # noqa: SIM115
    try:
        wait_for(lambda: state(config), 60, "the service")
        onset = args.learn + args.healthy
        total = onset + args.damaged
        modes, identify_s = [], []
        for k in range(total):
            b = truth(None if k < onset else element, loss)
            amb = ambient_model(b.K, b.C, b.M, b.dofs, args.rate, inputs=FORCES,
                                outputs=SENSORS)
            path = folder / f"record-{k:03d}.npz"
            write_recording(path, simulate(amb, args.seconds, 2.0, seed=10_000 + k))
            t0 = time.perf_counter()
            status, text = cli("identify", str(path), "--publish", "--config", str(config),
                               "--structure", "paper-beam", "--sequence", str(k),
                               "--start-time", (START + timedelta(hours=k)).isoformat())
            identify_s.append(time.perf_counter() - t0)
            found = re.match(r"(\d+) modes from", text)
            modes.append(int(found.group(1)) if found else 0)
            if status != 0:
                print(f"  record {k}: shm identify exited {status}", file=sys.stderr)
            if sys.stderr.isatty():
                print(f"  {element}: record {k + 1} of {total}", file=sys.stderr, end="\r")
        final = wait_for(lambda: (s := state(config)) and _processed(s) >= total and s, 120,
                         "the service to process every estimate")
    finally:
        service.terminate()
        service.wait(30)
    history = json.loads(cli("history", "--config", str(config), "--format", "json")[1])
    return summarise(element, loss, args, modes, identify_s, history, final)


def _processed(s: dict) -> int:
    counters = s["paper-beam"]["counters"]
    return sum(v for k, v in counters.items() if k in ("updated", "unusable", "rejected"))


def summarise(element, loss, args, modes, identify_s, history, final) -> dict:
    records = sorted(history["estimates"], key=lambda r: r["sequence"])
    onset = args.learn + args.healthy
    paired = Counter(len(r["pairing"].get("modes", [])) for r in records)
    charted = [r for r in records if r.get("detection", {}).get("charted")]
    notes = Counter((r["detection"].get("note") or "")[:80] for r in records
                    if not r["detection"].get("charted"))
    raised = [a for a in history["alerts"] if a["state"] == "raised"]
    false = [a for a in raised if a["sequence"] < onset
             or (a["element"], a["parameter"]) != (element, "alpha")]
    hits = [a["sequence"] - onset + 1 for a in raised
            if a["sequence"] >= onset and (a["element"], a["parameter"]) == (element, "alpha")]
    chart = final["paper-beam"]["elements"][element]["alpha"]
    det_cfg = yaml.safe_load((ROOT / "config" / "monitor.yaml").read_text())["detection"]
    lam, persistence = det_cfg["ewma_lambda"], det_cfg["persistence"]
    width = abs(chart["control_limit"] - chart["mean"]) if chart["control_limit"] else None
    n = args.within - persistence + 1
    return {"element": element, "loss": loss, "records": len(records),
            "modes_found": dict(sorted(Counter(modes).items())),
            "modes_paired": dict(sorted(paired.items())),
            "charted": len(charted), "not_charted": dict(notes),
            "false_alarms": [(a["element"], a["parameter"], a["kind"], a["sequence"])
                             for a in false],
            "delay_records": min(hits) if hits else None,
            "chart_sigma": chart["sigma"], "limit_width": width,
            "mdl_within": None if width is None else width / (1 - (1 - lam) ** n),
            "identify_s_median": sorted(identify_s)[len(identify_s) // 2]}


def main_(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--elements", nargs="+", default=["e7", "e10"])
    p.add_argument("--losses", nargs="+", type=float, default=[0.15, 0.20])
    p.add_argument("--learn", type=int, default=30, help="records that learn the charts")
    p.add_argument("--healthy", type=int, default=30, help="healthy records watched after it")
    p.add_argument("--damaged", type=int, default=12)
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--rate", type=float, default=4000.0)
    p.add_argument("--within", type=int, default=6,
                   help="records within which the minimum detectable loss is flagged")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if len(args.losses) != len(args.elements):
        p.error("give one --losses value per --elements entry")
    rows = []
    for element, loss in zip(args.elements, args.losses, strict=True):
        t0 = time.perf_counter()
        rows.append(run_case(element, loss, args))
        rows[-1]["seconds"] = time.perf_counter() - t0
        r = rows[-1]
        if not args.json:
            print(f"{element} −{100 * loss:g} %: {r['records']} estimates stored of "
                  f"{args.learn}+{args.healthy} healthy + {args.damaged} damaged records")
            print(f"  modes identified per record {r['modes_found']}, paired "
                  f"{r['modes_paired']}")
            print(f"  charted {r['charted']}/{r['records']} "
                  f"({100 * r['charted'] / max(r['records'], 1):.0f} %); not charted: "
                  f"{r['not_charted'] or 'none'}")
            print(f"  false alarms {len(r['false_alarms'])} {r['false_alarms'] or ''}")
            print(f"  detection delay {r['delay_records']} damaged records; chart σ "
                  f"{r['chart_sigma']:.4f}, limit width {r['limit_width']:.4f}: minimum "
                  f"detectable loss {100 * r['limit_width']:.1f} % (seen long enough), "
                  f"{100 * r['mdl_within']:.1f} % within {args.within} records")
            print(f"  identify median {r['identify_s_median']:.1f} s per record; case "
                  f"{r['seconds']:.0f} s")
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
