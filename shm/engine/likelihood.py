"""Maximum-likelihood refinement of a CMCM update: the coefficients whose model reproduces the
measured frequencies, damping ratios and shape entries within their stated noise.

The cross equations (Eq. 20) are linear in the noisy measured shapes on both sides, so their
least-squares solution is biased and does not reach the precision the data hold. Started from
the CMCM answer, this refinement minimizes the whitened misfit of the measured quantities
themselves,

    T(x) = Σⱼ [(fⱼ(x) − f̂ⱼ)/σ_f]² + [(ζⱼ(x) − ζ̂ⱼ)/σ_ζ]² + ‖Wⱼ(cⱼφⱼ(x) − φ̂ⱼ)‖²,

each model shape φⱼ(x) on the measured DOFs scaled by its best complex factor cⱼ (variable
projection: a measured shape's scale is arbitrary), Wⱼ the inverse std of each real and imaginary
part. Modes are followed by Newton steps on the bordered quadratic eigenproblem, and their exact
derivatives come from the same matrix:

    [Q(λ)   Q'(λ)φ] [∂φ/∂xₖ]   [−(∂Q/∂xₖ)φ]
    [  vᵀ      0  ] [∂λ/∂xₖ] = [     0    ],   Q = K' + λC' + λ²M',  Q' = C' + 2λM'.

At the minimum T is χ² with ν = 2·(measured entries) − (free coefficients) degrees of freedom
when the stated noise is right, and (JᵀJ)⁻¹ is the coefficients' covariance: the Cramér–Rao
bound at the estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg as sl
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from shm.engine.basis import real_times
from shm.engine.measurement import Measurement, Noise
from shm.engine.modal import DENSE_LIMIT, complex_modes, mac, pair_modes
from shm.engine.model import Model

POWER = {"stiffness": 0, "damping": 1, "mass": 2}
NEWTON_STEPS = 8
NEWTON_TOL = 1e-10  # a Newton step of relative size δ leaves an error of about δ²
CHORD_NEWTON_TOL = 1e-16  # with a reused factorization: about (contraction ≤ 1/4) × δ
SAME_MODE_MAC = 0.9  # a step that moves a followed mode further than this is refused
STEP_RCOND = 1e-6  # directions of J (column-scaled) weaker than this are not stepped along
POLISH_LIMIT = 0.01  # the last step, taken without a model evaluation, at most this large
MAX_STEP = 0.5  # the first step changes no coefficient x by more than this × max(1, |x|)
MAX_RADIUS = 8.0  # … and no step by more than this (the trust region's largest box)
CHORD = 0.01  # within this × max(1, |x|) of where J was derived, J is carried (Broyden)
# model evaluations a refinement may take: the 14,220-DOF frame's slow draws on its translations
# converge in 52–75 (a limit of 40 stopped 2 of 5 draws short, their α up to 4.4σ off)
MAX_EVALUATIONS = 100
CHUNK = 1 << 16  # complex entries of the Jacobian's temporaries, at most
FLOOR = 1e-6  # smallest shape std, relative to the mode's largest (entries with none are no data)


@dataclass(frozen=True)
class Refinement:
    """The maximum-likelihood coefficients, their covariance and how well they fit.

    ``chi2`` is the whitened misfit T at the solution and ``dof`` its degrees of freedom;
    ``covariance`` (p, p) spans every coefficient (zero for fixed ones).
    """

    x: np.ndarray
    covariance: np.ndarray
    chi2: float
    dof: int
    rank: int
    evaluations: int
    jacobians: int  # evaluations with the derivative solves; the others carry J (Broyden)
    converged: bool
    message: str
    eigenvalues: np.ndarray  # the model's eigenvalue paired with each measured mode
    shapes: np.ndarray = field(repr=False)  # its shape on every DOF (ndof, Nⱼ)


# ----------------------------------------------------------------------------- the model side

class ParameterizedModel:
    """K', C', M' for coefficients x over ``entries``, and the derivative terms (∂Q/∂xₖ)φ."""

    def __init__(self, model: Model, entries: tuple[tuple[str, str], ...],
                 rows: np.ndarray | None = None):
        self.model, self.entries = model, entries
        self.rows = rows  # large models keep ∂φ/∂x at these DOFs only (the measured ones)
        self.power = np.array([POWER[f] for f, _ in entries], int)
        self.index = [(f, model.family(f).names.index(n)) for f, n in entries]
        families = list(dict.fromkeys(f for f, _ in self.index))  # entries come family by family
        self.columns = [(f, [k for g, k in self.index if g == f]) for f in families]
        self.dense = model.ndof <= DENSE_LIMIT
        self.stack = None
        if self.dense:
            stacks = {f: model.family(f).dense_stack() for f, _ in self.index}
            self.stack = (np.stack([stacks[f][k] for f, k in self.index]) if entries
                          else np.zeros((0, model.ndof, model.ndof)))
        self.twins = {} if self.dense else proportional_twins(model, entries)
        self.order = None if self.dense else fill_order(model)

    def independent(self) -> np.ndarray:
        """Entries whose derivative is not a multiple of another's (see :attr:`twins`)."""
        return np.array([k for k in range(len(self.entries)) if k not in self.twins], int)

    def matrices(self, x: np.ndarray):
        values: dict[str, dict[str, float]] = {f: {} for f in POWER}
        for (f, n), v in zip(self.entries, x, strict=True):
            values[f][n] = float(v)
        get = self.model.dense_matrices if self.dense else self.model.matrices
        return get(values["stiffness"], values["mass"], values["damping"])

    def derivatives(self, phi: np.ndarray, lam: np.ndarray,
                    keep: np.ndarray | None = None) -> np.ndarray:
        """(∂Q/∂xₖ)φⱼ = λⱼ^pₖ Xₖφⱼ as (Nⱼ, ndof, p); ``keep``: only these entries (in order)."""
        if self.stack is not None:
            stack, power = (self.stack, self.power) if keep is None else \
                (self.stack[keep], self.power[keep])
            p, n, _ = stack.shape
            xphi = real_times(stack.reshape(p * n, n), phi).reshape(p, n, -1)  # no upcast
            return xphi.transpose(2, 1, 0) * (lam[:, None] ** power[None, :])[:, None, :]
        wanted = set(range(len(self.entries)) if keep is None else np.asarray(keep).tolist())
        out = np.empty((phi.shape[1], phi.shape[0], len(wanted)), complex)
        start = k = 0  # per family one sparse product for every mode at once, its columns picked
        for f, ks in self.columns:
            picked = [i for i, _ in enumerate(ks) if k + i in wanted]
            k += len(ks)
            if not picked:
                continue
            t = self.model.family(f).times(phi)  # (ndof·n_f, Nⱼ) → (ndof, n_f, Nⱼ)
            t = t.reshape(phi.shape[0], -1, phi.shape[1])
            cols = [ks[i] for i in picked]
            pick = slice(None) if cols == list(range(t.shape[1])) else cols
            for j, lj in enumerate(lam):
                out[j, :, start:start + len(cols)] = t[:, pick, j] * lj ** POWER[f]
            start += len(cols)
        return out


