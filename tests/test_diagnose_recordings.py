"""Missing physics found from recordings of structures built independently of the library
(``beam_truths``: numpy matrices, not the diagnosis basis): record → identify → diagnose, the
10 transverse sensors of the paper beam, 300 s at 4 kHz, 2 % sensor noise.
"""

from __future__ import annotations

import pytest
from beam_truths import bending_modes, clamp_rotation, clamp_translation, damper

from shm.diagnosis.search import diagnose
from shm.engine.modal import model_modes
from shm.engine.model import load_model
from shm.estimates import make_estimate
from shm.identify import identify
from shm.simulate.ambient import ambient_model, simulate

SENSORS = [f"n{k}.uy" for k in range(1, 11)]


@pytest.fixture(scope="module")
def model():
    return load_model("paper-beam")


def recorded(model, build, seed: int = 100):
    """The identification of a 300 s record of the truth ``build(seed)``."""
    b = build(seed)
    amb = ambient_model(b.K, b.C, b.M, b.dofs, 4000.0, inputs=SENSORS[::3], outputs=SENSORS)
    record = simulate(amb, 300.0, 2.0, seed=seed)
    return identify(record, model_hz=model_modes(model, 4, family="bending").frequency_hz,
                    seed=seed)


def test_shadows_of_a_mode_are_not_published_and_the_clamp_is_found(model):
    """SSI splits a mode over orders into a stable pole and a poorly determined one of the same
    shape (here 263.6 Hz beside 258.2 Hz, std 107× larger): published, it was a mode the model
    cannot pair, and the diagnosis explained it with two compensating terms."""
    result = recorded(model, clamp_translation)
    shadows = [(m.frequency_hz, why) for m, why in result.refused if "a shadow of" in why]
    assert len(shadows) >= 1 and len(result.modes) == 4, result.table()
    for f, _ in shadows:
        assert min(abs(f / m.frequency_hz - 1) for m in result.modes) <= 0.05
    d = diagnose(model, [result.to_estimate("paper-beam")], n_modes=10, family="bending")
    assert d.verdict == "explained", d.text()
    (effect,) = d.effects
    assert (effect.effect, effect.location, effect.dof) == ("support-spring", "n0", "uy")
    assert effect.value == pytest.approx(1e9, rel=0.03)


def test_physics_near_the_librarys_form_is_named_with_what_it_leaves(model):
    """The clamp's rotation on a spring condensed statically (no inertia or damping at the
    released DOF): the library's explicit release is near, not exactly, that form, and leaves
    about twice the noise — named alone with the remainder stated, not with a damper that
    only fits the remainder."""
    estimate = recorded(model, clamp_rotation).to_estimate("paper-beam")
    d = diagnose(model, [estimate], n_modes=10, family="bending")
    assert d.verdict == "explained", d.text()
    (effect,) = d.effects
    assert (effect.effect, effect.location, effect.dof) == ("support-spring", "n0", "rz")
    assert effect.value == pytest.approx(2e6, rel=0.03)
    assert 1.0 < d.fit_after.T / d.fit_after.expected_T <= 3.0  # beyond noise, near it
    (note,) = [n for n in d.notes if n.startswith("approximately")]
    assert "% of the misfit" in note and "× what noise explains" in note
    assert "approximately" in d.text()


@pytest.mark.parametrize("at", ["every DOF", "uy"])
def test_the_condensed_clamp_from_exact_modes_is_named_within_3_percent(model, at):
    """Noise-free first 3 bending modes of the condensed clamp (no uncertainty stated: assumed
    noise), every DOF of the model or its transverse ones only: the release the library has is
    named. (With the 4th mode too the condensation's model-form error shows beyond the assumed
    noise — 77× — and the verdict is "unexplained", the spring still the best term.)"""
    b = clamp_rotation(100)
    dofs = list(model.dofs) if at == "every DOF" else SENSORS
    lam, shapes = bending_modes(b, dofs, 3)
    d = diagnose(model, [make_estimate("paper-beam", dofs, lam, shapes)], n_modes=10,
                 family="bending")
    assert d.verdict == "explained", d.text()
    (effect,) = d.effects
    assert (effect.effect, effect.location, effect.dof) == ("support-spring", "n0", "rz")
    assert effect.value == pytest.approx(2e6, rel=0.03)


def test_a_damping_like_misfit_is_read_as_such_and_puts_dampers_in_play(model):
    """A grounded dashpot (20 N·s/m at n5, numpy-built): the misfit is read as damping-like
    (λ¹) — from the best local term and from how the predicted damping ratios miss — and the
    damper is named within 2 stated std."""
    d = diagnose(model, [recorded(model, damper).to_estimate("paper-beam")], n_modes=10,
                 family="bending")
    kinds = [s for s in d.location if s.kind == "kind"]
    assert kinds and kinds[0].id == "damping-like (λ¹)" and kinds[0].share >= 0.5, d.location
    assert "kind of misfit: damping-like" in d.text()
    (effect,) = d.effects
    assert (effect.effect, effect.location, effect.dof) == ("damper", "n5", "uy")
    assert abs(effect.value - 20.0) <= 2 * effect.std, effect.text()
