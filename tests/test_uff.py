"""UFF 58 recordings (through pyuff): round trip, other writers' conventions (node numbers,
negative directions, g), identification from a UFF file equal to the NPZ one, clear errors."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from shm.cli import main
from shm.errors import ShmError
from shm.identify.recordings import Recording, read_recording, write_recording

pyuff = pytest.importorskip("pyuff")


def recording(n: int = 500, rate: float = 200.0) -> Recording:
    data = np.random.default_rng(7).standard_normal((n, 3)) * [1e-3, 2.0, 5e4]
    return Recording(("n4.uy", "n10.uy", "m2.ux"), rate, data)


def foreign_set(node: int, direction: int, data: np.ndarray, dt: float, id1: str = "acc",
                units: str = "g") -> dict:
    return pyuff.prepare_58(
        binary=0, id1=id1, func_type=1, rsp_node=node, rsp_dir=direction, ref_node=0,
        ref_dir=0, abscissa_spacing=1, abscissa_min=0.0, abscissa_inc=dt,
        abscissa_spec_data_type=17, ordinate_spec_data_type=12, ordinate_axis_units_lab=units,
        orddenom_spec_data_type=0, z_axis_spec_data_type=0, data=data,
        x=np.arange(len(data)) * dt)


def test_round_trip_keeps_names_rate_and_values(tmp_path):
    rec = recording()
    path = tmp_path / "rec.uff"
    write_recording(path, rec)
    back = read_recording(path)
    assert back.channels == rec.channels
    assert back.sample_rate == pytest.approx(rec.sample_rate, rel=1e-12)
    assert np.allclose(back.data, rec.data, rtol=1e-10, atol=0)
    kinds = pyuff.UFF(str(path)).get_set_types()
    assert list(kinds) == [58, 58, 58]
    first = pyuff.UFF(str(path)).read_sets(0)
    assert (first["rsp_node"], first["rsp_dir"], first["func_type"]) == (4, 2, 1)
    write_recording(path, Recording(rec.channels[:1], 100.0, rec.data[:10, :1]))  # overwrite
    assert read_recording(path).data.shape == (10, 1)


def test_other_writers_files_are_named_by_node_and_direction_in_si_units(tmp_path):
    dt = 1 / 128
    a, b = np.sin(np.arange(256) * 0.3), np.cos(np.arange(256) * 0.2)
    path = tmp_path / "survey.unv"
    pyuff.UFF(str(path)).write_sets([foreign_set(7, -2, a, dt), foreign_set(12, 1, b, dt,
                                                                           units="m/s^2")],
                                    mode="overwrite")
    rec = read_recording(path)
    assert rec.channels == ("7.uy", "12.ux") and rec.sample_rate == pytest.approx(128.0)
    assert np.allclose(rec.data[:, 0], -9.80665 * a)  # −Y in g → +uy in m/s²
    assert np.allclose(rec.data[:, 1], b)


def test_identification_from_uff_equals_npz(tmp_path, capsys):
    common = ["simulate-recordings", "paper-beam", "--duration", "20", "--sample-rate", "2500",
              "--dofs", "n2.uy", "n4.uy", "n6.uy", "n8.uy", "n10.uy", "--alpha", "e4=-0.25",
              "--gamma", "e4=1", "--noise", "2", "--seed", "3"]
    for suffix in ("uff", "npz"):
        assert main([*common, "-o", str(tmp_path / f"rec.{suffix}")]) == 0
    capsys.readouterr()
    out = {}
    for suffix in ("uff", "npz"):
        assert main(["identify", str(tmp_path / f"rec.{suffix}"), "--json"]) == 0
        out[suffix] = capsys.readouterr().out
    uff, npz = (json.loads(out[s]) for s in ("uff", "npz"))
    assert len(uff["modes"]) == len(npz["modes"]) >= 1
    for a, b in zip(uff["modes"], npz["modes"], strict=True):
        assert a["eigenvalue"] == pytest.approx(b["eigenvalue"], rel=1e-8)
        assert np.ravel(a["shape"]) == pytest.approx(np.ravel(b["shape"]), abs=1e-8)


def test_bad_uff_files_get_one_clear_error(tmp_path, capsys):
    dt = 0.01
    uneven = tmp_path / "lengths.uff"
    pyuff.UFF(str(uneven)).write_sets([foreign_set(1, 2, np.ones(10), dt),
                                       foreign_set(2, 2, np.ones(12), dt)], mode="overwrite")
    with pytest.raises(ShmError, match="different lengths"):
        read_recording(uneven)
    nodes = tmp_path / "nodes.uff"
    pyuff.UFF(str(nodes)).write_sets([pyuff.prepare_15(node_nums=[1, 2], def_cs=[0, 0],
                                                       disp_cs=[0, 0], color=[1, 1],
                                                       x=[0.0, 1.0], y=[0.0, 0.0],
                                                       z=[0.0, 0.0])], mode="overwrite")
    with pytest.raises(ShmError, match="no time-response dataset"):
        read_recording(nodes)
    junk = tmp_path / "junk.uff"
    junk.write_text("    -1\n    58\nthis is not a dataset\n    -1\n")
    assert main(["identify", str(junk)]) == 2
    err = capsys.readouterr().err
    assert "junk.uff" in err and "Traceback" not in err


def test_without_pyuff_the_error_says_what_to_install(tmp_path, monkeypatch):
    path = tmp_path / "rec.uff"
    write_recording(path, recording())
    monkeypatch.setitem(sys.modules, "pyuff", None)
    with pytest.raises(ShmError, match=r"pip install 'shm\[uff\]'"):
        read_recording(path)
