"""Estimates one mode short are charted (shm.monitor.partial): corrected by what leaving that
mode out did over the baseline period, well-determined elements only. Measured against the
same scenario with them left out: more estimates charted, no false alarm, no later alarm."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from shm.monitor.config import config_from_dict
from shm.monitor.partial import LeaveOneOut, Running
from shm.monitor.pipeline import Accepted, Message, Pipeline
from shm.monitor.stages import Monitored
from shm.simulate.estimates import Damage, Scenario, Simulator, first_index_after
from shm.simulate.truth import Temperature


def run(scenario: Scenario, partial: bool = True, advisories: bool = False) -> dict:
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}},
                            "detection": {"partial_estimates": partial},
                            "advisories": {"enabled": advisories}})
    pipe = Pipeline(cfg, {"paper-beam": Monitored.build(cfg.structures["paper-beam"])},
                    lambda *a: False)
    out = {"raised": [], "charted": 0, "partial": [], "pipe": pipe}
    for name, payload, _ in Simulator(scenario).messages():
        if not payload:
            continue
        o = pipe.process(Message(f"shm/{name}/modal", payload, time.time()))
        assert isinstance(o, Accepted)
        d = o.record["detection"]
        out["charted"] += bool(d["charted"] and not d["learning"])
        if "partial" in o.record:
            out["partial"].append(o.record["partial"])
        out["raised"] += [a for a in o.alerts if a.state == "raised"]
    return out


@pytest.fixture(autouse=True)
def quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def test_running_statistics_and_their_round_trip():
    x = np.random.default_rng(1).normal(0.3, 0.02, 50)
    r = Running()
    for v in x:
        r.add(float(v))
    assert r.mean == pytest.approx(x.mean()) and r.std == pytest.approx(x.std(ddof=1))
    loo = LeaveOneOut()
    for v in x:
        loo.learn(4, {"alpha": {"e1": 0.0}}, {"alpha": {"e1": float(v)}})
    again = LeaveOneOut.from_dict(loo.to_dict())
    assert again.ready(4) and not again.ready(3)
    assert again.correct(4, {"alpha": {"e1": 0.5}}, {("e1", "alpha"): 0.05}) == {
        "alpha": {"e1": pytest.approx(0.5 - x.mean())}, "gamma": {}}
    assert again.correct(4, {"alpha": {"e1": 0.5}}, {("e1", "alpha"): 0.01}) == {
        "alpha": {}, "gamma": {}}  # scatters more than the chart: left out


def test_healthy_estimates_missing_modes_are_charted_without_alarms():
    out = run(Scenario(count=900, seed=12, p_missing=0.15, p_spurious=0.05))
    assert out["raised"] == []
    assert len(out["partial"]) > 100
    assert {p["missing"] for p in out["partial"]} == {1, 2, 3, 4}
    # without the fourth bending mode the beam's free end is not determined: left out
    without_4 = next(p["charted"] for p in out["partial"] if p["missing"] == 4)
    assert without_4 and "e10.alpha" not in without_4
    stored = out["pipe"].snapshot("paper-beam")[0]["extra"]["partial"]
    assert set(stored) == {"1", "2", "3", "4"}
    watched = out["pipe"].state("paper-beam")["partial_estimates"]  # what on-call sees
    assert set(watched) == {"1", "2", "3", "4"} and watched["4"] == without_4


def test_damage_is_found_no_later_with_more_estimates_charted():
    sc = Scenario(count=1000, seed=5, p_missing=0.25, damage=(Damage(60.0, "e4", -0.1, 0.02),))
    onset = first_index_after(sc, 60.0)
    with_partial, without = run(sc, True), run(sc, False)
    assert with_partial["charted"] > 1.8 * without["charted"]

    def first(out) -> int:
        assert {(a.element, a.parameter) for a in out["raised"]} <= {("e4", "alpha"),
                                                                      ("e4", "gamma")}
        return min(a.sequence for a in out["raised"] if a.parameter == "alpha") - onset

    assert 0 <= first(with_partial) <= first(without)


def test_with_temperature_compensation_a_5_percent_loss_is_still_the_only_alarm():
    """Partial estimates go through the temperature correction too (±8 % seasonal swing),
    with the advisories on as the service runs them."""
    season = Temperature.swing(8.0, period_days=50.0)
    healthy = run(Scenario(count=600, seed=5, temperature=season, p_missing=0.1),
                  advisories=True)
    assert healthy["raised"] == [] and len(healthy["partial"]) > 50
    sc = Scenario(count=600, seed=4, temperature=season, p_missing=0.1,
                  damage=(Damage(30.0, "e4", -0.05),))
    out = run(sc, advisories=True)
    onset = first_index_after(sc, 30.0)
    assert {(a.element, a.parameter) for a in out["raised"]} == {("e4", "alpha")}
    assert 0 <= min(a.sequence for a in out["raised"]) - onset <= 10

