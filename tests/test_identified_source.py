"""Estimates identified from simulated ambient records pair with the model and feed CMCM, and
``shm simulate --source recordings`` publishes them to the service."""

import json

import numpy as np
from monitor_support import Collector, running, service_config
from site_support import wait_until

from shm.cli import main
from shm.engine.cmcm import Measurement, prepare
from shm.engine.modal import model_modes, pair_modes
from shm.engine.model import load_model
from shm.engine.update import update
from shm.simulate.identified import RecordingSettings, identified_estimate
from shm.site.transport import free_port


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
    # identification errors (f ~0.05 %, ζ ~5 %, shapes 0.1–0.4 %) on 10 of 30 DOFs, no noise
    # stated (assumed): α₄ −0.260 ± 0.006 here; the others within 0.06 or, where the modes
    # determine them worse (e9: ± 0.031), within 3σ
    assert result.success, result.message
    assert abs(result.alpha["e4"] + 0.25) < 0.06
    for k, v in result.alpha.items():
        if k != "e4":
            assert abs(v) < max(0.06, 3 * result.std["alpha"][k]), k
    assert np.isfinite(result.x).all()


def test_shm_simulate_from_recordings_feeds_the_service(tmp_path, capsys):
    """``shm simulate --source recordings``: identified estimates the service accepts."""
    port = free_port()
    cfg = service_config(tmp_path, port, structures={
        "paper-beam": {"model": "paper-beam", "modes": [1, 2, 3]}})
    with running(tmp_path, cfg) as (service, client, cfg):
        updates = Collector(client, cfg.key("paper-beam", "updates"))
        assert main(["simulate", "--connect", f"tcp/127.0.0.1:{port}", "--source",
                     "recordings", "--dofs", "uy", "--modes", "3", "--count", "3",
                     "--record-seconds", "60", "--rate", "0", "--damage", "0:e4:-0.25:1"]) == 0
        assert json.loads(capsys.readouterr().out.splitlines()[-1]) == {
            "published": {"estimate": 3}}
        assert updates.wait(3, 30)
        # the state is prepared after each batch: it may lag the last update published
        assert wait_until(lambda: service.state("paper-beam")["counters"].get("updated") == 3,
                          10)
        state = service.state("paper-beam")
    assert state["counters"]["updated"] == 3 and state["counters"].get("rejected", 0) == 0
    assert all(u["status"] == "updated" and u["charted"] for u in updates.items)
    # identified, not exact: e4's loss seen through identification errors
    assert all(-0.35 < u["alpha"]["e4"] < -0.15 for u in updates.items)