def proportional_twins(model: Model, entries: tuple[tuple[str, str], ...]
                       ) -> dict[int, tuple[int, float]]:
    """{k: (t, c)} for entries whose submatrix is c times entry t's (a damping group Cₙ = c·Kₙ
    of element-proportional damping, the stiffness group of the same name): then
    (∂Q/∂xₖ)φ = c·λ^(pₖ−pₜ)·(∂Q/∂xₜ)φ, and so are their derivatives — one solve for both.
    Found from one product with a random vector (exact proportionality, to round-off)."""
    v = np.random.default_rng(0).standard_normal((model.ndof, 1))
    times = {f: model.family(f).times(v).reshape(model.ndof, -1)
             for f in dict.fromkeys(f for f, _ in entries)}
    at = {e: k for k, e in enumerate(entries)}
    out = {}
    for k, (f, n) in enumerate(entries):
        t = at.get(("stiffness", n))
        if f == "stiffness" or t is None:
            continue
        a = times[f][:, model.family(f).names.index(n)]
        b = times["stiffness"][:, model.stiffness.names.index(n)]
        c = float(a @ b) / float(b @ b) if b.any() else 0.0
        if c and np.linalg.norm(a - c * b) <= 1e-12 * np.linalg.norm(a):
            out[k] = (t, c)
    return out


