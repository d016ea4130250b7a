"""Estimate parsing benchmark: the cost of decoding and validating a ``shm.modal/1`` message
grows linearly with its size, whether it is valid or bad at its very end.

    python benchmarks/bench_parse.py [--quick]

Messages of one mode on n DOFs at four sizes up to ``max_message_bytes`` (1 MB by default),
each measured as it is (valid), with its last DOF a repeat of the one before, with its last
shape entry not a number, and — through the service's decode → validate stages for the paper
beam — with DOFs the model does not have. Then a typical paper-beam estimate (30 DOFs, 4 modes)
and one ``shm update`` of a repeated-DOF file of 85,000 DOFs (start-up measured apart).

Prints the median time of each, its cost per kB, and each size's time relative to the
smallest (linear: the size ratio; quadratic: its square). Ratios within one run only (shared
machines are noisy).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shm.errors import ShmError  # noqa: E402
from shm.estimates import parse_estimate  # noqa: E402
from shm.monitor.config import config_from_dict  # noqa: E402
from shm.monitor.stages import Monitored, Rejected, decode, validate  # noqa: E402
from shm.simulate.estimates import Scenario, Simulator  # noqa: E402

SIZES = (125_000, 250_000, 500_000, 1_000_000)
CASES = ("valid", "repeated DOF", "bad shape entry", "unknown DOFs (service)")


def message(n: int, case: str, names: str = "x{}.uy") -> bytes:
    """One mode on n DOFs, bad at its end as ``case`` says."""
    dofs = [names.format(k) for k in range(n)]
    shape: list = [[0.1, -0.02]] * n
    if case == "repeated DOF":
        dofs[-1] = dofs[-2]
    elif case == "bad shape entry":
        shape = shape[:-1] + [[0.1, "0"]]
    doc = {"schema": "shm.modal/1", "structure": "paper-beam", "time": "2026-12-12T13:00:00Z",
           "sequence": 1, "dofs": dofs,
           "modes": [{"eigenvalue": [-0.5, 30.0], "shape": shape}]}
    return json.dumps(doc, separators=(",", ":")).encode()


def dofs_for(size: int) -> int:
    """The most DOFs whose valid message fits in ``size`` bytes (sizes grow linearly)."""
    a, b = len(message(1000, "valid")), len(message(2000, "valid"))
    n = 1000 + int((size - a) * 1000 / (b - a))
    while len(message(n, "valid")) > size:
        n -= 1 + n // 1000
    return n


def timed(fn: Callable[[], object], repeat: int, cap: float) -> float:
    """Median seconds of ``fn`` over ``repeat`` runs (fewer once ``cap`` s are spent)."""
    times: list[float] = []
    while len(times) < repeat and (not times or sum(times) < cap):
        start = time.perf_counter()
        with contextlib.suppress(ShmError, Rejected):
            fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def service_stages(monitored: Monitored) -> Callable[[bytes], object]:
    """decode → validate as the service runs them on one message."""
    def run(payload: bytes) -> object:
        estimate = decode(payload, "paper-beam estimate", 1_000_000)
        return validate(estimate, "paper-beam", monitored, "paper-beam estimate")
    return run


def sizes_table(repeat: int, cap: float) -> None:
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}}})
    stages = service_stages(Monitored.build(cfg.structures["paper-beam"]))
    print(f"== decode + validate, one mode on n DOFs (median of up to {repeat})")
    print(f"{'case':24} {'bytes':>9} {'DOFs':>7} {'ms':>9} {'µs/kB':>7} {'t/t0':>6} "
          f"{'size/size0':>10}")
    for case in CASES:
        first = last = None
        for size in SIZES:
            n = dofs_for(size)
            payload = message(n, "valid" if case.startswith("unknown") else case)
            fn = (lambda p=payload: stages(p)) if case.startswith("unknown") else \
                (lambda p=payload: parse_estimate(p))
            t = timed(fn, repeat, cap)
            first = first or (t, len(payload))
            last = (t, len(payload))
            print(f"{case:24} {len(payload):9d} {n:7d} {t * 1e3:9.2f} "
                  f"{t * 1e6 / (len(payload) / 1e3):7.1f} {t / first[0]:6.2f} "
                  f"{len(payload) / first[1]:10.2f}")
        # t ∝ size^k between the smallest and the largest: k ≈ 1 linear, ≈ 2 quadratic
        k = math.log(last[0] / first[0]) / math.log(last[1] / first[1])
        print(f"{case:24} growth exponent {k:.2f}")


def typical(repeat: int) -> None:
    sim = Simulator(Scenario(count=50, seed=1))
    payloads = [sim.estimate(k).to_json().encode() for k in range(50)]
    t = timed(lambda: [parse_estimate(p) for p in payloads], repeat, 30.0) / len(payloads)
    print(f"== a typical paper-beam estimate ({len(payloads[0])} bytes, 30 DOFs, 4 modes): "
          f"{t * 1e6:.0f} µs to decode and validate")


def cli_update(n: int, cap: float) -> None:
    """``shm update`` of a repeated-DOF file of n DOFs, less the same command's start-up on a
    one-line bad file."""
    with tempfile.TemporaryDirectory() as tmp:
        big, tiny = Path(tmp) / "F.json", Path(tmp) / "tiny.json"
        big.write_bytes(message(n, "repeated DOF", names="n{}.uy"))
        tiny.write_text("{}")
        code = ("import sys, time; t = time.perf_counter(); from shm.cli import main; "
                "main(['update', '--model', 'paper-beam', '--modes', sys.argv[1]]); "
                "print(time.perf_counter() - t)")

        def run(path: Path) -> tuple[float, str]:
            start = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", code, str(path)], cwd=ROOT,
                                 capture_output=True, text=True, timeout=max(cap, 600),
                                 env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
            return time.perf_counter() - start, out.stderr.strip().splitlines()[-1][:120]

        base = statistics.median(run(tiny)[0] for _ in range(3))
        total, said = run(big)
        print(f"== shm update --model paper-beam --modes F.json ({big.stat().st_size} bytes, "
              f"{n} DOFs, the last repeated): {total:.2f} s, start-up {base:.2f} s, "
              f"beyond start-up {total - base:.2f} s\n   it says: {said}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--cap", type=float, default=5.0,
                    help="s spent at most on one case's repeats (default 5)")
    ap.add_argument("--no-cli", action="store_true", help="skip the shm update run")
    args = ap.parse_args()
    repeat = 3 if args.quick else 9
    sizes_table(repeat, args.cap)
    typical(repeat)
    if not args.no_cli:
        cli_update(85_000, args.cap)


if __name__ == "__main__":
    main()
