"""Trustworthy α and γ: every coefficient's std is checked against Monte Carlo on random chains,
shrinks as 1/√n with n estimates of one state, and a model that does not fit its data within the
stated noise is refused by the χ² test — never `success` on a wrong answer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import Phase, example, given, settings
from hypothesis import strategies as st
from test_properties import chains

from shm.engine import generate
from shm.engine.cmcm import prepare
from shm.engine.modal import model_modes
from shm.engine.model import load_model, model_from_dict
from shm.engine.update import update
from shm.simulate.estimates import NoiseLevels, add_noise, stated_estimate

LEVELS = NoiseLevels(frequency=5e-4, damping=0.02, shape=5e-3)


def draws(model, modes, dofs, levels, n, seed):
    """``n`` noisy estimates of ``modes`` on ``dofs``, each stating its noise."""
    rng = np.random.default_rng(seed)
    shapes = modes.on(dofs)
    out = []
    for _ in range(n):
        f, z, phi = add_noise(modes.frequency_hz, modes.damping_ratio, shapes, levels, rng)
        out.append(stated_estimate(model.name, dofs, f, z, phi, levels))
    return out


def chain_case(masses, k, c, alpha=None, gamma=None):
    """A chain of ``chains()``'s form, its coefficients 0 except those given."""
    model = model_from_dict(generate.chain(masses, k, c))
    zero = {e: 0.0 for e in model.stiffness.names}
    return model, zero | (alpha or {}), {m: 0.0 for m in model.mass.names}, zero | (gamma or {})


# a uniform chain's shapes have exact zeros (nodal points): they are no data, not infinitely
# precise data (weighted as such they pinned x to 0 on every draw)
UNIFORM = chain_case([1.0] * 7, [0.5] * 7, [0.01] * 7)
# a CMCM start far from the answer (γ off by 1.3): the trust region's edge found by bisection,
# or 4 draws in 60 stopped at the evaluation limit on a path of gain ≈ 1 (CI, 2026-12-15)
FAR_START = chain_case([19.12466015, 17.78318654, 2.0, 18.72512343, 2.50117213, 13.56378954, 1.1],
                       [1.94738624, 5.0, 3.77023494, 3.23003169, 2.28264024, 3.28838155, 1.5],
                       [0.04955324, 0.02140715, 0.02, 0.014, 0.04155005, 0.00541258, 0.00566744],
                       alpha={"e3": -0.3, "e4": 0.15509352797415366, "e6": 0.2820156382139644},
                       gamma={"e6": -0.29610308758958803})

# 60 draws whose e1 α came out 4.1 standard errors high (mean z 0.526; over 600 other draws
# −0.04 ± 0.04): chance, which the bounds below allow (CI, 2026-12-22, with a bound of 0.5)
CHANCE = chain_case([1.25008338, 17.20242047, 17.83941884, 19.59452737, 2.49796552],
                    [4.33455517, 1.48031778, 3.43102232, 2.02670846, 4.93861611],
                    [0.02278517, 0.02485214, 0.03119493, 0.00616396, 0.04388921],
                    alpha={"e1": -0.01573233433002086, "e2": -0.2512693555632139,
                           "e3": -0.18348618318675342, "e4": 0.00926474711363695,
                           "e5": -0.19886026092534392},
                    gamma={"e1": 0.05272020901534913, "e2": -0.29977326981107716,
                           "e5": -0.1294302300029318})
DRAWS = 60
# each mean and sd of z within 4.5 of its standard errors (1/√n, 1/√(2n)): with 10
# coefficients, 8 examples and 2 statistics, a correct estimator fails a run about once in 1,000
BOUND = 4.5


# no shrinking: each example is 60 updates, and shrinking a failure ran past CI's 15 minutes
@settings(max_examples=6, deadline=None, phases=(Phase.explicit, Phase.reuse, Phase.generate))
@given(chains(), st.integers(0, 2**16))
@example(UNIFORM, 0)
@example(FAR_START, 4962)
@example(CHANCE, 261)
def test_reported_std_matches_the_monte_carlo_scatter_on_random_chains(case, seed):
    model, alpha, _beta, gamma = case  # the property tests' random chains; masses exact
    modes = model_modes(model, alpha=alpha, gamma=gamma)
    truth = np.array([alpha[e] for e in model.stiffness.names]
                     + [gamma[e] for e in model.damping.names])
    z, fails = [], 0
    for est in draws(model, modes, list(model.dofs), LEVELS, DRAWS, seed):
        r = update(model, est)
        fails += not r.success
        x = np.array(list(r.alpha.values()) + list(r.gamma.values()))
        sd = np.array(list(r.std["alpha"].values()) + list(r.std["gamma"].values()))
        z.append((x - truth) / sd)
    z = np.array(z)
    assert fails <= 3  # the χ² test at 10⁻³ refuses a correct fit now and then, rarely
    assert np.all(np.abs(z.mean(0)) < BOUND / np.sqrt(DRAWS))  # unbiased: |mean| < 0.58
    assert np.all(np.abs(z.std(0) - 1) < BOUND / np.sqrt(2 * DRAWS))  # std as stated: ±0.41
    assert 0.88 <= np.mean(np.abs(z) <= 2) <= 1.0  # 2σ coverage over every coefficient


