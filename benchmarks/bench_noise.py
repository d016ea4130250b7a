"""Trust in α and γ under noise: bias, scatter, stated std, coverage and the Cramér–Rao bound.

The paper's beam, healthy (element stiffness deviations ~1 %, γ uniform in 0.015–0.025 on
Cₙ = 10⁻³Kₙ), its 4 lowest bending modes measured with stated noise — frequency 0.05 %, damping
ratio 2 %, each complex shape entry multiplied by 1 + ε(n₁ + i n₂) with ε = 0.2 %, 1 % and 3 %
(stated ``std_shape`` ε√2) — on every DOF or on the 10 transverse DOFs an accelerometer
installation measures. Each draw goes through ``shm.update`` from a ``shm.modal/1`` estimate,
as a user's would. The truth's modes come from scipy's state-space eigensolver, and the
Cramér–Rao bound from central differences of those modes (each shape's complex scale a
nuisance, projected out) — neither uses the code under test.

Per element: bias, Monte-Carlo sd, mean reported std, 2σ coverage, the bound's sd, sd/CRB.
Run: ``python benchmarks/bench_noise.py [--draws 200] [--estimator ml|cmcm] [--quick]
[--layout all|uy] [--level EPS]``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import scipy.linalg as sl

import shm  # noqa: F401  (single-threaded BLAS before numpy loads)
from shm.engine.cmcm import prepare
from shm.engine.model import load_model
from shm.engine.update import update
from shm.simulate.estimates import NoiseLevels, add_noise, stated_estimate

F_NOISE, Z_NOISE = 5e-4, 0.02
LEVELS = (0.002, 0.01, 0.03)
N_MODES = 4


def healthy(model, seed: int = 1) -> tuple[dict, dict]:
    rng = np.random.default_rng(seed)
    alpha = {e: 0.01 * rng.standard_normal() for e in model.stiffness.names}
    gamma = {e: rng.uniform(0.015, 0.025) for e in model.damping.names}
    return alpha, gamma


def bending_modes(model, alpha: dict, gamma: dict) -> tuple[np.ndarray, np.ndarray]:
    """The lowest transverse-dominated complex modes, from scipy's state-space eigensolver."""
    K, C, M = (a.toarray() for a in model.matrices(alpha, None, gamma))
    n = K.shape[0]
    z = np.zeros((n, n))
    lam, vec = sl.eig(np.block([[z, np.eye(n)], [-np.linalg.solve(M, K),
                                                  -np.linalg.solve(M, C)]]))
    keep = lam.imag > 0
    lam, phi = lam[keep], vec[:n, keep]
    ux = [k for k, d in enumerate(model.dofs) if d.endswith(".ux")]
    uy = [k for k, d in enumerate(model.dofs) if d.endswith(".uy")]
    bending = np.linalg.norm(phi[uy], axis=0) > np.linalg.norm(phi[ux], axis=0)
    lam, phi = lam[bending], phi[:, bending]
    order = np.argsort(np.abs(lam))[:N_MODES]
    return lam[order], phi[:, order]


