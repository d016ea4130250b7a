"""Every numerical study of the paper, recomputed and set beside the paper's own numbers.

Fig. 2 (4-DOF chain, all of M, C, K), Table 1 (beam, two complete modes, α₁ = 0), Fig. 5–7
(beam, incomplete shapes) and Fig. 8 (Fig. 7 with 0.1 % shape noise, as statistics over seeded
draws). The paper's numbers travel with the package (``shm/data/paper.json``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any

import numpy as np

from shm.engine.cmcm import Measurement, prepare
from shm.engine.modal import Modes, model_modes
from shm.engine.model import Model, load_model
from shm.engine.update import UpdateResult, update

TRANSVERSE = tuple(f"n{k}.uy" for k in range(1, 11))


@cache
def reference() -> dict[str, Any]:
    """The paper's numbers (from ``shm/data/paper.json``)."""
    return json.loads((resources.files("shm") / "data" / "paper.json").read_text())


@dataclass
class Study:
    """One reproduced study: a table of rows and the headline numbers."""

    name: str
    title: str
    columns: list[str]
    rows: list[list[Any]]
    summary: dict[str, Any] = field(default_factory=dict)

    def text(self) -> str:
        cells = [[_fmt(v) for v in row] for row in self.rows]
        widths = [max(len(c), *(len(r[k]) for r in cells)) for k, c in enumerate(self.columns)]
        line = "  ".join(c.rjust(w) for c, w in zip(self.columns, widths, strict=True))
        out = [f"== {self.name}: {self.title}", line, "-" * len(line)]
        out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
        out += [f"   {k}: {_fmt(v)}" for k, v in self.summary.items()]
        return "\n".join(out)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "columns": self.columns,
                "rows": self.rows, "summary": self.summary}


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"
    if isinstance(v, complex):
        return f"{v.real:+.4f}{v.imag:+.4f}i"
    return str(v)


def _relative(est: float, true: float) -> float:
    return (est - true) / true if true else est - true


# ----------------------------------------------------------------------------- 4-DOF chain

def fig2() -> Study:
    """4-DOF chain: eigenvalues to four decimals; all 12 coefficients from 2 measured modes."""
    ref = reference()["fig2"]
    chain = load_model("paper-4dof")
    truth = {k: ref[k] for k in ("alpha", "beta", "gamma")}
    analytical = model_modes(chain)
    true_modes = model_modes(chain, **truth)
    rows: list[list[Any]] = []
    eig_err = 0.0
    for label, modes, printed in (("analytical", analytical, ref["analytical_eigenvalues"]),
                                  ("true", true_modes, ref["true_eigenvalues"])):
        for k, (lam, p) in enumerate(zip(modes.eigenvalues, printed, strict=True)):
            ours = complex(round(lam.real, 4), round(lam.imag, 4))
            eig_err = max(eig_err, abs(ours - complex(*p)))
            rows.append([f"λ{k + 1} {label}", complex(*p), lam, abs(ours - complex(*p))])
    measured = Measurement.of(true_modes.eigenvalues[:2], true_modes.shapes[:, :2],
                              np.arange(chain.ndof))
    result = update(chain, measured, families=("stiffness", "damping", "mass"),
                    total_mass_change=ref["total_mass_change"], weighting="none",
                    estimator="cmcm")
    coef_err = 0.0
    for sym in ("alpha", "beta", "gamma"):
        for key, true in truth[sym].items():
            est = getattr(result, sym)[key]
            coef_err = max(coef_err, abs(est - true))
            rows.append([f"{sym} {key}", true, est, abs(est - true)])
    return Study("fig2", "4-DOF mass–spring–damper, 4 analytical × 2 measured modes, "
                 "Σβₙmₙ = 0.25 exact", ["quantity", "paper / preset", "shm", "|error|"], rows,
                 {"eigenvalues: max |error| at the paper's 4 decimals": eig_err,
                  "coefficients: max |error| (paper: 'a perfect match')": coef_err,
                  "rank": f"{result.solve.rank}/{result.solve.n_free}"})


