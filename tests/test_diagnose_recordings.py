"""Missing physics found from recordings of a structure built independently of the library
(``beam_truths``: numpy matrices, not the diagnosis basis): record → identify → diagnose.

A clamp whose vertical support is a spring (the root's rotation held): the library's
``support-spring`` at n0.uy is its form, but what identification delivers leaves about twice
the noise after it — named, with that remainder stated, not called unexplained nor
"explained" by two compensating terms.
"""

from __future__ import annotations

import pytest
from beam_truths import clamp_translation

from shm.diagnosis.search import diagnose
from shm.engine.modal import model_modes
from shm.engine.model import load_model
from shm.identify import identify
from shm.simulate.ambient import ambient_model, simulate

SENSORS = [f"n{k}.uy" for k in range(1, 11)]


@pytest.fixture(scope="module")
def clamp_estimate():
    model = load_model("paper-beam")
    b = clamp_translation(100)
    amb = ambient_model(b.K, b.C, b.M, b.dofs, 4000.0, inputs=SENSORS[::3], outputs=SENSORS)
    record = simulate(amb, 300.0, 2.0, seed=100)
    hz = model_modes(model, 4, family="bending").frequency_hz
    return model, identify(record, model_hz=hz, seed=100).to_estimate("paper-beam")


def test_a_near_fit_of_one_effect_is_named_with_what_it_leaves(clamp_estimate):
    model, estimate = clamp_estimate
    d = diagnose(model, [estimate], n_modes=10, family="bending")
    assert d.verdict == "explained", d.text()
    (effect,) = d.effects
    assert (effect.effect, effect.location, effect.dof) == ("support-spring", "n0", "uy")
    assert effect.value == pytest.approx(1e9, rel=0.03)
    assert 1.0 < d.fit_after.T / d.fit_after.expected_T <= 3.0  # beyond noise, near it
    (note,) = [n for n in d.notes if n.startswith("approximately")]
    assert "% of the misfit" in note and "× what noise explains" in note
    assert "approximately" in d.text()
