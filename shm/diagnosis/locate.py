"""Where a misfit lives: nodes, DOFs and elements ranked two ways.

*Generic local terms*: a spring, dashpot and mass (k, c, m: three coefficients) on every DOF to
the ground, and between every pair of nodes along a DOF, each screened like a candidate — the
part of the weighted CMCM residual it removes once the fitted parameters have had their say (to
first order: the residual projected on its Jacobian columns made orthogonal to the fitted ones;
the best few refitted). Which of k, λc, λ²m carries the best term tells how the misfit scales
with λ. A pair term finds couplings no single place explains (a tie between distant nodes).

*Modal force residuals*: (λ²M' + λC' + K')φ of the updated model with the measured (expanded)
shapes, standardized per DOF by what the measurement noise puts there — the picture on the
structure (``--rrd``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shm.diagnosis import physics
from shm.diagnosis.misfit import Fit, Prediction, extra_jacobian
from shm.engine.measurement import Noise
from shm.engine.model import FAMILIES, Model

LABEL = {"stiffness": "stiffness-like (λ⁰)", "damping": "damping-like (λ¹)",
         "mass": "mass-like (λ²)"}
KIND_SHARE = 0.5  # a kind is in play when it carries at least this share of the misfit


@dataclass(frozen=True)
class Suspect:
    """A ranked place (node, DOF, element) or candidate term where the misfit lives."""

    kind: str  # term | node | dof | element | candidate | kind | force-residual
    id: str
    score: float  # term/node/dof/element: % of the misfit the best local term there removes;
    #               candidate: its χ²₁ score; kind: % of the misfit of that kind;
    #               force-residual: Σ standardized residual²
    share: float  # of the misfit T (force-residual: of the residual map)
    scaling: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if v is not None}


@dataclass(frozen=True)
class Term:
    """A generic local term: k, c and m on one DOF (to the ground) or between two nodes."""

    label: str
    nodes: tuple[str, ...]
    blocks: tuple[physics.Block, ...]  # one per family, in FAMILIES order


def generic_terms(model: Model) -> list[Term]:
    """Ground terms on every free DOF and coupling terms between every pair of nodes."""
    pos = model.dof_position
    out = []
    for d in model.dofs:
        if ":" in d:
            continue
        block = physics._unit_block([pos[d]], [[1.0]])
        out.append(Term(d, (model.node_of(d),), (block,) * 3))
    nodes = list(model.nodes)
    unit = np.array([[1.0, -1.0], [-1.0, 1.0]])
    for i, a in enumerate(nodes):
        for b in nodes[i + 1:]:
            for name in ("ux", "uy", "rz"):
                da, db = f"{a}.{name}", f"{b}.{name}"
                if da in pos and db in pos:
                    block = physics._unit_block([pos[da], pos[db]], unit)
                    out.append(Term(f"{a}~{b}.{name}", (a, b), (block,) * 3))
    return out


def _with_term(model: Model, term: Term, tag: str) -> Model:
    for fam, block in zip(FAMILIES, term.blocks, strict=True):
        model = physics.with_parameter(model, fam, f"{tag}{fam}", [block])
    return model


def _projected(mis, cols: np.ndarray) -> float:
    """‖projection of the residual on span(cols)‖² after removing the fitted directions."""
    u = cols - mis.basis @ (mis.basis.T @ cols)
    if not np.any(u):
        return 0.0
    q, sv, _ = np.linalg.svd(u, full_matrices=False)
    q = q[:, sv > 1e-10 * sv[0]]
    return float(np.sum((q.T @ mis.residual) ** 2))


def linear_removal(f: Fit, terms: list[Term]) -> np.ndarray:
    """Misfit each term would remove to first order (its three columns at the fit)."""
    blocks = [b for t in terms for b in t.blocks]
    power = [0, 1, 2] * len(terms)
    jac = extra_jacobian(f, blocks, power)
    return np.array([_projected(f.misfit, jac[:, 3 * k: 3 * k + 3]) for k in range(len(terms))])


def rank_places(f: Fit, model: Model, refit, top: int = 5,
                refine: int = 12) -> list[Suspect]:
    """Nodes, DOFs, elements and generic terms ranked by the misfit a local term removes.

    Every generic term is screened to first order; the best ``refine`` are refitted
    (``refit(model) -> Fit``) and ranked by what they really remove. A node's score is that of
    the best term acting on it. ``refine=0`` keeps the first-order ranking.
    """
    terms = generic_terms(model)
    total = max(f.misfit.T, 1e-300)
    removal = linear_removal(f, terms) / total
    order = np.argsort(-removal)
    ranked: list[tuple[float, Term, str | None]] = []
    for k in order[:refine]:
        g = refit(_with_term(f.model, terms[k], "@:"))
        ranked.append((1 - g.misfit.T / total, terms[k], _scaling(g, f)))
    ranked += [(float(removal[k]), terms[k], None) for k in order[refine:]]
    ranked.sort(key=lambda t: -t[0])
    out = [Suspect("term", t.label, round(100 * share, 2), share, lab)
           for share, t, lab in ranked[:top]]
    best_node: dict[str, tuple[float, str | None]] = {}
    best_dof: dict[str, float] = {}
    for share, t, lab in ranked:
        for n in t.nodes:
            best_node.setdefault(n, (share, lab))
        if len(t.nodes) == 1:
            best_dof.setdefault(t.label, share)
    nodes = sorted(best_node.items(), key=lambda kv: -kv[1][0])
    out += [Suspect("node", n, round(100 * v, 2), v, lab) for n, (v, lab) in nodes[:top]]
    out += [Suspect("dof", d, round(100 * v, 2), v)
            for d, v in sorted(best_dof.items(), key=lambda kv: -kv[1])[:top]]
    elems = {e: float(np.mean([best_node.get(n, (0.0, None))[0] for n in v.nodes]))
             for e, v in model.elements.items()}
    out += [Suspect("element", e, round(100 * v, 2), v)
            for e, v in sorted(elems.items(), key=lambda kv: -kv[1])[:top]]
    return out


def _scaling(g: Fit, f: Fit) -> str:
    """Which of the term's k, λc, λ²m carries it at the measured eigenvalues."""
    lam = np.abs(f.measurement.eigenvalues).mean()
    part = {fam: abs(g.coefficients.get(f"@:{fam}", 0.0)) * lam**power
            for fam, power in zip(FAMILIES, (0, 1, 2), strict=True)}
    best = max(part, key=part.get)
    return f"{LABEL[best]}, {part[best] / max(sum(part.values()), 1e-300):.0%}"