# ----------------------------------------------------------------------------- beam

@cache
def beam() -> tuple[Model, Modes, dict[str, dict[str, float]]]:
    """The paper beam, its true model's first 4 complex bending modes and the presets."""
    table = reference()["table1"]
    truth = {s: table[f"{s}_preset"] for s in ("alpha", "beta", "gamma")}
    model = load_model("paper-beam")
    return model, model_modes(model, 4, family="bending", **truth), truth


@cache
def beam_baseline():
    return prepare(beam()[0], n_modes=10, family="bending")


def _beam_measurement(dofs: tuple[str, ...] | None, modes: list[int],
                      noise: np.ndarray | None = None) -> Measurement:
    model, true_modes, _ = beam()
    index = np.arange(model.ndof) if dofs is None else model.dof_indices(dofs)
    shapes = true_modes.shapes[index][:, modes]
    if noise is not None:
        shapes = shapes * (1 + noise)
    return Measurement.of(true_modes.eigenvalues[modes], shapes, index)


def _coefficient_rows(result: UpdateResult, truth, symbols) -> tuple[list, float]:
    rows, worst = [], 0.0
    for sym in symbols:
        for key, est in getattr(result, sym).items():
            true = truth[sym][key]
            rel = _relative(est, true)
            if true:
                worst = max(worst, abs(rel))
            rows.append([f"{sym} {key}", true, est, rel])
    return rows, worst


def table1() -> Study:
    """Beam, 10 analytical × 2 complete measured bending modes, α₁ = 0: all 30 coefficients."""
    model, true_modes, truth = beam()
    table = reference()["table1"]
    result = update(beam_baseline(), _beam_measurement(None, [0, 1]),
                    families=("stiffness", "damping", "mass"), fix={"e1.alpha": 0.0},
                    weighting="none", estimator="cmcm")
    rows, worst = [], 0.0
    paper_worst = 0.0
    for sym in ("alpha", "beta", "gamma"):
        for key, est in getattr(result, sym).items():
            true = truth[sym][key]
            paper_est = table[f"{sym}_paper_estimate"][key]
            paper_rel = table[f"{sym}_paper_rel_error"][key]
            rel = _relative(est, true)
            if true:
                worst = max(worst, abs(rel))
                paper_worst = max(paper_worst, abs(paper_rel or 0.0))
            rows.append([f"{sym} {key}", true, paper_est, paper_rel, est, rel])
    return Study("table1", "beam, 10 analytical × 2 complete measured modes, α₁ = 0 exact",
                 ["coefficient", "preset", "paper", "paper rel.err", "shm", "shm rel.err"],
                 rows, {"max relative error, paper": paper_worst,
                        "max relative error, shm": worst,
                        "improvement factor": paper_worst / worst if worst else float("inf"),
                        "rank": f"{result.solve.rank}/{result.solve.n_free}",
                        "condition (column-scaled)": result.solve.condition})


INCOMPLETE = {
    "fig5": ("only the 10 transverse DOFs of 2 modes; M, C, K updated, α₁ = 0",
             TRANSVERSE, [0, 1], ("stiffness", "damping", "mass")),
    "fig6": ("10 transverse DOFs + n3.rz, n4.rz of 2 modes; M, C, K updated, α₁ = 0",
             TRANSVERSE + ("n3.rz", "n4.rz"), [0, 1], ("stiffness", "damping", "mass")),
    "fig7": ("masses not updated (true masses are a model error); 10 transverse DOFs of mode 1",
             TRANSVERSE, [0], ("stiffness", "damping")),
}


