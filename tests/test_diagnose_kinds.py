"""The kind of a misfit (stiffness λ⁰, damping λ¹, mass λ²) read two ways: the family of the
best local term of the CMCM residual, and how the predicted modes miss the measured ones."""

from __future__ import annotations

import numpy as np
import pytest

from shm.diagnosis.locate import LABEL, Suspect, residual_kinds
from shm.diagnosis.misfit import Prediction
from shm.engine.measurement import Noise


def noise(n: int) -> Noise:
    return Noise(np.full(n, 0.01), np.full(n, 1e-4), np.full((10, n), 1e-3),
                 {"eigenvalues": "stated", "shapes": "stated"})


def predicted(j: int, df_sigma: float, dz_sigma: float) -> Prediction:
    return Prediction(j, 100.0 * (j + 1), 100.0 * (j + 1) + 0.01 * df_sigma, 0.01,
                      0.01 + 1e-4 * dz_sigma, 1.0, df_sigma**2 + dz_sigma**2)


def term(scaling: str | None) -> Suspect:
    return Suspect("term", "n5.uy", 80.0, 0.8, scaling)


def test_damping_ratios_that_miss_put_damping_in_play_beside_the_terms_kind():
    """The CMCM residual's best term is mass-like, but the modes miss in damping ratio
    (13σ in mode 1): both kinds are in play, damping first."""
    kinds = residual_kinds([term(f"{LABEL['mass']}, 70%")],
                           [predicted(0, 1.0, 13.0), predicted(1, 0.5, 0.2)], noise(2))
    assert [k.id for k in kinds] == [LABEL["damping"], LABEL["mass"]]
    assert kinds[0].share == pytest.approx((13.0**2 + 0.2**2) / (1 + 0.5**2 + 13.0**2 + 0.2**2))
    assert kinds[1].share == 0.70


def test_frequencies_that_miss_leave_the_terms_kind_alone():
    kinds = residual_kinds([term(f"{LABEL['stiffness']}, 92%")],
                           [predicted(0, 6.0, 1.0), predicted(1, 3.0, 0.5)], noise(2))
    assert [(k.id, k.share) for k in kinds] == [(LABEL["stiffness"], 0.92)]


def test_no_kind_carries_a_mixed_term_or_unpaired_modes():
    """A term no family dominates (45 %), and a prediction that failed (NaN), name no kind."""
    failed = Prediction(0, 100.0, np.nan, 0.01, np.nan, 0.0, np.inf)
    assert residual_kinds([term(f"{LABEL['damping']}, 45%")], [failed], noise(1)) == []
