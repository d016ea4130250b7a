"""Model-form advisories in the service, over real zenoh sessions on 127.0.0.1 (free ports, no
multicast scouting): a loosening clamp is advised (support-spring at n0.rz) and raises no
element alarm; adopting the augmented model continues detection and survives a restart;
healthy data gives no advisory; a clamp present from the start is advised in the baseline
period (inline pipeline); the diagnosis child process; ``shm demo --concealed --json``."""

from __future__ import annotations

import json
import time

import pytest
from monitor_support import Collector, column, rrd_entities, running

from shm.cli import main
from shm.errors import ShmError
from shm.monitor.config import config_from_dict
from shm.monitor.offload import ProcessWorker
from shm.monitor.pipeline import Accepted, Message, Pipeline
from shm.monitor.stages import Monitored
from shm.monitor.store import open_store
from shm.simulate.estimates import Scenario, Simulator, first_index_after, publish
from shm.simulate.truth import Hidden
from shm.site.service import Service

CLAMP = 2e6  # N·m/rad: the beam-clamp-rz case of shm.simulate.scenarios


def loosening(day: float = 10.0, count: int = 200, seed: int = 3) -> Scenario:
    return Scenario(count=count, seed=seed,
                    hidden=(Hidden(day, "support-spring", "n0", CLAMP, "rz"),))


def advised(service, structure: str = "paper-beam", timeout: float = 30.0) -> None:
    """Until no diagnosis is pending and no alarm held."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        adv = service.state(structure)["advisories"]
        if adv["pending"] is None and not adv["held"]:
            return
        time.sleep(0.1)


def run_scenario(tmp, scenario: Scenario, rate: float = 100.0, pause_at: int | None = None,
                 **top):
    """Publish ``scenario`` to a service; with ``pause_at`` the publisher waits after that
    estimate until an advisory is out, as a real site's hours between estimates allow."""
    with running(tmp, **top) as (service, client, cfg):
        alerts = Collector(client, cfg.key("*", "alerts"))
        advisories = Collector(client, cfg.key("*", "advisories"))

        def pause(k: int, _kind: str, _t: float) -> None:
            deadline = time.monotonic() + 60
            while k == pause_at and not advisories.items and time.monotonic() < deadline:
                time.sleep(0.05)

        publish(client, scenario, cfg.key_prefix, rate=rate, on_sent=pause)
        assert service.wait_idle(60)
        advised(service)
        time.sleep(0.3)
        state = service.state("paper-beam")
    return alerts.items, advisories.items, state, cfg


@pytest.mark.parametrize("data, field", [
    ({"advisories": {"window": 0}}, "advisories.window"),
    ({"advisories": {"adopt": "yes"}}, "advisories.adopt"),
    ({"advisories": {"significance": 0}}, "advisories.significance"),
    ({"advisories": {"bogus": 1}}, "advisories.bogus"),
    ({"temperature": {"min_range_c": -1}}, "temperature.min_range_c"),
    ({"structures": {"b": {"model": "paper-beam", "advisories": {"queue": 0}}}},
     "structures.b.advisories.queue"),
])
def test_advisory_config_errors_name_file_and_field(data, field):
    data = {"structures": {"b": {"model": "paper-beam"}}, **data}
    with pytest.raises(ShmError) as err:
        config_from_dict(data, "monitor.yaml")
    assert str(err.value).startswith(f"monitor.yaml: {field}: ")


def test_a_loosening_clamp_is_advised_and_raises_no_stiffness_alarm(tmp_path):
    sc = loosening()
    alerts, advisories, state, cfg = run_scenario(tmp_path, sc)
    onset = first_index_after(sc, 10.0)
    assert [a for a in alerts if a["state"] == "raised"] == []  # no alarm at all went out
    assert len(advisories) == 1
    adv = advisories[0]
    assert adv["structure"] == "paper-beam" and adv["verdict"] == "explained"
    assert set(adv) >= {"time", "sequence", "effects", "location", "fit_before", "fit_after"}
    assert adv["sequence"][0] >= onset  # the window holds only estimates with the loose clamp
    (effect,) = adv["effects"]
    assert (effect["effect"], effect["location"], effect["dof"]) == ("support-spring", "n0",
                                                                      "rz")
    assert abs(effect["value"] - CLAMP) < 0.03 * CLAMP and effect["units"] == "N·m/rad"
    assert 0 < effect["std"] < 0.02 * CLAMP
    assert adv["fit_before"]["misfit_ratio"] > 100 > 3 > adv["fit_after"]["misfit_ratio"]
    assert any(s["kind"] == "node" and s["id"] in ("n1", "n2") for s in adv["location"][:8])
    assert ("e1", "alpha") in {(a["element"], a["parameter"]) for a in adv["suppressed_alarms"]}
    assert adv["attributed"]["alpha"]["e1"]["service_change"] < -0.25  # e1's false −37 %
    assert state["advisories"]["current"]["verdict"] == "explained"
    assert not state["active_alarms"]
    store = open_store(cfg.store, readonly=True)
    try:
        (stored,) = store.advisories("paper-beam", published=True)
        assert stored["id"] == adv["id"] and stored["effects"] == adv["effects"]
        suppressed = [a for a in store.alerts("paper-beam") if a["state"] == "suppressed"]
        assert any(a["element"] == "e1" and a["explained_by"] == adv["id"] for a in suppressed)
    finally:
        store.db.close()
    rows, batches = rrd_entities(cfg.rerun.file)
    texts = [t for row in column(batches["/paper-beam/advisories"], "TextLog:text") for t in row]
    assert any("support-spring at n0.rz" in t for t in texts)


