"""Maximum-likelihood refinement of a CMCM update: the coefficients whose model reproduces the
measured frequencies, damping ratios and shape entries within their stated noise.

The cross equations (Eq. 20) are linear in the noisy measured shapes on both sides, so their
least-squares solution is biased and does not reach the precision the data hold. Started from
the CMCM answer, this refinement minimizes the whitened misfit of the measured quantities
themselves,

    T(x) = Σⱼ [(fⱼ(x) − f̂ⱼ)/σ_f]² + [(ζⱼ(x) − ζ̂ⱼ)/σ_ζ]² + ‖Wⱼ(cⱼφⱼ(x) − φ̂ⱼ)‖²,

each model shape φⱼ(x) on the measured DOFs scaled by its best complex factor cⱼ (variable
projection: a measured shape's scale is arbitrary), Wⱼ the inverse std of each real and imaginary
part; the model's modes and their exact derivatives come from :mod:`shm.engine.following`.
At the minimum T is χ² with ν = 2·(measured entries) − (free coefficients) degrees of freedom
when the stated noise is right, and (JᵀJ)⁻¹ is the coefficients' covariance: the Cramér–Rao
bound at the estimate. A weak prior x ~ N(0, τ²) (``PRIOR_STD``) holds the coefficients the
data leave almost free: T gains Σ(x/τ)², the covariance is the posterior (JᵀJ + P)⁻¹ and ν
counts the coefficients the data determine, tr((JᵀJ + P)⁻¹JᵀJ), not the prior.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sl

from shm.engine.following import (
    DENSE_LIMIT,
    FollowedModes,
    ParameterizedModel,
    derive,
    follow,
    parameterized,
    resembles,
    start_modes,
)
from shm.engine.measurement import Measurement, Noise
from shm.engine.modal import mac
from shm.engine.model import Model
from shm.engine.normal import Normal, bounded_step, broyden, scaled_eigh

SAME_MODE_MAC = 0.9  # a step that moves a followed mode further than this is refused
# a step that takes a followed mode's MAC with its measured mode (at the measured DOFs) below
# this share of its MAC at the start is refused, as is one after which another followed mode
# pairs better with a measured mode than its own partner did at the start: many small steps,
# each within SAME_MODE_MAC of the last, can carry a followed mode off to another one (a fit
# to a mass-loaded beam ended with MAC 0.12 and 0.0025 on its modes 2 and 3), while a step of a
# fit to noisy modes moves a MAC by a few per cent
PAIRED_SHARE = 0.5
POLISH_LIMIT = 0.01  # the last step, taken without a model evaluation, at most this large
MAX_STEP = 0.5  # the first step changes no coefficient x by more than this × max(1, |x|)
MAX_RADIUS = 8.0  # … and no step by more than this (the trust region's largest box)
# a refused trial cuts the box to this share of its step, and the next step taken does not widen
# it: in the curved valley of the 10,428-DOF frame's translations (1 draw in 10) the box doubled,
# its next trial was refused and it fell to a quarter, again and again — with a half and no
# widening right after, 4 crawling draws took 60, 32, 32 and 48 derivative solves per mode where
# 88, 64, 44 and 68 (40, 18, 18 and 28 evaluations where 58, 42, 26 and 42); the other 13 draws,
# which refuse none, the same 20–24
REFUSED_SHRINK = 0.5
CHORD = 0.01  # within this × max(1, |x|) of where J was derived, J is carried (Broyden)
# geodesic acceleration (Transtrum & Sethna) corrects each step from this model evaluation on
# — where a cold start enters a curved valley (from the 6th, the 10,428-DOF frame's draws still
# crawled for 42–54 evaluations; from the 1st, every draw took 3 more) — from one evaluation
# without derivatives at GEODESIC_PROBE of the step, taken when 2‖a‖ ≤ GEODESIC_RATIO·‖v‖
GEODESIC_FROM = 4
GEODESIC_PROBE = 0.1
GEODESIC_RATIO = 0.75
# model evaluations a refinement may take: the 14,220-DOF frame's slow draws on its translations
# converge in 41–87 (a limit of 40 stopped 2 of 5 draws short, their α up to 4.4σ off); about 1
# in 20 of its draws does not converge in 100 (a curved valley of α: see README)
MAX_EVALUATIONS = 100
CHUNK = 1 << 16  # complex entries of the Jacobian's temporaries, at most
FLOOR = 1e-6  # smallest shape std, relative to the mode's largest (entries with none are no data)
# the prior's std τ per family: a coefficient the data leave undetermined is held within about
# τ of the baseline instead of wandering a flat valley (the 14,220-DOF frame on its translations:
# γ with std up to 16 from the data alone; one draw in five took 75 evaluations, with the prior
# 9 like the others). τ_γ = 5 by that frame's study: with 3, its exact modes (stated noise)
# crawled for 100 evaluations against the prior's pull; with 10, a noisy draw took 51; with 5
# both took 9 — and so did they with no prior on α. τ_α = τ_β = 3: a coefficient the data
# determine to σ moves by (σ/τ)²·x, on the beam (σ ≤ 0.18 at its tip) under 0.4 % of x
PRIOR_STD = {"stiffness": 3.0, "damping": 5.0, "mass": 3.0}


@dataclass(frozen=True)
class Refinement:
    """The maximum-likelihood coefficients, their covariance and how well they fit.

    ``chi2`` is the whitened misfit T at the solution and ``dof`` its degrees of freedom;
    ``covariance`` (p, p) spans every coefficient (zero for fixed ones).
    """

    x: np.ndarray
    covariance: np.ndarray
    chi2: float
    dof: float  # measured entries less the coefficients' effective number
    rank: int  # directions the data determine (of the free coefficients)
    evaluations: int
    jacobians: int  # evaluations with the derivative solves; the others carry J (Broyden)
    converged: bool
    message: str
    eigenvalues: np.ndarray  # the model's eigenvalue paired with each measured mode
    shapes: np.ndarray = field(repr=False)  # its shape on every DOF (ndof, Nⱼ)
    held: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # the data's std > τ
    followed: FollowedModes | None = field(default=None, repr=False)  # to resume from
    swaps_refused: int = 0  # trial steps refused because a mode lost its pairing (PAIRED_SHARE)


# ----------------------------------------------------------------------------- the data side

class Likelihood:
    """Whitened residual of the measured quantities and its Jacobian, for coefficients x.

    Each measured shape y is compared with the model's v = W·φ at its best complex scale
    c = vᴴy/‖v‖² (a nuisance: variable projection), r = c·v − y. The Jacobian is Kaufman's,
    ∂r ≈ c·∂v − v·(c·vᴴ∂v)/‖v‖²: it drops the scale's term −v·(∂vᴴr)/‖v‖², exact where r = 0.
    Golub and Pereyra's full form (Golub & Pereyra 2003, "Separable nonlinear least squares")
    gives the same answers here without a surer path to them on the large frames of
    ``benchmarks/bench_engine.py``, at the cost of the extra term.
    """

    def __init__(self, pm: ParameterizedModel, measured: Measurement, noise: Noise,
                 modes: FollowedModes):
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

    def evaluate(self, x: np.ndarray, jacobian: bool = True, near: float = 0.0,
                 later: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """The whitened residual at ``x`` and, with ``jacobian``, its Jacobian (else None:
        the model's modes are followed without the derivative solves, or with ``later`` as
        for them, to be derived by a next call at x) — from the modes' derivatives where they
        were derived, when that is within ``near``·max(1, |x|) of x (a carried Jacobian, see
        ``CHORD``), else derived at x."""
        md = self.modes
        before = md.phi
        followed = md.x is not None and np.array_equal(md.x, x)
        derived = md.derived is not None and bool(np.all(
            np.abs(md.derived - x) <= near * np.maximum(1.0, np.abs(x))))  # near = 0: at x
        if followed and jacobian and not derived:  # followed here without them: derived
            derive(self.pm, md)
        elif not followed:
            md.predict(x)
            follow(self.pm, x, md, derivatives=jacobian and not derived, later=later)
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
        if dphi.size <= CHUNK:  # a small model: every mode at once
            shapes = jt[:, 2 * nj:].view(complex).reshape(len(x), nj, nm).transpose(1, 0, 2)
            np.multiply(dphi, (c[:, None] * self.w.T)[:, None, :], out=shapes)
            along = _projection(dphi, self.w.T, v.T, c, vv)
            shapes -= along[:, :, None] * v.T[:, None, :]
            return residual, jt.T
        for j in range(nj):
            top = 2 * nj + 2 * j * nm
            block = jt[:, top:top + 2 * nm].view(complex)
            np.multiply(dphi[j], (c[j] * self.w[:, j])[None, :], out=block)
            # minus v times the projection, in chunks of rows (no (p, m) temporary on a
            # large model)
            along = _projection(dphi[j], self.w[:, j], v[:, j], c[j], vv[j])
            for k in range(0, len(x), rows):
                block[k:k + rows] -= along[k:k + rows, None] * v[None, :, j]
        return residual, jt.T


class _Pairing:
    """The followed modes' pairing with the measured ones at the start of a refinement, and
    the test that a step keeps it (see ``PAIRED_SHARE``): MAC[k, j] between followed mode k
    and measured mode j on the measured DOFs. Only the followed modes are compared (the others
    are not computed at a step); a followed mode that turns into another analytical mode loses
    its MAC with its measured one, which the floor catches."""

    def __init__(self, lik: Likelihood):
        macs = self.macs(lik)
        own = np.diag(macs)
        self.floor = PAIRED_SHARE * own
        self.paired = own >= macs.max(axis=0)  # measured modes whose own partner pairs best

    @staticmethod
    def macs(lik: Likelihood) -> np.ndarray:
        return np.atleast_2d(mac(lik.modes.phi[lik.rows], lik.measured.shapes))

    def holds(self, lik: Likelihood) -> bool:
        """Whether the modes followed now keep the start's pairing."""
        macs = self.macs(lik)
        own = np.diag(macs)
        return bool(np.all(own >= self.floor)
                    and np.all(own[self.paired] >= macs.max(axis=0)[self.paired]))


