"""The candidate library: every effect's basis term, units, exactness of the releases."""

from pathlib import Path

import numpy as np
import pytest

from shm.diagnosis import physics
from shm.engine import elements as el
from shm.engine.modal import model_modes
from shm.engine.model import load_model
from shm.simulate import scenarios

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def beam():
    return load_model("paper-beam")


@pytest.fixture(scope="module")
def frame():
    return scenarios.structure("portal-frame").model


def by_name(model, name):
    return next(c for c in physics.library(model) if c.name == name)


def test_library_has_every_effect_with_units(beam, frame):
    seen = {}
    for model in (beam, frame, load_model("paper-4dof")):
        for c in physics.library(model):
            seen.setdefault(c.effect, set()).add(c.units)
    assert set(seen) == set(physics.EFFECTS) - {"temperature-stiffness"}
    assert seen["support-spring"] >= {"N/m", "N·m/rad"}
    assert seen["lumped-mass"] == {"kg"} and seen["rotary-inertia"] == {"kg·m²"}
    assert seen["axial-force"] == {"N"} and seen["mass-proportional-damping"] == {"1/s"}
    assert "N·s/m" in seen["damper"]


def test_places(beam, frame):
    names = {c.name for c in physics.library(beam)}
    assert {"support-spring:n0.rz", "support-spring:n0.uy", "joint-spring:n5.rz@e6",
            "lumped-mass:n10", "rotary-inertia:n10", "damper:n7.uy",
            "axial-force:e1..e10", "mass-proportional-damping:structure"} <= names
    # two elements meet at a beam node: one hinge there, not two
    assert sum(c.effect == "joint-spring" and c.location == "n5" for c in
               physics.library(beam)) == 1
    assert physics.members(frame) == {"cl1..cl4": ("cl1", "cl2", "cl3", "cl4"),
                                      "cr1..cr4": ("cr1", "cr2", "cr3", "cr4"),
                                      "b1..b4": ("b1", "b2", "b3", "b4")}
    chain = load_model("paper-4dof")
    assert not physics.support_springs(chain)  # no support: its ground spring is e1's α
    pairs = {c.name for c in physics.dampers(chain) if c.to}
    assert pairs == {"damper:m1.ux~m3", "damper:m1.ux~m4", "damper:m2.ux~m4"}


def test_element_rows_match_every_element(frame):
    for family in ("stiffness", "damping", "mass"):
        rows = physics.element_rows(frame, family)
        assert set(rows) == set(frame.elements)


def _schur(K, r):
    """K with DOF r condensed out (static condensation)."""
    keep = [k for k in range(K.shape[0]) if k != r]
    return K[np.ix_(keep, keep)] - np.outer(K[keep, r], K[r, keep]) / K[r, r]


@pytest.mark.parametrize("name", ["support-spring:n0.rz", "support-spring:n0.uy",
                                  "joint-spring:n5.rz@e6"])
def test_condensed_release_is_the_exact_static_condensation(beam, name):
    """K − θ·vvᵀ with θ = 1/(k_rr + k) equals the explicit model condensed on its new DOF."""
    c = by_name(beam, name)
    alpha = {f"e{k}": 0.01 * k for k in range(1, 11)}
    k = 3e6 if c.dof == "rz" else 2e9
    block, k_rr = physics.condensed_block(beam, c.release, alpha)
    theta = 1 / (k_rr + k)
    K0 = beam.matrices(alpha)[0].toarray()
    condensed = K0 + theta * block.coo(np.ones(1), beam.ndof).toarray()
    explicit = physics.augment(physics.restrict(beam, ("stiffness",)),
                               [physics.Applied(c, "dk", k)])
    K1 = explicit.matrices(alpha)[0].toarray()
    assert explicit.dofs[:beam.ndof] == beam.dofs  # measured indices unchanged
    np.testing.assert_allclose(_schur(K1, beam.ndof), condensed, rtol=1e-9,
                               atol=1e-9 * abs(K0).max())


def test_stiff_release_tends_to_the_rigid_model(beam):
    c = by_name(beam, "support-spring:n0.rz")
    rigid = model_modes(beam, 3, family="bending").frequency_hz
    soft = physics.augment(beam, [physics.Applied(c, "dk", 2e6)])
    stiff = physics.augment(beam, [physics.Applied(c, "dk", 2e12)])
    f_soft = model_modes(soft, 3, family="bending").frequency_hz
    f_stiff = model_modes(stiff, 3, family="bending").frequency_hz
    assert np.all(f_soft < 0.99 * rigid)
    np.testing.assert_allclose(f_stiff, rigid, rtol=1e-5)
    # the released DOF carries e1's mass and damping, and the spring is the parameter
    assert stiff.mass.baseline().toarray()[-1, -1] > 0
    assert stiff.stiffness.names[-1] == "dk"


def test_linear_terms(beam):
    pos = beam.dof_position
    mass = by_name(beam, "lumped-mass:n6").blocks[0]
    assert [beam.dofs[d] for d in mass.dofs[0]] == ["n6.ux", "n6.uy"]
    np.testing.assert_array_equal(mass.mats[0], np.eye(2))
    assert by_name(beam, "rotary-inertia:n10").blocks[0].dofs[0].tolist() == [pos["n10.rz"]]
    kg = by_name(beam, "axial-force:e1..e10").blocks[0]
    xy1 = np.array([beam.nodes[f"n{k}"] for k in range(10)])
    xy2 = np.array([beam.nodes[f"n{k}"] for k in range(1, 11)])
    np.testing.assert_allclose(kg.mats, el.frame2d_geometric_stiffness(xy1, xy2, np.ones(10)))
    C = physics.with_fixed(beam, "damping",
                           by_name(beam, "mass-proportional-damping:structure").blocks, 2.0).C
    np.testing.assert_allclose(C.toarray(), 2.0 * beam.M.toarray())


def test_axial_force_sign(beam):
    c = by_name(beam, "axial-force:e1..e10")
    f0 = model_modes(beam, 2, family="bending").frequency_hz
    up = model_modes(physics.with_fixed(beam, "stiffness", c.blocks, 2e4), 2,
                     family="bending").frequency_hz
    down = model_modes(physics.with_fixed(beam, "stiffness", c.blocks, -2e4), 2,
                       family="bending").frequency_hz
    assert np.all(up > f0) and np.all(down < f0)  # tension positive stiffens


def test_damper_makes_modes_complex():
    chain = load_model("paper-4dof")
    c = by_name(chain, "damper:m1.ux~m3")
    np.testing.assert_array_equal(c.blocks[0].mats[0], [[1, -1], [-1, 1]])
    damped = model_modes(physics.with_fixed(chain, "damping", c.blocks, 0.05), 4)
    assert np.abs(damped.shapes.imag).max() > 1e-4  # non-proportional


def test_plausible():
    c = physics.Candidate("lumped-mass", "n1", None, "mass", "kg")
    assert physics.plausible(c, 0.5)[0] and not physics.plausible(c, -0.1)[0]
    a = physics.Candidate("axial-force", "e1", None, "stiffness", "N")
    assert physics.plausible(a, -1e4)[0] and not physics.plausible(a, np.nan)[0]


def test_shipped_yaml_matches_the_generators():
    for name, doc in (("portal-frame", scenarios.portal_frame_document()),
                      ("girder-3span", scenarios.girder_document())):
        shipped = load_model(ROOT / "config" / f"{name}.yaml")
        built = scenarios.structure(name).model
        assert shipped.dofs == built.dofs and set(shipped.elements) == set(doc["elements"])
        np.testing.assert_allclose(shipped.K.toarray(), built.K.toarray())
