"""``shm check-config CONFIG``: a monitor config and its models validated without starting
anything — one summary line per structure and exit 0, or the error naming the file and field and
exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from shm.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_check_config_summarises_each_structure(capsys):
    assert main(["check-config", str(ROOT / "config" / "monitor.yaml")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith(".yaml: ok: zenoh peer (listen tcp/127.0.0.1:7447), keys "
                           "shm/<structure>/modal, store " + str(ROOT / "monitor-store" /
                                                                  "monitor.sqlite"))
    assert out[1] == ("paper-beam: model paper-beam (30 DOFs, 10 elements), pairs bending "
                      "modes 1, 2, 3, 4 (41.25, 258.5, 724, 1420 Hz), charts learn from 100 "
                      "estimates")
    assert len(out) == 2


@pytest.mark.parametrize("change, words", [
    (("model: paper-beam", "model: nope.yaml"), "structures.paper-beam.model: no such model "
                                                "file"),
    (("model: paper-beam", "model: nope"), "no built-in model of that name"),
    (("modes: [1, 2, 3, 4]", "modes: [1, 12]"), "structures.paper-beam.modes: mode 12 is "
                                                "beyond test_modes (10)"),
    (("ewma_lambda: 0.25", "ewma_lambda: 2"), "detection.ewma_lambda"),
])
def test_check_config_names_what_is_wrong(tmp_path, capsys, change, words):
    text = (ROOT / "config" / "monitor.yaml").read_text()
    assert change[0] in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(change[0], change[1], 1))
    assert main(["check-config", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith(f"shm check-config: {bad}: ")
    assert words in err and "Traceback" not in err
