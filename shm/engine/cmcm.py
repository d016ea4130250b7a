"""The cross-model cross-mode (CMCM) update of stiffness, damping and mass (Eqs. 10–27).

For baseline test vectors Φᵢ and measured modes (λⱼ, Φ'ⱼ), premultiplying
(K' + λⱼC' + λⱼ²M')Φ'ⱼ = 0 by Φᵢᵀ gives one complex equation per pair (Eq. 20):

    Σ αₙ Kₙ,ᵢⱼ + λⱼ Σ γₙ Cₙ,ᵢⱼ + λⱼ² Σ βₙ Mₙ,ᵢⱼ = −(Kᵢⱼ + λⱼCᵢⱼ + λⱼ²Mᵢⱼ),

with Xₙ,ᵢⱼ = Φᵢᵀ Xₙ Φ'ⱼ (Eqs. 13–18). The Nᵢ·Nⱼ equations are split into real and imaginary
parts (Eqs. 23–26) and solved by least squares (Eq. 27) with the equality constraints exact
(:mod:`shm.engine.solve`). Test vectors are the baseline's mass-normalized real modes — any vectors
are valid premultipliers, and these make each equation's noise sensitivity |ωᵢ² + λⱼ²| explicit,
which is the default weighting (``../shared/notes/cmcm-with-noise.md``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from shm.engine import expansion as ex
from shm.engine.basis import Projector
from shm.engine.joint import JointProblem, solve_joint
from shm.engine.modal import Modes, model_modes, pair_modes, real_modes, with_families
from shm.engine.model import COEFFICIENT, FAMILIES, Model
from shm.engine.solve import LstsqResult, constrained_lstsq, describe_direction
from shm.errors import ShmError
from shm.estimates import ModalEstimate

SYMBOLS = {v: k for k, v in COEFFICIENT.items()}  # alpha → stiffness, …


# ----------------------------------------------------------------------------- baseline

@dataclass(frozen=True)
class Baseline:
    """What an update needs of the baseline model, computed once and reused per estimate."""

    model: Model
    test_vectors: np.ndarray  # Φᵢ, (ndof, Nᵢ), real, ΦᵢᵀMΦᵢ = 1
    omega2: np.ndarray  # ωᵢ² of the test vectors
    projectors: Mapping[str, Projector]  # family → Φᵢᵀ Xₙ (·)
    base_products: tuple[np.ndarray, np.ndarray, np.ndarray]  # KΦᵢ, CΦᵢ, MΦᵢ

    @property
    def n_test(self) -> int:
        return self.test_vectors.shape[1]


def prepare(model: Model, n_modes: int | None = None, family: str | None = None,
            test_vectors: np.ndarray | None = None) -> Baseline:
    """Precompute the baseline part of every cross term (Eqs. 13–18).

    ``n_modes`` lowest real modes of (K, M) — of ``family`` ('bending', 'axial') when given —
    serve as test vectors; default all modes up to 40. ``test_vectors`` overrides them.
    """
    K, C, M = model.K, model.C, model.M
    if test_vectors is None:
        n = min(model.ndof, n_modes or 40)
        wanted = n if family is None else min(model.ndof, 2 * n + 10)
        rm = real_modes(K, M, None if wanted >= model.ndof else wanted)
        phi, w2 = rm.shapes, rm.omega2
        if family is not None:
            labelled = with_families(model, Modes(np.sqrt(w2.astype(complex)), phi,
                                                  model.dofs, np.zeros(len(w2))))
            if labelled.families is None:
                raise ShmError(f"model {model.name!r} has no mode families (frames only)",
                               model.source)
            keep = [k for k, f in enumerate(labelled.families) if f == family][:n]
            phi, w2 = phi[:, keep], w2[keep]
        else:
            phi, w2 = phi[:, :n], w2[:n]
    else:
        phi = np.asarray(test_vectors, float)
        w2 = np.einsum("ik,ik->k", phi, K @ phi) / np.einsum("ik,ik->k", phi, M @ phi)
    projectors = {f: model.family(f).projector(phi) for f in FAMILIES if model.family(f).n}
    return Baseline(model, phi, w2, projectors, (K @ phi, C @ phi, M @ phi))


# ----------------------------------------------------------------------------- measurement

@dataclass(frozen=True)
class Measurement:
    """Measured modes on model DOFs: eigenvalues (Nⱼ), shapes (m, Nⱼ) with unit norm."""

    eigenvalues: np.ndarray
    shapes: np.ndarray
    dof_index: np.ndarray
    std_eigenvalue: np.ndarray | None = None  # |δλ| per mode, when the estimate states it

    @classmethod
    def from_estimate(cls, model: Model, estimate: ModalEstimate,
                      source: str = "estimate") -> Measurement:
        index = model.dof_indices(estimate.dofs, f"{source}: dofs")
        lam = estimate.eigenvalues
        std = None
        if all(m.std_frequency_hz is not None for m in estimate.modes):
            zeta = np.array([m.damping_ratio for m in estimate.modes])
            omega = np.abs(lam)
            sf = np.array([m.std_frequency_hz for m in estimate.modes])
            sz = np.array([m.std_damping_ratio or 0.0 for m in estimate.modes])
            std = np.hypot(2 * np.pi * sf, omega * sz / np.sqrt(np.maximum(1 - zeta**2, 1e-6)))
        return cls.of(lam, estimate.shapes, index, std)

    @classmethod
    def of(cls, eigenvalues, shapes, dof_index, std_eigenvalue=None) -> Measurement:
        """Normalize each shape to unit norm with its largest entry real and positive.

        This makes every result invariant to a complex factor on a measured shape.
        """
        shapes = np.asarray(shapes, complex).reshape(len(dof_index), -1)
        big = shapes[np.argmax(np.abs(shapes), axis=0), np.arange(shapes.shape[1])]
        shapes = shapes * (np.abs(big) / big) / np.linalg.norm(shapes, axis=0)
        return cls(np.asarray(eigenvalues, complex), shapes, np.asarray(dof_index, int),
                   None if std_eigenvalue is None else np.asarray(std_eigenvalue, float))

    @property
    def n(self) -> int:
        return len(self.eigenvalues)

    def complete(self, ndof: int) -> bool:
        return len(np.unique(self.dof_index)) == ndof

    def placed(self, ndof: int) -> np.ndarray:
        """Shapes on all DOFs (zeros where unmeasured)."""
        full = np.zeros((ndof, self.n), complex)
        full[self.dof_index] = self.shapes
        return full

    def select(self, modes: Sequence[int]) -> Measurement:
        modes = list(modes)
        std = None if self.std_eigenvalue is None else self.std_eigenvalue[modes]
        return Measurement(self.eigenvalues[modes], self.shapes[:, modes], self.dof_index, std)


# ----------------------------------------------------------------------------- equations

@dataclass(frozen=True)
class Parameters:
    """The unknown vector: (family, parameter id) per entry, in family order."""

    entries: tuple[tuple[str, str], ...]

    @classmethod
    def of(cls, model: Model, families: Sequence[str]) -> Parameters:
        return cls(tuple((f, n) for f in FAMILIES if f in families
                         for n in model.family(f).names))

    @property
    def labels(self) -> list[str]:
        return [f"{n}.{COEFFICIENT[f]}" for f, n in self.entries]

    def index(self, label: str) -> int:
        try:
            return self.labels.index(label)
        except ValueError:
            raise ShmError(f"{label!r} is not an updated coefficient (use <id>.alpha, "
                           f"<id>.beta or <id>.gamma for an updated family)", "--fix") from None

    def split(self, x: np.ndarray) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {c: {} for c in ("alpha", "beta", "gamma")}
        for (f, n), v in zip(self.entries, x, strict=True):
            out[COEFFICIENT[f]][n] = float(v)
        return out


def cmcm_equations(baseline: Baseline, families: Sequence[str], eigenvalues: np.ndarray,
                   shapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Complex G† (Nᵢ·Nⱼ × p) and f† (Nᵢ·Nⱼ) of Eq. 22 for complete shapes (ndof × Nⱼ)."""
    lam = np.asarray(eigenvalues)
    power = {"stiffness": 0, "damping": 1, "mass": 2}
    cols = []
    for f in FAMILIES:
        if f in families and f in baseline.projectors:
            cross = baseline.projectors[f].cross(shapes)  # (p_f, Nᵢ, Nⱼ)
            cols.append((cross * lam[None, None, :] ** power[f]).reshape(len(cross), -1).T)
    kp, cp, mp = baseline.base_products
    f_rhs = -(_real_times(kp.T, shapes) + lam * _real_times(cp.T, shapes)
              + lam**2 * _real_times(mp.T, shapes))
    n_eq = baseline.n_test * len(lam)
    G = np.hstack(cols) if cols else np.zeros((n_eq, 0), complex)
    return G, f_rhs.reshape(-1)


