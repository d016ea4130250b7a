"""The model side of the maximum-likelihood refinement: a model's modes followed as its
coefficients x change, and their exact derivatives.

Modes are followed by Newton steps on the bordered quadratic eigenproblem, and their exact
derivatives come from the same matrix:

    [Q(λ)   Q'(λ)φ] [∂φ/∂xₖ]   [−(∂Q/∂xₖ)φ]
    [  vᵀ      0  ] [∂λ/∂xₖ] = [     0    ],   Q = K' + λC' + λ²M',  Q' = C' + 2λM'.

Small models solve it dense, every mode at once; large ones by sparse LU, mode by mode, on
one sparsity pattern (:mod:`shm.engine.bordered`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from shm.engine.basis import real_times
from shm.engine.bordered import BorderedLU, BorderedPattern
from shm.engine.measurement import Measurement
from shm.engine.modal import Modes, complex_modes, mac, pair_modes
from shm.engine.model import Model, remembered

POWER = {"stiffness": 0, "damping": 1, "mass": 2}
# DOFs up to which every mode is followed at once by dense batched solves; above, by sparse LU
# mode by mode (bench_engine.py's plane frames on their translations, cold updates followed the
# other way: sparse 1.5× slower at 48 DOFs, dense 1.9× slower at 99, 3.0× at 207, 6.4× at
# 297, the same χ²; before the cold start's choice, a 666-DOF frame's took 58 s dense and 1.1 s
# sparse); the beam's 30 stay dense
DENSE_LIMIT = 80
NEWTON_STEPS = 8
NEWTON_TOL = 1e-10  # a Newton step of relative size δ leaves an error of about δ²
CHORD_NEWTON_TOL = 1e-16  # with a reused factorization: about (contraction ≤ 1/4) × δ
# after a Newton step at most this large (relative), chord steps on its LU finish the follow:
# no second LU; the derivatives then come from an LU up to that far from the converged point
# (one noisy draw of the 14,220-DOF frame on translations: answers within 3e-5 σ and std within
# 2e-6 of a second LU's; 30 draws: a median 3.9 s where 4.3 s; 3 noisy draws of the beam made
# sparse: 1e-4 σ, 2e-4)
CHORD_AFTER = 1e-3
PARAMETERIZED_CACHE = 8  # parameterizations kept per model (see :func:`parameterized`)
PARAMETERIZED_BYTES = 64 << 20  # … each with a dense stack of at most this size


class ParameterizedModel:
    """K', C', M' for coefficients x over ``entries``, and the derivative terms (∂Q/∂xₖ)φ."""

    def __init__(self, model: Model, entries: tuple[tuple[str, str], ...],
                 rows: np.ndarray | None = None):
        self.model, self.entries = model, entries
        self.rows = rows  # large models keep ∂φ/∂x at these DOFs only (the measured ones)
        self.power = np.array([POWER[f] for f, _ in entries], int)
        self.index = [(f, model.family(f).names.index(n)) for f, n in entries]
        self.dense = model.ndof <= DENSE_LIMIT
        self.stack = None
        if self.dense:
            stacks = {f: model.family(f).dense_stack() for f, _ in self.index}
            self.stack = (np.stack([stacks[f][k] for f, k in self.index]) if entries
                          else np.zeros((0, model.ndof, model.ndof)))
            # K', C', M' = baseline + (x·mask) @ stack: one product per family, no dict
            self.base = [model.family(f).dense_baseline() for f in POWER]
            self.masks = [self.power == q for q in range(3)]
        self.twins = {} if self.dense else proportional_twins(model, entries)
        self.pattern = None if self.dense else BorderedPattern(model, entries,
                                                               self.independent(), self.power)
        # at the baseline (x = 0), where every cold start of an estimate stream begins: the
        # modes each eigen-solve found ({"ritz" | "eigen": Modes}) and the last paired ones
        # followed, with their derivatives ({"followed": ((solve, pairing), FollowedModes)})
        self.at_baseline: dict = {}

    def independent(self) -> np.ndarray:
        """Entries whose derivative is not a multiple of another's (see :attr:`twins`)."""
        return np.array([k for k in range(len(self.entries)) if k not in self.twins], int)

    def matrices(self, x: np.ndarray):
        if self.dense:
            n = self.model.ndof
            flat = self.stack.reshape(len(x), n * n)
            return tuple(b + (np.where(m, x, 0.0) @ flat).reshape(n, n)
                         for b, m in zip(self.base, self.masks, strict=True))
        values: dict[str, dict[str, float]] = {f: {} for f in POWER}
        for (f, n), v in zip(self.entries, x, strict=True):
            values[f][n] = float(v)
        get = self.model.dense_matrices if self.dense else self.model.matrices
        return get(values["stiffness"], values["mass"], values["damping"])

    def derivatives(self, phi: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """(∂Q/∂xₖ)φⱼ = λⱼ^pₖ Xₖφⱼ as (Nⱼ, ndof, p), from the dense stack (a small model's; a
        large one's come from its :attr:`pattern`)."""
        p, n, _ = self.stack.shape
        xphi = real_times(self.stack.reshape(p * n, n), phi).reshape(p, n, -1)  # no upcast
        return xphi.transpose(2, 1, 0) * (lam[:, None] ** self.power[None, :])[:, None, :]


def parameterized(model: Model, entries: tuple[tuple[str, str], ...],
                  rows: np.ndarray | None = None) -> ParameterizedModel:
    """The :class:`ParameterizedModel` of ``model`` over ``entries`` (derivatives kept at
    ``rows``), built once and kept in ``model.memo`` (read-only: its stacks, twins and fill
    order, and the modes it followed at the baseline; an estimate stream updates the same
    entries every time) — unless its dense stack,
    a copy of the families' own, exceeds ``PARAMETERIZED_BYTES``."""
    key = (tuple(entries), None if rows is None else np.asarray(rows).tobytes(),
           model.ndof <= DENSE_LIMIT)  # (a test may lower the dense limit)
    return remembered(model.memo.setdefault("parameterized", {}), key,
                      lambda: ParameterizedModel(model, tuple(entries), rows),
                      PARAMETERIZED_CACHE,
                      lambda pm: pm.stack is None or pm.stack.nbytes <= PARAMETERIZED_BYTES)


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
class FollowedModes:
    """The model modes followed through the iterations, with their derivatives at ``x``."""

    lam: np.ndarray  # (Nⱼ,)
    phi: np.ndarray  # (ndof, Nⱼ)
    v: np.ndarray  # normalization vectors, vᵀφ = 1
    x: np.ndarray | None = None  # where lam, phi were followed to
    derived: np.ndarray | None = None  # where dlam, dphi were derived
    dlam: np.ndarray | None = None  # (Nⱼ, p)
    dphi: np.ndarray | None = None  # (Nⱼ, p, ndof or the measured DOFs)
    lus: tuple | None = field(default=None, repr=False)  # large models: each mode's last LU
    fresh: tuple | None = None  # … whether it is of this x (Newton's last, not an earlier x's)

    @classmethod
    def starting(cls, lam: np.ndarray, phi: np.ndarray) -> FollowedModes:
        phi = np.asarray(phi, complex)
        return cls(np.asarray(lam, complex).copy(), phi.copy(),
                   phi.conj() / np.sum(np.abs(phi) ** 2, axis=0))

    def copy(self) -> FollowedModes:
        return replace(self, lam=self.lam.copy(), phi=self.phi.copy())

    def predict(self, x: np.ndarray) -> None:
        """First-order prediction at ``x`` from the last derivatives (Newton then has little
        left to do; of a large model's shapes only the measured entries are derived)."""
        if self.x is not None and self.dlam is not None:
            dx = x - self.x
            self.lam = self.lam + self.dlam @ dx
            if self.dphi.shape[2] == self.phi.shape[0]:
                self.phi = self.phi + (dx @ self.dphi).T


def follow(pm: ParameterizedModel, x: np.ndarray, modes: FollowedModes,
           derivatives: bool = True, later: bool = False) -> None:
    """Newton steps taking ``modes`` to the modes of the model at ``x`` (in place), and, with
    ``derivatives``, ∂λ/∂x and ∂φ/∂x from the bordered matrix at the converged point.
    Without them a large model's follow may be finished by chord steps on the last point's
    LU — unless they are wanted ``later`` (:func:`derive`): then by Newton's, whose last LU
    they come from (a follow by chord steps, its derivatives from a new LU at the point, took
    the 14,220-DOF frame's translations one more Gauss–Newton step on 5 of 16 draws)."""
    if pm.dense:
        _follow_dense(pm, *pm.matrices(x), x, modes, derivatives)
    else:
        values = pm.pattern.values(x)
        _follow_sparse(pm.pattern, values, modes, chord=not (derivatives or later))
    modes.x = x.copy()
    if derivatives and not pm.dense:
        derive(pm, modes, values)  # from each mode's last Newton LU
    elif derivatives:
        modes.derived = modes.x


def _follow_dense(pm, K, C, M, x, modes: FollowedModes, derivatives: bool) -> None:
    """All modes at once: one batched solve per step. The derivatives' right-hand sides ride
    along on a step that is likely the last — one after a step of size s with s⁴ ≤
    NEWTON_TOL (quadratic convergence: the next is about s²) — and are then the derivatives at
    the converged point to within that step; else one more solve at the converged point gives
    them (a follow beyond the last derivatives' chord takes 2 steps: ~4e-4, then ~2e-8)."""
    n = len(modes.phi)
    ride = False
    for _ in range(NEWTON_STEPS):
        lam, phi = modes.lam, modes.phi
        B, residual = _bordered(K, C, M, modes)
        rhs = residual[:, :, None]
        if ride:
            rhs = np.concatenate([rhs, _derivative_terms(pm, modes)], axis=2)
        sol = np.linalg.solve(B, rhs)
        step = sol[:, :, 0]
        modes.phi, modes.lam = phi + step[:, :n].T, lam + step[:, n]
        size = max(np.max(np.linalg.norm(step[:, :n], axis=1) / np.linalg.norm(phi, axis=0)),
                   np.max(np.abs(step[:, n]) / np.abs(lam)))
        if size**2 <= NEWTON_TOL:
            break
        ride = derivatives and size**4 <= NEWTON_TOL
    else:
        raise np.linalg.LinAlgError("Newton steps on the model's modes did not converge")
    if derivatives and ride:
        modes.dlam, modes.dphi = sol[:, n, 1:], sol[:, :n, 1:].transpose(0, 2, 1)
    elif derivatives:
        _dense_derivatives(pm, K, C, M, modes)


def _dense_derivatives(pm, K, C, M, modes: FollowedModes) -> None:
    """∂λ/∂x and ∂φ/∂x of every mode at once, from the bordered matrices where they are."""
    n = len(modes.phi)
    sol = np.linalg.solve(_bordered(K, C, M, modes)[0], _derivative_terms(pm, modes))
    modes.dlam, modes.dphi = sol[:, n], sol[:, :n].transpose(0, 2, 1)


def derive(pm: ParameterizedModel, modes: FollowedModes, values=None) -> None:
    """The derivatives of ``modes``, followed to ``modes.x``, at that point (in place): a
    large model's from each mode's LU of that point where its follow left one (Newton's
    last), else from one new LU there (``values``: K', C', M' there, if at hand) — no Newton
    step."""
    x = modes.x
    if pm.dense:
        _dense_derivatives(pm, *pm.matrices(x), modes)
    else:
        nj = modes.phi.shape[1]
        rows = modes.phi.shape[0] if pm.rows is None else len(pm.rows)
        dlam, dphi = np.zeros((nj, len(x)), complex), np.zeros((nj, len(x), rows), complex)
        lus, fresh = list(modes.lus or [None] * nj), modes.fresh or (False,) * nj
        for j in range(nj):
            if not fresh[j] or lus[j] is None:
                values = pm.pattern.values(x) if values is None else values
                lus[j] = _bordered_lu(pm.pattern, values, modes, j)[0]
            _mode_derivatives(pm, modes, j, lus[j], dlam[j], dphi[j])
        modes.lus, modes.fresh = tuple(lus), (True,) * nj
        modes.dlam, modes.dphi = dlam, dphi
    modes.derived = x


def _bordered(K, C, M, modes: FollowedModes) -> tuple[np.ndarray, np.ndarray]:
    """Each mode's bordered matrix [Q(λ) Q'(λ)φ; vᵀ 0] (Nⱼ, n+1, n+1) and Newton's right-hand
    side [−Q(λ)φ; 1 − vᵀφ] (Nⱼ, n+1)."""
    lam, phi = modes.lam, modes.phi
    n, nj = phi.shape
    kp, cp, mp = (K @ phi).T, (C @ phi).T, (M @ phi).T
    B = np.empty((nj, n + 1, n + 1), complex)
    B[:, :n, :n] = K[None] + lam[:, None, None] * C[None] + (lam**2)[:, None, None] * M[None]
    B[:, :n, n] = cp + 2 * lam[:, None] * mp
    B[:, n, :n] = modes.v.T
    B[:, n, n] = 0.0
    residual = np.empty((nj, n + 1), complex)
    residual[:, :n] = -(kp + lam[:, None] * cp + (lam**2)[:, None] * mp)
    residual[:, n] = 1.0 - np.sum(modes.v * phi, axis=0)
    return B, residual


def _derivative_terms(pm, modes: FollowedModes) -> np.ndarray:
    """The derivative solves' right-hand sides [−(∂Q/∂xₖ)φ; 0], (Nⱼ, n+1, p)."""
    terms = -pm.derivatives(modes.phi, modes.lam)
    return np.concatenate([terms, np.zeros((terms.shape[0], 1, terms.shape[2]), complex)],
                          axis=1)


def _follow_sparse(pattern: BorderedPattern, values, modes: FollowedModes,
                   chord: bool = True) -> None:
    """Mode by mode, one sparse LU of the bordered matrix per Newton step until a step is
    within ``CHORD_AFTER`` (chord steps on its LU then finish) — or, with ``chord``, none
    where the last point's LU still contracts (2 threads were no faster: SuperLU holds the
    GIL). ``values``: K', C', M' at x on the pattern. Each mode's last LU is kept in
    ``modes.lus``, and whether it is of this point (Newton's) in ``modes.fresh``."""
    nj = modes.phi.shape[1]
    lus, fresh = list(modes.lus or [None] * nj), [False] * nj
    for j in range(nj):
        if not (chord and lus[j] is not None
                and _chord_newton(pattern, values, modes, j, lus[j])):
            lus[j], fresh[j] = _newton(pattern, values, modes, j), True
    modes.lus, modes.fresh = tuple(lus), tuple(fresh)


def _bordered_lu(pattern: BorderedPattern, values, modes: FollowedModes, j: int
                 ) -> tuple[BorderedLU, np.ndarray]:
    """The LU of mode j's bordered matrix where the mode is, and Q's values there."""
    K, C, M = values
    lam, phi = modes.lam[j], modes.phi[:, j]
    q = K + lam * C + lam**2 * M
    return pattern.factor(q, pattern.times(C + 2 * lam * M, phi), modes.v[:, j]), q


def _newton(pattern: BorderedPattern, values, modes: FollowedModes, j: int) -> BorderedLU:
    """Newton steps on mode j's bordered matrix, in place, finished by chord steps on the
    last LU once a step is within ``CHORD_AFTER``; that LU."""
    n = len(modes.phi)
    for _ in range(NEWTON_STEPS):
        lam, phi, v = modes.lam[j], modes.phi[:, j], modes.v[:, j]
        lu, q = _bordered_lu(pattern, values, modes, j)
        step = lu.solve(np.append(-pattern.times(q, phi), 1.0 - v @ phi))
        modes.phi[:, j], modes.lam[j] = phi + step[:n], lam + step[n]
        size = max(np.linalg.norm(step[:n]) / np.linalg.norm(phi), abs(step[n]) / abs(lam))
        if size**2 <= NEWTON_TOL:
            return lu
        if size <= CHORD_AFTER and _chord_newton(pattern, values, modes, j, lu):
            return lu
    raise np.linalg.LinAlgError("Newton steps on the model's modes did not converge")


def _mode_derivatives(pm, modes: FollowedModes, j: int, lu, dlam: np.ndarray,
                      dphi: np.ndarray) -> None:
    """∂λⱼ/∂x and ∂φⱼ/∂x (at ``pm.rows``) into ``dlam`` (p,), ``dphi`` (p, rows): one solve
    per independent entry, its proportional twins scaled from it."""
    n = len(modes.phi)
    solved = pm.independent()  # entries solved for; their twins are multiples of them
    rows = np.arange(n + 1) if pm.rows is None else np.append(pm.rows, n)
    part = lu.solve_ordered(pm.pattern.derivative_terms(modes.phi[:, j], modes.lam[j]), rows)
    kept = part[:-1].T
    at = _as_slice(solved)
    dlam[at], dphi[at] = part[-1], kept
    twins = np.array(list(pm.twins), int)
    if len(twins):
        of = _as_slice(np.searchsorted(solved, [pm.twins[k][0] for k in twins]))
        ratio = np.array([pm.twins[k][1] for k in twins])
        dp = np.array([pm.power[k] - pm.power[pm.twins[k][0]] for k in twins], int)
        factor = ratio * modes.lam[j] ** dp
        twins = _as_slice(twins)
        dlam[twins] = part[-1, of] * factor
        dphi[twins] = kept[of] * factor[:, None]


def _chord_newton(pattern: BorderedPattern, values, modes: FollowedModes, j: int,
                  lu: BorderedLU) -> bool:
    """Mode j followed by Newton steps with an earlier point's bordered LU (the modified Newton
    method: a solve per step, no factorization); False, the mode untouched, when the steps do
    not contract fast enough. Stopped at a step of CHORD_NEWTON_TOL: linear convergence leaves
    an error of about (contraction × step), not step²."""
    K, C, M = values
    n = len(modes.phi)
    lam, phi, v = modes.lam[j], modes.phi[:, j], modes.v[:, j]
    last = np.inf
    for _ in range(NEWTON_STEPS):
        step = lu.solve(np.append(-pattern.times(K + lam * C + lam**2 * M, phi),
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


def resembles(lam: np.ndarray, phi: np.ndarray, lam_ref: np.ndarray, phi_ref: np.ndarray,
              mac_min: float) -> bool:
    """Whether each mode (λ, φ) is still its reference mode: eigenvalue within 5 %, MAC of
    the shapes (on the same DOFs) at least ``mac_min``."""
    return bool(np.all(np.abs(lam - lam_ref) <= 0.05 * np.abs(lam_ref))
                and np.all(mac(phi, phi_ref).diagonal() >= mac_min))


def start_modes(pm: ParameterizedModel, measured: Measurement, x: np.ndarray,
                shapes: np.ndarray | None = None, basis: np.ndarray | None = None
                ) -> FollowedModes:
    """The model's modes at ``x`` nearest the measured ones, with their derivatives there.

    From ``shapes`` (the measured shapes expanded to every DOF, e.g. by the CMCM update) and the
    measured eigenvalues when Newton takes each to a mode that still resembles it; otherwise
    from an eigen-solve, paired by MAC and frequency — on a large model first in ``basis``
    (real vectors, e.g. the baseline's modes: Rayleigh–Ritz, a small dense eigen-solve, exact
    at a baseline of proportional damping; Newton then finishes), else on the whole model. At
    the baseline (x = 0) the followed modes and their derivatives are kept in ``pm``: the next
    cold start there only pairs them (the 10,428-DOF frame: 0.25 s saved of each update).
    """
    if shapes is not None:
        modes = FollowedModes.starting(measured.eigenvalues, shapes)
        try:
            follow(pm, x, modes)
            if resembles(modes.lam, modes.phi, measured.eigenvalues, shapes, 0.95):
                return modes
        except np.linalg.LinAlgError:
            pass
    model = pm.model
    K, C, M = pm.matrices(x)
    n = min(model.ndof, max(2 * measured.n + 10, 20))
    solves = [("eigen", lambda: complex_modes(K, C, M, model.dofs, n, refine=False))]
    if basis is not None and not pm.dense and basis.shape[1] >= 2 * measured.n:
        solves.insert(0, ("ritz", lambda: _ritz_modes(K, C, M, basis, model.dofs)))
    dofs = [model.dofs[i] for i in measured.dof_index]
    kept = pm.at_baseline if not np.any(x) else None  # at the baseline: solved once
    for k, (name, solve) in enumerate(solves):
        last = k == len(solves) - 1
        found = None if kept is None else kept.get(name)
        if found is None:
            found = solve()
            if kept is not None:
                kept[name] = found
        pairing = pair_modes(measured.eigenvalues, measured.shapes, found, dofs, mac_min=0.0,
                             max_frequency_error=np.inf)
        if len(pairing.measured) < measured.n:
            if last:
                raise np.linalg.LinAlgError("not every measured mode pairs with a mode of the "
                                            "model")
            continue
        pick = np.asarray(pairing.analytical)[np.argsort(pairing.measured)]
        key = (name, tuple(pick.tolist()))
        if kept is not None and kept.get("followed", (None,))[0] == key:
            return kept["followed"][1].copy()
        modes = FollowedModes.starting(found.eigenvalues[pick], found.shapes[:, pick])
        try:
            follow(pm, x, modes)
        except np.linalg.LinAlgError:
            if last:
                raise
            continue
        if kept is not None:
            kept["followed"] = (key, modes.copy())  # one set of paired modes kept
        return modes
    raise AssertionError("unreachable")  # the last solve returns or raises


def _ritz_modes(K, C, M, basis: np.ndarray, dofs) -> Modes:
    """The damped modes of K, C, M in the span of ``basis`` (Rayleigh–Ritz: a dense
    eigen-solve of its size), lifted to every DOF."""
    reduced = [basis.T @ np.asarray(A @ basis) for A in (K, C, M)]
    found = complex_modes(*reduced, refine=False)
    return Modes(found.eigenvalues, real_times(basis, found.shapes), tuple(dofs),
                 found.residuals)