def crb(model, alpha: dict, gamma: dict, index: np.ndarray, eps: float) -> np.ndarray:
    """sd of each coefficient at the Cramér–Rao bound: Fisher information of f, ζ and shape
    entries at their noise, by central differences, each shape's complex scale a nuisance."""
    lam0, phi0 = bending_modes(model, alpha, gamma)
    names = [("a", e) for e in model.stiffness.names] + [("g", e) for e in model.damping.names]

    def data(a: dict, g: dict) -> tuple[np.ndarray, np.ndarray]:
        lam, phi = bending_modes(model, a, g)
        phi = phi[index]
        ref = phi0[index]
        phi = phi * (np.sum(ref.conj() * phi, 0).conj() / np.sum(np.abs(phi) ** 2, 0))
        return lam, phi

    f0, z0 = np.abs(lam0) / 2 / np.pi, -lam0.real / np.abs(lam0)
    ref = phi0[index]
    sd_shape = eps * np.abs(ref)  # each of Re, Im; entries without motion carry no data
    sd_shape = np.where(np.abs(ref) > 1e-9 * np.abs(ref).max(0), sd_shape, np.inf)
    cols = []
    for kind, e in names:
        h = 1e-6 if kind == "a" else 1e-5
        out = []
        for sign in (1, -1):
            a, g = dict(alpha), dict(gamma)
            (a if kind == "a" else g)[e] += sign * h
            lam, phi = data(a, g)
            f, z = np.abs(lam) / 2 / np.pi, -lam.real / np.abs(lam)
            out.append(np.concatenate([f / (F_NOISE * f0), z / (Z_NOISE * z0),
                                       (phi.real / sd_shape).ravel(),
                                       (phi.imag / sd_shape).ravel()]))
        cols.append((out[0] - out[1]) / (2 * h))
    J = np.column_stack(cols)
    nuisance = []  # each mode's complex scale: d(c·φ)/dc at c = 1, re and im
    m = len(index)
    for j in range(N_MODES):
        for unit in (1.0, 1j):
            d = np.zeros((m, N_MODES), complex)
            d[:, j] = unit * ref[:, j]
            nuisance.append(np.concatenate([np.zeros(2 * N_MODES), (d.real / sd_shape).ravel(),
                                            (d.imag / sd_shape).ravel()]))
    Nu = np.column_stack(nuisance)
    P = np.eye(len(J)) - Nu @ np.linalg.pinv(Nu)
    fisher = J.T @ P @ J
    return np.sqrt(np.diag(np.linalg.inv(fisher)))


def draw_estimate(model, lam: np.ndarray, phi: np.ndarray, dofs, index, eps: float,
                  rng: np.random.Generator):
    """A noisy ``shm.modal/1`` estimate stating its noise (complex shape std ε√2)."""
    levels = NoiseLevels(F_NOISE, Z_NOISE, eps * np.sqrt(2))
    f, z, shapes = add_noise(np.abs(lam) / 2 / np.pi, -lam.real / np.abs(lam), phi[index],
                             levels, rng)
    return stated_estimate(model.name, dofs, f, z, shapes, levels)


def study(model, base, layout: str, eps: float, draws: int, estimator: str,
          seed: int = 7) -> dict:
    alpha, gamma = healthy(model)
    lam, phi = bending_modes(model, alpha, gamma)
    dofs = [d for d in model.dofs if layout == "all" or d.endswith(".uy")]
    index = model.dof_indices(dofs)
    labels = [f"{e}.alpha" for e in model.stiffness.names] + \
        [f"{e}.gamma" for e in model.damping.names]
    truth = np.array([alpha[e] for e in model.stiffness.names]
                     + [gamma[e] for e in model.damping.names])
    rng = np.random.default_rng(seed)
    xs, sds, failed, seconds = [], [], 0, 0.0
    tty = sys.stderr.isatty()
    for k in range(draws):
        est = draw_estimate(model, lam, phi, dofs, index, eps, rng)
        t0 = time.perf_counter()
        r = update(base, est, estimator=estimator)
        seconds += time.perf_counter() - t0
        failed += not r.success
        xs.append([r.alpha[e] for e in model.stiffness.names]
                  + [r.gamma[e] for e in model.damping.names])
        sds.append([r.std["alpha"][e] for e in model.stiffness.names]
                   + [r.std["gamma"][e] for e in model.damping.names])
        if tty:
            print(f"\r  {layout} {eps:.1%}: draw {k + 1}/{draws}", end="", file=sys.stderr)
    if tty:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr)
    xs, sds = np.array(xs), np.array(sds)
    err = xs - truth
    bound = crb(model, alpha, gamma, index, eps)
    return {"labels": labels, "bias": err.mean(0), "sd": err.std(0, ddof=1),
            "reported": sds.mean(0), "coverage": np.mean(np.abs(err) <= 2 * sds, axis=0),
            "crb": bound, "failed": failed, "ms": 1e3 * seconds / draws, "draws": draws}


def monte_carlo_std(s: dict) -> dict[str, np.ndarray]:
    """The Monte-Carlo std of each figure of ``s`` (its own uncertainty over ``draws``): the
    bias's sd/√n, the coverage's binomial √(c(1−c)/n), the sd's relative 1/√(2(n−1))."""
    n = s["draws"]
    c = s["coverage"]
    return {"bias": s["sd"] / np.sqrt(n), "coverage": np.sqrt(np.maximum(c * (1 - c), 1 / n) / n),
            "sd": s["sd"] / np.sqrt(2 * (n - 1))}


