"""Estimates identified from simulated ambient records pair with the model and feed CMCM."""

import numpy as np

from shm.cmcm import Measurement, prepare, update
from shm.identify.source import RecordingSettings, identified_estimate
from shm.modal import model_modes, pair_modes
from shm.model import load_model


def test_identified_estimate_of_the_damaged_beam_updates_to_the_damage():
    beam = load_model("paper-beam")
    dofs = [f"n{k}.uy" for k in range(1, 11)]
    truth = {"alpha": {"e4": -0.25}, "gamma": {"e4": 1.0}}
    est = identified_estimate(beam, dofs, "paper-beam", **truth, sequence=7, seed=2,
                              settings=RecordingSettings(duration_s=120.0, modes=3))
    assert est.structure == "paper-beam" and est.sequence == 7 and est.dofs == tuple(dofs)
    exact = model_modes(beam, 3, family="bending", **truth)
    pairing = pair_modes(est.eigenvalues, est.shapes, exact, dofs, mac_min=0.99,
                         max_frequency_error=0.005)
    assert len(pairing.measured) == 3 and not pairing.unpaired_measured  # nothing spurious
    meas = Measurement.from_estimate(beam, est).select(list(pairing.measured))
    result = update(prepare(beam, n_modes=10, family="bending"), meas)
    # identification errors (f ~0.05 %, ζ ~5 %, MAC 0.99999) on 10 of 30 DOFs: measured α₄
    # −0.203 here (seeds 2–3 give −0.20…−0.26), the other elements within ±0.04
    assert abs(result.alpha["e4"] + 0.25) < 0.06
    others = [abs(v) for k, v in result.alpha.items() if k not in ("e4", "e10")]
    assert max(others) < 0.06
    assert np.isfinite(result.x).all()