@pytest.fixture(scope="module")
def beam_truth():
    """The healthy beam's truth: (model, α, γ) by element."""
    model = load_model("paper-beam")
    rng = np.random.default_rng(1)
    alpha = {e: 0.01 * rng.standard_normal() for e in model.stiffness.names}
    gamma = {e: rng.uniform(0.015, 0.025) for e in model.damping.names}
    return model, alpha, gamma


@pytest.fixture(scope="module")
def beam(beam_truth):
    model, alpha, gamma = beam_truth
    modes = model_modes(model, 4, family="bending", alpha=alpha, gamma=gamma)
    return model, prepare(model, n_modes=10, family="bending"), modes, alpha


UY = [f"n{k}.uy" for k in range(1, 11)]


def test_std_shrinks_as_one_over_root_n_with_n_estimates_of_one_state(beam):
    model, base, modes, _ = beam
    estimates = draws(model, modes, UY, LEVELS, 16, seed=4)
    one = update(base, estimates[0])
    four, sixteen = update(base, estimates[:4]), update(base, estimates)
    assert one.success and four.success and sixteen.success
    for p in ("alpha", "gamma"):
        for e in one.std[p]:
            assert four.std[p][e] / one.std[p][e] == pytest.approx(0.5, rel=0.15)
            assert sixteen.std[p][e] / one.std[p][e] == pytest.approx(0.25, rel=0.15)
    # without stated noise the scatter of the estimates is the noise: still about 1/√n
    bare = [type(e)(e.structure, e.time, e.dofs, tuple(
        type(m)(m.eigenvalue, m.shape) for m in e.modes)) for e in estimates]
    scatter = update(base, bare)
    assert scatter.noise_source == {"eigenvalues": "scatter", "shapes": "scatter"}
    ratio = np.array([scatter.std["alpha"][e] / sixteen.std["alpha"][e]
                      for e in sixteen.std["alpha"]])
    assert np.all((ratio > 0.5) & (ratio < 2.0))


def test_a_frequency_off_by_more_than_its_noise_is_refused_not_called_success(beam):
    model, base, modes, _ = beam
    (est,) = draws(model, modes, UY, LEVELS, 1, seed=9)
    good = update(base, est)
    assert good.success and good.fit_ok, good.message
    bad_modes = list(est.modes)
    m = bad_modes[1]
    bad_modes[1] = type(m)(m.eigenvalue * 1.01, m.shape, m.std_frequency_hz,
                           m.std_damping_ratio)  # 1 % off; the estimate states 0.05 %
    bad = update(base, type(est)(est.structure, est.time, est.dofs, tuple(bad_modes),
                                 extra=est.extra))
    assert not bad.success and not bad.fit_ok
    assert "does not fit the measured modes within their stated noise" in bad.message
    assert bad.p_value < 1e-3


def test_chi2_refuses_a_model_that_lacks_the_physics(beam):
    """A clamp that is not rigid (rotational spring at the root) measured with stated noise:
    the model without it cannot fit within noise, whatever its element coefficients."""
    model, base, _, _ = beam
    doc = load_model("paper-beam")
    from shm.diagnosis.adopt import find_candidate, with_effect
    from shm.diagnosis.physics import element_rows

    c = find_candidate(doc, "support-spring", "n0", "rz")
    rows = {f: element_rows(doc, f) for f in ("stiffness", "damping", "mass")}
    truth = with_effect(doc, c, 2e6, rows)
    modes = model_modes(truth, 4, family="bending", gamma={e: 0.02 for e in doc.damping.names})
    on_model = type(modes)(modes.eigenvalues, modes.shapes[[truth.dof_position[d]
                                                            for d in model.dofs]], model.dofs,
                           modes.residuals)
    (est,) = draws(model, on_model, UY, LEVELS, 1, seed=2)
    r = update(base, est)
    assert not r.success and not r.fit_ok and r.p_value < 1e-6, r.message
    assert r.chi2 > 10 * r.chi2_dof


def test_cmcm_std_is_its_own_scatter_and_the_likelihood_is_tighter(beam):
    """The 'cmcm' estimator's std (first-order propagation through the cross equations)
    matches its Monte-Carlo scatter, and its cross-equation χ² is in χ²(ν) units (its mean over
    the draws is ν, within 3 Monte-Carlo std, with every DOF and on the 10 transverse DOFs); the
    default maximum likelihood is more precise."""
    model, base, modes, alpha = beam
    estimates = draws(model, modes, list(model.dofs), LEVELS, 60, seed=12)
    cm = [update(base, e, estimator="cmcm") for e in estimates[:60]]
    ml = [update(base, e) for e in estimates[:20]]
    chi2, nu = np.array([r.chi2 for r in cm]), np.mean([r.chi2_dof for r in cm])
    print(f"cmcm χ²: mean {chi2.mean():.3g} (sd {chi2.std(ddof=1):.3g}) for ν {nu:.3g}")
    assert abs(chi2.mean() - nu) <= 3 * np.sqrt(2 * nu / len(cm))
    # the same on the 10 transverse DOFs (the dynamic expansion's statistics): 22.5 for 23.9
    on_uy = [update(base, e, estimator="cmcm") for e in draws(model, modes, UY, LEVELS, 60,
                                                              seed=12)]
    chi2_uy, nu_uy = np.array([r.chi2 for r in on_uy]), np.mean([r.chi2_dof for r in on_uy])
    assert on_uy[0].expansion == "dynamic"
    assert abs(chi2_uy.mean() - nu_uy) <= 3 * np.sqrt(2 * nu_uy / len(on_uy))
    assert all(r.success and "the CMCM cross equations fit within" in r.message for r in cm)
    for e in ("e2", "e4", "e6"):
        scatter = np.std([r.alpha[e] for r in cm], ddof=1)
        stated = np.mean([r.std["alpha"][e] for r in cm])
        assert stated == pytest.approx(scatter, rel=0.35), e
        assert np.mean([r.std["alpha"][e] for r in ml]) < 0.7 * stated


