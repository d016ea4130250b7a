"""A refinement that cannot get lost: never a fit worse than its start, no swapped mode, the
evaluation limit a failure with the best point, and the exit statuses that say so."""

from types import SimpleNamespace

import numpy as np
import pytest

from shm.cli import main
from shm.engine import update as update_module
from shm.engine.cmcm import Parameters, constraint_rows, prepare, solve_cmcm
from shm.engine.likelihood import PAIRED_SHARE, _Pairing, refine, start_misfit
from shm.engine.paper import INCOMPLETE, _beam_measurement, beam, beam_baseline
from shm.engine.starts import cmcm_fits_better, keep_better
from shm.engine.update import measured_with_noise, update
from shm.estimates import make_estimate, write_estimate


def fig7():
    _, dofs, modes, families = INCOMPLETE["fig7"]
    return _beam_measurement(dofs, modes), families


def misfit_at(baseline, meas, families, x, shapes=None):
    m, noise = measured_with_noise(baseline.model, meas, None)
    entries = Parameters.of(baseline.model, families).entries
    return start_misfit(baseline.model, m, noise, entries, x, shapes, baseline.test_vectors)[0]


@pytest.mark.parametrize("n_test", [None, 30])  # the paper's 10 bending modes; the CLI's 30
def test_fig7_with_the_defaults_gives_the_papers_answer(n_test):
    # the weighted CMCM answers are no model (e10's α −43 to −124, or every α −0.99): from the
    # baseline alone the refinement crawled to the evaluation limit, e10's α at −1 (χ² 64),
    # and that try, passing its χ² test for want of degrees of freedom, replaced the SEREP
    # start's converged one (χ² 0.07); the unweighted CMCM answer is now a start too
    meas, families = fig7()
    baseline = beam_baseline() if n_test is None else prepare(beam()[0], n_modes=n_test)
    r = update(baseline, meas, families=families)
    assert r.success, r.message
    assert r.alpha["e4"] == pytest.approx(-0.25, abs=0.01)
    assert r.gamma["e4"] == pytest.approx(5.0, rel=0.02)
    cmcm = update(baseline, meas, families=families, estimator="cmcm", weighting="none")
    assert r.chi2 <= misfit_at(baseline, meas, families, cmcm.x, cmcm.expanded_shapes) + 1e-12
    assert r.chi2 <= misfit_at(baseline, meas, families, np.zeros_like(r.x))


def test_the_evaluation_limit_is_a_failure_that_gives_the_best_point(monkeypatch):
    baseline = beam_baseline()
    meas, families = fig7()
    m, noise = measured_with_noise(baseline.model, meas, None)
    params = Parameters.of(baseline.model, families)
    A, b = constraint_rows(baseline.model, params, None, None)
    sol = solve_cmcm(baseline, m, params, A, b, "serep", weighting="sensitivity",
                     shape_noise=1e-3, regularization=0.0, rcond=1e-12, max_iterations=200,
                     tol=1e-6)
    start = start_misfit(baseline.model, m, noise, params.entries, sol.x, sol.shapes,
                         baseline.test_vectors)[0]
    ref = refine(baseline.model, m, noise, params.entries, sol.x, A, b, sol.shapes,
                 max_evaluations=3, prior_std={}, basis=baseline.test_vectors)
    assert not ref.converged and "limit of 3 model evaluations" in ref.message
    assert "best point" in ref.message and ref.chi2 < start
    # no step at all: every try fails, and the update keeps the one that fits best
    monkeypatch.setattr(update_module, "MAX_EVALUATIONS", 1)
    r = update(baseline, meas, families=families)
    assert not r.success and "limit of 1 model evaluation;" in r.message
    assert r.estimator == "ml" and r.chi2 <= start


def tried(converged, fit_ok, chi2, refined=True):
    ref = SimpleNamespace(converged=converged, chi2=chi2) if refined else None
    return SimpleNamespace(ref=ref, fit_ok=fit_ok, chi2=chi2)