def _projection(dphi: np.ndarray, w: np.ndarray, v: np.ndarray, c: np.ndarray,
                vv: np.ndarray) -> np.ndarray:
    """c·vᴴ∂v/‖v‖² for each coefficient, ∂v = W·∂φ: v times it is the share of c·∂v along v,
    which the shape scale takes up (Kaufman's projection, see :class:`Likelihood`). ``dphi``
    (..., p, m); ``w``, ``v`` (..., m); ``c``, ``vv`` (...) — one mode or a stack of them."""
    return (np.einsum("...pm,...m->...p", dphi, w * v.conj())
            * (np.asarray(c) / np.asarray(vv))[..., None])


def refine(model: Model, measured: Measurement, noise: Noise,
           entries: tuple[tuple[str, str], ...], x0: np.ndarray, A: np.ndarray, b: np.ndarray,
           shapes: np.ndarray | None = None, max_evaluations: int = MAX_EVALUATIONS,
           tol: float = 0.1, prior_std: Mapping[str, float] = PRIOR_STD,
           warm: bool = False, resume: FollowedModes | None = None,
           basis: np.ndarray | None = None, started: FollowedModes | None = None
           ) -> Refinement:
    """The coefficients that best explain the measured modes, from ``x0`` (the CMCM answer),
    with ``A x = b`` exact: the likelihood's maximum under the weak prior x ~ N(0, τ²) of
    ``prior_std`` (τ per family; ∞ for none), which only the directions the data leave
    undetermined feel.

    ``shapes``: the CMCM update's expanded shapes, to start the model's modes from (else an
    eigen-solve). Levenberg–Marquardt in the null space of the constraints, its steps scaled by
    the Jacobian's columns and its damping set by a trust region — a box of radius·max(1, |x|)
    on every coefficient, from ``MAX_STEP``, doubled (to ``MAX_RADIUS``) while the model follows
    its steps, cut to a fraction of the step when it does not (Moré's rule; Nielsen's damping
    update, which lowers the damping at most 3× a step, took 27 evaluations from the baseline
    on the 3,792-DOF frame where this takes 7); from the ``GEODESIC_FROM``-th evaluation on,
    each step is corrected by geodesic acceleration (:func:`_accelerated`: a curved valley of
    α on the large frame's translations, where 1 draw in 20 crawled to 100 evaluations, is then
    followed in 12–14). Stopped when the next Gauss–Newton step would
    lower T by less than
    ``tol`` (in χ² units: within √(2·tol) σ of the minimum; that step is then taken without a
    model evaluation). A trial point where the model's modes cannot be followed (e.g. K' no
    longer definite), or after which they no longer pair with the measured modes as they did
    at the start (``PAIRED_SHARE``), is rejected like one that raises T: every step taken
    lowers T, so the refinement ends no worse than it started and with the start's pairing;
    stopped at ``max_evaluations``, it returns that best point, not converged, and says so.
    MINPACK's relative tests would cost one more model evaluation per estimate, a third of the
    time from a warm start.

    The Jacobian (the derivative solves: most of a large model's cost) is derived at the start
    and wherever a step lands farther than ``CHORD``·max(1, |x|) from where it last was; nearer,
    it is carried by Broyden's update, exact along the step and off by O(CHORD) elsewhere —
    the residual, and so the minimum, stay exact; the std then differs from one derived at the
    answer by up to 5 % (the beam at 10 uy, 11 chained draws: 4.5 % warm from the values, 4.7 %
    resumed; not the 2·CHORD a linear model would give).

    ``warm``: ``x0`` is a warm start (the previous estimate's answer), given up at once when its
    first Gauss–Newton step leaves the trust region: the answer is then a curved valley away
    (the 14,220-DOF frame's warm starts, the weakly determined γ a σ ≈ 1–3 off, never converged
    in 12 evaluations; cold from the baseline they converge in 9).

    ``resume``: the modes a previous refinement of this model followed (``Refinement.followed``),
    near ``x0``, to start from instead of ``shapes`` when they are still the measured ones
    (eigenvalues within 5 %, MAC ≥ ``SAME_MODE_MAC`` at the measured DOFs): no start-up solve,
    and their derivatives carried (Broyden's rule) when derived within ``CHORD`` of ``x0``.

    ``basis``: real vectors (the baseline's modes) in which a large model's modes are first
    sought when ``shapes`` do not start them (see :func:`~shm.engine.following.start_modes`).
    ``started``: the modes :func:`start_misfit` started at ``x0``, taken as they are (no
    start-up solve, and no test that they are a previous refinement's).
    """
    p = len(entries)
    null = sl.null_space(A) if len(A) else np.eye(p)
    xc = np.linalg.lstsq(A, b, rcond=None)[0] if len(A) else np.zeros(p)
    pm = _parameterized(model, entries, measured)
    z = null.T @ (np.asarray(x0, float) - xc)
    floor = _floor(entries)
    inverse_std = np.array([1.0 / prior_std.get(f, np.inf) for f, _ in entries])
    space = _Space(xc, null, floor, tol, inverse_std)
    _check_physical(space.x(z), floor)
    resumed = started is None and resume is not None and _resumable(resume, pm, measured)
    if started is not None:
        modes = started.copy()
    else:
        modes = resume.copy() if resumed else start_modes(pm, measured, space.x(z), shapes,
                                                          basis)
    lik = Likelihood(pm, measured, noise, modes)
    return _result(_minimize(lik, z, space, max_evaluations, warm, CHORD if resumed else 0.0),
                   lik, space)