@dataclass
class Modes:
    """The model modes followed through the iterations, with their derivatives at ``x``."""

    lam: np.ndarray  # (Nⱼ,)
    phi: np.ndarray  # (ndof, Nⱼ)
    v: np.ndarray  # normalization vectors, vᵀφ = 1
    x: np.ndarray | None = None  # where lam, phi were followed to
    derived: np.ndarray | None = None  # where dlam, dphi were derived
    dlam: np.ndarray | None = None  # (Nⱼ, p)
    dphi: np.ndarray | None = None  # (Nⱼ, p, ndof or the measured DOFs)
    lus: tuple | None = field(default=None, repr=False)  # large models: each mode's last LU

    @classmethod
    def starting(cls, lam: np.ndarray, phi: np.ndarray) -> Modes:
        phi = np.asarray(phi, complex)
        return cls(np.asarray(lam, complex).copy(), phi.copy(),
                   phi.conj() / np.sum(np.abs(phi) ** 2, axis=0))

    def copy(self) -> Modes:
        return replace(self, lam=self.lam.copy(), phi=self.phi.copy())

    def predict(self, x: np.ndarray) -> None:
        """First-order prediction at ``x`` from the last derivatives (Newton then has little
        left to do; of a large model's shapes only the measured entries are derived)."""
        if self.x is not None and self.dlam is not None:
            dx = x - self.x
            self.lam = self.lam + self.dlam @ dx
            if self.dphi.shape[2] == self.phi.shape[0]:
                self.phi = self.phi + (dx @ self.dphi).T


def follow(pm: ParameterizedModel, x: np.ndarray, modes: Modes, derivatives: bool = True) -> None:
    """Newton steps taking ``modes`` to the modes of the model at ``x`` (in place), and, with
    ``derivatives``, ∂λ/∂x and ∂φ/∂x from the bordered matrix at the converged point."""
    K, C, M = pm.matrices(x)
    if pm.dense:
        _follow_dense(pm, K, C, M, x, modes, derivatives)
    else:
        _follow_sparse(pm, K, C, M, x, modes, derivatives)
    modes.x = x.copy()
    if derivatives:
        modes.derived = modes.x


def _follow_dense(pm, K, C, M, x, modes: Modes, derivatives: bool) -> None:
    """All modes at once: one batched solve per step, the derivatives' right-hand sides riding
    along (when the step is at round-off, they are the derivatives at the converged point)."""
    n, nj = modes.phi.shape
    p = len(x)
    for _ in range(NEWTON_STEPS):
        lam, phi = modes.lam, modes.phi
        Q = K[None] + lam[:, None, None] * C[None] + (lam**2)[:, None, None] * M[None]
        B = np.zeros((nj, n + 1, n + 1), complex)
        B[:, :n, :n] = Q
        B[:, :n, n] = (C @ phi).T + 2 * lam[:, None] * (M @ phi).T
        B[:, n, :n] = modes.v.T
        rhs = np.zeros((nj, n + 1, 1 + (p if derivatives else 0)), complex)
        kp, cp, mp = (K @ phi).T, (C @ phi).T, (M @ phi).T
        rhs[:, :n, 0] = -(kp + lam[:, None] * cp + (lam**2)[:, None] * mp)
        rhs[:, n, 0] = 1.0 - np.sum(modes.v * phi, axis=0)
        if derivatives:
            rhs[:, :n, 1:] = -pm.derivatives(phi, lam)
        sol = np.linalg.solve(B, rhs)
        step = sol[:, :, 0]
        modes.phi, modes.lam = phi + step[:, :n].T, lam + step[:, n]
        size = max(np.max(np.linalg.norm(step[:, :n], axis=1) / np.linalg.norm(phi, axis=0)),
                   np.max(np.abs(step[:, n]) / np.abs(lam)))
        if size**2 <= NEWTON_TOL:
            break
    else:
        raise np.linalg.LinAlgError("Newton steps on the model's modes did not converge")
    if derivatives:
        modes.dlam, modes.dphi = sol[:, n, 1:], sol[:, :n, 1:].transpose(0, 2, 1)


