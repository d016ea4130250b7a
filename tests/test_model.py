"""Model files: matrices, DOF names, damping types, and one clear error per mistake."""

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sl
import yaml

from shm.engine.model import load_model, model_from_dict
from shm.errors import ShmError

ROOT = Path(__file__).resolve().parents[1]

def frequencies(model, n=None):
    w2 = sl.eigh(model.K.toarray(), model.M.toarray(), eigvals_only=True)
    return np.sqrt(w2[:n]) / (2 * np.pi)


def test_paper_beam_has_the_papers_bending_frequencies():
    beam = load_model("paper-beam")
    assert beam.ndof == 30 and beam.dofs[0] == "n1.ux" and beam.dofs[-1] == "n10.rz"
    assert beam.stiffness.names == tuple(f"e{k}" for k in range(1, 11))
    f = frequencies(beam)
    bending = [41.25, 258.5, 724.0, 1419.7, 2350.6]  # NOTES.md
    for target in bending:
        assert np.min(np.abs(f - target)) / target < 2e-4
    assert np.abs(beam.C.toarray()).max() == 0  # undamped baseline
    c4 = beam.damping.submatrix(3).toarray()
    np.testing.assert_allclose(c4, 1e-3 * beam.stiffness.submatrix(3).toarray())


def test_paper_chain_matrices_are_eqs_30_to_32():
    chain = load_model("paper-4dof")
    K = np.array([[2, -1, 0, 0], [-1, 2, -1, 0], [0, -1, 2, -1], [0, 0, -1, 1.0]])
    np.testing.assert_allclose(chain.K.toarray(), K)
    np.testing.assert_allclose(chain.C.toarray(), 0.01 * K)
    np.testing.assert_allclose(chain.M.toarray(), np.diag([5, 10, 10, 5.0]))
    assert chain.mass.names == ("m1", "m2", "m3", "m4")
    np.testing.assert_allclose(chain.mass.sizes(), [5, 10, 10, 5])


def portal(angle=0.0, **extra):
    c, s = np.cos(angle), np.sin(angle)
    pts = {"a": (0, 0), "b": (0, 3), "c": (4, 3), "d": (4, 0)}
    nodes = {k: [float(c * x - s * y), float(s * x + c * y)] for k, (x, y) in pts.items()}
    data = {
        "name": "portal", "nodes": nodes,
        "materials": {"steel": {"E": 2.1e11, "density": 7850}},
        "sections": {"col": {"A": 5e-3, "I": 8e-5}},
        "elements": {"c1": {"type": "frame2d", "nodes": ["a", "b"], "material": "steel",
                            "section": "col"},
                     "bm": {"type": "frame2d", "nodes": ["b", "c"], "material": "steel",
                            "section": "col"},
                     "c2": {"type": "frame2d", "nodes": ["c", "d"], "material": "steel",
                            "section": "col"},
                     "br": {"type": "truss2d", "nodes": ["a", "c"], "material": "steel",
                            "section": "col"}},
        "supports": {"a": "fixed", "d": "pinned"},
    }
    data.update(extra)
    return data


def test_frame_and_truss_frequencies_do_not_depend_on_orientation():
    f0 = frequencies(model_from_dict(portal(0.0)))
    f1 = frequencies(model_from_dict(portal(0.7)))
    np.testing.assert_allclose(f0, f1, rtol=1e-9)
    m = model_from_dict(portal())
    assert "d.rz" in m.dofs and "d.ux" not in m.dofs and "a.ux" not in m.dofs


def test_rigid_body_translation_of_a_free_frame_has_zero_strain_energy():
    data = portal(0.3)
    data.pop("supports")
    m = model_from_dict(data)
    ux = np.array([1.0 if d.endswith(".ux") else 0.0 for d in m.dofs])
    assert np.abs(m.K @ ux).max() < 1e-6 * abs(m.K).max()
    # consistent mass: total translational mass = Σ ρAL
    lengths = [3, 4, 3, 5]
    assert ux @ (m.M @ ux) == pytest.approx(7850 * 5e-3 * sum(lengths))


def test_lumped_masses_dampers_and_rayleigh():
    m = model_from_dict(portal(masses={"b": 100.0, "c": {"ux": 50.0, "rz": 2.0}},
                               dampers={"d1": {"nodes": ["b"], "dof": "ux", "c": 300.0}},
                               damping={"type": "rayleigh", "mass_factor": 0.1,
                                        "stiffness_factor": 1e-4}))
    assert "b" in m.mass.names and "d1" in m.damping.names
    i = m.dof_indices(["b.ux", "c.rz"])
    base = model_from_dict(portal())
    dm = (m.M - base.M).toarray()
    assert dm[i[0], i[0]] == pytest.approx(100.0) and dm[i[1], i[1]] == pytest.approx(2.0)
    expected_c = 0.1 * base.M.toarray() + 1e-4 * base.K.toarray()
    expected_c[i[0], i[0]] += 300.0
    np.testing.assert_allclose(m.C.toarray(), expected_c, atol=1e-9)


def test_parameter_groups():
    m = model_from_dict(portal(parameters={"stiffness": {"columns": ["c1", "c2"], "beam": ["bm"]},
                                           "mass": "none"}))
    assert m.stiffness.names == ("columns", "beam") and m.mass.names == ()
    k_cols = m.stiffness.submatrix(0).toarray()
    assert np.abs(k_cols).max() > 0
    K, _, _ = m.matrices(alpha={"columns": -0.1})
    np.testing.assert_allclose((K - m.K).toarray(), -0.1 * k_cols)


