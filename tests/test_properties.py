"""Property tests: corrections recovered on random structures, invariances, rank deficiency,
and refinements that neither end worse than their start nor swap modes."""

import numpy as np
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from shm.engine import generate
from shm.engine.cmcm import Measurement, Parameters, constraint_rows
from shm.engine.cmcm_check import unphysical
from shm.engine.likelihood import refine, start_misfit
from shm.engine.modal import mac, model_modes
from shm.engine.model import model_from_dict
from shm.engine.update import measured_with_noise, update

SETTINGS = settings(max_examples=25, deadline=None)


@st.composite
def chains(draw):
    n = draw(st.integers(3, 7))
    masses = draw(st.lists(st.floats(1.0, 20.0), min_size=n, max_size=n))
    k = draw(st.lists(st.floats(0.5, 5.0), min_size=n, max_size=n))
    c = draw(st.lists(st.floats(0.005, 0.05), min_size=n, max_size=n))
    model = model_from_dict(generate.chain(masses, k, c))
    coef = st.floats(-0.3, 0.3)
    alpha = {e: draw(coef) for e in model.stiffness.names}
    gamma = {e: draw(coef) for e in model.damping.names}
    beta = {m: draw(coef) for m in model.mass.names}
    return model, alpha, beta, gamma


@st.composite
def frames(draw):
    spans = draw(st.lists(st.floats(4.0, 12.0), min_size=1, max_size=3))
    doc = generate.girder(spans, elements_per_span=draw(st.integers(2, 4)),
                          damping={"type": "element-proportional", "factor": 1e-4})
    model = model_from_dict(doc)
    alpha = {e: draw(st.floats(-0.3, 0.2)) for e in model.stiffness.names}
    gamma = {e: draw(st.floats(-0.5, 3.0)) for e in model.damping.names}
    return model, alpha, gamma


def measured(model, n, **truth):
    modes = model_modes(model, n, **truth)
    return Measurement.of(modes.eigenvalues, modes.shapes, np.arange(model.ndof))


def uniform_chain(n: int = 7):
    """A uniform chain, every coefficient 0: its shapes have exact zeros (nodal points)."""
    model = model_from_dict(generate.chain([1.0] * n, [1.0] * n, [0.015625] * n))
    zero = {e: 0.0 for e in model.stiffness.names}
    return model, zero, {m: 0.0 for m in model.mass.names}, zero


@SETTINGS
@given(chains())
@example(uniform_chain())  # with purely relative assumed shape noise: "19 of 20 determined"
def test_random_chain_all_of_mass_damping_stiffness_recovered(case):
    model, alpha, beta, gamma = case
    sizes = dict(zip(model.mass.names, model.mass.sizes(), strict=True))
    total = sum(beta[m] * sizes[m] for m in beta)
    result = update(model, measured(model, 2, alpha=alpha, beta=beta, gamma=gamma),
                    families=("stiffness", "damping", "mass"), total_mass_change=total,
                    weighting="none")
    assert result.success, result.message
    for sym, truth in (("alpha", alpha), ("beta", beta), ("gamma", gamma)):
        for key, value in truth.items():
            assert abs(getattr(result, sym)[key] - value) < 1e-7, (sym, key)


@SETTINGS
@given(frames())
def test_random_girder_stiffness_and_damping_recovered(case):
    model, alpha, gamma = case
    result = update(model, measured(model, 3, alpha=alpha, gamma=gamma))
    assert result.success, result.message
    got = np.array([result.alpha[e] for e in alpha] + [result.gamma[e] for e in gamma])
    want = np.array(list(alpha.values()) + list(gamma.values()))
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert max(abs(f.frequency_error) for f in result.fit) < 1e-9


@SETTINGS
@given(chains(), st.lists(st.complex_numbers(min_magnitude=1e-3, max_magnitude=1e3,
                                              allow_nan=False, allow_infinity=False),
                          min_size=2, max_size=2))
def test_result_invariant_to_complex_scaling_of_measured_shapes(case, factors):
    model, alpha, beta, gamma = case
    modes = model_modes(model, 2, alpha=alpha, gamma=gamma)
    index = np.arange(model.ndof)
    plain = update(model, Measurement.of(modes.eigenvalues, modes.shapes, index))
    scaled = update(model, Measurement.of(modes.eigenvalues, modes.shapes * np.array(factors),
                                          index))
    np.testing.assert_allclose(scaled.x, plain.x, atol=1e-8)  # both at round-off of truth