def _follow_sparse(pm, K, C, M, x, modes: Modes, derivatives: bool) -> None:
    """Mode by mode, one sparse LU of the bordered matrix per Newton step — or none, where the
    last point's LU still contracts (2 threads were no faster: SuperLU holds the GIL)."""
    n, nj = modes.phi.shape
    rows = np.arange(n) if pm.rows is None else pm.rows
    dlam, dphi = np.zeros((nj, len(x)), complex), np.zeros((nj, len(x), len(rows)), complex)
    lus = list(modes.lus or [None] * nj)

    def one(j: int) -> None:
        if not derivatives and lus[j] is not None and _chord_newton(K, C, M, modes, j, lus[j]):
            return
        lus[j] = _newton(K, C, M, modes, j, pm.order)
        if derivatives:
            _mode_derivatives(pm, modes, j, lus[j], dlam[j], dphi[j])

    for j in range(nj):
        one(j)
    modes.lus = tuple(lus)
    if derivatives:
        modes.dlam, modes.dphi = dlam, dphi


def _newton(K, C, M, modes: Modes, j: int, order: np.ndarray):
    """Newton steps on mode j's bordered matrix, in place; its last LU (in ``order``)."""
    n = len(modes.phi)
    for _ in range(NEWTON_STEPS):
        lam, phi, v = modes.lam[j], modes.phi[:, j], modes.v[:, j]
        Q = (K + lam * C + lam**2 * M).tocsc()
        dq = (C + 2 * lam * M) @ phi
        top = sp.hstack([Q, sp.csc_array(dq[:, None])])
        lu = OrderedLU(sp.vstack([top, sp.csc_array(np.append(v, 0.0)[None, :])]), order)
        step = lu.solve(np.append(-(Q @ phi), 1.0 - v @ phi))
        modes.phi[:, j], modes.lam[j] = phi + step[:n], lam + step[n]
        if max(np.linalg.norm(step[:n]) / np.linalg.norm(phi),
               abs(step[n]) / abs(lam)) ** 2 <= NEWTON_TOL:
            return lu
    raise np.linalg.LinAlgError("Newton steps on the model's modes did not converge")


def fill_order(model: Model) -> np.ndarray:
    """A fill-reducing symmetric ordering for the bordered matrices of ``model``: minimum
    degree on the pattern of K + C + M (SuperLU's MMD on A + Aᵀ, from a diagonally dominant
    matrix of that pattern), the border's row and column last. On the 14,220-DOF frame the
    factors hold 0.2 M entries where column AMD on the bordered matrix (its dense row and
    column) leaves 0.5 M: the factorization 3× and each solve 1.2× faster."""
    K, C, M = model.K, model.C, model.M
    pattern = (abs(K) + abs(C) + abs(M)).tocsc()
    pattern.data[:] = 1.0
    pattern = pattern + (model.ndof + 1.0) * sp.identity(model.ndof, format="csc")
    lu = spl.splu(pattern, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options=dict(SymmetricMode=True))
    return np.append(np.argsort(lu.perm_c), model.ndof)


class OrderedLU:
    """Sparse LU of P A Pᵀ, P the symmetric ``order``, solving A x = b. Threshold pivoting
    (0.1) keeps it stable where Q(λ) is singular at the eigenvalue (its last pivot ≈ 0: the
    border's row takes over)."""

    def __init__(self, A, order: np.ndarray):
        self.order, self.inverse = order, np.argsort(order)
        self.lu = spl.splu(sp.csc_array(A)[order][:, order].tocsc(), permc_spec="NATURAL",
                           diag_pivot_thresh=0.1, options=dict(SymmetricMode=True))

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.lu.solve(b[self.order])[self.inverse]


def _mode_derivatives(pm, modes: Modes, j: int, lu, dlam: np.ndarray, dphi: np.ndarray) -> None:
    """∂λⱼ/∂x and ∂φⱼ/∂x (at ``pm.rows``) into ``dlam`` (p,), ``dphi`` (p, rows): one solve
    per independent entry, its proportional twins scaled from it."""
    n = len(modes.phi)
    solved = pm.independent()  # entries solved for; their twins are multiples of them
    rhs = np.zeros((n + 1, len(solved)), complex)
    rhs[:n] = pm.derivatives(modes.phi[:, j:j + 1], modes.lam[j:j + 1], solved)[0]
    part = lu.solve(-rhs)  # (n + 1, solved entries)
    kept = (part[:n] if pm.rows is None else part[pm.rows]).T
    at = _as_slice(solved)
    dlam[at], dphi[at] = part[n], kept
    twins = np.array(list(pm.twins), int)
    if len(twins):
        of = _as_slice(np.searchsorted(solved, [pm.twins[k][0] for k in twins]))
        ratio = np.array([pm.twins[k][1] for k in twins])
        dp = np.array([pm.power[k] - pm.power[pm.twins[k][0]] for k in twins], int)
        factor = ratio * modes.lam[j] ** dp
        twins = _as_slice(twins)
        dlam[twins] = part[n, of] * factor
        dphi[twins] = kept[of] * factor[:, None]


