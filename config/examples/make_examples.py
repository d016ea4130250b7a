"""Write the example estimates of this directory with ``shm simulate``'s own code:

- ``paper-beam.json``: the paper's beam, healthy, measured at its 10 transverse DOFs
  (n1.uy … n10.uy), modes 1–4 with the noise ``shm simulate`` adds and states — what a sensor
  system would publish; the service of ``config/monitor.yaml`` accepts it;
- ``paper-beam-unknown-dof.json``: the same with one DOF renamed to one the model lacks
  (n12.uy) — the service rejects it, naming the DOF.

Run from the repository root: ``python config/examples/make_examples.py`` (seeded: the files
come out the same every time).
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

from shm.simulate.estimates import Scenario, Simulator

HERE = Path(__file__).resolve().parent
DOFS = tuple(f"n{k}.uy" for k in range(1, 11))


def main() -> None:
    scenario = Scenario(structure="paper-beam", model="paper-beam", count=1, seed=7,
                        dofs=DOFS, first_sequence=17,
                        start=datetime(2026, 12, 12, 13, 0, tzinfo=UTC))
    estimate = Simulator(scenario).estimate(0)
    doc = json.loads(estimate.to_json())
    (HERE / "paper-beam.json").write_text(json.dumps(doc, indent=1) + "\n")
    doc["dofs"] = [d.replace("n10.uy", "n12.uy") for d in doc["dofs"]]
    doc["sequence"] = 18
    (HERE / "paper-beam-unknown-dof.json").write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