@pytest.mark.parametrize("mutate, field, words", [
    (lambda d: d["elements"]["c1"].update(nodes=["a", "zz"]), "elements.c1.nodes[1]", "zz"),
    (lambda d: d["elements"]["c1"].update(type="beam3d"), "elements.c1.type", "beam3d"),
    (lambda d: d["materials"]["steel"].pop("E"), "materials.steel.E", "missing"),
    (lambda d: d["materials"]["steel"].update(E=-1), "materials.steel.E", "> 0"),
    (lambda d: d["sections"]["col"].update(A="wide"), "sections.col.A", "number"),
    (lambda d: d["supports"].update(b=["uz"]), "supports.b", "uz"),
    (lambda d: d["nodes"].update(b=[1.0]), "nodes.b", "[x, y]"),
    (lambda d: d["elements"]["bm"].update(nodes=["b", "b"]), "elements.bm.nodes", "itself"),
    (lambda d: d.update(parameters={"stiffness": {"g": ["nope"]}}), "parameters.stiffness.g",
     "nope"),
    (lambda d: d.update(damping={"type": "magic"}), "damping.type", "magic"),
])
def test_bad_model_files_get_one_error_naming_file_and_field(tmp_path, mutate, field, words):
    data = portal()
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ShmError) as err:
        load_model(path)
    text = str(err.value)
    assert str(path) in text and field in text and words in text
    assert "\n" not in text


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ShmError, match="no such file"):
        load_model("not-a-model")
    p = tmp_path / "broken.yaml"
    p.write_text("nodes: [1, 2\n")
    with pytest.raises(ShmError, match="not valid YAML"):
        load_model(p)


def test_unknown_dof_names_are_reported():
    beam = load_model("paper-beam")
    with pytest.raises(ShmError, match="n11.uy"):
        beam.dof_indices(["n1.uy", "n11.uy"])


@pytest.mark.parametrize("mutate, field, words", [
    (lambda d: d.update(suports=d.pop("supports")), "suports", "did you mean 'supports'?"),
    (lambda d: d["materials"]["steel"].update(densty=1.0), "materials.steel.densty",
     "did you mean 'density'?"),
    (lambda d: d["sections"]["col"].update(Iy=1.0), "sections.col.Iy", "known: A, I"),
    (lambda d: d["elements"]["c1"].update(k=1.0), "elements.c1.k", "unknown field"),
    (lambda d: d["elements"]["c1"].update(mass="lumpd"), "elements.c1.mass", "'lumpd'"),
    (lambda d: d.update(damping={"type": "rayleigh", "factor": 1e-3}), "damping.factor",
     "unknown field"),
    (lambda d: d.update(dampers={"d1": {"nodes": ["b"], "dof": "ux", "cc": 1.0}}),
     "dampers.d1.cc", "did you mean 'c'?"),
    (lambda d: d.update(parameters={"stifness": "each"}), "parameters.stifness",
     "did you mean 'stiffness'?"),
    (lambda d: d["elements"]["c1"].update(material="stel"), "elements.c1.material",
     "did you mean 'steel'?"),
])
def test_unknown_keys_are_refused_with_the_closest_known_one(mutate, field, words):
    data = portal()
    mutate(data)
    with pytest.raises(ShmError) as err:
        model_from_dict(data, "m.yaml")
    assert str(err.value).startswith(f"m.yaml: {field}: ") and words in str(err.value)


def test_a_duplicate_key_is_refused_with_its_path_and_lines(tmp_path):
    text = yaml.safe_dump(portal(), sort_keys=False).replace(
        "    type: truss2d\n", "    type: truss2d\n    type: frame2d\n")
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    line = [k for k, t in enumerate(text.splitlines(), 1) if t == "    type: frame2d"][-1]
    with pytest.raises(ShmError) as err:
        load_model(path)
    assert str(err.value) == (f"{path}: elements.br.type: duplicate key at line {line} "
                              f"(first at line {line - 1})")


def test_an_exponent_without_a_dot_is_a_number_in_models_and_configs(tmp_path):
    """YAML 1.1 reads 1e-3 as a string; both loaders read it as the number it means."""
    from shm.monitor.config import load_config

    text = (ROOT / "shm" / "models" / "paper-beam.yaml").read_text()
    path = tmp_path / "beam.yaml"
    path.write_text(text.replace("factor: 1.0e-3", "factor: 1e-3").replace("E: 2.05e11",
                                                                           "E: 205e9"))
    np.testing.assert_allclose(load_model(path).C.toarray(),
                               load_model("paper-beam").C.toarray())
    np.testing.assert_allclose(frequencies(load_model(path), 4),
                               frequencies(load_model("paper-beam"), 4))
    cfg = tmp_path / "monitor.yaml"
    cfg.write_text("structures: {b: {model: paper-beam}}\nadvisories: {significance: 1e-3}\n")
    assert load_config(cfg).structures["b"].advisories.significance == 1e-3


@pytest.mark.parametrize("path", sorted((ROOT / "config").glob("*.yaml"))
                         + sorted((ROOT / "deploy").glob("monitor*.yaml")), ids=str)
def test_every_shipped_model_and_config_still_loads(path):
    from shm.monitor.config import load_config

    if path.name.startswith("monitor"):
        assert load_config(path, check_files=False).structures
    else:
        assert load_model(path).ndof > 0


@pytest.mark.parametrize("name", ["paper-beam", "paper-4dof"])
def test_every_builtin_model_still_loads(name):
    assert load_model(name).ndof > 0
