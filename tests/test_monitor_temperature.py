"""Temperature compensation: the service learns κ over its baseline period and charts only what
the stiffness–temperature relation does not explain — a ±8 % seasonal stiffness swing raises no
alarm, a 5 % stiffness loss of e4 inside it still does (real zenoh sessions on 127.0.0.1); the
pooled regression and the modes brought to T_ref, one by one."""

from __future__ import annotations

import time

import numpy as np
import pytest
from monitor_support import Collector, running

from shm.engine.modal import model_modes
from shm.engine.model import load_model
from shm.monitor.compensate import Compensator, at_reference, pooled_relation
from shm.monitor.config import TemperatureConfig, config_from_dict
from shm.monitor.pipeline import Accepted, Message, Pipeline
from shm.monitor.stages import Monitored
from shm.simulate.estimates import Damage, Scenario, Simulator, first_index_after, publish
from shm.simulate.truth import Temperature

SWING = Temperature.swing(8.0, period_days=50.0)  # ±15 °C, κ = 0.533 %/°C: ±8 % stiffness


def seasonal(damage: tuple[Damage, ...] = (), count: int = 600, seed: int = 4) -> Scenario:
    return Scenario(count=count, seed=seed, temperature=SWING, damage=damage)


def serve(tmp, scenario: Scenario):
    with running(tmp) as (service, client, cfg):
        alerts = Collector(client, cfg.key("*", "alerts"))
        advisories = Collector(client, cfg.key("*", "advisories"))
        publish(client, scenario, cfg.key_prefix, rate=250)
        assert service.wait_idle(60)
        time.sleep(0.3)
        state = service.state("paper-beam")
    return alerts.items, advisories.items, state


def test_the_simulated_season_swings_every_stiffness_by_8_percent():
    sim = Simulator(seasonal())
    temps = np.array([sim.temperature(k) for k in range(600)])
    factors = np.array([sim.stiffness_factor(k) for k in range(600)])
    assert temps.max() - temps.min() > 30  # a whole season (±15 °C) plus the daily cycle
    assert factors.min() < 0.93 and factors.max() > 1.07
    est = sim.estimate(3)
    assert est.environment["temperature_c"] == pytest.approx(temps[3], abs=1e-3)


def test_a_seasonal_swing_raises_no_alarm(tmp_path):
    alerts, advisories, state = serve(tmp_path, seasonal())
    assert alerts == [] and advisories == []
    t = state["temperature"]
    assert t["in_use"] and t["mode"] == "learned"
    assert t["relation"]["kappa_per_c"] == pytest.approx(SWING.kappa, rel=0.03)
    assert state["counters"]["updated"] == 600 and not state["active_alarms"]


def test_a_5_percent_loss_inside_the_swing_still_raises_its_alarm(tmp_path):
    sc = seasonal(damage=(Damage(30.0, "e4", -0.05),))
    alerts, _, state = serve(tmp_path, sc)
    raised = [a for a in alerts if a["state"] == "raised"]
    assert {(a["element"], a["parameter"]) for a in raised} == {("e4", "alpha")}
    onset = first_index_after(sc, 30.0)
    assert 0 <= min(a["sequence"] for a in raised) - onset <= 10
    assert any(a["element"] == "e4" for a in state["active_alarms"])


def test_without_compensation_the_swing_alarms_everywhere():
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}},
                            "temperature": {"compensate": False},
                            "advisories": {"enabled": False}})
    pipe = Pipeline(cfg, {"paper-beam": Monitored.build(cfg.structures["paper-beam"])},
                    lambda *a: False)
    flagged = set()
    for name, payload, _ in Simulator(seasonal(count=400)).messages():
        out = pipe.process(Message(f"shm/{name}/modal", payload, time.time()))
        assert isinstance(out, Accepted)
        flagged |= {a.element for a in out.alerts if a.state == "raised"}
    assert len(flagged) >= 6  # what the compensation removes


def test_pooled_regression_recovers_kappa_despite_a_noisy_tip():
    rng = np.random.default_rng(0)
    t = rng.uniform(-5, 25, 100)
    kappa, sigma = 4e-3, {"e1": 0.003, "e2": 0.004, "e10": 0.1}
    alphas = [{e: (1 + 0.01 * k) * (1 + kappa * (ti - 10)) - 1 + s * rng.standard_normal()
               for k, (e, s) in enumerate(sigma.items())} for ti in t]
    rel = pooled_relation(list(t), alphas)
    assert rel.kappa == pytest.approx(kappa, rel=0.02) and rel.significant
    corrected = rel.correct(alphas[0], t[0])
    assert corrected["e1"] == pytest.approx(0.0, abs=0.01)
    assert pooled_relation([None, None, 1.0], [{}, {}, {}]) is None


def test_compensator_holds_the_baseline_then_hands_it_back_corrected():
    comp = Compensator(TemperatureConfig(), needed=4)
    coeffs = [({"alpha": {"e1": 0.01 * (t - 7.5)}, "gamma": {"e1": 0.0}}, t)
              for t in (0, 5, 10, 15)]
    outs = [comp.observe(t, c, f"t{k}", k) for k, (c, t) in enumerate(coeffs)]
    assert all(o == ([], None) for o in outs[:3]) and comp.mode == "learned"
    handed = outs[3][0]
    assert len(handed) == 4 and comp.in_use
    assert all(abs(h.coefficients["alpha"]["e1"] - handed[0].coefficients["alpha"]["e1"]) < 1e-9
               for h in handed)
    assert comp.observe(None, coeffs[0][0], "t9", 9) == ([], "not charted: no "
                                                          "environment.temperature_c")
    again = Compensator.restore(TemperatureConfig(), 4, comp.to_dict())
    assert again.in_use and again.relation.kappa == pytest.approx(comp.relation.kappa)
    off = Compensator(TemperatureConfig(), needed=4)
    assert off.observe(None, coeffs[0][0], "t", 0)[0][0].coefficients == coeffs[0][0]
    assert off.mode == "off"  # a stream without temperatures is charted as it comes


def test_modes_at_reference_temperature():
    beam = load_model("paper-beam")
    gamma = {e: 0.002 for e in beam.damping.names}
    cold = model_modes(beam, 3, family="bending", gamma=gamma,
                       alpha={e: -0.05 for e in beam.stiffness.names})
    ref = model_modes(beam, 3, family="bending", gamma=gamma)
    from shm.estimates import make_estimate
    est = make_estimate("paper-beam", beam.dofs, cold.eigenvalues, cold.shapes,
                        environment={"temperature_c": 0.0})
    rel = pooled_relation([0.0, 10.0, 20.0], [{"e1": -0.05}, {"e1": 0.0}, {"e1": 0.05}])
    back = at_reference(est, rel)
    assert "temperature_c" not in back.environment
    assert np.allclose(back.eigenvalues, ref.eigenvalues, rtol=1e-6)