def _chord_newton(K, C, M, modes: Modes, j: int, lu) -> bool:
    """Mode j followed by Newton steps with an earlier point's bordered LU (the modified Newton
    method: a solve per step, no factorization); False, the mode untouched, when the steps do
    not contract fast enough. Stopped at a step of CHORD_NEWTON_TOL: linear convergence leaves
    an error of about (contraction × step), not step²."""
    n = len(modes.phi)
    lam, phi, v = modes.lam[j], modes.phi[:, j], modes.v[:, j]
    last = np.inf
    for _ in range(NEWTON_STEPS):
        step = lu.solve(np.append(-(K @ phi + lam * (C @ phi) + lam**2 * (M @ phi)),
                                  1.0 - v @ phi))
        phi, lam = phi + step[:n], lam + step[n]
        size = max(np.linalg.norm(step[:n]) / np.linalg.norm(phi), abs(step[n]) / abs(lam))
        if size**2 <= CHORD_NEWTON_TOL:
            modes.phi[:, j], modes.lam[j] = phi, lam
            return True
        if size > 0.25 * last:
            return False
        last = size
    return False


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """A run of consecutive indices as a slice (a fast, contiguous copy), else the indices."""
    index = np.asarray(index, int)
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


def start_modes(pm: ParameterizedModel, measured: Measurement, x: np.ndarray,
                shapes: np.ndarray | None = None) -> Modes:
    """The model's modes at ``x`` nearest the measured ones, with their derivatives there.

    From ``shapes`` (the measured shapes expanded to every DOF, e.g. by the CMCM update) and the
    measured eigenvalues when Newton takes each to a mode that still resembles it; otherwise
    from an eigen-solve, paired by MAC and frequency.
    """
    if shapes is not None:
        modes = Modes.starting(measured.eigenvalues, shapes)
        try:
            follow(pm, x, modes)
            near = np.abs(modes.lam - measured.eigenvalues) <= 0.05 * np.abs(measured.eigenvalues)
            if near.all() and np.all(mac(modes.phi, shapes).diagonal() >= 0.95):
                return modes
        except np.linalg.LinAlgError:
            pass
    model = pm.model
    K, C, M = pm.matrices(x)
    n = min(model.ndof, max(2 * measured.n + 10, 20))
    found = complex_modes(K, C, M, model.dofs, n, refine=False)
    dofs = [model.dofs[i] for i in measured.dof_index]
    pairing = pair_modes(measured.eigenvalues, measured.shapes, found, dofs, mac_min=0.0,
                         max_frequency_error=np.inf)
    if len(pairing.measured) < measured.n:
        raise np.linalg.LinAlgError("not every measured mode pairs with a mode of the model")
    pick = np.asarray(pairing.analytical)[np.argsort(pairing.measured)]
    modes = Modes.starting(found.eigenvalues[pick], found.shapes[:, pick])
    follow(pm, x, modes)
    return modes


# ----------------------------------------------------------------------------- the data side