def _real_times(a: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Real matrix times complex matrix without promoting the real one to complex."""
    return a @ z.real + 1j * (a @ z.imag)


def equation_weights(baseline: Baseline, eigenvalues: np.ndarray, shapes: np.ndarray,
                     std_eigenvalue: np.ndarray | None, shape_noise: float) -> np.ndarray:
    """1/σ of each cross equation (Nᵢ·Nⱼ) from first-order noise propagation.

    Shape noise δΦ' enters as (ωᵢ² + λⱼ²)ΦᵢᵀMδΦ'; eigenvalue noise δλ as Φᵢᵀ(C + 2λM)Φ'δλ.
    """
    lam = np.asarray(eigenvalues)
    sens = np.abs(baseline.omega2[:, None] + lam[None, :] ** 2) * shape_noise
    if std_eigenvalue is not None:
        _, cp, mp = baseline.base_products
        d = np.abs(_real_times(cp.T, shapes) + 2 * lam * _real_times(mp.T, shapes))
        sens = np.hypot(sens, d * std_eigenvalue[None, :])
    sens = sens + 1e-9 * sens.max()
    return (1.0 / sens).reshape(-1)


def constraint_rows(model: Model, params: Parameters, fix: Mapping[str, float] | None,
                    total_mass_change: float | None) -> tuple[np.ndarray, np.ndarray]:
    """A, b of the exact constraints: fixed coefficients and Σβₙmₙ = Δm."""
    rows, rhs = [], []
    for label, value in (fix or {}).items():
        row = np.zeros(len(params.entries))
        row[params.index(label)] = 1.0
        rows.append(row)
        rhs.append(float(value))
    if total_mass_change is not None:
        sizes = dict(zip(model.mass.names, model.mass.sizes(), strict=True))
        row = np.array([sizes[n] if f == "mass" else 0.0 for f, n in params.entries])
        if not row.any():
            raise ShmError("a total mass change needs the mass family updated "
                           "(--update ...,mass)", "--total-mass-change")
        rows.append(row)
        rhs.append(float(total_mass_change))
    n = len(params.entries)
    return np.array(rows).reshape(-1, n), np.array(rhs)


# ----------------------------------------------------------------------------- result

@dataclass(frozen=True)
class ModeFit:
    """How the updated model reproduces one measured mode."""

    measured: int
    frequency_hz: float
    predicted_frequency_hz: float
    frequency_error: float  # relative
    damping_ratio: float
    predicted_damping_ratio: float
    damping_error: float  # relative to the measured ζ (absolute when ζ = 0)
    mac: float

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class UpdateResult:
    """One CMCM update: the coefficients, how they were found, and how well they fit.

    ``alpha``, ``beta``, ``gamma`` map parameter ids to corrections (empty when the family was
    not updated). ``success`` is False when the system was rank deficient; ``undetermined`` then
    names the parameter combinations the data cannot determine.
    """

    alpha: dict[str, float]
    beta: dict[str, float]
    gamma: dict[str, float]
    x: np.ndarray
    labels: list[str]
    solve: LstsqResult
    success: bool
    message: str
    expansion: str
    iterations: int
    n_equations: int
    baseline: Baseline = field(repr=False)
    measurement: Measurement = field(repr=False)
    expanded_shapes: np.ndarray = field(repr=False)
    dofs: tuple[str, ...] = field(repr=False, default=())

    @property
    def undetermined(self) -> list[str]:
        return [describe_direction(d, self.labels) for d in self.solve.null_directions]

    def matrices(self):
        """Updated K', C', M' (scipy.sparse)."""
        return self.baseline.model.matrices(self.alpha, self.beta, self.gamma)

    @cached_property
    def modes(self) -> Modes:
        """Modes of the updated model (enough to pair every measured mode)."""
        n = min(self.baseline.model.ndof, max(2 * self.measurement.n + 10, 20))
        return model_modes(self.baseline.model, n, self.alpha, self.beta, self.gamma)

    @cached_property
    def fit(self) -> list[ModeFit]:
        return mode_fit(self.modes, self.measurement, self.baseline.model)

    def diagnostics(self) -> dict[str, Any]:
        s = self.solve
        return {
            "success": self.success, "message": self.message, "rank": s.rank,
            "unknowns": len(self.labels), "free_unknowns": s.n_free,
            "equations": self.n_equations, "condition": s.condition,
            "singular_values": s.singular_values.tolist(), "residual_norm": s.residual_norm,
            "relative_residual": s.relative_residual, "constraint_error": s.constraint_error,
            "undetermined": self.undetermined, "expansion": self.expansion,
            "iterations": self.iterations,
        }

    def to_dict(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "beta": self.beta, "gamma": self.gamma,
                "fit": [f.to_dict() for f in self.fit], "diagnostics": self.diagnostics()}


def mode_fit(modes: Modes, measurement: Measurement, model: Model) -> list[ModeFit]:
    """Pair each measured mode with a mode of ``modes`` and compare (MAC on measured DOFs)."""
    dofs = [model.dofs[i] for i in measurement.dof_index]
    pairing = pair_modes(measurement.eigenvalues, measurement.shapes, modes, dofs, mac_min=0.0,
                         max_frequency_error=np.inf)
    out = []
    for j, a, m in zip(pairing.measured, pairing.analytical, pairing.mac, strict=True):
        lm, la = measurement.eigenvalues[j], modes.eigenvalues[a]
        fm, fa = abs(lm) / 2 / np.pi, abs(la) / 2 / np.pi
        zm, za = -lm.real / abs(lm), -la.real / abs(la)
        out.append(ModeFit(int(j), fm, fa, (fa - fm) / fm, zm, za,
                           (za - zm) / zm if zm else za - zm, float(m)))
    return out


# ----------------------------------------------------------------------------- update

def update(model: Model | Baseline, measured: ModalEstimate | Measurement, *,
           families: Sequence[str] = ("stiffness", "damping"),
           fix: Mapping[str, float] | None = None, total_mass_change: float | None = None,
           expansion: str = "auto", weighting: str = "sensitivity", shape_noise: float = 1e-3,
           regularization: float = 0.0, rcond: float = 1e-12, max_iterations: int = 200,
           tol: float = 1e-13, initial: Mapping[str, float] | None = None) -> UpdateResult:
    """Update ``families`` of ``model`` from measured complex modes by CMCM.

    ``expansion`` completes shapes measured on a subset of DOFs: 'complete' (all measured),
    'guyan', 'serep' or 'dynamic' (iterated modal-dynamic-residual expansion); 'auto' picks
    'complete' when every DOF is measured and 'dynamic' otherwise. ``initial`` ({label:
    value}, labels like 'e4.alpha') starts the dynamic iteration, e.g. from the previous
    estimate's answer: a monitor's state changes slowly, and a warm start saves most steps.
    ``weighting`` is 'sensitivity' (each equation divided by its noise sensitivity) or 'none'.
    """
    baseline = model if isinstance(model, Baseline) else prepare(model)
    mdl = baseline.model
    if isinstance(measured, ModalEstimate):
        measured = Measurement.from_estimate(mdl, measured)
    bad = [f for f in families if f not in FAMILIES]
    if bad:
        raise ShmError(f"unknown family {bad[0]!r} (use {', '.join(FAMILIES)})", "--update")
    if weighting not in ("sensitivity", "none"):
        raise ShmError(f"unknown weighting {weighting!r} (use sensitivity or none)", "weighting")
    params = Parameters.of(mdl, families)
    if not params.entries:
        raise ShmError("no parameter to update in the chosen families", mdl.source)
    A, b = constraint_rows(mdl, params, fix, total_mass_change)
    complete = measured.complete(mdl.ndof)
    method = ("complete" if complete else "dynamic") if expansion == "auto" else expansion
    if method not in ex.METHODS:
        raise ShmError(f"unknown expansion {method!r} (use {', '.join(ex.METHODS)} or auto)",
                       "expansion")
    if method == "complete" and not complete:
        raise ShmError(f"only {len(measured.dof_index)} of the model's {mdl.ndof} DOFs are "
                       "measured: choose an expansion (guyan, serep or dynamic)", "expansion")

    def system(base: Baseline, shapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weighted real form (Eqs. 23–25) of the cross equations."""
        G, f = cmcm_equations(base, families, measured.eigenvalues, shapes)
        if weighting == "sensitivity":
            w = equation_weights(base, measured.eigenvalues, shapes, measured.std_eigenvalue,
                                 shape_noise)
            G, f = G * w[:, None], f * w
        return np.vstack([G.real, G.imag]), np.concatenate([f.real, f.imag])

    def solve(base: Baseline, shapes: np.ndarray) -> LstsqResult:
        return constrained_lstsq(*system(base, shapes), A, b, regularization, rcond)

    iterations = 1
    if method in ("complete", "serep"):
        shapes = (measured.placed(mdl.ndof) if method == "complete" else
                  ex.serep_expand(baseline.test_vectors, measured.dof_index, measured.shapes))
        result = solve(baseline, shapes)
    elif method == "guyan":
        T = ex.guyan_transform(mdl.K, measured.dof_index)
        Kr, Mr = T.T @ (mdl.K @ T), T.T @ (mdl.M @ T)
        reduced = real_modes(Kr, Mr)
        baseline = prepare(mdl, test_vectors=T @ reduced.shapes[:, : baseline.n_test])
        shapes = T @ measured.shapes
        result = solve(baseline, shapes)
    else:
        start = None if initial is None else np.array([initial.get(lab, 0.0)
                                                       for lab in params.labels])
        if start is None and "mass" in families and len(families) > 1:  # masses free: start
            # from a fit without them
            rest = [f for f in families if f != "mass"]
            first = update(baseline, measured, families=rest, expansion="dynamic",
                           weighting=weighting, shape_noise=shape_noise,
                           max_iterations=max_iterations, tol=tol)
            start = np.array([first.x[first.labels.index(lab)] if lab in first.labels else 0.0
                              for lab in params.labels])
        def weights(shapes: np.ndarray) -> np.ndarray:
            if weighting == "none":
                return np.ones(baseline.n_test * measured.n)
            return equation_weights(baseline, measured.eigenvalues, shapes,
                                    measured.std_eigenvalue, shape_noise)

        problem = JointProblem(baseline, measured, params, weights)
        x, iterations = solve_joint(problem, A, b, start, max_iterations, tol)
        shapes = problem.shapes(x)
        result = solve(baseline, shapes)
    coeffs = params.split(result.x)
    ok = result.full_rank
    message = ("full rank" if ok else
               f"rank deficient: rank {result.rank} of {result.n_free} free unknowns; "
               f"undetermined: {'; '.join(describe_direction(d, params.labels) for d in result.null_directions)}")  # noqa: E501
    return UpdateResult(
        alpha=coeffs["alpha"], beta=coeffs["beta"], gamma=coeffs["gamma"], x=result.x,
        labels=params.labels, solve=result, success=ok, message=message, expansion=method,
        iterations=iterations, n_equations=2 * baseline.n_test * measured.n, baseline=baseline,
        measurement=measured, expanded_shapes=shapes, dofs=mdl.dofs,
    )
