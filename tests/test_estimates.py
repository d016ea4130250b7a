"""The shm.modal/1 format: round trip and one clear error per kind of bad input."""

import json
import math

import numpy as np
import pytest

from shm.errors import ShmError
from shm.estimates import (
    MAX_BYTES,
    Budget,
    OverBudget,
    eigenvalue_from,
    estimate_from_dict,
    make_estimate,
    parse_estimate,
    read_estimate,
    write_estimate,
)


def valid() -> dict:
    return {"schema": "shm.modal/1", "structure": "paper-beam", "time": "2026-12-12T13:00:00Z",
            "sequence": 17, "dofs": ["n1.uy", "n2.uy"],
            "modes": [{"eigenvalue": [-19.95, 268.5], "shape": [[0.1, 0.0], [0.4, -0.01]],
                       "std_frequency_hz": 0.01, "mpc": 0.98},
                      {"frequency_hz": 274.0, "damping_ratio": 0.27,
                       "shape": [[1, 0], [-0.5, 0.02]]}],
            "environment": {"temperature_c": 7.5}, "source": "ssi"}


def test_round_trip_keeps_every_field():
    est = parse_estimate(json.dumps(valid()).encode())
    assert est.structure == "paper-beam" and est.sequence == 17
    assert est.eigenvalues[0] == complex(-19.95, 268.5)
    assert est.modes[1].frequency_hz == pytest.approx(274.0)
    assert est.modes[1].damping_ratio == pytest.approx(0.27)
    assert est.environment == {"temperature_c": 7.5} and est.extra == {"source": "ssi"}
    again = parse_estimate(est.to_json())
    np.testing.assert_allclose(again.shapes, est.shapes)
    assert again.time == est.time and again.extra == est.extra


def test_files_and_builder(tmp_path):
    est = make_estimate("paper-4dof", ["m1.ux", "m2.ux"], [eigenvalue_from(0.02, 0.01)],
                        np.array([[1.0], [0.5 + 0.1j]]), sequence=3, mpc=[0.9])
    path = tmp_path / "e.json"
    write_estimate(est, path)
    back = read_estimate(path)
    assert back.modes[0].mpc == 0.9 and back.sequence == 3
    assert back.modes[0].frequency_hz == pytest.approx(0.02)


def mutate(path: str, value):
    doc = valid()
    keys = path.split(".")
    target = doc
    for k in keys[:-1]:
        target = target[int(k)] if k.isdigit() else target[k]
    last = keys[-1]
    if value is KeyError:
        del target[int(last) if last.isdigit() else last]
    elif last.isdigit():
        target[int(last)] = value
    else:
        target[last] = value
    return json.dumps(doc)


@pytest.mark.parametrize("path, value, field", [
    ("schema", "shm.modal/2", "schema"),
    ("structure", KeyError, "structure"),
    ("time", "yesterday", "time"),
    ("time", "2026-12-12T13:00:00", "time"),
    ("sequence", -1, "sequence"),
    ("dofs", [], "dofs"),
    ("dofs", ["n1.uy", "n1.uy"], "dofs[1]"),
    ("dofs.0", "n1-uy", "dofs[0]"),
    ("dofs.1", "n2.uy\n", "dofs[1]"),
    ("dofs.0", "n1.uy\nn2.uy", "dofs[0]"),
    ("dofs.1", 7, "dofs[1]"),
    ("modes", [], "modes"),
    ("modes.0.eigenvalue", [-1.0, -3.0], "modes[0].eigenvalue"),
    ("modes.0.eigenvalue", [1.0], "modes[0].eigenvalue"),
    ("modes.0.eigenvalue", [3.1, 268.5], "modes[0].eigenvalue"),
    ("modes.0.shape", [[1, 0]], "modes[0].shape"),
    ("modes.0.shape", [[0, 0], [0, 0]], "modes[0].shape"),
    ("modes.0.shape.1", ["a", 0], "modes[0].shape[1]"),
    ("modes.0.shape.1", ["0.4", 0], "modes[0].shape[1]"),
    ("modes.0.shape.1", [True, 0], "modes[0].shape[1]"),
    ("modes.0.shape.1", [10**400, 0], "modes[0].shape[1]"),
    ("modes.0.shape.1", [0.4], "modes[0].shape[1]"),
    ("modes.0.shape.1", (0.4, 0, 1), "modes[0].shape[1]"),
    ("modes.1.damping_ratio", 1.5, "modes[1].damping_ratio"),
    ("modes.1.frequency_hz", KeyError, "modes[1]"),
    ("modes.0.mpc", 2.0, "modes[0].mpc"),
    ("modes.0.std_frequency_hz", -0.1, "modes[0].std_frequency_hz"),
    ("environment", {"temperature_c": "warm"}, "environment.temperature_c"),
])
def test_each_bad_field_is_named(path, value, field):
    with pytest.raises(ShmError) as err:
        parse_estimate(mutate(path, value), "msg")
    assert field in str(err.value) and str(err.value).startswith("msg")


@pytest.mark.parametrize("data, words", [
    (b"\xff\xfe", "UTF-8"),
    (b"{not json", "not valid JSON"),
    (b"[1, 2]", "JSON object"),
    (json.dumps(valid()).replace("-19.95", "NaN").encode(), "NaN"),
    (json.dumps(valid()).replace("-19.95", "Infinity").encode(), "Infinity"),
    (b"[" * 100000 + b"]" * 100000, "deep"),
    (b" " * (MAX_BYTES + 1), "limit"),
])
def test_undecodable_messages(data, words):
    with pytest.raises(ShmError, match=words):
        parse_estimate(data)


