"""CMCM engine benchmark: update time on the paper beam and a ≥10,000-DOF frame, and CMCM
against sensitivity-based iterative updating (scipy.optimize.least_squares) on the beam.

Run: ``python benchmarks/bench_engine.py [--quick]``. Prints its figures; compares ratios
measured within this one run (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import scipy.optimize as so

import shm  # noqa: F401  (single-threaded BLAS before numpy loads)
from shm.engine import generate
from shm.engine.cmcm import Measurement, Parameters, constraint_rows, prepare, solve_cmcm
from shm.engine.cmcm_check import cmcm_statistics
from shm.engine.modal import complex_modes, model_modes
from shm.engine.model import model_from_dict
from shm.engine.paper import beam, beam_baseline
from shm.engine.update import WARM_EVALUATIONS, measured_with_noise, update
from shm.simulate.estimates import NoiseLevels, add_noise, stated_estimate

NOISE = NoiseLevels(frequency=5e-4, damping=0.02, shape=5e-3)  # the frame's noisy estimate


def median_time(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def max_error(result, truth: dict[str, dict[str, float]]) -> float:
    return max(abs(getattr(result, s)[k] - v) for s in ("alpha", "gamma")
               for k, v in truth[s].items())


def beam_updates(repeat: int) -> None:
    model, modes, truth = beam()
    truth = {"alpha": truth["alpha"], "gamma": truth["gamma"]}
    sk = model_modes(model, 4, family="bending", **truth)  # masses exact: a fair comparison
    light = {"alpha": truth["alpha"], "gamma": {e: 0.02 for e in truth["gamma"]}}
    lk = model_modes(model, 4, family="bending", **light)  # ζ 0.3–8 %, not 7–27 %
    base = beam_baseline()
    params = Parameters.of(model, ("stiffness", "damping"))
    A, b = constraint_rows(model, params, None, None)
    print("== paper beam (30 DOFs), stiffness+damping (20 unknowns), masses fixed")
    uy = [f"n{k}.uy" for k in range(1, 11)]
    for label, dofs, n, case, true in (
            ("4 complete modes", None, 4, sk, truth), ("2 complete modes", None, 2, sk, truth),
            ("1 mode, 10 transverse DOFs", uy, 1, sk, truth),
            ("4 modes, 10 uy, light damping", uy, 4, lk, light)):
        index = np.arange(model.ndof) if dofs is None else model.dof_indices(dofs)
        meas = Measurement.of(case.eigenvalues[:n], case.shapes[index][:, :n], index)
        method = "complete" if dofs is None else "dynamic"
        t_bare, _ = median_time(lambda m=meas, k=method: solve_cmcm(
            base, m, params, A, b, k, "none"), repeat)
        sol = solve_cmcm(base, meas, params, A, b, method, "none")
        _, noise = measured_with_noise(model, meas, None)
        t_std, _ = median_time(lambda s=sol, m=meas, z=noise: cmcm_statistics(
            s, m, z, params, A), repeat)  # its std and fit test alone
        t_cmcm, r = median_time(lambda m=meas: update(base, m, weighting="none",
                                                      estimator="cmcm"), repeat)
        t_ml, rm = median_time(lambda m=meas: update(base, m, weighting="none"), repeat)
        warm = dict(zip(rm.labels, rm.x, strict=True))
        t_warm, _ = median_time(lambda m=meas, w=warm: update(base, m, initial=w,
                                                            weighting="none"), repeat)
        print(f"  {label:<28} CMCM alone {t_bare * 1e3:7.3f} ms, its std and fit test "
              f"{t_std * 1e3:6.3f} ms (together {(t_bare + t_std) / t_bare:.2f}×); update() "
              f"with them {t_cmcm * 1e3:7.3f} ms; maximum likelihood "
              f"{t_ml * 1e3:7.3f} ms ({rm.evaluations} model evaluations, {rm.expansion} "
              f"expansion ×{rm.iterations}), warm-started "
              f"{t_warm * 1e3:6.3f} ms; max |error| {max_error(r, true):.1e} / "
              f"{max_error(rm, true):.1e}")
    t, _ = median_time(lambda: prepare(model, n_modes=10, family="bending"), repeat)
    print(f"  baseline precompute (10 bending modes): median {t * 1e3:.3f} ms")


def sensitivity_comparison(repeat: int) -> None:
    """Iterative updating that re-solves the eigenproblem at every evaluation (the usual way)."""
    model, _, truth = beam()
    truth = {"alpha": truth["alpha"], "gamma": truth["gamma"]}
    measured = model_modes(model, 2, family="bending", **truth)
    n_a, n_g = model.stiffness.n, model.damping.n
    base = beam_baseline()
    meas = Measurement.of(measured.eigenvalues, measured.shapes, np.arange(model.ndof))

    def residual(x):
        K, C, M = model.matrices(dict(zip(model.stiffness.names, x[:n_a], strict=True)), None,
                                 dict(zip(model.damping.names, x[n_a:], strict=True)))
        modes = complex_modes(K.toarray(), C.toarray(), M.toarray(), model.dofs, 6)
        out = []
        for lam_m, phi_m in zip(measured.eigenvalues, measured.shapes.T, strict=True):
            k = int(np.argmin(np.abs(modes.eigenvalues - lam_m)))
            lam, phi = modes.eigenvalues[k], modes.shapes[:, k]
            phi = phi * (np.vdot(phi, phi_m) / np.vdot(phi, phi))  # best complex scale
            out += [(lam.real - lam_m.real) / abs(lam_m), (lam.imag - lam_m.imag) / abs(lam_m)]
            out += list((phi - phi_m).real) + list((phi - phi_m).imag)
        return np.array(out)

    def sensitivity():
        return so.least_squares(residual, np.zeros(n_a + n_g), x_scale=1.0, xtol=1e-14,
                                ftol=1e-14, gtol=1e-14)

    t_s, sol = median_time(sensitivity, max(1, repeat // 10))
    est = {"alpha": dict(zip(model.stiffness.names, sol.x[:n_a], strict=True)),
           "gamma": dict(zip(model.damping.names, sol.x[n_a:], strict=True))}
    err_s = max(abs(est[s][k] - v) for s in truth for k, v in truth[s].items())
    t_c, r = median_time(lambda: update(base, meas, weighting="none", estimator="cmcm"), repeat)
    err_c = max_error(r, truth)
    t_m, rm = median_time(lambda: update(base, meas), repeat)
    print("== beam, 2 complete modes, stiffness+damping: CMCM vs sensitivity-based updating")
    print(f"  sensitivity (least_squares, {sol.nfev} evaluations + Jacobians, eigen-solve each):"
          f" {t_s * 1e3:9.1f} ms   max |error| {err_s:.2e}")
    print(f"  CMCM (baseline precomputed):{'':>38} {t_c * 1e3:9.3f} ms   max |error| "
          f"{err_c:.2e}")
    print(f"  CMCM is {t_s / t_c:,.0f}x faster, error ratio sensitivity/CMCM "
          f"{err_s / max(err_c, 1e-300):.3g}")
    print(f"  CMCM refined to maximum likelihood (exact modal derivatives, followed modes):"
          f" {t_m * 1e3:7.3f} ms ({t_s / t_m:,.0f}x faster than least_squares), max |error| "
          f"{max_error(rm, truth):.2e}")


def grouped_frame(bays: int, storeys: int, divisions: int, n_groups: int
                  ) -> tuple[dict, dict[str, list[str]]]:
    """A plane frame's document (element-proportional damping), its members gathered in order
    into about ``n_groups`` groups, each a stiffness and a damping parameter; and the groups."""
    doc = generate.plane_frame(bays, storeys, divisions=divisions,
                               damping={"type": "element-proportional", "factor": 2e-4})
    members = list(dict.fromkeys(e.rsplit("_", 1)[0] for e in doc["elements"]))
    chunk = -(-len(members) // n_groups)
    groups = {f"g{k + 1}": [e for m in members[k * chunk:(k + 1) * chunk]
                            for e in doc["elements"] if e.rsplit("_", 1)[0] == m]
              for k in range(n_groups)}
    groups = {g: v for g, v in groups.items() if v}
    doc["parameters"] = {"stiffness": groups, "damping": groups, "mass": "none"}
    return doc, groups


def column_line_translations(model) -> list[str]:
    """The ux and uy DOFs of a frame's outer and middle column lines, above the ground."""
    xs = sorted({v[0] for v in model.nodes.values()})
    lines = {xs[0], xs[len(xs) // 2], xs[-1]}
    return [f"{n}.{d}" for n, v in model.nodes.items() if v[0] in lines and v[1] > 0
            for d in ("ux", "uy")]


def large_frame(repeat: int, quick: bool, draws: int = 5, storeys: int | None = None) -> None:
    storeys = storeys or (8 if quick else 30)  # 474 DOFs each: 30 → 14,220, 22 → 10,428
    doc, groups = grouped_frame(10, storeys, 8, 120 if not quick else 40)
    t0 = time.perf_counter()
    model = model_from_dict(doc)
    t_build = time.perf_counter() - t0
    rng = np.random.default_rng(3)
    truth = {"alpha": {g: float(rng.normal(0, 0.02)) for g in groups},
             "gamma": {g: float(abs(rng.normal(0, 0.5))) for g in groups}}
    truth["alpha"]["g7"] = -0.3
    t0 = time.perf_counter()
    measured = model_modes(model, 4, **truth)
    t_truth = time.perf_counter() - t0
    meas = Measurement.of(measured.eigenvalues, measured.shapes, np.arange(model.ndof))
    t0 = time.perf_counter()
    base = prepare(model, n_modes=40)
    t_base = time.perf_counter() - t0
    t_upd, r = median_time(lambda: update(base, meas, estimator="cmcm"), repeat)
    t_ml, rm = median_time(lambda: update(base, meas), max(1, repeat // 3))
    print(f"== plane frame: {model.ndof} DOFs, {len(model.elements)} elements, "
          f"{len(groups)} parameter groups × (stiffness, damping) = {len(r.labels)} unknowns")
    print(f"  40 analytical × 4 measured modes = {r.n_equations} real equations; rank "
          f"{r.solve.rank}/{r.solve.n_free}, condition {r.solve.condition:.3g}")
    print(f"  model build {t_build:.2f} s; truth modes {t_truth:.2f} s (residual "
          f"{measured.residuals.max():.1e})")
    print(f"  one-time baseline cost (40 modes by shift-invert + projections): {t_base:.2f} s")
    print(f"  one stiffness+damping update, CMCM with its std: median {t_upd * 1e3:.2f} ms   "
          f"max |error| {max_error(r, truth):.2e}")
    print(f"  maximum likelihood (the default): median {t_ml:.2f} s, {rm.evaluations} model "
          f"evaluations (sparse LU per mode and step)   max |error| {max_error(rm, truth):.2e}")
    # the realistic path: translations at three column lines, stated noise
    dofs = column_line_translations(model)
    shapes = measured.shapes[model.dof_indices(dofs)]

    def noisy():
        f, z, phi = add_noise(measured.frequency_hz, measured.damping_ratio, shapes, NOISE, rng)
        return stated_estimate(model.name, dofs, f, z, phi, NOISE)

    def line(r, seconds: float) -> str:
        worst = max(abs(r.alpha[g] - truth["alpha"][g]) / r.std["alpha"][g] for g in groups)
        return (f"{seconds:.1f} s, {r.evaluations} evaluations ({r.jacobians} with derivative "
                f"solves), success {r.success}, worst |α − truth| / std {worst:.1f}")

    exact = stated_estimate(model.name, dofs, measured.frequency_hz, measured.damping_ratio,
                            shapes, NOISE)
    start = update(base, exact, estimator="cmcm")  # what the refinement could start from
    print(f"  at {len(dofs)} translations of 3 column lines, CMCM's one-shot answer (SEREP) "
          f"from exact modes: max |α − truth| "
          f"{max(abs(start.alpha[g] - truth['alpha'][g]) for g in groups):.3g} — the refinement "
          "starts from the baseline instead")
    t0 = time.perf_counter()
    r = update(base, exact)
    print(f"  maximum likelihood there from exact modes (noise stated): "
          f"{line(r, time.perf_counter() - t0)}, max |error| {max_error(r, truth):.1e}")
    print(f"  maximum likelihood at {len(dofs)} translations of 3 column lines, {draws} noisy "
          f"estimates (f {NOISE.frequency:.2%}, ζ {NOISE.damping:.0%}, shapes "
          f"{NOISE.shape:.1%}), each from cold:")
    answers, times = [], []
    for k in range(draws):
        t0 = time.perf_counter()
        r = update(base, noisy())
        t = time.perf_counter() - t0
        times.append(t)
        undetermined = sum(r.std["gamma"][g] > 0.5 for g in groups)
        print(f"    {k + 1}: {line(r, t)}, {undetermined} of {len(groups)} γ with std > 0.5; "
              f"{r.message[:80]}")
        answers.append(r)
    evaluations = [r.evaluations for r in answers]
    seconds = sorted(times)
    print(f"  {sum(r.success for r in answers)} of {draws} succeeded; evaluations "
          f"{evaluations}: {sum(e > 20 for e in evaluations)} of {draws} crawled past 20 "
          f"(a curved valley); median {seconds[len(seconds) // 2]:.1f} s, slowest "
          f"{seconds[-1]:.1f} s")
    last = next((r for r in answers if r.success), None)
    if last is not None:  # as the service would: each next estimate from the last success
        print(f"  the next {draws} noisy estimates, each resumed from the last success "
              f"(given up for a cold start at a first step beyond the trust region, or after "
              f"{WARM_EVALUATIONS} evaluations):")
        for k in range(draws):
            t0 = time.perf_counter()
            rw = update(base, noisy(), initial=last)  # as the service does: resumed
            print(f"    {k + 1}: {line(rw, time.perf_counter() - t0)}")
            last = rw if rw.success else last


def service_path(n: int) -> None:
    """Warm updates as the service makes them: a stream of simulated estimates of the paper
    beam at its 20 translations (``shm simulate``'s noise), each update resumed from the
    previous one (``initial=`` its result: its answer and the modes it followed); for
    comparison, a second chain started from the previous answer's values alone. The two chains
    take turns estimate by estimate, so that a shared host's slow minutes weigh on both."""
    from shm.simulate.estimates import Scenario, Simulator

    base = prepare(beam()[0], n_modes=10, family="bending")
    dofs = tuple(f"n{k}.{d}" for k in range(1, 11) for d in ("ux", "uy"))
    sim = Simulator(Scenario(count=n + 20, seed=4, dofs=dofs))
    estimates = [sim.estimate(k) for k in range(n + 20)]
    print(f"== the service's path: {n} warm updates of the beam at 20 translations, 4 noisy "
          "modes (the two chains alternate)")
    last = {True: None, False: None}  # each chain's last result (True: resumed from it)
    seen = {True: [], False: []}  # (seconds, evaluations, Jacobians) past the cold start
    for k, est in enumerate(estimates):
        for resume, prev in last.items():
            start = prev if resume or prev is None else dict(zip(prev.labels, prev.x,
                                                                 strict=True))
            t0 = time.perf_counter()
            r = update(base, est, initial=start)
            if k >= 20:
                seen[resume].append((time.perf_counter() - t0, r.evaluations, r.jacobians))
            last[resume] = r
    for resume, rows in seen.items():
        seconds, evaluations, jacobians = np.array(rows).T
        q = np.percentile(seconds, [25, 50, 75]) * 1e3
        how = "resumed from the last result" if resume else "from the last values alone"
        print(f"  {how}: median {q[1]:.2f} ms (quartiles {q[0]:.2f}–{q[2]:.2f}), "
              f"{evaluations.mean():.2f} model evaluations and {jacobians.mean():.2f} "
              "Jacobians on average")


def mid_frames(repeat: int) -> None:
    """Plane frames of 48–666 DOFs, 4 noisy modes at the translations of three column lines
    (stated noise), one group per few members × (α, γ): a cold update's median time, by
    default and — up to 300 DOFs — with the modes followed the other way (dense batched
    solves above ``following.DENSE_LIMIT``, sparse LU below: the crossover; the dense way was
    the default up to 1,500 DOFs, 73 s an update at 666)."""
    import shm.engine.following as following
    import shm.engine.likelihood as likelihood

    print("== plane frames on their translations (4 noisy modes, each update from cold): "
          "the default against the other way of following the modes")
    for bays, storeys, divisions, n_groups in ((2, 2, 2, 8), (3, 3, 2, 12), (4, 3, 3, 16),
                                                (6, 3, 3, 16), (10, 3, 4, 16)):
        doc, groups = grouped_frame(bays, storeys, divisions, n_groups)
        model = model_from_dict(doc)
        rng = np.random.default_rng(3)
        truth = {"alpha": {g: float(rng.normal(0, 0.02)) for g in groups},
                 "gamma": {g: float(abs(rng.normal(0, 0.5))) for g in groups}}
        measured = model_modes(model, 4, **truth)
        base = prepare(model, n_modes=min(40, model.ndof - 2))
        dofs = column_line_translations(model)
        f, z, phi = add_noise(measured.frequency_hz, measured.damping_ratio,
                              measured.shapes[model.dof_indices(dofs)], NOISE, rng)
        est = stated_estimate(model.name, dofs, f, z, phi, NOISE)
        update(base, est)  # the parameterization and the baseline's modes, once
        t, r = median_time(lambda b=base, e=est: update(b, e), repeat)
        line = (f"  {model.ndof:4d} DOFs, {len(groups)} groups, {len(dofs)} translations: "
                f"{t * 1e3:.0f} ms, {r.evaluations} evaluations, success {r.success}")
        if model.ndof <= 300:  # the other way of following the modes
            limit = following.DENSE_LIMIT
            dense = model.ndof > limit
            following.DENSE_LIMIT = likelihood.DENSE_LIMIT = 10**9 if dense else 0
            try:
                model.memo.clear()
                update(base, est)
                t_other, ro = median_time(lambda b=base, e=est: update(b, e), repeat)
            finally:
                following.DENSE_LIMIT = likelihood.DENSE_LIMIT = limit
                model.memo.clear()
            line += (f" ({'sparse' if dense else 'dense'} follow: the default); "
                     f"{'dense' if dense else 'sparse'} follow {t_other * 1e3:.0f} ms "
                     f"({t_other / t:.2f}×), χ² {ro.chi2:.6g} against {r.chi2:.6g}")
        print(line)
        if model.ndof > 300:  # the 'cmcm' estimator there: its expansion's bias (README)
            c = update(base, est, estimator="cmcm", expansion="serep")
            z = [abs(c.alpha[g] - truth["alpha"][g]) / c.std["alpha"][g] for g in groups]
            print(f"    the 'cmcm' estimator there (SEREP): |α − truth| / std {min(z):.0f}–"
                  f"{max(z):.0f}, success {c.success}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="smaller frame, fewer repeats")
    parser.add_argument("--frame-draws", type=int, default=None, metavar="N",
                        help="noisy estimates of the large frame, each from cold (default 5; "
                             "2 with --quick)")
    parser.add_argument("--frame-only", action="store_true", help="only the large frame")
    parser.add_argument("--storeys", type=int, default=None, metavar="N",
                        help="the large frame's storeys, 474 DOFs each (default 30: 14,220 DOFs; "
                             "8 with --quick; 22: 10,428)")
    args = parser.parse_args()
    repeat = 5 if args.quick else 50
    if not args.frame_only:
        beam_updates(repeat)
        service_path(40 if args.quick else 200)
        sensitivity_comparison(repeat)
        mid_frames(3 if args.quick else 5)
    draws = args.frame_draws or (2 if args.quick else 5)
    large_frame(max(3, repeat // 5), args.quick, draws, args.storeys)


if __name__ == "__main__":
    main()