def test_a_cmcm_std_below_the_cramer_rao_bound_is_reported_and_the_claim_holds(beam, beam_truth):
    """On the 10 transverse DOFs the 'cmcm' estimator's std claims more precision than the data
    hold (its variance in some direction below the Cramér–Rao bound's): `success` is false and
    the message says so on nearly every draw. The claim holds by Monte Carlo: along that
    direction its answers over 40 draws are biased by many of their own std, or scatter more
    than stated; the 'ml' answers on the same draws pass, unbiased along it. (With every DOF
    there is no expansion and no check: see the test above.)"""
    from shm.engine.cmcm import Parameters, constraint_rows
    from shm.engine.cmcm_check import BOUND_SHARE, bound_share
    from shm.engine.likelihood import fisher_information
    from shm.engine.update import measured_with_noise

    model, base, modes, _ = beam
    _, alpha, gamma = beam_truth
    estimates = draws(model, modes, UY, LEVELS, 40, seed=21)
    cm = [update(base, e, estimator="cmcm") for e in estimates]
    flagged = [not r.success and "below the Cramér–Rao bound" in r.message for r in cm]
    print(f"flagged {sum(flagged)} of {len(cm)}: {cm[0].message}")
    assert np.mean(flagged) >= 0.9
    ml = [update(base, e) for e in estimates]
    assert sum(r.success for r in ml) >= len(ml) - 1
    k = flagged.index(True)  # that draw's direction, recomputed
    meas, noise = measured_with_noise(model, estimates[k], None)
    params = Parameters.of(model, ("stiffness", "damping"))
    fisher = fisher_information(model, meas, noise, params.entries, cm[k].x,
                                cm[k].expanded_shapes, base.test_vectors)
    share, d = bound_share(cm[k].cov, fisher, constraint_rows(model, params, None, None)[0])
    assert share < BOUND_SHARE
    truth = {**{f"{e}.alpha": v for e, v in alpha.items()},
             **{f"{e}.gamma": v for e, v in gamma.items()}}
    x_true = np.array([truth[lab] for lab in cm[k].labels])
    err = np.array([r.x - x_true for r in cm]) @ d
    mc = err.std(ddof=1) / np.sqrt(len(err))
    print(f"along it: CMCM error {err.mean():.3g} ± {mc:.2g}, sd {err.std(ddof=1):.3g} where "
          f"it states {np.sqrt(d @ cm[k].cov @ d):.3g}")
    assert abs(err.mean()) > 3 * mc or err.var(ddof=1) > 1.5 * (d @ cm[k].cov @ d)
    err_ml = np.array([r.x - x_true for r in ml]) @ d
    assert abs(err_ml.mean()) <= 3 * err_ml.std(ddof=1) / np.sqrt(len(err_ml))


@pytest.mark.parametrize(("columns", "chord"), [(16, 0.0), (3, 0.0), (16, None)],
                         ids=["one block", "blocks of 3", "chord steps"])
def test_the_sparse_likelihood_of_large_models_matches_the_dense_one(beam, monkeypatch, columns,
                                                                     chord):
    """Above DENSE_LIMIT DOFs the modes are followed by sparse LU, mode by mode, and only the
    measured rows of ∂φ/∂x are kept: the same answer (to 1e-5 σ), std and χ² as the dense path,
    its 10 derivative solves per mode in one block or in blocks of 3 (a large model's way). With
    chord steps after a Newton step within CHORD_AFTER (the default), the derivatives may come
    from an LU up to that far from the converged point: the same to 1e-3 σ and 1e-3 of the std.
    A trial's derivatives are solved only once the trial is taken, on its Newton's last LU."""
    import shm.engine.bordered as bordered
    import shm.engine.following as following
    import shm.engine.likelihood as likelihood

    model, base, modes, _ = beam
    (est,) = draws(model, modes, UY, LEVELS, 1, seed=21)
    dense = update(base, est)
    for module in (following, likelihood):
        monkeypatch.setattr(module, "DENSE_LIMIT", 10)  # the beam's 30 DOFs: sparse
    monkeypatch.setattr(bordered, "SOLVE_COLUMNS", columns)
    if chord is not None:
        monkeypatch.setattr(following, "CHORD_AFTER", chord)
    chords = []  # follows finished by chord steps on an earlier LU
    chord_newton = following._chord_newton
    monkeypatch.setattr(following, "_chord_newton",
                        lambda *a: chords.append(chord_newton(*a)) or chords[-1])
    entries = tuple((f, n) for f in ("stiffness", "damping") for n in model.family(f).names)
    twins = following.ParameterizedModel(model, entries).twins  # Cₙ = 1e-3·Kₙ: γ rides on α
    assert sorted(twins) == list(range(10, 20))
    assert all(t == k - 10 and c == pytest.approx(1e-3) for k, (t, c) in twins.items())
    sparse = update(base, est)
    assert dense.success and sparse.success, (dense.message, sparse.message)
    sd = np.sqrt(np.diag(dense.covariance()))
    exact = chord == 0.0
    assert np.all(np.abs(sparse.x - dense.x) <= (1e-5 if exact else 1e-3) * sd)
    assert np.all(np.abs(sparse.covariance() - dense.covariance())
                  <= (1e-5 if exact else 2e-3) * np.outer(sd, sd))
    assert sparse.chi2 == pytest.approx(dense.chi2, rel=1e-6)
    assert any(chords) != exact  # chord steps finished follows only where they may