def incomplete(name: str) -> Study:
    """Fig. 5–7: our expansion-with-the-updated-model beside the paper's Guyan reduction."""
    title, dofs, modes, families = INCOMPLETE[name]
    _, _, truth = beam()
    symbols = [{"stiffness": "alpha", "damping": "gamma", "mass": "beta"}[f] for f in families]
    fix = {"e1.alpha": 0.0} if "mass" in families else None
    measured = _beam_measurement(dofs, modes)
    results = {method: update(beam_baseline(), measured, families=families, fix=fix,
                              expansion=method, weighting="none", estimator="cmcm")
               for method in ("guyan", "serep", "dynamic")}
    rows_d, worst_d = _coefficient_rows(results["dynamic"], truth, symbols)
    rows_g, worst_g = _coefficient_rows(results["guyan"], truth, symbols)
    worst_s = _coefficient_rows(results["serep"], truth, symbols)[1]
    rows = [[r[0], r[1], g[2], g[3], r[2], r[3]] for r, g in zip(rows_d, rows_g, strict=True)]
    summary = {
        "paper": reference()[name],
        "max relative error, Guyan (the paper's method, recomputed)": worst_g,
        "max relative error, SEREP (one shot)": worst_s,
        "max relative error, shm (expansion by the updated model)": worst_d,
        "max |error|, shm": max(abs(r[2] - r[1]) for r in rows_d),
        "alpha e4 (preset −0.25)": results["dynamic"].alpha["e4"],
        "gamma e4 (preset 5)": results["dynamic"].gamma["e4"],
        "iterations": results["dynamic"].iterations,
    }
    return Study(name, title, ["coefficient", "preset", "Guyan", "Guyan rel.err", "shm",
                               "shm rel.err"], rows, summary)


def fig8(draws: int = 200, seed: int = 8) -> Study:
    """Fig. 7 with each shape entry multiplied by (1 + ε), ε ~ N(0, 0.001): mean ± std."""
    _, dofs, modes, families = INCOMPLETE["fig7"]
    _, _, truth = beam()
    rng = np.random.default_rng(seed)
    samples = []
    for _ in range(draws):
        noise = 1e-3 * rng.standard_normal((len(dofs), len(modes)))
        r = update(beam_baseline(), _beam_measurement(dofs, modes, noise), families=families,
                   expansion="dynamic", weighting="none", estimator="cmcm")
        samples.append([r.alpha[k] for k in r.alpha] + [r.gamma[k] for k in r.gamma])
    s = np.array(samples)
    keys = [("alpha", k) for k in truth["alpha"]] + [("gamma", k) for k in truth["gamma"]]
    mean, std = s.mean(0), s.std(0)
    lo, median, hi = np.percentile(s, [16, 50, 84], axis=0)
    rows = [[f"{sym} {k}", truth[sym][k], float(m), float(sd), float(md), float(a), float(b)]
            for (sym, k), m, sd, md, a, b in zip(keys, mean, std, median, lo, hi, strict=True)]
    n_alpha = len(truth["alpha"])
    unphysical = int(np.count_nonzero((s[:, :n_alpha] <= -1).any(1) | (s[:, n_alpha:] < 0).any(1)))
    a4, g4 = keys.index(("alpha", "e4")), keys.index(("gamma", "e4"))
    return Study("fig8", f"Fig. 7 with 0.1 % proportional shape noise, {draws} seeded draws "
                 f"(seed {seed})",
                 ["coefficient", "preset", "mean", "std", "median", "16 %", "84 %"], rows,
                 {"paper": reference()["fig8"],
                  "alpha e4 mean ± std": f"{mean[a4]:.4f} ± {std[a4]:.4f}",
                  "gamma e4 mean ± std": f"{mean[g4]:.3f} ± {std[g4]:.3f}",
                  "draws with a non-physical value (α ≤ −1 or γ < 0)": unphysical,
                  "elements with std(alpha) > 0.05": [k for (sym, k), sd in
                                                      zip(keys, std, strict=True)
                                                      if sym == "alpha" and sd > 0.05]})


def all_studies(draws: int = 200) -> list[Study]:
    return [fig2(), table1(), incomplete("fig5"), incomplete("fig6"), incomplete("fig7"),
            fig8(draws)]
