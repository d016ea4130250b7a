"""Find the physics a model left out: detect, locate, explain, report.

1. **Detect.** Fit the model's own parameterization (stiffness and damping, masses fixed, as
   the service does) to the measured modes by CMCM (Eq. 20 with unmeasured entries expanded,
   :mod:`shm.diagnosis.misfit`) and compare the weighted residual T with what the measurement
   noise puts there (first-order propagation, :mod:`shm.engine.propagate`); also how it
   predicts each mode left out of the fit. A mismatch is a p-value below ``significance``.
2. **Locate** (:mod:`shm.diagnosis.locate`). Generic local terms — k, c, m to the ground on every
   DOF and between every node pair — ranked by the misfit they remove, and which of k, λc, λ²m
   carries it; the modal force residuals (λ²M' + λC' + K')φ per node; the candidates' score
   statistics.
3. **Explain.** Candidates (:mod:`shm.diagnosis.physics`) ranked by the misfit their term removes at
   the current fit are fitted as extra parameters (a release explicitly, started from its condensed
   estimate). A trial counts when its value is physical and significant and it changes a
   predicted mode by more than 2σ; explanations are compared by evidence — the held-out
   predictive deviance plus T on its χ² scale, ``penalty`` per effect — in a small beam search,
   effects a later one makes redundant are dropped, and the answer is the smallest explanation
   leaving no misfit beyond noise that predicts held-out modes better than the element-wise
   model.
4. **Report.** :class:`~shm.diagnosis.report.Diagnosis`. Effects are named only when the final
   model leaves no misfit beyond noise; otherwise the verdict is 'unexplained' with the
   location (and the terms tried as ``partial``). Always also what the tests could have seen
   (:mod:`shm.diagnosis.power`): per candidate kind, the smallest size at each place that step 1
   flags with 90 % probability — what "no mismatch beyond noise" rules out.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from shm.diagnosis import physics
from shm.diagnosis.locate import LABEL, Suspect, force_residuals, rank_places, residual_kinds
from shm.diagnosis.misfit import (
    Fit,
    Prediction,
    fit,
    held_out,
    predict,
    prepared_baseline,
)
from shm.diagnosis.power import POWER, candidate_columns, power_of
from shm.diagnosis.report import Diagnosis, Effect, FitReport
from shm.diagnosis.temperature import diagnose_series
from shm.engine.cmcm import Baseline, Measurement, prepare
from shm.engine.measurement import Noise, eigenvalue_covariance
from shm.engine.model import FAMILIES, Model
from shm.engine.noise import combine
from shm.errors import ShmError
from shm.estimates import ModalEstimate, eigenvalue_from

# ----------------------------------------------------------------------------- entry point

def diagnose(model: Model, estimates: Sequence[ModalEstimate], *,
             baseline: Baseline | None = None, families: Sequence[str] = ("stiffness",
                                                                           "damping"),
             effects: Sequence[str] | None = None, significance: float = 1e-3,
             max_effects: int = 3, top: int = 6, penalty: float = 2.0,
             shape_noise: float | None = None, n_modes: int | None = None,
             family: str | None = None, temperature_channel: str = "temperature_c",
             power: float = POWER) -> Diagnosis:
    """Diagnose ``model`` against recent ``estimates`` (one state, or a temperature series).

    ``baseline``: the caller's prepared CMCM baseline (its test vectors are reused; the
    service passes its own); else ``n_modes``/``family`` choose them. Several estimates of one
    state are averaged first and their scatter is the noise unless they state uncertainties;
    estimates spread over ``temperature_channel`` go to
    :func:`shm.diagnosis.temperature.diagnose_series`. ``power``: the probability of
    detection at which :attr:`Diagnosis.power` states the minimum detectable sizes.
    """
    start = time.perf_counter()
    if not estimates:
        raise ShmError("no modal estimate to diagnose", model.source)
    temps = [e.environment.get(temperature_channel) for e in estimates]
    if len(estimates) >= 4 and None not in temps and np.ptp(temps) >= 5.0:
        return diagnose_series(model, estimates, baseline=baseline, families=families,
                               significance=significance, n_modes=n_modes, family=family,
                               channel=temperature_channel, shape_noise=shape_noise,
                               power=power)
    measurement, noise, notes = combine(model, estimates, shape_noise)
    base_model = physics.restrict(model, families)
    base = prepared_baseline(base_model, baseline, measurement.n, n_modes, family)
    context = Context(model, base_model, base, measurement, noise, tuple(FAMILIES),
                      significance, penalty, n_modes, family, power)
    out = run(context, physics.library(model, effects), max_effects, top)
    out.notes = notes + out.notes
    if noise.source.get("shapes") == "assumed" or noise.source.get("eigenvalues") == "assumed":
        out.notes.append("the estimates state no (complete) uncertainty: assumed noise "
                         f"levels {noise.source}; the verdict depends on them")
    out.seconds = time.perf_counter() - start
    return out


@dataclass(frozen=True)
class Context:
    """Everything a diagnosis of one measurement holds fixed."""

    model: Model  # as given
    base_model: Model  # parameters only in the updated families
    baseline: Baseline
    measurement: Measurement
    noise: Noise
    families: tuple[str, ...]
    significance: float
    penalty: float
    n_modes: int | None
    family: str | None
    power: float = POWER  # the detection probability the minimum detectable sizes are at

    def baseline_for(self, model: Model) -> Baseline:
        if model.ndof == self.base_model.ndof:
            return prepare(model, test_vectors=self.baseline.test_vectors)
        return prepare(model, n_modes=self.baseline.n_test, family=self.family)

    @property
    def own(self) -> dict[str, set[str]]:
        """The model's own parameters (they get the weak prior of
        :func:`shm.diagnosis.misfit.fit`)."""
        return {f: set(self.base_model.family(f).names) for f in FAMILIES}

    def fit(self, model: Model, baseline: Baseline | None = None,
            start: dict | None = None) -> Fit:
        """Fit from ``start`` and, where shapes are incomplete (the joint problem is not
        linear), also from zero; the lower misfit wins (a fit started where a wrong model
        compensated can stop in that model's valley)."""
        baseline = baseline or self.baseline_for(model)
        warm = fit(model, baseline, self.measurement, self.noise, self.families, self.own,
                   start)
        if not start or self.measurement.complete(model.ndof):  # linear: one minimum
            return warm
        cold = fit(model, baseline, self.measurement, self.noise, self.families, self.own)
        return warm if warm.misfit.T < cold.misfit.T else cold

    def held_out(self, f: Fit) -> list[Prediction]:
        return held_out(f, self.measurement, self.noise, self.own)

    def report(self, f: Fit, held: list[Prediction]) -> FitReport:
        return FitReport(predict(f, self.measurement, self.noise), held, f.relative_residual,
                         f.misfit.T, f.misfit.mean, f.misfit.p_value)


# ----------------------------------------------------------------------------- the steps

@dataclass
class Trial:
    """A candidate fitted on top of the accepted ones."""

    candidate: physics.Candidate
    applied: list[physics.Applied]
    fit: Fit | None = None
    held: list[Prediction] = field(default_factory=list)
    value: float = np.nan
    std: float = np.nan
    score: float = 0.0
    change: float = 0.0  # largest change of a predicted eigenvalue, in measurement σ
    reason: str = ""

    @property
    def cost(self) -> float:
        return float(sum(p.deviance for p in self.held))

    def summary(self) -> dict[str, Any]:
        return {"candidate": self.candidate.name, "score": self.score, "value": self.value,
                "std": self.std, "units": self.candidate.units,
                "p_value": self.fit.misfit.p_value if self.fit else None,
                "held_out_score": self.cost if self.held else None,
                "change_sigma": self.change, "rejected": self.reason or None}


def run(ctx: Context, candidates: list[physics.Candidate], max_effects: int,
        top: int) -> Diagnosis:
    """Detect, locate and explain for one measurement (see the module docstring)."""
    naive = ctx.fit(ctx.base_model, ctx.baseline)
    held0 = ctx.held_out(naive)
    before = ctx.report(naive, held0)
    mismatch = beyond_noise(ctx, naive, held0)
    reduction, scores, u = screen(ctx, naive, candidates)
    ranked = sorted(range(len(candidates)), key=lambda k: -reduction[k])[:5]
    location = rank_places(naive, ctx.base_model, ctx.fit, refine=8 if mismatch else 0) + [
        Suspect("candidate", candidates[k].name, float(scores[k]),
                float(reduction[k] / max(naive.misfit.T, 1e-300))) for k in ranked]
    kinds = residual_kinds(location, before.fitted + held0, ctx.noise) if mismatch else []
    location += kinds
    forces = force_residuals(naive, ctx.base_model, ctx.noise)
    total = max(sum(forces.values()), 1e-300)
    location += [Suspect("force-residual", n, v, v / total)
                 for n, v in sorted(forces.items(), key=lambda kv: -kv[1])[:5]]
    alpha0, gamma0 = _element_coefficients(ctx, naive)
    out = Diagnosis(mismatch, False, "no mismatch beyond noise", [], location, before, None,
                    alpha0, alpha0, gamma0, gamma0, _element_std(ctx, naive),
                    _element_std(ctx, naive), noise=dict(ctx.noise.source),
                    model=ctx.model.name, residual_map=forces,
                    power=power_of(ctx.base_model, naive, candidates, ctx.significance,
                                   ctx.significance * HELD_OUT_FACTOR, ctx.noise.dof,
                                   ctx.power))
    if naive.misfit.dof < 10:
        out.notes.append(f"the measured modes leave about {naive.misfit.dof:.0f} degrees of "
                         "freedom beyond the model's own parameters: little power to detect a "
                         "mismatch (measure more modes or DOFs)")
    if not mismatch:
        return out
    in_play = [f for f, lab in LABEL.items() if any(k.id == lab for k in kinds)]
    best = explain(ctx, candidates, State(naive, held0, [], {}), u, reduction, scores,
                   max_effects, top, out, in_play)
    if not best.applied:
        out.verdict = "unexplained"
        out.notes.append("no candidate term explains the misfit")
        return out
    current, current_held = best.fit, best.held
    effects = final_effects(current, best.applied, best.same)
    alpha1, gamma1 = _element_coefficients(ctx, current)
    out.fit_after = ctx.report(current, current_held)
    out.alpha_after, out.gamma_after = alpha1, gamma1
    out.std_after = _element_std(ctx, current)
    worse = held0 and sum(p.deviance for p in current_held) >= sum(p.deviance for p in held0)
    if near_noise(ctx, current, current_held) and not worse:
        out.explained, out.verdict, out.effects = True, "explained", effects
        if beyond_noise(ctx, current, current_held):
            out.notes.append(approximate_note(naive, held0, current, current_held))
    elif worse:
        out.verdict, out.partial = "unexplained", effects
        out.notes.append("the candidate terms fit, but predict held-out modes no better")
    else:
        out.verdict, out.partial = "unexplained", effects
        out.notes.append("the best candidate terms reduce the misfit but leave it beyond noise")
    return out


def approximate_note(before: Fit, held0: list[Prediction], after: Fit,
                     held: list[Prediction]) -> str:
    """What an approximate explanation leaves: the share of the misfit it removes and the
    remainder in units of the noise."""
    removed = 1 - after.misfit.T / before.misfit.T if before.misfit.T > 0 else 1.0
    text = (f"approximately: the effects remove {removed:.1%} of the misfit; what is left is "
            f"{after.misfit.ratio:.2g}× what noise explains")
    if held:
        text += f", the held-out modes {held_ratio(held):.2g}× (was {held_ratio(held0):.3g}×)"
    return text + " — physics near, not exactly in, the library's form (or noise understated)"


@dataclass
class State:
    """A partial explanation: accepted effects, their fit and held-out predictions."""

    fit: Fit
    held: list[Prediction]
    applied: list[physics.Applied]
    same: dict[str, tuple[str, ...]]

    @property
    def names(self) -> frozenset[str]:
        return frozenset(a.candidate.name for a in self.applied)


def explain(ctx: Context, candidates: list[physics.Candidate], start: State, u: np.ndarray,
            reduction: np.ndarray, scores: np.ndarray, max_effects: int, top: int,
            out: Diagnosis, kinds: Sequence[str] = (), width: int = 3) -> State:
    """Beam search over explanations (``width`` kept per round, ranked by evidence).

    Each round tries the ``top`` candidates by the misfit their term removes, and, for each
    family in ``kinds`` (the kinds of the misfit, see
    :func:`~shm.diagnosis.locate.residual_kinds`) none of those belongs to, its best
    :data:`PER_KIND` — a damping-like misfit the CMCM residual barely sees still puts dampers
    in play.

    Greedy choice fails when two effects mask each other (either alone can predict held-out
    modes worse than the element-wise compensation of both); keeping a few partial
    explanations finds the pair. The answer: the explanation with the fewest effects that
    leaves no misfit beyond noise (least evidence among those), else the least evidence seen.
    """
    threshold = stats.chi2.isf(ctx.significance, 1)
    beams, seen, visited = [start], {start.names}, []
    screens = {start.names: (reduction, scores, u)}
    for _ in range(max_effects):
        grown: list[State] = []
        for state in beams:
            red, sco, uu = screens.get(state.names) or screen(ctx, state.fit, candidates)
            fresh = [k for k in np.argsort(-red) if candidates[k].name not in state.names]
            order = [k for k in fresh if sco[k] > threshold][:top]
            for family in kinds:  # a kind the strongest leave out (each costs a fit)
                if all(candidates[k].family != family for k in order):
                    order += [k for k in fresh if candidates[k].family == family][:PER_KIND]
            trials = [try_candidate(ctx, state.fit, state.applied, candidates[k],
                                    float(sco[k])) for k in order]
            out.tried.extend(t.summary() for t in trials)
            now = evidence(state.fit, state.held)
            for t in trials:
                if t.reason or t.fit is None:
                    continue
                if evidence(t.fit, t.held) + ctx.penalty >= now:
                    t.reason = "not better than without it"
                    continue
                k = next(i for i, c in enumerate(candidates) if c is t.candidate)
                same = {**state.same, t.candidate.name: equivalent(candidates, uu, k)}
                applied, f, held = prune(ctx, t.applied, t.fit, t.held, out)
                new = State(f, held, applied, same)
                if new.names not in seen:
                    seen.add(new.names)
                    grown.append(new)
        if not grown:
            break
        grown.sort(key=lambda st: evidence(st.fit, st.held))
        visited += grown
        if any(near_noise(ctx, st.fit, st.held) for st in grown):
            break  # a further effect is not needed (see below)
        beams = grown[:width]
    # within noise, or near it: the fewest effects win — physics that is near, not exactly,
    # in the library's form leaves a little misfit, and a further term would only fit that
    done = [st for st in visited if near_noise(ctx, st.fit, st.held)]
    pool = done or visited
    if not pool:
        return start
    return min(pool, key=lambda st: (len(st.applied) if done else 0,
                                     beyond_noise(ctx, st.fit, st.held),
                                     evidence(st.fit, st.held)))


PER_KIND = 2  # candidates of each kind in play tried beside the strongest ones
NEAR = 3.0  # a fit leaving at most this many times the noise's misfit explains approximately


def near_noise(ctx: Context, f: Fit, held: list[Prediction]) -> bool:
    """Within noise (not :func:`beyond_noise`), or within :data:`NEAR` times it: the CMCM
    misfit T ≤ NEAR·E[T] and the held-out Σz² ≤ NEAR·(its expectation)."""
    if not beyond_noise(ctx, f, held):
        return True
    return bool(held_ratio(held) <= NEAR and f.misfit.ratio <= NEAR)


def held_ratio(held: list[Prediction]) -> float:
    """Held-out Σz² over its expectation under noise, 2 per mode (0 without held-out modes)."""
    return sum(p.z2 for p in held) / (2 * len(held)) if held else 0.0


HELD_OUT_FACTOR = 0.1  # the held-out test runs at significance × this (first-order covariance)


def beyond_noise(ctx: Context, f: Fit, held: list[Prediction]) -> bool:
    """Misfit beyond noise: the CMCM residual (p < ``significance``), or the held-out
    predictions (Σz² against χ²(2·modes), p < ``significance``·HELD_OUT_FACTOR — their
    covariance is first order, so the test is kept stricter). Damping terms the element
    damping absorbs at the fitted modes often show only in what they predict for the others.
    """
    if f.misfit.p_value < ctx.significance:
        return True
    if not held:
        return False
    h, dof = sum(p.z2 for p in held), 2 * len(held)
    dn = ctx.noise.dof
    p = stats.chi2.sf(h, dof) if not np.isfinite(dn) else stats.f.sf(h / dof, dof, dn)
    return bool(p < ctx.significance * HELD_OUT_FACTOR)


def screen(ctx: Context, current: Fit, candidates: list[physics.Candidate]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each candidate's linear term at the current fit: residual reduction ΔT and score χ²₁.

    ΔT = (uᵀr)²/‖u‖² with u the candidate's Jacobian column made orthogonal to the fitted
    ones (the exact least-squares reduction where the problem is linear); χ²₁ = (uᵀr)²/uᵀΣu.
    Also returns the u (columns), whose directions tell candidates the data cannot separate.
    """
    cols = candidate_columns(ctx.base_model, current, candidates)
    mis = current.misfit
    u = cols - mis.basis @ (mis.basis.T @ cols)
    reduction = (u.T @ mis.residual) ** 2 / np.maximum(np.sum(u**2, axis=0), 1e-300)
    return reduction, mis.score(cols), u


def try_candidate(ctx: Context, current: Fit, applied: list[physics.Applied],
                  c: physics.Candidate, score: float) -> Trial:
    """Fit ``c`` on top of ``applied``: value, plausibility, change and held-out prediction."""
    param = c.name
    trial = Trial(c, [], score=score)
    k0, k_rr = 0.0, 0.0
    if c.release is not None:
        block, k_rr = physics.condensed_block(ctx.base_model, c.release, current.alpha)
        cond = ctx.fit(physics.with_parameter(current.model, "stiffness", param, [block]),
                       start=current.start)
        theta = cond.alpha[param]
        k0 = 1 / theta - k_rr if theta > 0 else -1.0
        if k0 <= 0:  # condensed estimate unphysical (it ignores mass and damping at the DOF):
            k0 = k_rr  # start the explicit fit from a spring as stiff as the elements there
    try:
        trial.applied, f = _fit_applied(ctx, current, applied, c, param, k0, k_rr)
    except (ShmError, np.linalg.LinAlgError, ValueError) as exc:
        trial.reason = f"fit failed: {exc}"
        return trial
    trial.fit = f
    trial.value = trial.applied[-1].value(f.coefficients[param])
    trial.std = f.std_of(c.family, param)
    ok, why = physics.plausible(c, trial.value)
    if not ok or not _stable(f):
        trial.reason = f"implausible: {why or 'the fitted model is unstable or unphysical'}"
        return trial
    z = significance_of(f, trial.applied[-1])
    if z < np.sqrt(stats.chi2.isf(ctx.significance, 1)):
        trial.reason = f"not significant: {z:.2g}σ"
        return trial
    trial.change = _change(ctx, current, f)
    if trial.change < 2.0:
        trial.reason = (f"negligible: changes no predicted mode by more than 2σ "
                        f"({trial.change:.2g}σ)")
        return trial
    trial.held = ctx.held_out(f)
    return trial


def _fit_applied(ctx: Context, current: Fit, applied: list[physics.Applied],
                 c: physics.Candidate, param: str, k0: float, k_rr: float,
                 rounds: int = 4) -> tuple[list[physics.Applied], Fit]:
    """Fit ``c`` on top of ``applied``; a release is re-centred (k₀ ← k₀ + Δk) and refitted.

    The explicit release is nonlinear through the expansion of its DOF, so the fit started at
    the condensed estimate can stop in a valley (e.g. the element next to a clamp trading
    stiffness with the clamp); restarting from the found spring escapes it. The lowest misfit
    wins.
    """
    best: tuple[list[physics.Applied], Fit] | None = None
    start = current.start
    for _ in range(rounds if c.release is not None else 1):
        trial = applied + [physics.Applied(c, param, k0, k_rr)]
        f = ctx.fit(physics.augment(ctx.base_model, trial), start=start)
        if best is None or f.misfit.T < best[1].misfit.T:
            best = (trial, f)
        dk = f.coefficients.get(param, 0.0)
        if c.release is None or k0 + dk <= 0 or abs(dk) < 1e-3 * k0:
            break
        k0 = k0 + dk
        start = {**f.start, ("stiffness", param): 0.0}
    return best


def evidence(f: Fit, held: list[Prediction]) -> float:
    """χ²-like cost of a fit: held-out predictive deviance plus the CMCM misfit on its χ²
    scale."""
    m = f.misfit
    scale = m.var / (2 * m.mean) if m.mean > 0 and m.var > 0 else 1.0
    return float(sum(p.deviance for p in held) + m.T / scale)


def significance_of(f: Fit, a: physics.Applied) -> float:
    """z of an accepted effect in a fit: value/std, or for a release θ/std(θ)."""
    coef = f.coefficients[a.parameter]
    std = f.std_of(a.candidate.family, a.parameter)
    if not np.isfinite(std) or std <= 0:
        return np.inf
    if a.candidate.release is not None:
        return (a.k_rr + a.value(coef)) / std
    return abs(coef) / std


def prune(ctx: Context, applied: list[physics.Applied], f: Fit, held: list[Prediction],
          out: Diagnosis) -> tuple[list[physics.Applied], Fit, list[Prediction]]:
    """Backward elimination: drop accepted effects that the joint fit no longer supports."""
    limit = np.sqrt(stats.chi2.isf(ctx.significance, 1))
    while len(applied) > 1:
        z = [significance_of(f, a) for a in applied]
        bad = [k for k, a in enumerate(applied)
               if z[k] < limit or not physics.plausible(
                   a.candidate, a.value(f.coefficients[a.parameter]))[0]]
        if not bad:
            break
        k = min(bad, key=lambda i: z[i])
        out.notes.append(f"dropped {applied[k].candidate.name}: not supported once "
                         f"{', '.join(a.candidate.name for a in applied if a is not applied[k])}"
                         " was added")
        applied = applied[:k] + applied[k + 1:]
        f = ctx.fit(physics.augment(ctx.base_model, applied), start=f.start)
        held = ctx.held_out(f)
    return applied, f, held


def final_effects(f: Fit, applied: list[physics.Applied],
                  same: dict[str, tuple[str, ...]] | None = None) -> list[Effect]:
    out = []
    for a in applied:
        c = a.candidate
        out.append(Effect(c.effect, c.location, c.dof, a.value(f.coefficients[a.parameter]),
                          c.units, f.std_of(c.family, a.parameter), c.element, c.to,
                          (same or {}).get(c.name, ())))
    return out


EQUIVALENT = 0.995  # |cos| between two candidates' directions that the data cannot separate


def equivalent(candidates: list[physics.Candidate], u: np.ndarray, k: int) -> tuple[str, ...]:
    """Places of the same effect whose term acts on the data in the same direction as k's."""
    norms = np.linalg.norm(u, axis=0)
    if norms[k] == 0:
        return ()
    cos = np.abs(u.T @ u[:, k]) / np.maximum(norms * norms[k], 1e-300)
    c = candidates[k]
    return tuple(o.location + (f"~{o.to}" if o.to else "") for j, o in enumerate(candidates)
                 if j != k and o.effect == c.effect and o.dof == c.dof and cos[j] >= EQUIVALENT)


def _stable(f: Fit) -> bool:
    """Positive definite K' and M', and the fitted model's modes in the measured band decaying.

    (Modes far above it can carry the noise of the elements' own damping coefficients.)
    """
    K, _, M = (a.toarray() for a in f.matrices())
    ek, em = np.linalg.eigvalsh(K), np.linalg.eigvalsh(M)
    if ek.min() <= -1e-9 * abs(ek).max() or em.min() <= 0:
        return False
    modes = f.modes
    band = modes.frequency_hz <= 1.5 * np.abs(f.measurement.eigenvalues).max() / 2 / np.pi
    return bool(ek.min() > -1e-9 * abs(ek).max() and em.min() > 0
                and np.all(modes.damping_ratio[band] > -1e-9))


def _change(ctx: Context, a: Fit, b: Fit) -> float:
    """Largest change of a predicted eigenvalue between two fits, in measurement σ."""
    pa, pb = predict(a, ctx.measurement, ctx.noise), predict(b, ctx.measurement, ctx.noise)
    cov = eigenvalue_covariance(ctx.measurement.eigenvalues, ctx.noise)
    worst = 0.0
    other = {p.measured: p for p in pb}
    for x in pa:
        y = other.get(x.measured)
        if y is None:
            continue
        la = eigenvalue_from(x.predicted_frequency_hz, x.predicted_damping_ratio)
        lb = eigenvalue_from(y.predicted_frequency_hz, y.predicted_damping_ratio)
        d = np.array([la.real - lb.real, la.imag - lb.imag])
        c = cov[x.measured] + 1e-30 * np.eye(2)
        worst = max(worst, float(np.sqrt(d @ np.linalg.solve(c, d))))
    return worst


def _element_std(ctx: Context, f: Fit) -> dict[str, dict[str, float]]:
    """1σ of the model's own α and γ in fit ``f`` (its first-order covariance)."""
    return {"alpha": {k: f.std_of("stiffness", k) for k in ctx.base_model.stiffness.names},
            "gamma": {k: f.std_of("damping", k) for k in ctx.base_model.damping.names}}


def _element_coefficients(ctx: Context, f: Fit) -> tuple[dict[str, float], dict[str, float]]:
    own_a = set(ctx.base_model.stiffness.names)
    own_g = set(ctx.base_model.damping.names)
    return ({k: v for k, v in f.alpha.items() if k in own_a},
            {k: v for k, v in f.gamma.items() if k in own_g})
