"""Where a misfit lives: nodes, DOFs and elements ranked two ways.

*Local terms*: at every node, a generic symmetric stiffness, damping and mass term on the node's
DOFs (ground springs, dashpots, masses and their couplings) is screened like a candidate: the
part of the weighted CMCM residual it could remove once the fitted parameters have had their
say (the residual projected on its Jacobian columns made orthogonal to the fitted ones). Which
family removes most tells how the misfit scales with λ (K: λ⁰, C: λ¹, M: λ²).

*Modal force residuals*: (λ²M' + λC' + K')φ of the updated model with the measured (expanded)
shapes, standardized per DOF by what the measurement noise puts there — the picture on the
structure (``--rrd``).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations_with_replacement
from typing import Any

import numpy as np
from scipy import stats

from shm import physics
from shm.cmcm import Parameters
from shm.misfit import Fit, Noise, weights_problem
from shm.model import FAMILIES, Model

LABEL = {"stiffness": "stiffness-like (λ⁰)", "damping": "damping-like (λ¹)",
         "mass": "mass-like (λ²)"}


@dataclass(frozen=True)
class Suspect:
    """A ranked place (node, DOF, element) or candidate term where the misfit lives."""

    kind: str
    id: str
    score: float  # −log₁₀ p of the misfit a local term there removes (capped at 300)
    share: float  # of the misfit T
    scaling: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if v is not None}


def _local_blocks(model: Model) -> list[tuple[str, str, str, physics.Block]]:
    """(node, dof pair, family, unit block) for every local term of every node."""
    out = []
    for node in model.nodes:
        idx = [k for k, d in enumerate(model.dofs) if model.node_of(d) == node and ":" not in d]
        for a, b in combinations_with_replacement(idx, 2):
            mat = np.zeros((2, 2)) if a != b else np.ones((1, 1))
            dofs = [a, b] if a != b else [a]
            if a != b:
                mat[0, 1] = mat[1, 0] = 1.0
            pair = f"{model.dofs[a]}~{model.dofs[b]}" if a != b else model.dofs[a]
            for fam in FAMILIES:
                out.append((node, pair, fam, physics._unit_block(dofs, mat)))
    return out


def _projected(mis, cols: np.ndarray) -> float:
    """‖projection of the residual on span(cols)‖² after removing the fitted directions."""
    u = cols - mis.basis @ (mis.basis.T @ cols)
    if not np.any(u):
        return 0.0
    q, rr = np.linalg.qr(u)
    keep = np.abs(np.diag(rr)) > 1e-10 * np.abs(np.diag(rr)).max()
    return float(np.sum((q[:, keep].T @ mis.residual) ** 2))


def rank_places(f: Fit, model: Model, top: int = 5) -> list[Suspect]:
    """Nodes, DOFs and elements of ``model`` ranked by the local terms' misfit removal."""
    terms = _local_blocks(model)
    aug = f.model
    for k, (_, _, fam, block) in enumerate(terms):
        aug = physics.with_parameter(aug, fam, f"@{k}", [block])
    problem = weights_problem(f, aug)
    entries = list(Parameters.of(aug, FAMILIES).entries)
    start = f.start
    _, jac = problem.real_residual(np.array([start.get(e, 0.0) for e in entries]))
    mis = f.misfit
    pad = len(mis.residual) - jac.shape[0]
    cols = np.vstack([jac[:, [entries.index((fam, f"@{k}")) for k, (_, _, fam, _) in
                               enumerate(terms)]], np.zeros((pad, len(terms)))])
    scale = mis.var / (2 * mis.mean) if mis.mean > 0 and mis.var > 0 else 1.0
    total = max(mis.T, 1e-300)

    def suspect(kind: str, key: str, sel: list[int], label: bool) -> Suspect:
        removed = _projected(mis, cols[:, sel])
        p = stats.chi2.sf(removed / scale, len(sel))
        scaling = None
        if label:
            parts = {fam: _projected(mis, cols[:, [k for k in sel if terms[k][2] == fam]])
                     for fam in FAMILIES}
            best = max(parts, key=parts.get)
            scaling = f"{LABEL[best]}, {parts[best] / max(removed, 1e-300):.0%}"
        return Suspect(kind, key, float(min(-np.log10(max(p, 1e-300)), 300.0)),
                       removed / total, scaling)

    nodes = [suspect("node", n, [k for k, t in enumerate(terms) if t[0] == n], True)
             for n in model.nodes if any(t[0] == n for t in terms)]
    dofs = [suspect("dof", d, [k for k, t in enumerate(terms) if t[1] == d], True)
            for d in model.dofs if ":" not in d]
    score = {s.id: s for s in nodes}
    elems = [Suspect("element", e, float(np.mean([score[n].score for n in v.nodes if n in score]
                                                  or [0.0])),
                     float(np.mean([score[n].share for n in v.nodes if n in score] or [0.0])))
             for e, v in model.elements.items()]
    out = []
    for group in (nodes, dofs, elems):
        out += sorted(group, key=lambda s: (-s.score, -s.share))[:top]
    return out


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