@pytest.mark.parametrize("chunk", [None, 1], ids=["every mode at once", "mode by mode"])
def test_the_likelihoods_jacobian_is_the_derivative_of_its_residual(beam, monkeypatch, chunk):
    """At exact modes of the beam (scipy's eigensolver, at 10 uy DOFs, the coefficients
    x ≠ 0) the residual vanishes, so its Jacobian — the followed modes' exact derivatives — is
    the derivative of the residual: central differences agree to 1e-6 of each column's size,
    both where a follow's derivatives ride on its last Newton step (arriving from the baseline)
    and where they are solved for at the converged point (arriving from 1e-7 away). Both ways
    of filling Jᵀ: every mode at once, and mode by mode (a large model's)."""
    from shm.engine import likelihood
    from shm.engine.cmcm import Parameters
    from shm.engine.following import parameterized, start_modes
    from shm.engine.likelihood import Likelihood
    from shm.engine.measurement import Measurement

    if chunk:
        monkeypatch.setattr(likelihood, "CHUNK", chunk)
    model, _, _, alpha = beam
    gamma = {e: 0.02 for e in model.damping.names}
    exact = model_modes(model, 4, family="bending", alpha=alpha, gamma=gamma)
    est = stated_estimate(model.name, UY, exact.frequency_hz, exact.damping_ratio,
                          exact.on(UY), LEVELS)
    meas = Measurement.from_estimate(model, est)
    entries = Parameters.of(model, ("stiffness", "damping")).entries
    x = np.array([alpha[n] if f == "stiffness" else gamma[n] for f, n in entries])
    pm = parameterized(model, entries)
    h = 1e-5
    for start in (np.zeros_like(x), x + 1e-7):
        lik = Likelihood(pm, meas, meas.noise, start_modes(pm, meas, start))
        r, J = lik.evaluate(x)
        assert np.max(np.abs(r)) < 1e-3  # exact modes: no misfit
        fd = np.empty_like(J)
        for k in range(len(x)):
            e = np.zeros_like(x)
            e[k] = h
            fd[:, k] = (lik.evaluate(x + e, jacobian=False)[0]
                        - lik.evaluate(x - e, jacobian=False)[0]) / (2 * h)
        error = np.linalg.norm(J - fd, axis=0) / np.linalg.norm(fd, axis=0)
        assert np.max(error) < 1e-6, error


def test_a_models_parameterization_is_built_once_per_entries_and_dofs(beam, monkeypatch):
    """An estimate stream updates the same coefficients at the same DOFs: the parameterization
    (dense stacks, proportional twins, fill order) is built once and kept with the model; other
    DOFs or other entries get their own, at most PARAMETERIZED_CACHE are kept, none whose dense
    stack exceeds PARAMETERIZED_BYTES, and a pickled model (a diagnosis job's) leaves them
    behind. Updates through it give the same answer as one built afresh."""
    import pickle

    from shm.engine import following
    from shm.engine.cmcm import Parameters

    model = load_model("paper-beam")  # its own: the memo starts empty
    base = prepare(model, n_modes=10, family="bending")
    entries = Parameters.of(model, ("stiffness", "damping")).entries
    first = following.parameterized(model, entries)
    assert following.parameterized(model, entries) is first
    rows = np.arange(0, model.ndof, 3)
    other = following.parameterized(model, entries, rows)
    assert other is not first and following.parameterized(model, entries, rows) is other
    for k in range(following.PARAMETERIZED_CACHE + 1):
        following.parameterized(model, entries[:k + 1])
    assert 1 <= len(model.memo["parameterized"]) <= following.PARAMETERIZED_CACHE
    assert "memo" not in pickle.loads(pickle.dumps(model)).__dict__
    with monkeypatch.context() as patch:
        patch.setattr(following, "PARAMETERIZED_BYTES", first.stack.nbytes - 1)
        model.memo.clear()
        assert following.parameterized(model, entries) is not following.parameterized(
            model, entries)
    (est,) = draws(model, beam[2], UY, LEVELS, 1, seed=5)
    again = update(base, est)  # (its parameterization now kept)
    model.memo.clear()
    fresh = update(base, est)
    assert np.array_equal(again.x, fresh.x) and np.array_equal(again.cov, fresh.cov)