def test_non_finite_from_python_objects():
    doc = valid()
    doc["modes"][0]["eigenvalue"] = [math.inf, 1.0]
    from shm.estimates import estimate_from_dict
    with pytest.raises(ShmError, match="finite"):
        estimate_from_dict(doc)


@pytest.mark.parametrize(("value", "field", "words"), [
    ({"a": 1}, "std_shape", "must be a number"),
    (-0.01, "std_shape", "≥ 0"),
    ([0.01], "std_shape", "2 modes"),
    ([0.01, [0.1]], "std_shape[1]", "'dofs' has 2"),
    ([0.01, [0.1, "x"]], "std_shape[1][1]", "must be a number"),
    ([0.01, True], "std_shape[1]", "must be a number"),
    ([0.01, [0.1, -0.2]], "std_shape[1][1]", "≥ 0"),
    ([0.01, [0.1, "0.2"]], "std_shape[1][1]", "must be a number"),
    ([0.01, [0.1, 10**400]], "std_shape[1][1]", "out of range"),
])
def test_std_shape_is_validated_with_the_field_named(value, field, words):
    doc = {**valid(), "std_shape": value}
    with pytest.raises(ShmError) as err:
        parse_estimate(json.dumps(doc))
    assert f": {field}: " in str(err.value) and words in str(err.value)


def test_std_shape_one_number_per_mode_or_per_entry():
    for value, want in ((0.002, [[0.002, 0.002], [0.002, 0.002]]),
                        ([0.002, 0.01], [[0.002, 0.01], [0.002, 0.01]]),
                        ([[0.001, 0.002], 0.01], [[0.001, 0.01], [0.002, 0.01]])):
        est = parse_estimate(json.dumps({**valid(), "std_shape": value}))
        np.testing.assert_allclose(est.std_shape, want)
    assert parse_estimate(json.dumps(valid())).std_shape is None


def test_an_eigenvalue_of_negative_damping_is_refused_like_a_negative_damping_ratio():
    doc = valid()
    doc["modes"][1]["eigenvalue"] = [3.1, 268.5]  # ζ = −0.0115: a response growing unbounded
    del doc["modes"][1]["frequency_hz"], doc["modes"][1]["damping_ratio"]
    with pytest.raises(ShmError) as err:
        parse_estimate(json.dumps(doc), "F.json")
    assert str(err.value) == ("F.json: modes[1].eigenvalue: real part +3.1 > 0 means negative "
                              "damping (ζ = -0.0115), not a mode of a structure")
    doc["modes"][1]["eigenvalue"] = [0.0, 268.5]  # undamped, like damping_ratio 0: accepted
    assert parse_estimate(json.dumps(doc)).modes[1].damping_ratio == 0.0


def test_a_number_too_large_for_a_float_is_named():
    doc = valid()
    doc["modes"][0]["shape"][1] = [123456789, 0]
    text = json.dumps(doc).replace("123456789", "1e999")  # decodes to inf, not JSON's NaN
    with pytest.raises(ShmError) as err:
        parse_estimate(text, "msg")
    assert str(err.value) == "msg: modes[0].shape[1]: must be finite"


def test_a_bad_dof_name_is_named_at_its_index_among_many():
    doc = valid()
    names = [f"n{k}.uy" for k in range(5000)]
    for k, bad in ((0, "n0"), (2500, "n2500.uy.x"), (4999, "")):
        doc["dofs"] = names[:k] + [bad] + names[k + 1:]
        with pytest.raises(ShmError) as err:
            estimate_from_dict(doc, "msg")
        assert f"msg: dofs[{k}]: {bad!r} is not a DOF name" in str(err.value)


class Counted(str):
    """A DOF name that counts how often it is hashed or compared."""

    calls = 0

    def __hash__(self) -> int:
        Counted.calls += 1
        return super().__hash__()

    def __eq__(self, other: object) -> bool:
        Counted.calls += 1
        return super().__eq__(other)


def test_a_repeated_dof_is_found_in_linear_time_and_named_with_its_first():
    """Counted, not timed: the check hashes or compares each name a few times at most (the
    per-name count it replaces compared 2,000 names 4 million times)."""
    n = 2000
    names = [Counted(f"n{k}.uy") for k in range(n)]
    names[-1] = Counted(names[-2])
    doc = {**valid(), "dofs": names}
    Counted.calls = 0
    with pytest.raises(ShmError) as err:
        estimate_from_dict(doc, "msg")
    assert str(err.value) == (f"msg: dofs[{n - 1}]: 'n{n - 2}.uy' appears more than once "
                              f"(first as dofs[{n - 2}])")
    assert Counted.calls <= 4 * n


def ticking(step: float = 1.0):
    """A clock that advances ``step`` seconds each time it is read."""
    now = [0.0]

    def clock() -> float:
        now[0] += step
        return now[0]
    return clock


def test_a_message_over_its_budget_is_refused_naming_the_stage():
    with pytest.raises(OverBudget) as err:
        parse_estimate(json.dumps(valid()), "msg", Budget(0.5, clock=ticking()))
    assert str(err.value) == ("msg: took 1000 ms to decode and validate (at JSON decoding), "
                              "more than the budget of 500 ms (max_decode_seconds)")
    budget = Budget(4.5, clock=ticking())  # read at the start, after decoding, then per stage
    with pytest.raises(OverBudget, match=r"at modes\[1\]"):
        parse_estimate(json.dumps(valid()), "msg", budget)
    assert parse_estimate(json.dumps(valid()), "msg", Budget(None, clock=ticking())).modes
