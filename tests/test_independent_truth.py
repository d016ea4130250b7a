"""The default update against a structure built by other code: a finely meshed Timoshenko
cantilever (tests/timoshenko_beam.py, numpy and scipy only) watched through the paper beam's
10 Euler–Bernoulli elements, calibrated by one stiffness factor to its first three modes (1.1 %
off on average, 1.6 % at most: the shear flexibility the model leaves out grows with the
mode). A healthy estimate at the 10 transverse DOFs, with stated noise: the update must fit no
worse than the calibrated baseline, with every coefficient's std, and either fit within noise
or say that it does not."""

from __future__ import annotations

import numpy as np
import timoshenko_beam

from shm.engine.cmcm import Parameters, prepare
from shm.engine.following import ParameterizedModel, start_modes
from shm.engine.likelihood import Likelihood
from shm.engine.measurement import Measurement
from shm.engine.modal import model_modes
from shm.engine.model import load_model, model_from_dict
from shm.engine.update import update
from shm.simulate.estimates import NoiseLevels, add_noise, stated_estimate

UY = [f"n{k}.uy" for k in range(1, 11)]
LEVELS = NoiseLevels(frequency=5e-4, damping=0.02, shape=2e-3)


def calibrated_model(f_truth: np.ndarray):
    """The paper beam with E scaled so that its frequencies match the truth's on average."""
    from importlib import resources

    import yaml

    doc = yaml.safe_load((resources.files("shm") / "models" / "paper-beam.yaml").read_text())
    f_model = model_modes(load_model("paper-beam"), len(f_truth), family="bending").frequency_hz
    steel = doc["materials"]["steel"]  # (YAML reads 2.05e11 as text; the model as a number)
    steel["E"] = float(steel["E"]) * float(np.exp(2 * np.mean(np.log(f_truth / f_model))))
    return model_from_dict(doc, "calibrated paper beam")


def misfit_at(model, estimate, x: np.ndarray) -> float:
    """T of the measured quantities for coefficients ``x`` (x = 0: the baseline)."""
    meas = Measurement.from_estimate(model, estimate)
    params = Parameters.of(model, ("stiffness", "damping"))
    pm = ParameterizedModel(model, params.entries)
    lik = Likelihood(pm, meas, meas.noise, start_modes(pm, meas, x))
    r, _ = lik.evaluate(x)
    return float(r @ r)


def test_default_update_of_an_independent_truth_fits_no_worse_than_the_baseline():
    lam, shapes = timoshenko_beam.modes(n_modes=3)
    f, z = np.abs(lam) / 2 / np.pi, -lam.real / np.abs(lam)
    model = calibrated_model(f)
    base_f = model_modes(model, 3, family="bending").frequency_hz
    assert np.mean(np.abs(base_f / f - 1)) < 0.011 and np.max(np.abs(base_f / f - 1)) < 0.02
    fn, zn, phi = add_noise(f, z, shapes, LEVELS, np.random.default_rng(3))
    est = stated_estimate(model.name, UY, fn, zn, phi, LEVELS)
    r = update(prepare(model, n_modes=10, family="bending"), est)
    t0 = misfit_at(model, est, np.zeros(len(r.x)))
    assert r.chi2 <= t0  # no worse than the calibrated baseline — here far better
    errors = np.array([abs(m.frequency_error) for m in r.fit])
    assert np.all(errors <= np.abs(base_f / fn - 1) + 3 * LEVELS.frequency)
    assert all(s > 0 for p in ("alpha", "gamma") for s in r.std[p].values())
    if r.success:
        assert r.p_value >= 1e-3
    else:  # the model form shows: it says so, and why
        assert not r.fit_ok and "does not fit the measured modes" in r.message
    print(f"baseline T {t0:.4g}, updated T {r.chi2:.4g} for {r.chi2_dof:.0f} degrees of freedom"
          f" (p = {r.p_value:.2g}); success {r.success}")


def test_from_a_recording_of_the_independent_truth():
    """The realistic path: the Timoshenko beam recorded (120 s at 2 kHz, forces at every third
    sensor, 2 % sensor noise), ``identify`` (its bootstrap states every std), then the default
    update — better than the baseline, and refused as beyond noise (the shear it leaves out)."""
    from shm.engine.modal import pair_modes
    from shm.identify import identify
    from shm.simulate.ambient import ambient_model, simulate

    K, C, M, sensors = timoshenko_beam.matrices()
    names = [f"x{i}.{d}" for i in range(1, K.shape[0] // 3 + 1) for d in ("ux", "uy", "rz")]
    for name, k in zip(UY, sensors, strict=True):
        names[k] = name
    lam, _ = timoshenko_beam.modes(n_modes=3)
    model = calibrated_model(np.abs(lam) / 2 / np.pi)
    record = simulate(ambient_model(K, C, M, names, 2000.0, inputs=UY[::3], outputs=UY), 120.0,
                      2.0, seed=0)
    est = identify(record).to_estimate(model.name)
    reference = model_modes(model, 3, family="bending")
    pairing = pair_modes(est.eigenvalues, est.shapes, reference, UY, mac_min=0.9,
                         max_frequency_error=0.1)
    assert len(pairing.measured) == len(est.modes) == 3
    r = update(prepare(model, n_modes=10, family="bending"), est)
    assert r.noise_source == {"eigenvalues": "stated", "shapes": "stated"}
    t0 = misfit_at(model, est, np.zeros(len(r.x)))
    assert r.chi2 < 0.5 * t0
    assert not r.success and "does not fit the measured modes within their stated noise" in \
        r.message
    print(f"from a recording: baseline T {t0:.4g}, updated T {r.chi2:.4g} for "
          f"{r.chi2_dof:.0f} degrees of freedom")