def test_a_warm_start_that_does_not_converge_soon_gives_way_to_the_cold_one(beam, monkeypatch):
    """A warm start lost in a flat valley used every evaluation before the cold start was tried
    (the 14,220-DOF frame: 40, 80–97 s, where a cold start takes 9–10). It is given up after
    WARM_EVALUATIONS: here 2, from a start 0.1 off on every coefficient; the cold start then
    gives the answer an update without a start gives."""
    from shm.engine import likelihood
    from shm.engine import update as updating

    model, base, modes, _ = beam
    (est,) = draws(model, modes, UY, LEVELS, 1, seed=5)
    cold = update(base, est)
    far = {lab: x + 0.1 for lab, x in zip(cold.labels, cold.x, strict=True)}
    spent = []

    def counted(*args, **kwargs):
        try:
            found = likelihood.refine(*args, **kwargs)
        except Exception as exc:
            spent.append(repr(exc))
            raise
        spent.append((found.evaluations, found.converged))
        return found

    monkeypatch.setattr(updating, "WARM_EVALUATIONS", 2)
    monkeypatch.setattr(updating, "refine", counted)
    warm = update(base, est, initial=far)
    assert spent[0] == (2, False), spent  # the warm start, given up
    assert len(spent) > 1 and warm.success, (spent, warm.message)
    # both stop within √(2·tol) ≈ 0.45σ of the minimum (from other starts: 0.19σ apart here)
    assert np.max(np.abs(warm.x - cold.x) / np.sqrt(np.diag(cold.cov))) < 0.45


