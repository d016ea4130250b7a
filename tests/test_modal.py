"""Complex modes, residuals, sparse solves, MAC and pairing."""

import numpy as np
import pytest

from shm.engine import generate
from shm.engine.modal import complex_modes, mac, model_modes, mpc, pair_modes
from shm.engine.model import load_model, model_from_dict
from shm.engine.paper import beam


def test_refined_beam_modes_meet_the_residual_target():
    _, true_modes, _ = beam()
    assert true_modes.residuals.max() <= 1e-10
    lam = true_modes.eigenvalues[:2]
    np.testing.assert_allclose(lam.real, [-19.95, -462.45], atol=0.006)
    np.testing.assert_allclose(lam.imag, [268.50, 1658.61], atol=0.006)
    assert true_modes.families[:2] == ("bending", "bending")
    assert mpc(true_modes.shapes[:, 1]) < 0.999  # truly complex


def test_all_beam_modes_are_refined_and_sorted():
    model, _, truth = beam()
    modes = model_modes(model, alpha=truth["alpha"], beta=truth["beta"], gamma=truth["gamma"])
    assert modes.residuals.max() <= 1e-10
    assert np.all(np.diff(np.abs(modes.eigenvalues)) >= 0)
    assert np.all(modes.eigenvalues.imag > 0)
    # normalized to the largest entry
    np.testing.assert_allclose(np.abs(modes.shapes).max(0), 1.0)


def test_proportional_damping_gives_real_shapes():
    chain = load_model("paper-4dof")
    modes = model_modes(chain)
    assert np.abs(modes.shapes.imag).max() < 1e-15
    np.testing.assert_allclose(modes.damping_ratio, 0.01 * np.abs(modes.eigenvalues) / 2,
                               rtol=1e-9)


def test_discrete_damper_makes_complex_modes():
    doc = generate.chain([1, 1, 1, 1, 1], [1e3] * 5, 0.5,
                         dampers={"d": {"nodes": ["m5"], "dof": "ux", "c": 8.0}})
    modes = model_modes(model_from_dict(doc))
    assert modes.residuals.max() <= 1e-10
    assert min(mpc(modes.shapes[:, k]) for k in range(len(modes))) < 0.99


def test_sparse_shift_invert_agrees_with_dense(monkeypatch):
    import shm.engine.modal

    monkeypatch.setattr(shm.engine.modal, "DENSE_LIMIT", 200)  # exercise the sparse path quickly
    doc = generate.plane_frame(2, 6, divisions=3,
                               damping={"type": "rayleigh", "mass_factor": 0.2,
                                        "stiffness_factor": 2e-4})
    doc["dampers"] = {"d": {"nodes": [next(iter(doc["nodes"]))], "dof": "ux", "c": 1.0}}
    first_free = [n for n in doc["nodes"] if n not in doc["supports"]][0]
    doc["dampers"]["d"]["nodes"] = [first_free]
    model = model_from_dict(doc)
    assert model.ndof > 200  # beyond the (patched) dense limit
    sparse = model_modes(model, 6)
    K, C, M = (x.toarray() for x in model.matrices())
    dense = complex_modes(K, C, M, model.dofs, 6)
    np.testing.assert_allclose(sparse.eigenvalues, dense.eigenvalues, rtol=1e-9)
    assert sparse.residuals.max() <= 1e-10
    assert np.diag(mac(sparse.shapes, dense.shapes)).min() > 1 - 1e-9


def test_mac_properties():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((8, 3)) + 1j * rng.standard_normal((8, 3))
    m = mac(a, a * (2 - 3j))
    np.testing.assert_allclose(np.diag(m), 1.0)
    assert np.all((m >= 0) & (m <= 1 + 1e-12))


def test_pairing_reports_missing_and_spurious_modes():
    model = load_model("paper-beam")
    modes = model_modes(model, 6, family="bending")
    dofs = [f"n{k}.uy" for k in range(1, 11)]
    shapes = modes.on(dofs)
    rng = np.random.default_rng(0)
    spurious = rng.standard_normal(10) + 1j * rng.standard_normal(10)
    # measured: modes 3, 1 (shuffled), a spurious one; mode 2 missing
    lam = np.array([modes.eigenvalues[2], modes.eigenvalues[0], 2 * np.pi * 500j - 30])
    measured = np.column_stack([shapes[:, 2], shapes[:, 0], spurious])
    p = pair_modes(lam, measured, modes, dofs, mac_min=0.9)
    assert list(p.measured) == [0, 1] and list(p.analytical) == [2, 0]
    assert p.unpaired_measured == (2,) and 1 in p.unpaired_analytical
    assert "MAC" in p.reasons[2]
    assert p.mac.min() > 0.999999


@pytest.mark.parametrize("n", [1, 3])
def test_model_modes_family_selection(n):
    modes = model_modes(load_model("paper-beam"), n, family="axial")
    assert len(modes) == n and set(modes.families) == {"axial"}
    assert modes.frequency_hz[0] == pytest.approx(1278.06, rel=1e-4)


def test_a_few_damped_modes_of_a_mid_size_model_are_the_state_spaces(monkeypatch):
    """Above STATE_SPACE_LIMIT DOFs a few damped modes come from the lowest real modes,
    projected and Newton-refined on the sparse matrices, instead of the dense 2n state space
    (cubic in n: a 666-DOF frame's 20 modes took 18 s that way): the same eigenvalues and
    shapes, here on a 207-DOF frame with non-proportional damping (a damper, and damping that
    differs element by element) given as dense matrices."""
    import shm.engine.modal as modal

    doc = generate.plane_frame(4, 3, divisions=3,
                               damping={"type": "element-proportional", "factor": 2e-4})
    free = [n for n in doc["nodes"] if n not in doc["supports"]]
    doc["dampers"] = {"d": {"nodes": [free[-1]], "dof": "ux", "c": 3e3}}
    model = model_from_dict(doc)
    assert model.ndof > modal.STATE_SPACE_LIMIT
    rng = np.random.default_rng(0)
    gamma = {n: rng.uniform(0, 2) for n in model.damping.names}
    K, C, M = model.dense_matrices(None, None, gamma)
    projected = modal.complex_modes(K, C, M, model.dofs, 8)
    assert min(mpc(projected.shapes[:, k]) for k in range(8)) < 0.99  # truly complex
    monkeypatch.setattr(modal, "STATE_SPACE_LIMIT", 10**9)
    dense = modal.complex_modes(K, C, M, model.dofs, 8)
    np.testing.assert_allclose(projected.eigenvalues, dense.eigenvalues, rtol=1e-10)
    assert np.all(np.diag(mac(projected.shapes, dense.shapes)) > 1 - 1e-10)
    assert projected.residuals.max() <= 1e-10
