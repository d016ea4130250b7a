"""Property tests: corrections recovered on random structures, invariances, rank deficiency."""

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from shm.engine import generate
from shm.engine.cmcm import Measurement
from shm.engine.modal import model_modes
from shm.engine.model import model_from_dict
from shm.engine.update import update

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