def test_adopted_model_continues_detection_and_survives_a_restart(tmp_path):
    sc = loosening(day=12.0, count=420)
    alerts, advisories, state, cfg = run_scenario(
        tmp_path, sc, pause_at=first_index_after(sc, 12.0) + 20, advisories={"adopt": True})
    assert [a for a in alerts if a["state"] == "raised"] == []
    assert len(advisories) == 1, [(v["id"], v["trigger"], v["verdict"]) for v in advisories]
    (adv,) = advisories
    assert adv["adopted"] and adv["effects"][0]["effect"] == "support-spring"
    adopted = state["advisories"]["adopted"]
    assert [(e["effect"], e["location"], e["dof"]) for e in adopted] == [
        ("support-spring", "n0", "rz")]
    assert state["estimates_charted"] > 20  # the charts re-learn on the augmented model
    store = open_store(cfg.store, readonly=True)
    try:
        last = list(store.records("paper-beam"))[-1]
    finally:
        store.db.close()
    assert last["expansion"] in ("dynamic", "serep")  # the released rotation: nobody measures it
    assert abs(last["alpha"]["e1"]) < 0.1  # e1 as it is, not the false −37 %
    service = Service(cfg)  # restart on the same store: the augmented model again
    try:
        service.start()
        again = service.state("paper-beam")["advisories"]
        assert again["adopted"] == adopted
        assert service.pipeline.structures["paper-beam"].model.ndof == 31
    finally:
        service.stop()


def test_healthy_estimates_give_no_advisory(tmp_path):
    sc = Scenario(count=650, seed=11, p_missing=0.02, p_spurious=0.05)
    alerts, advisories, state, cfg = run_scenario(tmp_path, sc, rate=150)
    assert alerts == [] and advisories == []
    counters = state["advisories"]["counters"]
    assert counters["checks"] > 10 and counters.get("advisories", 0) == 0
    store = open_store(cfg.store, readonly=True)
    try:
        diagnoses = store.advisories("paper-beam")
    finally:
        store.db.close()
    assert diagnoses and {d["verdict"] for d in diagnoses} == {"no mismatch beyond noise"}
    assert {d["trigger"] for d in diagnoses} >= {"commissioning"}


def test_a_clamp_present_from_the_start_is_advised_in_the_baseline_period():
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}},
                            "advisories": {"check_interval": 0}})
    pipe = Pipeline(cfg, {"paper-beam": Monitored.build(cfg.structures["paper-beam"])},
                    lambda *a: False)  # no workers: checks and diagnoses inline
    advisories, alerts = [], []
    for name, payload, _ in Simulator(loosening(day=0.0, count=130)).messages():
        out = pipe.process(Message(f"shm/{name}/modal", payload, time.time()))
        pipe.committed()
        assert isinstance(out, Accepted)
        advisories += [v for v in out.advisories if v["publish"]]
        alerts += out.alerts
    assert alerts == []
    (adv,) = advisories
    assert adv["trigger"] == "misfit" and adv["sequence"][1] < 100  # before the charts learned
    assert adv["effects"][0]["location"] == "n0" and adv["effects"][0]["dof"] == "rz"
    chart = pipe.detectors["paper-beam"].charts["e1", "alpha"]
    assert chart.learned and abs(chart.mean) < 0.05  # learned on corrected values, not −0.37


def test_diagnosis_process_answers_and_its_death_is_a_failure():
    ok = ProcessWorker("t-ok", "builtins:abs", 2, lambda job, why: ("failed", why))
    dead = ProcessWorker("t-dead", "os:_exit", 2, lambda job, why: ("failed", job, why))
    try:
        assert ok.submit(-3) and ok.submit(-4)
        assert not ok.submit(-5) and ok.dropped == 1  # at most 2 in flight
        assert dead.submit(7)
        deadline = time.monotonic() + 30
        got, lost = [], []
        while time.monotonic() < deadline and (len(got) < 2 or not lost):
            got += ok.take()
            lost += dead.take()
            time.sleep(0.05)
        assert sorted(got) == [3, 4]
        assert lost[0][:2] == ("failed", 7) and "(7)" in lost[0][2]
    finally:
        ok.close()
        dead.close()


def test_shm_demo_concealed_json(tmp_path, capsys):
    rrd = tmp_path / "concealed.rrd"
    assert main(["demo", "--concealed", "--json", "--rrd", str(rrd)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["truth"]["effect"] == "support-spring" and out["truth"]["value"] == CLAMP
    assert out["naive"]["alpha"]["e1"] < -0.25  # the false alarm ...
    assert "e1" in {a["element"] for a in out["naive"]["alarms"]}
    assert out["published_alerts"] == []  # ... never went out
    adv = out["advisory"]
    assert adv["verdict"] == "explained" and adv["adopted"]
    assert abs(out["effect_error"]) < 0.03
    assert adv["fit_before"]["misfit_ratio"] > 100 > 3 > adv["fit_after"]["misfit_ratio"]
    assert out["after_adoption"]["misfit_ratio"] < 3
    assert rrd.is_file() and (tmp_path / "concealed-diagnosis.rrd").is_file()