@SETTINGS
@given(chains())
def test_complete_updating_without_a_constraint_is_reported_rank_deficient(case):
    model, alpha, beta, gamma = case
    result = update(model, measured(model, 2, alpha=alpha, beta=beta, gamma=gamma),
                    families=("stiffness", "damping", "mass"), weighting="none")
    # (aK', aC', aM') has the same modes: one direction — all coefficients+1 scaled — is free
    assert not result.success and "rank deficient" in result.message
    assert len(result.solve.null_directions) == 1
    direction = result.solve.null_directions[0]
    one_plus_x = np.concatenate([np.ones(len(direction))]) + np.array(
        [{"alpha": alpha, "beta": beta, "gamma": gamma}[lab.split(".")[1]][lab.split(".")[0]]
         for lab in result.labels])
    cos = abs(direction @ one_plus_x) / np.linalg.norm(one_plus_x)
    assert cos > 1 - 1e-6


def test_tikhonov_regularization_makes_a_rank_deficient_update_unique_and_small():
    from shm.engine.paper import beam, beam_baseline

    model, modes, truth = beam()
    # one complete mode, all three families, no constraint: many free directions
    meas = Measurement.of(modes.eigenvalues[:1], modes.shapes[:, :1], np.arange(model.ndof))
    plain = update(beam_baseline(), meas, families=("stiffness", "damping", "mass"))
    reg = update(beam_baseline(), meas, families=("stiffness", "damping", "mass"),
                 regularization=1e-3)
    assert not plain.success and len(plain.solve.null_directions) > 0
    assert np.linalg.norm(reg.x) <= np.linalg.norm(plain.x) + 1e-12
    # the regularized answer still satisfies the data almost as well
    assert reg.solve.relative_residual < 1e-2


@st.composite
def noisy_incomplete(draw):
    """A random chain, 2 of its modes measured on a random subset of its DOFs with complex
    shape noise of 0.5–5 % and frequency and damping noise; no noise stated (assumed levels,
    so no prior: the refinement's objective is the data's misfit itself)."""
    model, alpha, beta, gamma = draw(chains())
    n = model.ndof
    dofs = sorted(draw(st.sets(st.integers(0, n - 1), min_size=max(2, n - 2),
                               max_size=max(2, n - 1))))
    level = draw(st.floats(0.005, 0.05))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    modes = model_modes(model, 2, alpha=alpha, gamma=gamma)
    lam = modes.eigenvalues * (1 + 0.002 * rng.standard_normal(2))
    shapes = modes.shapes[dofs] * (1 + level * (rng.standard_normal((len(dofs), 2))
                                                + 1j * rng.standard_normal((len(dofs), 2))))
    return model, Measurement.of(lam, shapes, np.array(dofs))


def pairing(phi: np.ndarray, shapes: np.ndarray) -> np.ndarray:
    """For each measured mode, the followed mode that pairs best with it (MAC at the measured
    DOFs)."""
    return np.argmax(mac(phi, shapes), axis=0)


@settings(max_examples=40, deadline=None)
@given(noisy_incomplete())
def test_a_refinement_never_ends_worse_than_its_start_nor_with_a_swapped_mode(case):
    model, meas = case
    r = update(model, meas)
    event(f"update {'succeeded' if r.success else 'failed'}, estimator {r.estimator}")
    m, noise = measured_with_noise(model, meas, None)
    params = Parameters.of(model, ("stiffness", "damping"))
    A, b = constraint_rows(model, params, None, None)
    starts = [(np.zeros_like(r.x), None)]
    if not unphysical(params, r.start):
        starts.insert(0, (r.start, r.expanded_shapes))
        try:
            cmcm = start_misfit(model, m, noise, params.entries, r.start, r.expanded_shapes)[0]
        except np.linalg.LinAlgError:  # (its modes cannot be followed there: no start)
            cmcm = np.inf
        if r.estimator == "ml":  # the update is never worse than its CMCM answer
            assert r.chi2 <= cmcm * (1 + 1e-9) + 1e-12, (r.chi2, cmcm, r.message)
    for x0, shapes in starts:  # each refinement from each start: no worse, no swap
        try:
            t0, _, modes = start_misfit(model, m, noise, params.entries, x0, shapes)
            ref = refine(model, m, noise, params.entries, x0, A, b, shapes, prior_std={})
        except np.linalg.LinAlgError:
            event("a start could not be refined")
            continue
        event("converged" if ref.converged else "stopped at the evaluation limit")
        if ref.swaps_refused:
            event("trial steps refused for swapping a mode")
        assert ref.chi2 <= t0 * (1 + 1e-9) + 1e-12
        # every measured mode its own followed mode paired best with at the start still is
        # (a start that paired two measured modes with one followed mode may be put right)
        rows, own = meas.dof_index, np.arange(meas.n)
        paired = pairing(modes.phi[rows], meas.shapes) == own
        if not paired.all():
            event("a start paired a measured mode with another followed mode")
        assert np.all(pairing(ref.shapes[rows], meas.shapes)[paired] == own[paired])