def verdicts(s: dict) -> dict[str, str]:
    """Each criterion over every coefficient: 'yes', 'NO', or 'NO (within 2 MC std)' when
    every failing figure is within 2 of its Monte-Carlo std of the bound."""
    mc = monte_carlo_std(s)
    bias_bound = np.maximum(0.25 * s["sd"], 0.005)
    ratio, rel = s["reported"] / s["sd"], mc["sd"] / s["sd"]
    criteria = {  # (holds, holds within 2 MC std)
        "|bias| ≤ 0.25 sd or 0.005": (np.abs(s["bias"]) <= bias_bound,
                                      np.abs(s["bias"]) - 2 * mc["bias"] <= bias_bound),
        "reported std within 30 % of sd": (np.abs(ratio - 1) <= 0.3,
                                           np.abs(ratio - 1) - 2 * ratio * rel <= 0.3),
        "2σ coverage 90–99 %": ((s["coverage"] >= 0.90) & (s["coverage"] <= 0.99),
                                (s["coverage"] + 2 * mc["coverage"] >= 0.90)
                                & (s["coverage"] - 2 * mc["coverage"] <= 0.99)),
        "sd ≤ 1.5 CRB": (s["sd"] <= 1.5 * s["crb"], s["sd"] - 2 * mc["sd"] <= 1.5 * s["crb"]),
    }
    return {k: "yes" if ok.all() else "NO (within 2 MC std)" if near.all() else "NO"
            for k, (ok, near) in criteria.items()}


def print_study(layout: str, eps: float, s: dict, draws: int) -> None:
    print(f"\n== {layout} DOFs, shape noise {eps:.1%}: {draws} draws, "
          f"{s['ms']:.2f} ms per update, {s['failed']} reported a failed fit")
    mc = monte_carlo_std(s)
    print(f"{'coefficient':>12} {'bias':>9} {'± MC':>7} {'MC sd':>9} {'std':>9} {'2σ cov':>7} "
          f"{'± MC':>6} {'CRB':>9} {'sd/CRB':>7}")
    for k, lab in enumerate(s["labels"]):
        print(f"{lab:>12} {s['bias'][k]:>+9.4f} {mc['bias'][k]:>7.4f} {s['sd'][k]:>9.4f} "
              f"{s['reported'][k]:>9.4f} {s['coverage'][k]:>7.1%} {mc['coverage'][k]:>6.1%} "
              f"{s['crb'][k]:>9.4f} {s['sd'][k] / s['crb'][k]:>7.2f}")
    print(f"  (± MC: the figure's own Monte-Carlo std over {draws} draws; the MC sd's is "
          f"{1 / np.sqrt(2 * (draws - 1)):.1%} of it)")
    print("  " + "; ".join(f"{k}: {v}" for k, v in verdicts(s).items()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--estimator", default="ml", choices=["ml", "cmcm"])
    ap.add_argument("--quick", action="store_true", help="40 draws, 0.2 %% and 1 %% only")
    ap.add_argument("--layout", choices=["all", "uy"], action="append",
                    help="only this layout (repeatable; default both)")
    ap.add_argument("--level", type=float, action="append", metavar="EPS",
                    help="only this shape noise, e.g. 0.01 (repeatable; default 0.002 0.01 0.03)")
    args = ap.parse_args()
    draws = 40 if args.quick else args.draws
    levels = args.level or (LEVELS[:2] if args.quick else LEVELS)
    model = load_model("paper-beam")
    base = prepare(model, n_modes=10, family="bending")
    print(f"estimator {args.estimator}; noise: f {F_NOISE:.2%}, ζ {Z_NOISE:.0%}, shape ε as "
          "below (each complex entry × (1 + ε(n₁ + i n₂)))")
    for layout in args.layout or ("all", "uy"):
        for eps in levels:
            print_study(layout, eps, study(model, base, layout, eps, draws, args.estimator),
                        draws)


if __name__ == "__main__":
    main()
