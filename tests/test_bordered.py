"""A large model's bordered eigenproblem on one sparsity pattern (shm.engine.bordered): its
values, derivative terms and solves against the model's own sparse matrices, built directly."""

import numpy as np
import pytest
import scipy.sparse as sp

from shm.engine.bordered import BorderedPattern
from shm.engine.model import load_model


@pytest.fixture(scope="module")
def beam_pattern():
    model = load_model("paper-beam")
    entries = tuple((f, n) for f in ("stiffness", "damping", "mass")
                    for n in model.family(f).names)
    power = np.array([{"stiffness": 0, "damping": 1, "mass": 2}[f] for f, _ in entries])
    solved = np.arange(0, len(entries), 2)  # every other entry, of each family
    return model, entries, BorderedPattern(model, entries, solved, power), solved, power


def _mode(model, seed=0):
    rng = np.random.default_rng(seed)
    phi = rng.standard_normal(model.ndof) + 1j * rng.standard_normal(model.ndof)
    phi[3] = 0.0  # a nodal DOF: the border's zeros are not stored
    return -0.3 + 40j, phi


def test_the_patterns_values_are_the_models_matrices_at_any_coefficients(beam_pattern):
    model, entries, pattern, _, _ = beam_pattern
    x = np.random.default_rng(1).uniform(-0.5, 0.5, len(entries))
    values = dict(stiffness={}, damping={}, mass={})
    for (f, n), v in zip(entries, x, strict=True):
        values[f][n] = v
    expected = model.matrices(values["stiffness"], values["mass"], values["damping"])
    for got, want in zip(pattern.values(x), expected, strict=True):
        placed = sp.csc_array((got, pattern.rows, pattern.indptr), shape=want.shape)
        permuted = sp.csc_array(want)[pattern.perm][:, pattern.perm]
        assert abs(placed - permuted).max() <= 1e-12 * abs(want).max()
    _, phi = _mode(model)
    K = expected[0]
    assert np.allclose(pattern.times(pattern.values(x)[0], phi), K @ phi, rtol=0, atol=1e-9 *
                       np.abs(K @ phi).max())


def test_the_derivative_terms_and_the_bordered_solves_match_a_dense_build(beam_pattern):
    model, entries, pattern, solved, power = beam_pattern
    lam, phi = _mode(model)
    v = phi.conj() / np.sum(np.abs(phi) ** 2)
    K, C, M = (a.toarray() for a in model.matrices())
    Kv, Cv, Mv = pattern.values(np.zeros(len(entries)))
    n = model.ndof
    lu = pattern.factor(Kv + lam * Cv + lam**2 * Mv, (C + 2 * lam * M) @ phi, v)
    B = np.zeros((n + 1, n + 1), complex)
    B[:n, :n] = K + lam * C + lam**2 * M
    B[:n, n], B[n, :n] = (C + 2 * lam * M) @ phi, v
    b = np.arange(n + 1) + 1j
    assert np.allclose(lu.solve(b), np.linalg.solve(B, b), rtol=1e-10, atol=0)

    terms = pattern.derivative_terms(phi, lam)  # (n + 1, solved) in B's order, sparse
    assert terms.shape == (n + 1, len(solved)) and terms.nnz < 0.5 * (n + 1) * len(solved)
    want = np.zeros((n + 1, len(solved)), complex)
    for s, k in enumerate(solved):
        f, name = entries[k]
        X = model.family(f).submatrix(model.family(f).names.index(name)).toarray()
        want[:n, s] = -(lam ** power[k]) * (X @ phi)
    in_dof_order = terms.toarray()[np.argsort(pattern.order)]
    assert np.allclose(in_dof_order, want, rtol=0, atol=1e-12 * np.abs(want).max())
    rows = np.array([0, 5, 17, n])  # three DOFs and the border
    for rhs in (terms, terms.toarray(order="F")):  # sparse as the follow gives them, or dense
        assert np.allclose(lu.solve_ordered(rhs, rows), np.linalg.solve(B, want)[rows],
                           rtol=1e-10, atol=1e-14)