def small_frame(storeys=8, divisions=8, n_groups=40):
    """A plane frame of 10 bays (by default 3,792 DOFs, 34 groups × (α, γ)), its truth (g7 down
    30 %), its baseline and the translations of three column lines."""
    doc = generate.plane_frame(10, storeys, divisions=divisions,
                               damping={"type": "element-proportional", "factor": 2e-4})
    members = list(dict.fromkeys(e.rsplit("_", 1)[0] for e in doc["elements"]))
    chunk = -(-len(members) // n_groups)
    groups = {f"g{k + 1}": [e for e in doc["elements"]
                            if e.rsplit("_", 1)[0] in members[k * chunk:(k + 1) * chunk]]
              for k in range(n_groups)}
    groups = {g: v for g, v in groups.items() if v}
    doc["parameters"] = {"stiffness": groups, "damping": groups, "mass": "none"}
    model = model_from_dict(doc)
    rng = np.random.default_rng(3)
    alpha = {g: float(rng.normal(0, 0.02)) for g in groups} | {"g7": -0.3}
    gamma = {g: float(abs(rng.normal(0, 0.5))) for g in groups}
    xs = sorted({v[0] for v in model.nodes.values()})
    lines = {xs[0], xs[len(xs) // 2], xs[-1]}
    dofs = [f"{n}.{d}" for n, v in model.nodes.items() if v[0] in lines and v[1] > 0
            for d in ("ux", "uy")]
    return model, alpha, gamma, prepare(model, n_modes=40), dofs


def test_a_warm_start_whose_first_step_leaves_the_trust_region_is_given_up_at_once(beam,
                                                                                    monkeypatch):
    """A warm start a trust region (0.5) away from the answer is given up after its first
    evaluation (the 14,220-DOF frame's warm starts, weak γ a σ ≈ 1–3 off, never converged in
    12 evaluations where a cold start takes 9); the cold start then gives the answer."""
    from shm.engine import likelihood
    from shm.engine import update as updating

    model, base, modes, _ = beam
    (est,) = draws(model, modes, UY, LEVELS, 1, seed=5)
    cold = update(base, est)
    spent = []

    def counted(*args, **kwargs):
        found = likelihood.refine(*args, **kwargs)
        spent.append((found.evaluations, found.converged, found.message))
        return found

    monkeypatch.setattr(updating, "refine", counted)
    far = {lab: x + (0.8 if lab.endswith("alpha") else 0.0)  # 0.9 away: the region is 0.5
           for lab, x in zip(cold.labels, cold.x, strict=True)}
    warm = update(base, est, initial=far)
    assert spent[0] == (1, False, "the warm start's first step leaves the trust region"), spent
    assert warm.success, warm.message
    assert np.max(np.abs(warm.x - cold.x) / np.sqrt(np.diag(cold.cov))) < 0.45


def test_a_warm_update_resumes_from_the_modes_the_last_one_followed(beam, monkeypatch):
    """Given the previous result, a warm update starts where that refinement's modes were
    followed and carries their derivatives: fewer Jacobians than a warm start from the values
    alone, the same answer, and its std within 6 % of the std from a Jacobian derived at that
    answer (a carried Jacobian's, 4.7 % at worst from either start on these draws); warm from
    the values alone, its modes start from CMCM's expanded shapes, without an eigen-solve.
    Modes that are no longer the measured ones (one mode fewer), or measured at other DOFs, are
    not resumed from: their modes are solved for."""
    from shm.engine import following, likelihood
    from shm.engine import update as updating
    from shm.engine.likelihood import refine
    from shm.engine.update import measured_with_noise

    events = []  # each refinement, and each start-up solve of the modes within one
    inside = []

    def counted(name, function):
        def call(*args, **kwargs):
            if name == "refine" or inside:  # (a cold update's choice of start is not counted)
                events.append(name)
            inside.append(name)
            try:
                return function(*args, **kwargs)
            finally:
                inside.pop()
        return call

    monkeypatch.setattr(likelihood, "start_modes", counted("start", likelihood.start_modes))
    monkeypatch.setattr(updating, "refine", counted("refine", likelihood.refine))
    model, base, modes, _ = beam
    estimates = draws(model, modes, UY, LEVELS, 8, seed=6)
    by_values = by_result = update(base, estimates[0])
    derived = {"values": 0, "result": 0}
    entries = tuple(("stiffness" if lab.endswith("alpha") else "damping", lab.split(".")[0])
                    for lab in by_result.labels)
    solved = []  # eigen-solves of the whole model (a start-up without shapes)
    monkeypatch.setattr(following, "complex_modes",
                        lambda *a, f=following.complex_modes, **k: solved.append(1) or f(*a, **k))
    from_values = []  # eigen-solves of each update warm from the values alone
    for est in estimates[1:]:
        solved.clear()
        a = update(base, est, initial=dict(zip(by_values.labels, by_values.x, strict=True)))
        from_values.append(len(solved))
        events.clear()
        b = update(base, est, initial=by_result)
        assert a.success and b.success, (a.message, b.message)
        assert events[:2] in (["refine"], ["refine", "refine"]), events  # resumed, no start-up
        sd = np.sqrt(np.diag(a.cov))
        assert np.max(np.abs(b.x - a.x) / sd) < 0.05
        at_answer = refine(model, *measured_with_noise(model, est, None), entries, b.x,
                           np.zeros((0, len(b.x))), np.zeros(0), max_evaluations=1)
        assert np.sqrt(np.diag(b.cov)) == pytest.approx(
            np.sqrt(np.diag(at_answer.covariance)), rel=0.06)
        derived["values"] += a.jacobians
        derived["result"] += b.jacobians
        by_values, by_result = a, b
    assert derived["result"] < derived["values"], derived
    # warm from the values, the modes start from CMCM's expanded shapes: no eigen-solve but
    # where the warm start failed and the cold one began at the baseline (here 1 of 7)
    assert sum(c == 0 for c in from_values) >= len(from_values) - 2, from_values
    fewer = dataclasses.replace(estimates[-1], modes=estimates[-1].modes[:3])
    events.clear()
    c = update(base, fewer, initial=by_result)
    assert events[:2] == ["refine", "start"] and c.success, (events, c.message)
    (other,) = draws(model, modes, UY[1:], LEVELS, 1, seed=7)  # other DOFs: solved afresh
    events.clear()
    d = update(base, other, initial=by_result)
    assert events[:2] == ["refine", "start"] and d.success, (events, d.message)


def test_a_frame_on_translations_converges_cold_from_its_baseline():
    """A 3,792-DOF plane frame, 34 groups × (α, γ), one estimate at the translations of three
    column lines with stated noise: CMCM's one-shot start is far off there (|x| up to 20), so the
    refinement starts from the baseline. The trust region that widens while the model follows
    its steps converges in 7 evaluations (Nielsen's damping update took 27; on the 14,220-DOF
    frame of bench_engine 10 against none in 40), the answer within its std of the truth."""
    model, alpha, gamma, base, dofs = small_frame()
    modes = model_modes(model, 4, alpha=alpha, gamma=gamma)
    (est,) = draws(model, modes, dofs, LEVELS, 1, seed=3)
    result = update(base, est)
    assert result.success, result.message
    assert result.evaluations <= 12, result.evaluations
    z = [(result.alpha[g] - alpha[g]) / result.std["alpha"][g] for g in alpha]
    assert np.max(np.abs(z)) < 4, z


def test_a_cold_update_refines_first_from_the_start_the_data_fit_better(monkeypatch):
    """A 666-DOF frame (3 storeys), 16 groups × (α, γ), 4 noisy modes at 72 translations:
    CMCM's one-shot answer misfits the data more than the baseline does (here 3×), so the
    refinement starts from the baseline — one refinement, converged within the noise — where
    refining from the CMCM answer (what was tried first) stops at the evaluation limit far from
    any fit (here χ² 2.3e7 after 100) — its many refused trials without a derivative solve: a
    large model's derivatives are solved only at the steps taken (37 of 100 evaluations here;
    51 before they waited)."""
    from shm.engine import following, likelihood
    from shm.engine import update as updating
    from shm.engine.cmcm import Parameters
    from shm.engine.likelihood import start_misfit
    from shm.engine.update import measured_with_noise

    model, alpha, gamma, base, dofs = small_frame(storeys=3, divisions=4, n_groups=20)
    modes = model_modes(model, 4, alpha=alpha, gamma=gamma)
    (est,) = draws(model, modes, dofs, LEVELS, 1, seed=3)
    cmcm = update(base, est, estimator="cmcm", expansion="serep")
    meas, noise = measured_with_noise(model, est, None)
    entries = Parameters.of(model, ("stiffness", "damping")).entries
    t_cmcm = start_misfit(model, meas, noise, entries, cmcm.x, cmcm.expanded_shapes)[0]
    t_base = start_misfit(model, meas, noise, entries, np.zeros(len(entries)))[0]
    assert t_base < t_cmcm, (t_base, t_cmcm)
    none = np.zeros((0, len(entries)))
    derived = []  # each mode's derivative solves: at the steps taken only, none at a refused one
    mode_derivatives = following._mode_derivatives
    monkeypatch.setattr(following, "_mode_derivatives",
                        lambda *a: derived.append(1) or mode_derivatives(*a))
    trials = []
    evaluate = likelihood.Likelihood.evaluate
    monkeypatch.setattr(likelihood.Likelihood, "evaluate", lambda self, x, *a, **k:
                        trials.append(float((out := evaluate(self, x, *a, **k))[0] @ out[0]))
                        or out)
    from_cmcm = likelihood.refine(model, meas, noise, entries, cmcm.x, none, np.zeros(0),
                                  cmcm.expanded_shapes)
    monkeypatch.setattr(likelihood.Likelihood, "evaluate", evaluate)
    refused = sum(b > a for a, b in zip(trials, trials[1:], strict=False))  # T rose: refused
    assert refused >= 10 and len(derived) == len(est.modes) * from_cmcm.jacobians, (
        refused, len(derived), from_cmcm.jacobians)
    starts = []
    monkeypatch.setattr(updating, "refine", lambda *a, **k: starts.append(a[4]) or
                        likelihood.refine(*a, **k))
    result = update(base, est)
    assert result.success, result.message
    assert len(starts) == 1 and not np.any(starts[0]), starts
    assert not from_cmcm.converged or from_cmcm.evaluations > 3 * result.evaluations
    assert from_cmcm.chi2 > 10 * result.chi2, (from_cmcm.chi2, result.chi2)
    z = [(result.alpha[g] - alpha[g]) / result.std["alpha"][g] for g in alpha]
    assert np.max(np.abs(z)) < 4, z


def test_a_mid_size_model_retries_a_failed_warm_start_without_the_iterated_expansion(
        monkeypatch):
    """Above RETRY_DYNAMIC_LIMIT DOFs a warm start that fails is retried cold with the quick
    (SEREP) CMCM answer and the baseline as starts, not the iterated expansion, whose dense
    joint solves took 35 s per update on this 666-DOF frame: the retry converges all the same."""
    from shm.engine import update as updating

    model, alpha, gamma, base, dofs = small_frame(storeys=3, divisions=4, n_groups=20)
    assert model.ndof > updating.RETRY_DYNAMIC_LIMIT
    modes = model_modes(model, 4, alpha=alpha, gamma=gamma)
    (est,) = draws(model, modes, dofs, LEVELS, 1, seed=4)
    cold = update(base, est)
    methods = []
    solve = updating.solve_cmcm
    monkeypatch.setattr(updating, "solve_cmcm",
                        lambda *a, **k: methods.append(a[5]) or solve(*a, **k))
    far = {lab: x + (0.8 if lab.endswith("alpha") else 0.0)
           for lab, x in zip(cold.labels, cold.x, strict=True)}
    warm = update(base, est, initial=far)
    assert methods == ["serep", "serep"], methods  # the warm try, then the cold retry
    assert warm.success and warm.expansion == "serep", warm.message
    assert np.max(np.abs(warm.x - cold.x) / np.sqrt(np.diag(cold.cov))) < 0.05


def test_the_prior_holds_what_the_data_leave_free_and_the_refinement_converges():
    """The same frame with only 2 modes: some γ are barely determined (std up to 6 from the data
    alone), and the pure likelihood crawls along their flat valley (87 and 47 evaluations for
    these two draws). The weak prior (τ: α 3, γ 5) holds them near the baseline: ≤ 12
    evaluations, the α within their std of the truth. Held are the coefficients whose std from
    the data alone — from an exact Jacobian at the answer, derived here — exceeds τ: the message
    counts them, and the prior tightens their std by more than 10 %."""
    from shm.engine.cmcm import Parameters
    from shm.engine.following import ParameterizedModel, start_modes
    from shm.engine.likelihood import PRIOR_STD, Likelihood, refine
    from shm.engine.update import measured_with_noise

    model, alpha, gamma, base, dofs = small_frame()
    modes = model_modes(model, 2, alpha=alpha, gamma=gamma)
    estimates = [draws(model, modes, dofs, LEVELS, 1, seed=seed)[0] for seed in (3, 4)]
    entries = Parameters.of(model, ("stiffness", "damping")).entries
    tau = np.array([PRIOR_STD[f] for f, _ in entries])
    for est in estimates:
        result = update(base, est)
        assert result.success, result.message
        assert result.evaluations <= 12, result.evaluations
        meas, noise = measured_with_noise(model, est, None)
        pm = ParameterizedModel(model, entries, meas.dof_index)
        _, J = Likelihood(pm, meas, noise, start_modes(pm, meas, result.x)).evaluate(result.x)
        alone = np.sqrt(np.diag(np.linalg.pinv(J.T @ J)))
        held = alone > tau
        assert held.any() and f"{held.sum()} held near the baseline" in result.message
        sd = np.sqrt(np.diag(result.cov))
        assert np.all(sd[held] < 0.9 * alone[held]), (sd[held], alone[held])
        z = [(result.alpha[g] - alpha[g]) / result.std["alpha"][g] for g in alpha]
        assert np.max(np.abs(z)) < 4, z
    # the pure likelihood from the same start: still crawling after 20 evaluations
    meas, noise = measured_with_noise(model, estimates[0], None)
    p = len(entries)
    crawl = refine(model, meas, noise, entries, np.zeros(p), np.zeros((0, p)), np.zeros(0),
                   max_evaluations=20, prior_std={})
    assert not crawl.converged, crawl.message


def test_no_degrees_of_freedom_to_round_off_leave_no_fit_to_test(monkeypatch):
    """One exact mode at the beam's 10 uy DOFs (noise assumed, so no prior): 22 measured
    quantities for 20 unknowns leave ν = 0 but for round-off (8e-13), which made χ² 0.0097 fail
    at p = 2e-12 — and the first converged refinement was followed by one from the baseline
    that crawled for 100 evaluations. Now ν is 0, there is nothing to test, the first converged
    refinement stands and the update says both."""
    from shm.engine import likelihood
    from shm.engine import update as updating
    from shm.engine.cmcm import Measurement
    from shm.engine.paper import beam as paper_beam
    from shm.engine.paper import beam_baseline

    model, _, truth = paper_beam()
    exact = model_modes(model, 1, family="bending", alpha=truth["alpha"], gamma=truth["gamma"])
    index = model.dof_indices(UY)
    meas = Measurement.of(exact.eigenvalues, exact.shapes[index], index)
    refined = []
    monkeypatch.setattr(updating, "refine", lambda *a, **k: refined.append(
        likelihood.refine(*a, **k)) or refined[-1])
    result = update(beam_baseline(), meas, weighting="none")
    assert result.success and result.chi2_dof == 0.0, result.message
    assert "no degrees of freedom are left" in result.message
    assert all(r.converged and r.evaluations < 100 for r in refined), [
        (r.evaluations, r.converged) for r in refined]


def test_a_cmcm_answer_without_stiffness_or_mass_is_named_as_a_problem(beam):
    """A CMCM answer taking an element's stiffness or mass to zero or below (α or β ≤ −1: the
    cross equations can fit it within their noise when an expansion amplifies that noise, as
    on a 10,428-DOF frame's 4 modes at its translations) is a problem naming the coefficients;
    damping coefficients γ have no such floor."""
    from shm.engine.cmcm import Parameters
    from shm.engine.cmcm_check import unphysical

    model, *_ = beam
    params = Parameters.of(model, ("stiffness", "damping"))
    x = np.zeros(len(params.labels))
    assert unphysical(params, x) == []
    x[params.labels.index("e3.gamma")] = -5.0
    assert unphysical(params, x) == []
    for e, v in (("e2", -1.0), ("e5", -4052.0), ("e7", -2.5), ("e9", -1.5)):
        x[params.labels.index(f"{e}.alpha")] = v
    (problem,) = unphysical(params, x)
    assert problem == ("the CMCM answer leaves the physical range (e2.alpha = -1, "
                       "e5.alpha = -4.05e+03, e7.alpha = -2.5 and 1 more: no stiffness or mass)")


def test_a_large_models_modes_start_from_the_baselines_and_are_kept_at_the_baseline(
        beam, monkeypatch):
    """Above DENSE_LIMIT a cold start seeks the model's modes first in the baseline's modes
    (Rayleigh–Ritz, then Newton): the same residual and Jacobian as from a whole-model
    eigen-solve (both scale-free: each shape's scale is a nuisance). At the baseline they are
    kept with the parameterization: the next start there returns them without a follow, as a
    copy (a refinement moving its modes leaves the kept ones as they were)."""
    from shm.engine import following, likelihood
    from shm.engine.cmcm import Parameters
    from shm.engine.likelihood import Likelihood
    from shm.engine.measurement import Measurement

    for module in (following, likelihood):
        monkeypatch.setattr(module, "DENSE_LIMIT", 10)  # the beam's 30 DOFs: sparse
    model, base, modes, _ = beam
    (est,) = draws(model, modes, UY, LEVELS, 1, seed=8)
    meas = Measurement.from_estimate(model, est)
    entries = Parameters.of(model, ("stiffness", "damping")).entries
    x = np.zeros(len(entries))
    ritz = []
    ritz_modes = following._ritz_modes
    monkeypatch.setattr(following, "_ritz_modes",
                        lambda *a: ritz.append(ritz_modes(*a)) or ritz[-1])
    fits = []
    for basis in (None, base.test_vectors):
        pm = following.ParameterizedModel(model, entries, meas.dof_index)
        fits.append(Likelihood(pm, meas, meas.noise,
                               following.start_modes(pm, meas, x, basis=basis)).evaluate(x))
    (r0, J0), (r1, J1) = fits
    assert len(ritz) == 1 and base.test_vectors.shape[1] == len(ritz[0])  # the basis's way
    assert np.max(np.abs(r1 - r0)) <= 1e-8 * np.max(np.abs(r0))
    assert np.max(np.abs(J1 - J0)) <= 1e-7 * np.max(np.abs(J0))

    calls = []
    monkeypatch.setattr(following, "follow", lambda *a, **k: calls.append(a))
    monkeypatch.setattr(following, "_ritz_modes", lambda *a: calls.append(a))
    kept = following.start_modes(pm, meas, x, basis=base.test_vectors)
    assert not calls  # no eigen-solve, no follow: the kept modes
    assert set(pm.at_baseline) == {"ritz", "followed"}
    stored = pm.at_baseline["followed"][1]
    assert kept is not stored and np.array_equal(kept.phi, stored.phi)
    assert kept.dphi is stored.dphi  # (never written in place: each follow makes its own)
    kept.phi[:] = 0.0
    kept.lam[:] = 0.0
    assert np.any(stored.phi) and np.all(stored.lam)
    monkeypatch.setattr(following, "_ritz_modes", ritz_modes)
    following.start_modes(pm, meas, x + 1e-3, basis=base.test_vectors)
    assert len(calls) == 1  # elsewhere than at the baseline: solved for and followed
