"""What a diagnosis that finds nothing could have seen: the minimum detectable size of each
candidate kind (shm.diagnosis.power), checked against the quadratic form it models and, by Monte
Carlo, against the diagnosis itself on the paper beam built independently in numpy."""

import json

import numpy as np
import pytest
from beam_truths import bending_modes, damper, plain, point_mass

from shm.cli import main
from shm.diagnosis.power import critical_value, detection_probability, minimum_detectable
from shm.diagnosis.search import diagnose
from shm.engine.model import load_model
from shm.engine.propagate import gram_cumulants
from shm.estimates import write_estimate
from shm.simulate.estimates import NoiseLevels, add_noise, stated_estimate

SENSORS = [f"n{k}.uy" for k in range(1, 11)]
LEVELS = NoiseLevels()  # 5e-4 of f, 2 % of ζ, 2e-3 of a shape entry
SEED = 100  # the beam's element deviations


def bending(b, n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The lowest ``n`` bending modes at the 10 uy sensors."""
    return bending_modes(b, SENSORS, n)


def estimate(b, rng: np.random.Generator | None):
    """The modes of ``b`` stating LEVELS, with that noise drawn from ``rng`` (None: exact)."""
    lam, shapes = bending(b)
    f, z = np.abs(lam) / 2 / np.pi, -lam.real / np.abs(lam)
    if rng is not None:
        f, z, shapes = add_noise(f, z, shapes, LEVELS, rng)
    return stated_estimate("paper-beam", SENSORS, f, z, shapes, LEVELS)


@pytest.fixture(scope="module")
def model():
    return load_model("paper-beam")


@pytest.fixture(scope="module")
def nothing(model):
    """The beam without missing physics, exact modes stating the noise: nothing found."""
    return diagnose(model, [estimate(plain(SEED), None)], n_modes=10, family="bending")


def test_the_noncentral_quadratic_form_has_the_stated_power():
    """T = ‖Rξ + θu‖² at the minimum detectable θ exceeds the null's critical value in 90 % of
    draws (and in α of them at θ = 0): the cumulants and the Pearson tail are right."""
    rng = np.random.default_rng(3)
    R = rng.standard_normal((40, 25)) @ np.diag(np.linspace(0.2, 2.0, 25))
    u = rng.standard_normal(40)
    gram = R.T @ R
    cum = gram_cumulants(gram)
    alpha = 1e-2
    t_alpha = critical_value(cum, alpha, np.inf)
    s = cum[0]
    null = (s, cum[2] * s**2, cum[3] * s**3)
    ru = R.T @ u
    shift = (u @ u, 4 * ru @ ru, 24 * (R @ ru) @ (R @ ru))
    theta = minimum_detectable(t_alpha, null, shift, 0.9)
    assert detection_probability(theta**2, t_alpha, null, shift) == pytest.approx(0.9)
    xi = rng.standard_normal((25, 20000))
    noise = R @ xi
    assert np.mean(np.sum(noise**2, axis=0) > t_alpha) == pytest.approx(alpha, abs=4e-3)
    share = np.mean(np.sum((noise + theta * u[:, None]) ** 2, axis=0) > t_alpha)
    assert share == pytest.approx(0.9, abs=0.02)


def test_nothing_found_states_what_would_have_shown(nothing):
    d = nothing
    assert d.verdict == "no mismatch beyond noise" and d.power is not None
    assert d.power.n_modes == 4 and d.power.power == 0.9
    masses, dampers = d.power.places["lumped-mass"], d.power.places["damper"]
    assert len(masses) == 10 and all(m.seen and m.units == "kg" for m in masses)
    assert [m.value for m in masses] == sorted(m.value for m in masses)
    # a mass at the tip moves every mode most, one next to the clamp least
    assert masses[0].place == "n10" and masses[-1].place == "n1"
    assert masses[-1].value > 5 * masses[0].value
    # dampers along ux: the bending modes do not move there, no size shows
    assert {p.place for p in dampers if not p.seen} == {f"n{k}.ux" for k in range(1, 11)}
    text = d.text()
    assert "power: with these 4 modes" in text and "lumped-mass ≥ " in text
    assert f"median {masses[5].phrase()}" in text
    assert f"damper ≥ {dampers[0].value:.2g} N·s/m at n10.uy" in text
    out = d.to_dict()["power"]
    json.dumps(out, allow_nan=False)
    assert out["kinds"]["lumped-mass"]["smallest"]["place"] == "n10"
    assert out["kinds"]["lumped-mass"]["largest"]["place"] == "n1"
    # a joint spring: softer springs show, the stiffest that shows is stated
    joints = [p for p in d.power.places["joint-spring"] if p.seen]
    assert joints and all(p.bound == "below" and p.value > 0 for p in joints)


def test_the_cli_states_the_power(nothing, tmp_path, capsys):
    path = tmp_path / "exact.json"
    write_estimate(estimate(plain(SEED), None), str(path))
    assert main(["diagnose", "--model", "paper-beam", "--modes", str(path), "--test-modes",
                 "10", "--family", "bending", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == "no mismatch beyond noise"
    kinds = out["power"]["kinds"]
    assert kinds["damper"]["smallest"]["value"] == pytest.approx(
        nothing.power.best("damper").value, rel=1e-6)
    assert main(["diagnose", "--model", "paper-beam", "--modes", str(path), "--test-modes",
                 "10", "--family", "bending"]) == 0
    assert "would have flagged, with 90% probability" in capsys.readouterr().out
    assert main(["diagnose", "--model", "paper-beam", "--modes", str(path), "--test-modes",
                 "10", "--family", "bending", "--power", "0.5", "--json"]) == 0
    half = json.loads(capsys.readouterr().out)["power"]
    assert half["power"] == 0.5
    assert half["kinds"]["damper"]["smallest"]["value"] < kinds["damper"]["smallest"]["value"]
    assert main(["diagnose", "--model", "paper-beam", "--modes", str(path), "--power",
                 "1.5"]) == 2
    assert "--power" in capsys.readouterr().err


def detected(model, build, value: float, draws: int) -> float:
    """Share of noise draws in which the diagnosis flags a mismatch (detection only)."""
    hits = 0
    for k in range(draws):
        e = estimate(build(value), np.random.default_rng(1000 + k))
        hits += diagnose(model, [e], n_modes=10, family="bending", max_effects=0).mismatch
    return hits / draws


DRAWS = 30
# at the stated size the share is the stated 90 % within 3 binomial σ of DRAWS draws
LOW = 0.9 - 3 * np.sqrt(0.9 * 0.1 / DRAWS)


@pytest.mark.slow
@pytest.mark.parametrize("effect, place, build", [
    ("lumped-mass", "n6", lambda v: point_mass(SEED, 6, v)),
    ("damper", "n7.uy", lambda v: damper(SEED, 7, v)),
])
def test_the_stated_size_is_detected_as_often_as_stated(model, nothing, effect, place, build):
    """Monte Carlo on the numpy beam (its own mass and dashpot, not the library's terms): the
    stated minimum detectable size is flagged in about 90 % of draws, half of it rarely."""
    p = next(p for p in nothing.power.places[effect] if p.place == place)
    at = detected(model, build, p.value, DRAWS)
    half = detected(model, build, p.value / 2, DRAWS)
    assert at >= LOW, (effect, p.value, at, half)
    assert half <= 0.3, (effect, p.value, at, half)


def test_a_temperature_series_that_shows_nothing_states_the_smallest_kappa():
    """A series over temperature with no temperature effect states the smallest |κ| its test
    would flag; the scenario's κ, which the same design finds, is above it."""
    from shm.simulate import scenarios

    found = next(s for s in scenarios.suite() if s.name == "beam-temperature+damage")
    none = next(s for s in scenarios.suite() if s.name == "beam-temperature-none")
    st = scenarios.structure(none.structure)
    d = diagnose(st.model, scenarios.estimates(none), n_modes=st.test_modes, family=st.family)
    assert not d.mismatch
    kappa = d.power.best("temperature-stiffness")
    assert kappa.units == "1/°C" and 0 < kappa.value < abs(found.kappa)
    assert kappa.value > 3 * kappa.std  # above the one-term std: a 90 % power at p < 1e-3
    assert "temperature-stiffness ≥ " in d.text() and "estimates" in d.text()