def start_misfit(model: Model, measured: Measurement, noise: Noise,
                 entries: tuple[tuple[str, str], ...], x0: np.ndarray,
                 shapes: np.ndarray | None = None, basis: np.ndarray | None = None
                 ) -> tuple[float, int, FollowedModes]:
    """The data's misfit T at ``x0``, the measured quantities it sums (2 per shape entry with a
    stated std) and the model's modes started there (as :func:`refine` starts them; give them
    as its ``resume``): to choose between starts before refining from one. Raises
    LinAlgError where ``x0`` is no model (a stiffness or mass at or below zero) or its modes
    cannot be started."""
    x0 = np.asarray(x0, float)
    _check_physical(x0, _floor(entries))
    pm = _parameterized(model, entries, measured)
    modes = start_modes(pm, measured, x0, shapes, basis)
    lik = Likelihood(pm, measured, noise, modes)
    r, _ = lik.evaluate(x0, jacobian=False)
    return float(r @ r), 2 * int(np.count_nonzero(lik.informative)), modes


def fisher_information(model: Model, measured: Measurement, noise: Noise,
                       entries: tuple[tuple[str, str], ...], x: np.ndarray,
                       shapes: np.ndarray | None = None, basis: np.ndarray | None = None
                       ) -> np.ndarray:
    """The measured data's Fisher information JᵀJ about the coefficients at ``x`` (p, p; no
    prior): any unbiased estimate of x from these frequencies, damping ratios and shape entries
    at their stated noise has a covariance of at least its inverse (the Cramér–Rao bound).
    Modes started as :func:`start_misfit` starts them; raises LinAlgError as it does."""
    x = np.asarray(x, float)
    _check_physical(x, _floor(entries))
    pm = _parameterized(model, entries, measured)
    lik = Likelihood(pm, measured, noise, start_modes(pm, measured, x, shapes, basis))
    _, J = lik.evaluate(x)
    return J.T @ J


