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

import numpy as np

from shm.engine import expansion as ex
from shm.engine.basis import Projector, real_times
from shm.engine.joint import JointProblem, solve_joint
from shm.engine.measurement import Measurement
from shm.engine.modal import DENSE_LIMIT, MODE_FAMILIES, Modes, massless, real_modes, with_families
from shm.engine.model import COEFFICIENT, FAMILIES, Model, remembered
from shm.engine.solve import LstsqResult, constrained_lstsq
from shm.errors import ShmError

SEREP_CACHE = 16  # DOF sets whose SEREP transform a baseline keeps
PRODUCT_CACHE_LIMIT = 2_000_000  # entries of the cached ΦᵢᵀXₙ stacks (16 MB)

# ----------------------------------------------------------------------------- baseline

@dataclass(frozen=True)
class Baseline:
    """What an update needs of the baseline model, computed once and reused per estimate."""

    model: Model
    test_vectors: np.ndarray  # Φᵢ, (ndof, Nᵢ), real, ΦᵢᵀMΦᵢ = 1
    omega2: np.ndarray  # ωᵢ² of the test vectors
    projectors: Mapping[str, Projector]  # family → Φᵢᵀ Xₙ (·)
    base_products: tuple[np.ndarray, np.ndarray, np.ndarray]  # KΦᵢ, CΦᵢ, MΦᵢ
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_test(self) -> int:
        return self.test_vectors.shape[1]

    def left_products(self, params: Parameters, x: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ΦᵢᵀK', ΦᵢᵀC', ΦᵢᵀM' (Nᵢ, ndof) of the model updated by ``x``: from cached stacks of
        every ΦᵢᵀXₙ where they fit in :data:`PRODUCT_CACHE_LIMIT` entries, else through the
        updated sparse matrices."""
        mdl, stacks, split = self.model, self._stacks(), params.split(x)
        if stacks is None:
            return tuple(np.asarray(X @ self.test_vectors).T for X in mdl.matrices(
                split["alpha"], split["beta"], split["gamma"]))
        out = [X.T.copy() for X in self.base_products]
        for k, f in enumerate(FAMILIES):
            if f in stacks and split[COEFFICIENT[f]]:
                c = mdl.coefficients(f, split[COEFFICIENT[f]])
                out[k] += (c @ stacks[f]).reshape(out[k].shape)
        return out[0], out[1], out[2]

    def cross(self, family: str, right: np.ndarray) -> np.ndarray:
        """Φᵢᵀ Xₙ Φ'ⱼ for every parameter n of ``family``: (n, Nᵢ, Nⱼ) (Eqs. 13–18)."""
        stacks = self._stacks()
        if stacks is None:
            return self.projectors[family].cross(right)
        out = real_times(stacks[family].reshape(-1, self.model.ndof), right)  # rows (n, i)
        return out.reshape(len(stacks[family]), self.n_test, right.shape[1])

    def serep_transform(self, measured: np.ndarray) -> np.ndarray:
        """SEREP's T (ndof × m) from the test vectors for the ``measured`` DOFs, built once per
        DOF set (an estimate stream measures the same DOFs every time)."""
        def build() -> np.ndarray:
            T = ex.serep_transform(self.test_vectors, measured)
            T.flags.writeable = False
            return T

        return remembered(self._cache.setdefault("serep", {}),
                          np.asarray(measured).tobytes(), build, SEREP_CACHE)

    def _stacks(self) -> dict[str, np.ndarray] | None:
        """Every ΦᵢᵀXₙ per family, (n, Nᵢ·ndof), built once; None when they would exceed
        :data:`PRODUCT_CACHE_LIMIT` entries (then products go through the sparse elements)."""
        if "stacks" not in self._cache:
            size = sum(p.n_params for p in self.projectors.values()) * self.test_vectors.size
            eye = np.eye(self.model.ndof) if size <= PRODUCT_CACHE_LIMIT else None
            self._cache["stacks"] = None if eye is None else {
                f: p.cross(eye).reshape(p.n_params, -1) for f, p in self.projectors.items()}
        return self._cache["stacks"]


def prepare(model: Model, n_modes: int | None = None, family: str | None = None,
            test_vectors: np.ndarray | None = None) -> Baseline:
    """Precompute the baseline part of every cross term (Eqs. 13–18).

    ``n_modes`` lowest real modes of (K, M) — of ``family`` ('bending', 'axial') when given —
    serve as test vectors; default all modes up to 40. ``test_vectors`` overrides them.
    """
    K, C, M = model.K, model.C, model.M
    if family is not None and family not in MODE_FAMILIES:
        raise ShmError(f"unknown mode family {family!r} (use {' or '.join(MODE_FAMILIES)})",
                       "family")
    if test_vectors is None:
        n = min(model.ndof, n_modes or 40)
        wanted = n if family is None else min(model.ndof, 2 * n + 10)
        try:
            rm = real_modes(K, M, None if wanted >= model.ndof else wanted)
        except np.linalg.LinAlgError:
            raise massless(model) from None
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


# ----------------------------------------------------------------------------- equations

@dataclass(frozen=True)
class Parameters:
    """The unknown vector: (family, parameter id) per entry, in family order."""

    entries: tuple[tuple[str, str], ...]

    @classmethod
    def of(cls, model: Model, families: Sequence[str]) -> Parameters:
        return cls(tuple((f, n) for f in FAMILIES if f in families
                         for n in model.family(f).names))

    @cached_property
    def _keys(self) -> tuple[tuple[str, str], ...]:
        return tuple((COEFFICIENT[f], n) for f, n in self.entries)

    @cached_property
    def _labels(self) -> tuple[str, ...]:
        return tuple(f"{n}.{c}" for c, n in self._keys)

    @property
    def labels(self) -> list[str]:
        return list(self._labels)

    def index(self, label: str) -> int:
        try:
            return self._labels.index(label)
        except ValueError:
            raise ShmError(f"{label!r} is not an updated coefficient (use <id>.alpha, "
                           f"<id>.beta or <id>.gamma for an updated family)", "--fix") from None

    def split(self, x: np.ndarray) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {"alpha": {}, "beta": {}, "gamma": {}}
        for (c, n), v in zip(self._keys, np.asarray(x, float).tolist(), strict=True):
            out[c][n] = v
        return out


def cmcm_equations(baseline: Baseline, families: Sequence[str], eigenvalues: np.ndarray,
                   shapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Complex G† (Nᵢ·Nⱼ × p) and f† (Nᵢ·Nⱼ) of Eq. 22 for complete shapes (ndof × Nⱼ)."""
    lam = np.asarray(eigenvalues)
    power = {"stiffness": 0, "damping": 1, "mass": 2}
    cols = []
    for f in FAMILIES:
        if f in families and f in baseline.projectors:
            cross = baseline.cross(f, shapes)  # (p_f, Nᵢ, Nⱼ)
            cols.append((cross * lam[None, None, :] ** power[f]).reshape(len(cross), -1).T)
    kp, cp, mp = baseline.base_products
    f_rhs = -(real_times(kp.T, shapes) + lam * real_times(cp.T, shapes)
              + lam**2 * real_times(mp.T, shapes))
    n_eq = baseline.n_test * len(lam)
    G = np.hstack(cols) if cols else np.zeros((n_eq, 0), complex)
    return G, f_rhs.reshape(-1)


def equation_weights(baseline: Baseline, eigenvalues: np.ndarray, shapes: np.ndarray,
                     std_eigenvalue: np.ndarray | None, shape_noise: float) -> np.ndarray:
    """1/σ of each cross equation (Nᵢ·Nⱼ) from first-order noise propagation.

    Shape noise δΦ' enters as (ωᵢ² + λⱼ²)ΦᵢᵀMδΦ'; eigenvalue noise δλ as Φᵢᵀ(C + 2λM)Φ'δλ.
    """
    lam = np.asarray(eigenvalues)
    sens = np.abs(baseline.omega2[:, None] + lam[None, :] ** 2) * shape_noise
    if std_eigenvalue is not None:
        _, cp, mp = baseline.base_products
        d = np.abs(real_times(cp.T, shapes) + 2 * lam * real_times(mp.T, shapes))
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


# ----------------------------------------------------------------------------- solve

@dataclass(frozen=True)
class CmcmSolution:
    """The CMCM answer for one measurement: coefficients, the final weighted least-squares
    solve and the shapes expanded to every DOF with which it was made."""

    x: np.ndarray
    solve: LstsqResult
    expansion: str
    iterations: int
    converged: bool  # False when the dynamic expansion stopped at its iteration limit
    shapes: np.ndarray = field(repr=False)
    baseline: Baseline = field(repr=False)  # Guyan: the reduced model's test vectors
    weights: np.ndarray = field(repr=False)  # 1/σ of each cross equation (ones: unweighted)
    transform: np.ndarray | None = field(repr=False, default=None)  # serep, guyan: s = T s_m
    system: tuple[np.ndarray, np.ndarray] | None = field(repr=False, default=None)  # (G, f),
    #   the final weighted real system (Eqs. 23–25) for these shapes

    @property
    def n_equations(self) -> int:
        return 2 * self.baseline.n_test * self.shapes.shape[1]


def expansion_method(expansion: str, complete: bool, ndof: int, measured: int) -> str:
    """The expansion a request means: 'auto' → 'complete' when every DOF is measured, else
    'dynamic' (dense models) or 'serep' (above :data:`DENSE_LIMIT` DOFs); an unknown name or
    'complete' on a DOF subset is a :class:`ShmError`."""
    subset = "dynamic" if ndof <= DENSE_LIMIT else "serep"
    method = ("complete" if complete else subset) if expansion == "auto" else expansion
    if method not in ex.METHODS:
        raise ShmError(f"unknown expansion {method!r} (use {', '.join(ex.METHODS)} or auto)",
                       "expansion")
    if method == "complete" and not complete:
        raise ShmError(f"only {measured} of the model's {ndof} DOFs are measured: choose an "
                       "expansion (guyan, serep or dynamic)", "expansion")
    return method


def solve_cmcm(baseline: Baseline, measured: Measurement, params: Parameters, A: np.ndarray,
               b: np.ndarray, method: str, weighting: str = "sensitivity",
               shape_noise: float = 1e-3, regularization: float = 0.0, rcond: float = 1e-12,
               max_iterations: int = 200, tol: float = 1e-13,
               start: np.ndarray | None = None) -> CmcmSolution:
    """The CMCM solve (Eqs. 20–27) with shapes completed by ``method`` ('complete', 'guyan',
    'serep' or 'dynamic'); ``start`` warm-starts the dynamic iteration."""
    mdl = baseline.model
    families = tuple(dict.fromkeys(f for f, _ in params.entries))

    def weights(base: Baseline, shapes: np.ndarray) -> np.ndarray:
        if weighting == "none":
            return np.ones(base.n_test * measured.n)
        return equation_weights(base, measured.eigenvalues, shapes, measured.std_eigenvalue,
                                shape_noise)

    def solve(base: Baseline, shapes: np.ndarray):
        """Weighted real form (Eqs. 23–25) of the cross equations, solved."""
        G, f = cmcm_equations(base, families, measured.eigenvalues, shapes)
        w = weights(base, shapes)
        G, f = G * w[:, None], f * w
        system = np.vstack([G.real, G.imag]), np.concatenate([f.real, f.imag])
        return constrained_lstsq(*system, A, b, regularization, rcond), w, system

    iterations, converged, transform = 1, True, None
    if method == "complete":
        shapes = measured.placed(mdl.ndof)
    elif method == "serep":
        transform = baseline.serep_transform(measured.dof_index)
        shapes = real_times(transform, measured.shapes)  # (no complex copy of T)
    elif method == "guyan":
        transform = ex.guyan_transform(mdl.K, measured.dof_index)
        Kr, Mr = transform.T @ (mdl.K @ transform), transform.T @ (mdl.M @ transform)
        reduced = real_modes(Kr, Mr)
        baseline = prepare(mdl, test_vectors=transform @ reduced.shapes[:, : baseline.n_test])
        shapes = real_times(transform, measured.shapes)
    else:
        if start is None and "mass" in families and len(families) > 1:  # masses free: start
            # from a fit without them
            rest = Parameters(tuple(e for e in params.entries if e[0] != "mass"))
            first = solve_cmcm(baseline, measured, rest, *constraint_rows(mdl, rest, None, None),
                               method, weighting, shape_noise, max_iterations=max_iterations,
                               tol=tol)
            start = np.array([dict(zip(rest.entries, first.x, strict=True)).get(e, 0.0)
                              for e in params.entries])
        problem = JointProblem(baseline, measured, params, lambda s: weights(baseline, s))
        x, iterations, converged = solve_joint(problem, A, b, start, max_iterations, tol)
        shapes = problem.shapes(x)
    result, w, system = solve(baseline, shapes)
    return CmcmSolution(result.x, result, method, iterations, converged, shapes, baseline, w,
                        transform, system)
