"""The paper's studies, recomputed: the Done-means numbers of the engine issue."""

import csv

import numpy as np
import pytest

from shm.engine import paper


def test_package_copy_of_table1_matches_shared(shared):
    with open(shared / "paper" / "table1.csv") as f:
        rows = list(csv.DictReader(f))
    table = paper.reference()["table1"]
    for row in rows:
        for col, value in row.items():
            if col != "element":
                expected = None if value == "" else float(value)
                assert table[col][row["element"]] == expected


def test_fig2_eigenvalues_and_all_12_coefficients():
    s = paper.fig2()
    assert s.summary["eigenvalues: max |error| at the paper's 4 decimals"] < 1e-12
    assert s.summary["coefficients: max |error| (paper: 'a perfect match')"] <= 1e-9
    assert len([r for r in s.rows if r[0].split()[0] in ("alpha", "beta", "gamma")]) == 12


def test_table1_all_30_coefficients_beat_the_paper():
    s = paper.table1()
    assert len(s.rows) == 30
    assert s.summary["max relative error, shm"] <= 1e-6
    assert s.summary["max relative error, paper"] == pytest.approx(0.12)
    alpha1 = next(r for r in s.rows if r[0] == "alpha e1")
    assert alpha1[4] == 0.0  # the constraint holds exactly, not approximately


@pytest.mark.parametrize("fig", ["fig5", "fig6"])
def test_incomplete_two_modes_recover_all_coefficients(fig):
    s = paper.incomplete(fig)
    assert s.summary["max relative error, shm (expansion by the updated model)"] <= 1e-6
    # and the paper's one-shot Guyan reduction, recomputed, is far worse
    assert s.summary["max relative error, Guyan (the paper's method, recomputed)"] > 1.0


def test_fig7_damaged_element_within_the_stated_tolerance():
    s = paper.incomplete("fig7")
    assert abs(s.summary["alpha e4 (preset −0.25)"] + 0.25) <= 0.01
    assert abs(s.summary["gamma e4 (preset 5)"] - 5) <= 0.02 * 5


def test_fig8_statistics_over_200_draws():
    s = paper.fig8(draws=200)
    rows = {r[0]: r for r in s.rows}
    mean_a4, std_a4 = rows["alpha e4"][2], rows["alpha e4"][3]
    median_g4 = rows["gamma e4"][4]
    assert abs(rows["alpha e4"][4] + 0.25) < 0.05 and abs(median_g4 - 5) < 0.5
    assert std_a4 > 0  # noise does move the estimate
    assert abs(mean_a4 + 0.25) < 3 * std_a4 / np.sqrt(200) + 0.02
    # as the paper observes, the free end is the most affected
    spread = [rows[f"alpha e{k}"][3] for k in range(1, 11)]
    assert np.argmax(spread) >= 6
