"""The engine's command line: update, modes, paper, and one-line errors with status 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from shm.cli import main
from shm.engine.paper import beam
from shm.estimates import make_estimate, write_estimate


@pytest.fixture
def beam_estimate(tmp_path):
    model, modes, truth = beam()
    dofs = [f"n{k}.uy" for k in range(1, 11)]
    est = make_estimate("paper-beam", dofs, modes.eigenvalues[:2], modes.on(dofs)[:, :2],
                        sequence=1)
    path = tmp_path / "est.json"
    write_estimate(est, path)
    full = make_estimate("paper-beam", model.dofs, modes.eigenvalues[:2],
                         modes.shapes[:, :2], sequence=2)
    full_path = tmp_path / "full.json"
    write_estimate(full, full_path)
    return path, full_path, truth


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_update_json_recovers_table1(capsys, beam_estimate):
    _, full, truth = beam_estimate
    code, out, _ = run(capsys, "update", "--model", "paper-beam", "--modes", str(full),
                       "--update", "stiffness,damping,mass", "--fix", "e1.alpha=0",
                       "--test-modes", "10", "--family", "bending", "--weighting", "none",
                       "--json")
    assert code == 0
    doc = json.loads(out)
    assert set(doc) >= {"alpha", "beta", "gamma", "fit", "diagnostics"}
    for sym in ("alpha", "beta", "gamma"):
        for k, v in truth[sym].items():
            assert doc[sym][k] == pytest.approx(v, rel=1e-6, abs=1e-12)
    assert doc["diagnostics"]["rank"] == 29 and doc["diagnostics"]["success"]
    assert max(abs(f["frequency_error"]) for f in doc["fit"]) < 1e-9


def test_update_default_families_and_incomplete_text(capsys, beam_estimate):
    path, _, truth = beam_estimate
    code, out, _ = run(capsys, "update", "--model", "paper-beam", "--modes", str(path),
                       "--test-modes", "10", "--family", "bending", "--estimator", "cmcm",
                       "--weighting", "none", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["beta"] == {} and doc["diagnostics"]["expansion"] == "dynamic"
    assert doc["alpha"]["e4"] == pytest.approx(-0.25, abs=0.01)  # the paper's Fig. 7 answer
    code, out, _ = run(capsys, "update", "--model", "paper-beam", "--modes", str(path),
                       "--test-modes", "10", "--family", "bending", "--json")
    doc = json.loads(out)  # the default: maximum likelihood, every coefficient with its std
    assert doc["diagnostics"]["estimator"] == "ml" and set(doc["std"]["alpha"]) == \
        set(doc["alpha"]) and all(s > 0 for s in doc["std"]["gamma"].values())
    assert doc["diagnostics"]["noise"] == {"eigenvalues": "assumed", "shapes": "assumed"}
    code, out, _ = run(capsys, "update", "--model", "paper-beam", "--modes", str(path),
                       "--test-modes", "10", "--family", "bending")
    assert code == 0 and "e4" in out and "MAC" in out and "±" in out and "assumed" in out


def test_modes_command(capsys):
    code, out, _ = run(capsys, "modes", "--model", "paper-4dof", "--json")
    doc = json.loads(out)
    lam = np.array([m["eigenvalue"] for m in doc["modes"]])
    np.testing.assert_allclose(lam[:, 1], [0.1256, 0.3864, 0.5922, 0.6959], atol=5e-5)
    code, out, _ = run(capsys, "modes", "--model", "paper-beam", "-n", "4")
    assert code == 0 and "bending" in out and "axial" in out


@pytest.mark.parametrize("argv, words", [
    (["update", "--model", "nope.yaml", "--modes", "x.json"], "nope.yaml"),
    (["update", "--model", "paper-beam", "--modes", "missing.json"], "missing.json"),
    (["update", "--model", "paper-beam", "--modes", "{est}", "--fix", "e1.alpha"], "--fix"),
    (["update", "--model", "paper-beam", "--modes", "{est}", "--fix", "e99.alpha=0"], "e99"),
    (["update", "--model", "paper-4dof", "--modes", "{est}"],
     "is an estimate of 'paper-beam', not of the model's structure 'paper-4dof'"),
    (["update", "--model", "paper-4dof", "--modes", "{est}", "--force"], "n1.uy"),
    (["diagnose", "--model", "paper-4dof", "--modes", "{est}"], "--force"),
    (["update", "--model", "paper-beam", "--modes", "{est}", "--total-mass-change", "1"],
     "mass"),
])
def test_errors_are_one_line_with_status_2(capsys, beam_estimate, argv, words):
    argv = [a.replace("{est}", str(beam_estimate[0])) for a in argv]
    code, out, err = run(capsys, *argv)
    assert code == 2 and words in err and err.count("\n") == 1 and "Traceback" not in err


def test_console_script_runs_paper_subset():
    out = subprocess.run([sys.executable, "-m", "shm.cli", "paper", "--only", "fig2"],
                         capture_output=True, text=True, check=True).stdout
    assert "fig2" in out and "perfect match" in out


BEAM_YAML = (Path(__file__).resolve().parents[1] / "shm" / "models" / "paper-beam.yaml").read_text()
# One typo each, and the key the refusal must name (today's silent answers: a free-free beam,
# the masses dropped, the damping basis dropped, an element key ignored, a node moved).
TYPOS = {
    "suports": (("supports:", "suports:"), "suports: unknown field (did you mean 'supports'?"),
    "masess": (("supports:", "masess: {n10: 1.5}\nsupports:"),
               "masess: unknown field (did you mean 'masses'?"),
    "dampign": (("\ndamping:", "\ndampign:"), "dampign: unknown field (did you mean 'damping'?"),
    "element key": (("nodes: [n3, n4], material: steel, section: bar",
                     "nodes: [n3, n4], material: steel, secton: bar"),
                    "elements.e4.secton: unknown field (did you mean 'section'?"),
    "duplicate node": (("  n2: [0.2, 0.0]\n", "  n2: [0.2, 0.0]\n  n1: [0.15, 0.0]\n"),
                       "nodes.n1: duplicate key at line 9 (first at line 7)"),
}


@pytest.mark.parametrize("command", ["modes", "update"])
@pytest.mark.parametrize("typo", sorted(TYPOS))
def test_a_typo_in_a_model_file_is_refused_naming_the_key(capsys, tmp_path, beam_estimate,
                                                          command, typo):
    (old, new), words = TYPOS[typo]
    assert BEAM_YAML.count(old) == 1  # the typo is made where meant, once
    path = tmp_path / "F.yaml"
    path.write_text(BEAM_YAML.replace(old, new))
    argv = ["--model", str(path)] + (["--modes", str(beam_estimate[0])] if command == "update"
                                     else [])
    code, out, err = run(capsys, command, *argv)
    assert code == 2 and out == "" and err.count("\n") == 1
    assert err.startswith(f"shm {command}: {path}: {words}")
