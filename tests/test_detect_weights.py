"""Charts take each coefficient with its own std: estimates of fewer modes enter with a smaller
gain, the false-alarm rate stays at most the configured one when precise and imprecise
estimates mix, and a coefficient an estimate does not determine skips that chart only."""

from __future__ import annotations

import numpy as np

from shm.monitor.config import DetectionConfig
from shm.monitor.detect import Detector

# a limit of L = 3 (not the shipped 6) so that false alarms are frequent enough to count
CFG = DetectionConfig(baseline_estimates=100, control_limit=3.0, min_change_alpha=0.0,
                      min_change_gamma=0.0, persistence=1, clear_after=1, min_sigma_alpha=1e-9,
                      min_sigma_gamma=1e-9)
S0 = 0.01  # std of an estimate with every mode


def raised(stds: np.ndarray, seed: int, weighted: bool = True, step: float = 0.0,
           at: int | None = None) -> tuple[int, Detector]:
    """Alarms raised on e1's α over a stream of estimates of std ``stds`` (after 100 learning
    estimates of std S0); a loss of ``step`` from estimate ``at`` on."""
    rng = np.random.default_rng(seed)
    det = Detector("s", ("e1",), CFG)
    n = 0
    for k, s in enumerate(np.concatenate([np.full(100, S0), stds])):
        x = rng.normal(0.0, s) - (step if at is not None and k >= 100 + at else 0.0)
        coefficients = {"alpha": {"e1": x}, "gamma": {"e1": 0.0}}
        if weighted:
            coefficients["std"] = {"alpha": {"e1": s}, "gamma": {"e1": 1e-3}}
        n += sum(a.state == "raised" and a.parameter == "alpha"
                 for a in det.observe(coefficients, "t", k))
    return n, det


def test_mixed_precision_keeps_the_false_alarm_rate():
    rng = np.random.default_rng(0)
    mixed = np.where(rng.random(20_000) < 0.5, S0, 3 * S0)  # half the estimates a mode short
    alone = sum(raised(np.full(20_000, S0), seed)[0] for seed in range(3))
    weighted = sum(raised(mixed, seed)[0] for seed in range(3))
    unweighted = sum(raised(mixed, seed, weighted=False)[0] for seed in range(3))
    print(f"false alarms over 3 × 20,000 estimates (L = 3): all precise {alone}, half 3× less "
          f"precise {weighted} weighted, {unweighted} at full gain")  # pytest -s shows them
    assert alone > 20  # enough to compare
    assert weighted <= 1.2 * alone + 3 * np.sqrt(alone), (weighted, alone)
    assert unweighted > 5 * alone  # what charting them at full gain does


def test_a_loss_is_still_found_in_a_mixed_stream():
    rng = np.random.default_rng(1)
    mixed = np.where(rng.random(200) < 0.5, S0, 3 * S0)
    det = raised(mixed, 2, step=0.05, at=100)[1]
    assert det.charts[("e1", "alpha")].alarms["statistical"].active


def test_an_undetermined_coefficient_skips_its_chart_only():
    det = Detector("s", ("e1", "e2"), CFG)
    for k in range(100):
        det.observe({"alpha": {"e1": 0.0, "e2": 0.0}, "gamma": {"e1": 0.0, "e2": 0.0},
                     "std": {"alpha": {"e1": S0, "e2": S0}, "gamma": {"e1": S0, "e2": S0}}},
                    "t", k)
    e1, e2 = det.charts[("e1", "alpha")], det.charts[("e2", "alpha")]
    assert e1.learned and e1.reference_std == S0
    det.observe({"alpha": {"e1": -0.5, "e2": -0.5}, "gamma": {"e1": 0.0, "e2": 0.0},
                 "std": {"alpha": {"e1": S0, "e2": 100 * S0}, "gamma": {"e1": S0, "e2": S0}}},
                "t", 100)
    assert e2.skipped == 1 and e2.ewma == e2.mean  # e2 not determined: its chart skips it
    assert e1.skipped == 0 and e1.ewma < e1.mean  # the same estimate counts on e1
    assert det.used == 101