class Likelihood:
    """Whitened residual of the measured quantities and its Jacobian, for coefficients x."""

    def __init__(self, pm: ParameterizedModel, measured: Measurement, noise: Noise,
                 modes: Modes):
        self.pm, self.measured, self.modes = pm, measured, modes
        lam = measured.eigenvalues
        self.f, self.z = np.abs(lam) / 2 / np.pi, -lam.real / np.abs(lam)
        self.sf = np.maximum(noise.std_frequency_hz, 1e-12 * self.f)
        self.sz = np.maximum(noise.std_damping_ratio, 1e-9)
        s = np.asarray(noise.std_shape, float)
        floor = FLOOR * s.max(axis=0, keepdims=True) + 1e-300
        self.informative = s > floor  # entries that carry data; the others weigh nothing
        # (weighed at 1/floor, a shape's exact zeros — a uniform chain's nodal points — pinned
        # the model to where they are zero: x = 0 on every draw, its std no scatter's)
        self.w = np.where(self.informative, np.sqrt(2.0) / np.maximum(s, floor), 0.0)
        self.y = self.w * measured.shapes
        index = measured.dof_index  # every DOF in model order: a view, not a copy
        self.rows = slice(None) if np.array_equal(index, np.arange(pm.model.ndof)) else index

    def evaluate(self, x: np.ndarray, jacobian: bool = True
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """The whitened residual at ``x`` and, with ``jacobian``, its Jacobian (else None:
        the model's modes are followed without the derivative solves)."""
        md = self.modes
        before = md.phi
        followed = md.x is not None and np.array_equal(md.x, x)
        derived = md.derived is not None and np.array_equal(md.derived, x)
        if not followed or (jacobian and not derived):
            md.predict(x)
            follow(self.pm, x, md, derivatives=jacobian)
        if np.min(np.abs(np.sum(before.conj() * md.phi, axis=0)) ** 2 / (
                np.sum(np.abs(before) ** 2, axis=0) * np.sum(np.abs(md.phi) ** 2, axis=0))) \
                < SAME_MODE_MAC:
            raise np.linalg.LinAlgError("a followed mode turned into another one")
        lam, dlam = md.lam, md.dlam
        a = np.abs(lam)
        r_f = (a / 2 / np.pi - self.f) / self.sf
        r_z = (-lam.real / a - self.z) / self.sz
        m = self.rows
        v = self.w * md.phi[m]  # (m, Nⱼ)
        vv = np.sum(np.abs(v) ** 2, axis=0)
        vv = np.where(vv > 0, vv, 1.0)  # a mode without shape data: c = 0, no shape residual
        c = np.sum(v.conj() * self.y, axis=0) / vv
        r = c * v - self.y
        residual = np.concatenate([r_f, r_z, r.T.ravel().view(float)])  # Re, Im side by side
        if not jacobian:
            return residual, None
        da = (np.conj(lam)[:, None] * dlam).real / a[:, None]
        j_f = da / (2 * np.pi * self.sf[:, None])
        j_z = (-dlam.real / a[:, None] + (lam.real / a**2)[:, None] * da) / self.sz[:, None]
        dphi = md.dphi if self.pm.rows is not None else md.dphi[:, :, m]  # at the measured DOFs
        nm, nj = v.shape
        rows = max(1, CHUNK // nm)
        # Jᵀ, its columns f, ζ of each mode, then each mode's shape entries, Re and Im of each
        # side by side: a mode's block is a complex (p, m) view, filled without a real copy
        jt = np.empty((len(x), 2 * nj * (1 + nm)))
        jt[:, :nj], jt[:, nj:2 * nj] = j_f.T, j_z.T
        for j in range(nj):
            top = 2 * nj + 2 * j * nm
            block = jt[:, top:top + 2 * nm].view(complex)
            np.multiply(dphi[j], (c[j] * self.w[:, j])[None, :], out=block)
            # Kaufman's projection: minus v·(vᴴ W ∂φ)/‖v‖², in chunks of rows (no (p, m)
            # temporary on a large model; one chunk on a small one)
            along = (dphi[j] @ (self.w[:, j] * v[:, j].conj())) * (c[j] / vv[j])
            for k in range(0, len(x), rows):
                block[k:k + rows] -= along[k:k + rows, None] * v[None, :, j]
        return residual, jt.T


def refine(model: Model, measured: Measurement, noise: Noise,
           entries: tuple[tuple[str, str], ...], x0: np.ndarray, A: np.ndarray, b: np.ndarray,
           shapes: np.ndarray | None = None, max_evaluations: int = MAX_EVALUATIONS,
           tol: float = 0.1) -> Refinement:
    """Maximum-likelihood coefficients from ``x0`` (the CMCM answer) with ``A x = b`` exact.

    ``shapes``: the CMCM update's expanded shapes, to start the model's modes from (else an
    eigen-solve). Levenberg–Marquardt in the null space of the constraints, its steps scaled by
    the Jacobian's columns and its damping set by a trust region — a box of radius·max(1, |x|)
    on every coefficient, from ``MAX_STEP``, doubled (to ``MAX_RADIUS``) while the model follows
    its steps, cut to a fraction of the step when it does not (Moré's rule; Nielsen's damping
    update, which lowers the damping at most 3× a step, took 27 evaluations from the baseline
    on the 3,792-DOF frame where this takes 7). Stopped when the next Gauss–Newton step would
    lower T by less than
    ``tol`` (in χ² units: within √(2·tol) σ of the minimum; that step is then taken without a
    model evaluation). A trial point where the model's modes cannot be followed (e.g. K' no
    longer definite) is rejected like one that raises T. MINPACK's relative tests would cost
    one more model evaluation per estimate, a third of the time from a warm start.

    The Jacobian (the derivative solves: most of a large model's cost) is derived at the start
    and wherever a step lands farther than ``CHORD``·max(1, |x|) from where it last was; nearer,
    it is carried by Broyden's update, exact along the step and off by O(CHORD) elsewhere —
    the residual, and so the minimum, stay exact; the covariance is then within about 2·CHORD.
    """
    p = len(entries)
    null = sl.null_space(A) if len(A) else np.eye(p)
    xc = np.linalg.lstsq(A, b, rcond=None)[0] if len(A) else np.zeros(p)
    pm = ParameterizedModel(model, entries, None if model.ndof <= DENSE_LIMIT
                            else measured.dof_index)
    z = null.T @ (np.asarray(x0, float) - xc)
    floor = np.array([-1.0 if f in ("stiffness", "mass") else -np.inf for f, _ in entries])
    if np.any(xc + null @ z <= floor):  # no element's stiffness or mass: no model to start at
        raise np.linalg.LinAlgError("the start leaves a coefficient's physical range")
    lik = Likelihood(pm, measured, noise, start_modes(pm, measured, xc + null @ z, shapes))
    reduce = (lambda J: J @ null) if len(A) else (lambda J: J)  # into the constraints' null space
    x_j = xc + null @ z  # where J was derived; near it, J is carried along the steps
    r, J = lik.evaluate(x_j)
    J = reduce(J)
    evaluations, jacobians, converged, message = 1, 1, False, "stopped at the evaluation limit"
    radius = MAX_STEP  # the trust region: a box of radius·max(1, |x|) around x
    normal, stale = _Normal(J, r), False
    while evaluations < max_evaluations:
        gauss_newton = normal.step(0.0)  # its decrease is the test (a damped step's is not)
        full = gauss_newton[1]
        if full <= tol:
            converged, message = True, f"the next step lowers T by {full:.2g} ≤ {tol:g}"
            break
        size = np.maximum(1.0, np.abs(xc + null @ z))
        boxed, step, predicted = _bounded_step(normal, null, radius * size, gauss_newton)
        moved = float(np.max(np.abs(null @ step) / size, initial=0.0))  # the step, in radii
        saved = lik.modes.copy()
        evaluations += 1
        trial = xc + null @ (z + step)
        carry = not stale and np.all(np.abs(trial - x_j) <= CHORD * np.maximum(1.0, np.abs(x_j)))
        try:
            if np.any(trial <= floor):  # an element without stiffness or mass: not a model
                raise np.linalg.LinAlgError("a coefficient left its physical range")
            r_new, J_new = lik.evaluate(trial, jacobian=not carry)
            gain = (r @ r - r_new @ r_new) / predicted  # actual over predicted decrease
        except np.linalg.LinAlgError:
            gain = -1.0
        if gain > 0:
            gram = None
            if carry:
                J_new, gram = _broyden(normal, step, r_new - r)
            else:
                J_new, x_j, jacobians = reduce(J_new), trial, jacobians + 1
            z, r, J = z + step, r_new, J_new
            normal, stale = _Normal(J, r, gram), False
            if gain > 0.75 and boxed:  # the box held a step the model follows: widen it
                radius = min(2 * radius, MAX_RADIUS)
            elif gain < 0.25:
                radius = max(moved / 2, 1e-9)
        else:
            lik.modes = saved
            radius = max(moved / 4, 1e-9)
            stale = carry  # a carried J that mispredicts: derive at the next trial
    if converged and np.max(np.abs(null @ gauss_newton[0]), initial=0.0) <= POLISH_LIMIT:
        delta = gauss_newton[0]  # the last Gauss–Newton step, to first order
        z, r = z + delta, r + J @ delta
    covariance = null @ normal.inverse() @ null.T
    rank = int(np.count_nonzero(normal.keep))
    dof = 2 * int(np.count_nonzero(lik.informative)) - rank
    return Refinement(xc + null @ z, covariance, float(r @ r), dof, rank, evaluations,
                      jacobians, converged, message, lik.modes.lam.copy(), lik.modes.phi.copy())


def _bounded_step(normal: _Normal, null: np.ndarray, limit: np.ndarray,
                  gauss_newton: tuple[np.ndarray, float]) -> tuple[bool, np.ndarray, float]:
    """(boxed, step, its predicted decrease): the Gauss–Newton step (``normal.step(0)``, given)
    or, when it moves a coefficient (``null`` maps the step to them) by more than ``limit``, the
    step at the least damping at which none moves farther (the trust region's edge, by
    geometric bisection: the steps are cheap once ``normal`` is diagonalized). A non-finite
    step is returned as it is (its trial fails and shrinks the region)."""
    def fits(step: np.ndarray) -> bool:
        return not np.any(np.abs(null @ step) > limit)

    step, predicted = gauss_newton
    if fits(step):
        return False, step, predicted
    lo = hi = 1e-9
    for _ in range(40):  # bracket: 10× per try, until the step fits
        hi *= 10.0
        step, predicted = normal.step(hi)
        if fits(step):
            break
    for _ in range(12):  # a factor √(hi/lo) per halving, in log space: within 3 % of the edge
        if hi <= 1.03 * lo:
            break
        mid = np.sqrt(hi * lo)
        trial, pred = normal.step(mid)
        if fits(trial):
            hi, step, predicted = mid, trial, pred
        else:
            lo = mid
    return True, step, predicted


def _broyden(normal: _Normal, step: np.ndarray, change: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Broyden's rank-one update J + u·wᵀ, the J nearest the old one with J·step = the residual's
    change, and its Gram matrix from the old one (no product over a large model's rows). The
    old J is overwritten (BLAS ger on its transpose: no temporary of J's size)."""
    J = normal.J
    w = step / (step @ step)
    u = change - J @ step
    ju = J.T @ u
    gram = normal.gram + np.outer(ju, w) + np.outer(w, ju) + (u @ u) * np.outer(w, w)
    ger = sl.get_blas_funcs("ger", (J,))
    if J.flags.f_contiguous:
        J = ger(1.0, u, w, a=J, overwrite_a=True)
    elif J.flags.c_contiguous:
        J = ger(1.0, w, u, a=J.T, overwrite_a=True).T
    else:
        J = J + np.outer(u, w)
    return J, gram


class _Normal:
    """The normal equations JᵀJ δ = −Jᵀr of one point, column-scaled and diagonalized once for
    every damped step tried there and for the covariance (JᵀJ)⁻¹ (rank-revealing)."""

    def __init__(self, J: np.ndarray, r: np.ndarray, gram: np.ndarray | None = None):
        self.J, self.r = J, r
        if gram is None:
            gram = J.T @ J  # one symmetric product, no scaled copy of a large model's J
        self.gram = gram
        scale = np.sqrt(np.diag(gram))
        self.scale = np.where(scale > 0, scale, 1.0)
        self.s2, self.v = np.linalg.eigh(gram / np.outer(self.scale, self.scale))
        top = self.s2.max() if len(self.s2) else 0.0
        self.keep = self.s2 > 1e-20 * top  # for the covariance: huge where barely determined
        self.moves = self.s2 > STEP_RCOND**2 * top  # directions a step may move along
        self.g = self.v.T @ ((J.T @ r) / self.scale)

    def step(self, damping: float) -> tuple[np.ndarray, float]:
        """argmin ‖r + Jδ‖² + λ·σ²_max‖Sδ‖² (λ = ``damping``; 0: Gauss–Newton) and the
        decrease of ‖r + Jδ‖² it predicts."""
        s2 = np.where(self.moves, self.s2, np.inf)
        top = self.s2.max() if len(self.s2) else 0.0
        y = -self.g / (s2 + damping * top)
        step = (self.v @ y) / self.scale
        predicted = float(-np.sum(y * (2 * self.g + self.s2 * y)))
        return step, predicted

    def inverse(self) -> np.ndarray:
        """(JᵀJ)⁺, the covariance of a whitened least-squares fit."""
        inv = np.where(self.keep, 1.0 / np.where(self.keep, self.s2, 1.0), 0.0)
        return ((self.v * inv) @ self.v.T) / np.outer(self.scale, self.scale)