def _parameterized(model: Model, entries: tuple[tuple[str, str], ...],
                   measured: Measurement) -> ParameterizedModel:
    """The refinement's parameterization: a large model's derivatives at the measured DOFs."""
    return parameterized(model, entries,
                         None if model.ndof <= DENSE_LIMIT else measured.dof_index)


def _floor(entries: tuple[tuple[str, str], ...]) -> np.ndarray:
    """Each coefficient's physical floor: −1 for stiffness and mass (none left), none for γ."""
    return np.array([-1.0 if f in ("stiffness", "mass") else -np.inf for f, _ in entries])


def _check_physical(x: np.ndarray, floor: np.ndarray) -> None:
    if np.any(x <= floor):  # no element's stiffness or mass: no model to start at
        raise np.linalg.LinAlgError("the start leaves a coefficient's physical range")


def _resumable(modes: FollowedModes, pm: ParameterizedModel, measured: Measurement) -> bool:
    """Whether ``modes`` (followed by an earlier refinement) are the measured modes of
    ``pm``'s model with its coefficients, derivatives at the same DOFs: same count, eigenvalues
    within 5 %, MAC ≥ ``SAME_MODE_MAC`` on the measured DOFs."""
    if (modes.dphi is None or modes.phi.shape != (pm.model.ndof, measured.n)
            or modes.dphi.shape[1] != len(pm.entries)
            or modes.dphi.shape[2] != (pm.model.ndof if pm.rows is None else len(pm.rows))):
        return False
    return resembles(modes.lam, modes.phi[measured.dof_index], measured.eigenvalues,
                     measured.shapes, SAME_MODE_MAC)


