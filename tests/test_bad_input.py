"""Bad input on the command line is one line naming the option, field or file, exit status 2:
no traceback, no numpy warning, no number taken unchecked (issue #33)."""

import gc
import json
import warnings
from pathlib import Path

import pytest

from shm.cli import main
from shm.engine.cmcm import prepare
from shm.engine.measurement import Measurement
from shm.engine.model import load_model
from shm.engine.paper import beam
from shm.errors import ShmError
from shm.estimates import make_estimate, read_estimate, write_estimate

MODELS = Path(__file__).resolve().parents[1] / "shm" / "models"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The bad files of the cases, by name, with a good estimate of the paper's beam."""
    tmp = tmp_path_factory.mktemp("bad")
    model, modes, _ = beam()
    dofs = [f"n{k}.uy" for k in range(1, 11)]
    est = make_estimate("paper-beam", dofs, modes.eigenvalues[:3], modes.on(dofs)[:, :3],
                        sequence=1)
    write_estimate(est, tmp / "est.json")
    doc = json.loads((tmp / "est.json").read_text())
    doc["modes"][1]["std_frequency_hz"] = 1e308  # 'unknown', written as a huge number
    for m in doc["modes"]:
        m.setdefault("std_frequency_hz", 0.01)
    (tmp / "huge-std.json").write_text(json.dumps(doc))
    beam_yaml = (MODELS / "paper-beam.yaml").read_text()
    (tmp / "no-density.yaml").write_text(beam_yaml.replace("density: 7860.0", "density: 0"))
    chain = (MODELS / "paper-4dof.yaml").read_text()
    (tmp / "no-mass.yaml").write_text(chain.replace("m1: 5.0", "m1: 0.0"))
    (tmp / "store.json").write_text('{"estimates": []}\n')
    (tmp / "empty.sqlite").write_text("")
    return tmp


CASES = [
    (["modes", "--model", "{no-density.yaml}"],
     "no-density.yaml: DOF n1.ux has no mass (and 29 more DOFs): a zero density or lumped mass?"),
    (["modes", "--model", "{no-mass.yaml}"], "no-mass.yaml: DOF m1.ux has no mass: "),
    (["update", "--model", "{no-density.yaml}", "--modes", "{est.json}"],
     "no-density.yaml: DOF n1.ux has no mass (and 29 more DOFs)"),
    (["update", "--model", "paper-beam", "--modes", "{est.json}", "--family", "bendng"],
     "--family: unknown value 'bendng' (did you mean 'bending'?"),
    (["diagnose", "--model", "paper-beam", "--modes", "{est.json}", "--family", "axal"],
     "--family: unknown value 'axal' (did you mean 'axial'?"),
    (["paper", "--draws", "0", "--only", "fig8"], "--draws: must be ≥ 1, got 0"),
    (["diagnose", "--model", "paper-beam", "--modes", "{huge-std.json}"],
     "huge-std.json: modes[1].std_frequency_hz: 1e+308 Hz is not below the mode's frequency"),
    (["update", "--model", "paper-beam", "--modes", "{huge-std.json}"],
     "huge-std.json: modes[1].std_frequency_hz: 1e+308 Hz is not below"),
    (["history", "--store", "{store.json}"],
     "store.json: cannot open the store (file is not a database)"),
    (["history", "--store", "{empty.sqlite}"], "empty.sqlite: is not a monitor store"),
    (["update", "--model", "paper-beam", "--modes", "{est.json}", "--shape-noise", "-1"],
     "--shape-noise: must be > 0, got -1"),
    (["diagnose", "--model", "paper-beam", "--modes", "{est.json}", "--shape-noise", "-1"],
     "--shape-noise: must be > 0, got -1"),
    (["update", "--model", "paper-beam", "--modes", "{est.json}", "--significance", "2"],
     "--significance: must be < 1, got 2"),
    (["diagnose", "--model", "paper-beam", "--modes", "{est.json}", "--significance", "2"],
     "--significance: must be < 1, got 2"),
    (["modes", "--model", "paper-beam", "-n", "-3"], "-n: must be ≥ 1, got -3"),
    (["update", "--model", "paper-beam", "--modes", "{est.json}", "--test-modes", "0"],
     "--test-modes: must be ≥ 1, got 0"),
    (["diagnose", "--model", "paper-beam", "--modes", "{est.json}", "--test-modes", "0"],
     "--test-modes: must be ≥ 1, got 0"),
    (["update", "--model", "paper-beam", "--modes", "{est.json}", "--total-mass-change",
      "nan"], "--total-mass-change: must be finite"),
    (["identify", "{est.json}", "--bootstrap", "-1"], "--bootstrap: must be ≥ 0, got -1"),
    (["identify", "{est.json}", "--segments", "0"], "--segments: must be ≥ 1, got 0"),
]


@pytest.mark.parametrize("argv, words", CASES, ids=lambda v: " ".join(v) if isinstance(v, list)
                         else None)
def test_bad_input_is_one_line_with_status_2(capsys, files, argv, words):
    argv = [str(files / a[1:-1]) if a.startswith("{") else a for a in argv]  # {file}: made
    gc.collect()  # other tests' unclosed files warn when collected: not while this one records
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and err.count("\n") == 1, err
    assert err.startswith(f"shm {argv[0]}: ") and words in err
    assert "Traceback" not in err and "Warning" not in err
    assert [str(w.message) for w in caught if w.category is not ResourceWarning] == []


def test_the_engine_refuses_them_too_for_python_callers(files):
    """The same checks where the work is done, not only in the command line."""
    with pytest.raises(ShmError, match="unknown mode family 'bendng'"):
        prepare(load_model("paper-beam"), family="bendng")
    with pytest.raises(ShmError, match=r"^x\.json: modes\[1\]\.std_frequency_hz: 1e\+308"):
        Measurement.from_estimate(load_model("paper-beam"),
                                  read_estimate(files / "huge-std.json"), "x.json")
    with pytest.raises(ShmError, match="DOF m1.ux has no mass"):
        prepare(load_model(files / "no-mass.yaml"))