def force_residuals(f: Fit, model: Model, noise: Noise) -> dict[str, float]:
    """Σ over modes of the standardized modal force residual² per node of ``model``."""
    n = model.ndof
    K, C, M = (a.toarray() for a in f.matrices())
    meas = f.measurement
    shapes = f.shapes
    m_idx = meas.dof_index
    u_idx = np.setdiff1d(np.arange(K.shape[0]), m_idx)
    std_lam = noise.std_eigenvalue(meas.eigenvalues)
    z2 = np.zeros(n)
    for j, lam in enumerate(meas.eigenvalues):
        Q = K + lam * C + lam**2 * M
        r = Q @ shapes[:, j]
        A = Q[:, m_idx]
        if len(u_idx):
            q, _ = np.linalg.qr(Q[:, u_idx])
            A = A - q @ (q.conj().T @ A)
        var = (np.abs(A) ** 2) @ (noise.std_shape[:, j] ** 2)
        var += np.abs((C + 2 * lam * M) @ shapes[:, j]) ** 2 * std_lam[j] ** 2
        z2 += (np.abs(r) ** 2 / np.maximum(var, 1e-30 * max(var.max(), 1e-300)))[:n]
    out: dict[str, float] = {}
    for d, v in zip(model.dofs, z2, strict=True):
        out[model.node_of(d)] = out.get(model.node_of(d), 0.0) + float(v)
    return out


def residual_kinds(terms: list[Suspect], predictions: list[Prediction], noise: Noise
                   ) -> list[Suspect]:
    """The kinds of misfit (families: stiffness λ⁰, damping λ¹, mass λ²), as 'kind' suspects.

    Two readings, since each sees what the other misses: the family carrying the best local
    term of the CMCM residual (``terms``, refitted: their ``scaling``), and how the predicted
    modes (fitted and held out) miss the measured ones — Σ(Δζ/σ_ζ)² against Σ(Δf/σ_f)², in
    units of each mode's measurement std. A damping ratio the element damping absorbs at the
    fitted modes shows only there. Shares are of the reading's own total; kinds below
    :data:`KIND_SHARE` are not listed.
    """
    out: dict[str, float] = {}
    best = next((s for s in terms if s.kind == "term" and s.scaling), None)
    if best is not None:
        family = next(f for f, lab in LABEL.items() if best.scaling.startswith(lab))
        share = float(best.scaling.rsplit(", ", 1)[1].rstrip("%")) / 100
        if share >= KIND_SHARE:
            out[family] = share
    zf = zz = 0.0
    for p in predictions:
        if not np.isfinite(p.predicted_frequency_hz):
            continue
        zf += ((p.predicted_frequency_hz - p.frequency_hz)
               / max(noise.std_frequency_hz[p.measured], 1e-300)) ** 2
        zz += ((p.predicted_damping_ratio - p.damping_ratio)
               / max(noise.std_damping_ratio[p.measured], 1e-300)) ** 2
    if zf + zz > 0 and zz / (zf + zz) >= KIND_SHARE:
        out["damping"] = max(out.get("damping", 0.0), float(zz / (zf + zz)))
    return [Suspect("kind", LABEL[f], round(100 * v, 2), v, LABEL[f])
            for f, v in sorted(out.items(), key=lambda kv: -kv[1])]