@dataclass(frozen=True)
class _Space:
    """The refinement's coefficients x = xc + null·z (the constraints' null space), their
    smallest physical values, the stopping tolerance and the prior's 1/τ."""

    xc: np.ndarray
    null: np.ndarray
    floor: np.ndarray
    tol: float
    inverse_std: np.ndarray

    def x(self, z: np.ndarray) -> np.ndarray:
        return self.xc + self.null @ z

    def prior(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The prior's whitened residual x/τ at z and its (constant) Jacobian in z."""
        return self.inverse_std * self.x(z), self.inverse_std[:, None] * self.null


@dataclass(frozen=True)
class _Fit:
    """Where a Levenberg–Marquardt run stopped: z, the data's residual, the normal equations."""

    z: np.ndarray
    r: np.ndarray
    normal: Normal
    evaluations: int
    jacobians: int
    converged: bool
    message: str
    swaps_refused: int = 0


def _minimize(lik: Likelihood, z: np.ndarray, space: _Space, max_evaluations: int,
              warm: bool = False, near: float = 0.0) -> _Fit:
    """The Levenberg–Marquardt loop of :func:`refine` from ``z`` (its first Jacobian from the
    modes' derivatives when derived within ``near`` of z's coefficients)."""
    null, floor, tol = space.null, space.floor, space.tol
    reduce = (lambda J: J @ null) if null.shape[1] < null.shape[0] else (lambda J: J)
    # a large model's derivative solves (most of its cost) wait until a trial step is taken:
    # a refused one needs none (a curved valley refuses 1 trial in 3); a small model's ride
    # along its last Newton step
    defer = not lik.pm.dense
    x = space.x(z)
    r, J = lik.evaluate(x, near=near)
    J = reduce(J)
    x_j = lik.modes.derived  # where J was derived; near it, J is carried along the steps
    evaluations, jacobians = 1, int(np.array_equal(x_j, x))
    converged, message = False, ""
    pairing, swapped = _Pairing(lik), 0  # a step that swaps modes is refused (PAIRED_SHARE)
    radius = MAX_STEP  # the trust region: a box of radius·max(1, |x|) around x
    normal, stale, refused = Normal(J, r, space.prior(z)), False, False
    while evaluations < max_evaluations:
        gauss_newton = normal.step(0.0)  # its decrease is the test (a damped step's is not)
        full = gauss_newton[1]
        if full <= tol:
            converged, message = True, f"the next step lowers T by {full:.2g} ≤ {tol:g}"
            break
        size = np.maximum(1.0, np.abs(space.x(z)))
        boxed, step, predicted, damping = bounded_step(normal, null, radius * size,
                                                        gauss_newton)
        if warm and boxed and evaluations == 1:
            message = "the warm start's first step leaves the trust region"
            break
        if GEODESIC_FROM <= evaluations < max_evaluations - 1:
            step = _accelerated(lik, space, z, r, normal, step, damping)
            evaluations += 1  # the probe
        moved = float(np.max(np.abs(null @ step) / size, initial=0.0))  # the step, in radii
        saved = lik.modes.copy()
        evaluations += 1
        trial = space.x(z + step)
        carry = not stale and np.all(np.abs(trial - x_j) <= CHORD * np.maximum(1.0, np.abs(x_j)))
        prior = space.prior(z + step)
        try:
            if np.any(trial <= floor):  # an element without stiffness or mass: not a model
                raise np.linalg.LinAlgError("a coefficient left its physical range")
            r_new, J_new = lik.evaluate(trial, jacobian=not (carry or defer),
                                        later=defer and not carry)
            gain = (normal.objective - r_new @ r_new - prior[0] @ prior[0]) / predicted
            if gain > 0 and not pairing.holds(lik):  # refused like one that raises T
                gain, swapped = -1.0, swapped + 1
            elif gain > 0 and not carry and J_new is None:  # taken: its derivatives now
                J_new = lik.evaluate(trial)[1]
        except np.linalg.LinAlgError:
            gain = -1.0
        if gain > 0:
            gram = None
            if carry:
                J_new, gram = broyden(normal, step, r_new - r)
            else:
                J_new, x_j, jacobians = reduce(J_new), trial, jacobians + 1
            z, r, J = z + step, r_new, J_new
            normal, stale = Normal(J, r, prior, gram), False
            # the box held a step the model follows: widen it — but not right after a refusal
            if gain > 0.75 and boxed and not refused:
                radius = min(2 * radius, MAX_RADIUS)
            elif gain < 0.25:
                radius = max(moved / 2, 1e-9)
            refused = False
        else:
            lik.modes = saved
            radius, refused = max(moved * REFUSED_SHRINK, 1e-9), True
            stale = carry  # a carried J that mispredicts: derive at the next trial
    if not converged and not message:  # each step taken lowered T: the best point reached
        message = (f"stopped at the limit of {max_evaluations} model evaluation"
                   f"{'s' if max_evaluations != 1 else ''}; the best point reached is given")
    if swapped:
        message += f" ({swapped} trial steps refused: they swapped a mode)"
    return _Fit(z, r, normal, evaluations, jacobians, converged, message, swapped)


def _result(fit: _Fit, lik: Likelihood, space: _Space) -> Refinement:
    """The answer where ``fit`` stopped — its last Gauss–Newton step taken to first order
    when small — with the posterior covariance and the data's degrees of freedom: the measured
    entries less the coefficients' effective number tr(C·JᵀJ) (1 for each the data determine,
    0 for each only the prior does)."""
    z, r, normal, null = fit.z, fit.r, fit.normal, space.null
    delta, _ = normal.step(0.0)
    if fit.converged and np.max(np.abs(null @ delta), initial=0.0) <= POLISH_LIMIT:
        z, r = z + delta, r + normal.J @ delta  # the last Gauss–Newton step, to first order
    inverse = normal.inverse()
    data = normal.gram - normal.prior_gram  # the data's JᵀJ
    effective = float(np.sum(inverse * data))
    scale, s2, v, known = scaled_eigh(data)
    rank = int(np.count_nonzero(known))
    # each coefficient's variance from the data alone; over τ² the prior holds it
    alone = (null @ (v / scale[:, None])) ** 2 @ np.where(known, 1.0 / np.where(known, s2, 1.0),
                                                          1e300)
    measured = 2 * int(np.count_nonzero(lik.informative))
    dof = measured - effective
    if abs(dof) <= 1e-9 * max(measured, 1):  # none left, to round-off: no test of the fit (a
        dof = 0.0  # ν of 8e-13 made χ² 0.0097 fail at p = 2e-12: 1 mode at 10 uy, 20 unknowns)
    return Refinement(space.x(z), null @ inverse @ null.T, float(r @ r), dof, rank,
                      fit.evaluations, fit.jacobians, fit.converged, fit.message,
                      lik.modes.lam.copy(), lik.modes.phi.copy(),
                      alone * space.inverse_std**2 > 1.0, lik.modes, fit.swaps_refused)


def _accelerated(lik: Likelihood, space: _Space, z: np.ndarray, r: np.ndarray,
                 normal: Normal, step: np.ndarray, damping: float) -> np.ndarray:
    """``step`` (the velocity v) corrected by geodesic acceleration (Transtrum and Sethna,
    2012): the residual's second derivative along v, r'' ≈ (2/h)·((r(z + h·v) − r)/h − J·v)
    from one evaluation without derivatives at h = GEODESIC_PROBE, gives a = −(JᵀJ + the
    step's damping)⁻¹Jᵀr''; v + a/2 where the valley bends gently enough, 2‖a‖ ≤
    GEODESIC_RATIO·‖v‖ (in the coefficients), else v. The model's modes are left as they were."""
    saved = lik.modes.copy()
    h = GEODESIC_PROBE
    try:
        probe, _ = lik.evaluate(space.x(z + h * step), jacobian=False)
    except np.linalg.LinAlgError:
        return step
    finally:
        lik.modes = saved
    a = normal.damped(2.0 / h * ((probe - r) / h - normal.J @ step), damping)
    null = space.null
    if 2 * np.linalg.norm(null @ a) <= GEODESIC_RATIO * np.linalg.norm(null @ step):
        return step + 0.5 * a
    return step