def test_keep_better_prefers_a_good_try_then_the_lower_misfit():
    good, lost = tried(True, True, 0.07), tried(False, True, 64.0)
    assert keep_better(good, lost) is good and keep_better(lost, good) is good
    both = tried(True, True, 1.0)
    assert keep_better(good, both) is both  # two good tries: the retry, as before
    a, c = tried(False, False, 5.0), tried(False, False, 3.0)
    assert keep_better(a, c) is c and keep_better(c, a) is c
    none = tried(False, False, np.inf, refined=False)
    assert keep_better(none, a) is a and keep_better(a, none) is a


def test_the_cmcm_answer_is_given_when_a_failed_refinement_fits_worse():
    assert cmcm_fits_better(SimpleNamespace(converged=False, chi2=10.0), 5.0)
    assert not cmcm_fits_better(SimpleNamespace(converged=True, chi2=10.0), 5.0)
    assert not cmcm_fits_better(SimpleNamespace(converged=False, chi2=4.0), 5.0)
    assert not cmcm_fits_better(SimpleNamespace(converged=False, chi2=4.0), None)


def pairing_state(phi, shapes):
    return SimpleNamespace(modes=SimpleNamespace(phi=phi), rows=slice(None),
                           measured=SimpleNamespace(shapes=shapes))


def test_a_step_that_swaps_or_loses_a_mode_breaks_the_pairing():
    model, modes, _ = beam()
    dofs = [f"n{k}.uy" for k in range(1, 11)]
    shapes = modes.on(dofs)[:, :3]
    rng = np.random.default_rng(3)
    noisy = shapes * (1 + 0.02 * rng.standard_normal(shapes.shape))
    pairing = _Pairing(pairing_state(noisy, shapes))
    assert pairing.holds(pairing_state(noisy * (1 + 0.01j), shapes))  # a small step
    assert not pairing.holds(pairing_state(noisy[:, [0, 2, 1]], shapes))  # modes 2, 3 swapped
    other = modes.on(dofs)[:, [0, 1, 3]]  # mode 3 turned into the 4th, which is not measured
    assert not pairing.holds(pairing_state(other, shapes))
    # a mode starting poorly paired keeps at least PAIRED_SHARE of its MAC
    blurred = noisy.copy()
    blurred[:, 2] = shapes[:, 2] + 0.8 * shapes[:, 1]
    weak = _Pairing(pairing_state(blurred, shapes))
    assert weak.holds(pairing_state(blurred, shapes))
    assert np.all(weak.floor <= PAIRED_SHARE)


@pytest.fixture
def fig7_estimate(tmp_path):
    model, modes, _ = beam()
    _, dofs, picked, _ = INCOMPLETE["fig7"]
    est = make_estimate("paper-beam", dofs, modes.eigenvalues[picked],
                        modes.on(list(dofs))[:, picked], sequence=1)
    path = tmp_path / "F.json"
    write_estimate(est, path)
    return str(path)


def test_update_exits_0_on_success_and_1_on_failure(capsys, monkeypatch, fig7_estimate):
    argv = ["update", "--model", "paper-beam", "--modes", fig7_estimate,
            "--update", "stiffness,damping"]
    assert main(argv) == 0
    assert "FAILED" not in capsys.readouterr().out
    monkeypatch.setattr(update_module, "MAX_EVALUATIONS", 1)
    assert main(argv) == 1
    out = capsys.readouterr().out
    assert "FAILED" in out and "limit of 1 model evaluation;" in out
    assert main([*argv, "--json"]) == 1


def test_diagnose_exits_1_when_the_mismatch_is_left_unexplained(tmp_path, capsys):
    from shm.simulate import scenarios

    s = next(s for s in scenarios.suite() if s.name == "chain-mass-m2")
    path = str(tmp_path / "e.json")
    write_estimate(scenarios.estimates(s)[0], path)
    base = ["diagnose", "--model", "paper-4dof", "--modes", path]
    assert main(base) == 0 and "EXPLAINED" in capsys.readouterr().out
    # a lumped mass the candidates cannot model: a failed diagnosis
    assert main([*base, "--effects", "damper"]) == 1
    assert "UNEXPLAINED" in capsys.readouterr().out
