"""Where the maximum-likelihood refinement starts, and which answer an update keeps.

An update refines from the CMCM answer and from the baseline (:func:`ordered_starts`), and may
do so twice (the one-shot SEREP start, then the iterated expansion's). The rules here choose
among those tries so that an update never returns a point that fits the measured modes worse
than one it already had: :func:`keep_better` between two tries, :func:`cmcm_fits_better`
between a refinement that failed and the CMCM answer it started from.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from shm.engine.cmcm import Baseline, CmcmSolution, Parameters, solve_cmcm
from shm.engine.cmcm_check import unphysical
from shm.engine.likelihood import Refinement, start_misfit
from shm.engine.measurement import Measurement, Noise

# a cold start whose misfit is within this many times the measured quantities' count is
# refined from at once, the others tried only if it does not fit (see ordered_starts)
CLOSE_START = 10.0


class Tried(Protocol):
    """One try of an update (``shm.engine.update._Step``): its refinement and fit test."""

    ref: Refinement | None
    fit_ok: bool
    chi2: float


def cold_candidates(baseline: Baseline, meas: Measurement, params: Parameters, A: np.ndarray,
                    b: np.ndarray, method: str, sol: CmcmSolution, start: np.ndarray | None,
                    settings: dict) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """A cold refinement's candidate starts (x0, expanded shapes): the CMCM answer ``sol``,
    then — only where that answer is no model (an α or β ≤ −1) under the sensitivity weighting
    — the unweighted CMCM answer (``settings`` as for ``sol``) when it is one, then the
    baseline. Both weightings solve the same cross equations (each exact on noise-free modes);
    which start is taken is the likelihood's to judge (:func:`ordered_starts`). The paper's
    Fig. 7 case (1 mode at the 10 transverse DOFs, all 30 analytical modes): the weighted
    answers take e10's α to −124 (iterated) or every α to −0.99 (one-shot), the unweighted
    iterated one is the paper's — from the baseline alone the refinement crawled to the
    evaluation limit, e10's α at −1."""
    candidates = [(sol.x, sol.shapes)]
    if settings.get("weighting") == "sensitivity" and unphysical(params, sol.x):
        plain = solve_cmcm(baseline, meas, params, A, b, method, start=start,
                           **{**settings, "weighting": "none"})
        if plain.solve.full_rank and not unphysical(params, plain.x):
            candidates.append((plain.x, plain.shapes))
    return [*candidates, (np.zeros_like(sol.x), None)]


def ordered_starts(baseline: Baseline, meas: Measurement, noise: Noise, params: Parameters,
                   candidates: list[tuple[np.ndarray, np.ndarray | None]]
                   ) -> tuple[list[tuple], Exception | None, float | None]:
    """The cold refinement's starts (x0, shapes, the modes started there) by the data's misfit
    there, the lowest first; those that cannot start left out (the first such failure given),
    and the misfit T at the first candidate (the CMCM answer; None where it is no model).
    A candidate within ``CLOSE_START`` of the data's own scatter is taken first without
    scoring the rest (they follow, unstarted: the beam's CMCM answers, where scoring the
    baseline too cost 1.3 ms of a 4 ms update)."""
    scored, failure, first = [], None, None
    for k, (x0, shapes) in enumerate(candidates):
        try:
            misfit, n, modes = start_misfit(baseline.model, meas, noise, params.entries, x0,
                                            shapes, baseline.test_vectors)
        except (np.linalg.LinAlgError, ValueError) as exc:
            failure = failure or exc
            continue
        if k == 0:
            first = misfit
        close = CLOSE_START * max(n, 1)
        if misfit <= close:
            rest = [(x, s, None) for x, s in candidates[k + 1:]]
            return [(x0, shapes, modes), *rest], failure, first
        scored.append((misfit, len(scored), (x0, shapes, modes)))
    return [start for *_, start in sorted(scored, key=lambda s: s[:2])], failure, first


def good(step: Tried) -> bool:
    """A try that stands by itself: refined, converged and passing its χ² test."""
    return step.ref is not None and step.ref.converged and step.fit_ok


def keep_better(first: Tried, again: Tried) -> Tried:
    """The try an update keeps of its first (``first``) and its retry (``again``): a refined
    one over none; a good one (:func:`good`) over one that is not; between two good ones the
    retry (the iterated expansion's start, the one the retry was made for); else the lower
    misfit. A retry that passes its χ² test only because no degrees of freedom are left to
    test it, stopped at the evaluation limit far from the minimum, is thus not preferred to a
    first try that converged (the paper's Fig. 7 case: χ² 64 after 100 evaluations from the
    baseline in place of 0.07 converged from the SEREP start)."""
    if again.ref is None:
        return first
    if first.ref is None:
        return again
    if good(again) or good(first):
        return again if good(again) else first
    return again if again.chi2 < first.chi2 else first


def cmcm_fits_better(ref: Refinement, cmcm_misfit: float | None) -> bool:
    """Whether the CMCM answer, with the data's misfit ``cmcm_misfit`` there (None: no model),
    is to be given in place of the refinement ``ref``: when the refinement did not converge
    and fits the measured quantities worse. (Each accepted step lowers the refinement's
    objective, so only the prior's share of it, or a swap of modes refused too late, can leave
    the data's misfit above its start's; a converged refinement is the posterior's maximum and
    is kept.)"""
    return (not ref.converged and cmcm_misfit is not None and np.isfinite(cmcm_misfit)
            and cmcm_misfit < ref.chi2)
