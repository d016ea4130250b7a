"""True structures for the paper beam built here in numpy, independently of ``shm``'s model
builder and of the diagnosis library's basis terms: what a user's structure really has that the
10-element model leaves out — in forms that are near, not exactly, the library's.

The beam: 1 m steel cantilever, 25 mm × 50 mm, 10 Euler–Bernoulli frame elements (axial and
bending, consistent mass) on (ux, uy, rz) per node, clamped at n0; each element's stiffness off
by a seeded ~1 %, light stiffness-proportional damping (C = βₑKₑ, ζ₁ ≈ 0.06 %). Each
:class:`Truth` gives K, C, M on named DOFs (``n<k>.<dof>``, extra DOFs named after their
effect) and, for scoring, what the diagnosis should answer (``answer``: effects in the library's
vocabulary, or out-of-library ones to be located).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sl

E, RHO = 2.05e11, 7860.0
AREA, INERTIA = 1.25e-3, 2.604e-7
N_ELEMENTS, LENGTH = 10, 1.0
BETA = 5e-6  # stiffness-proportional damping of each element (the model's γ ≈ 5e-3)


@dataclass
class Beam:
    """Matrices under construction on named DOFs (grown by :meth:`dof`)."""

    K: np.ndarray
    C: np.ndarray
    M: np.ndarray
    dofs: list[str]

    def dof(self, name: str) -> int:
        if name not in self.dofs:
            self.dofs.append(name)
            n = len(self.dofs)
            for a in ("K", "C", "M"):
                old = getattr(self, a)
                new = np.zeros((n, n))
                new[: n - 1, : n - 1] = old
                setattr(self, a, new)
        return self.dofs.index(name)

    def add(self, matrix: str, names: list[str | None], block: np.ndarray) -> None:
        """Add ``block`` on DOFs ``names`` (None: a fixed DOF, dropped)."""
        idx = [None if n is None else self.dof(n) for n in names]
        keep = [k for k, i in enumerate(idx) if i is not None]
        at = [idx[k] for k in keep]
        getattr(self, matrix)[np.ix_(at, at)] += block[np.ix_(keep, keep)]


def frame_element(length: float, ei: float = E * INERTIA, ea: float = E * AREA,
                  axial_force: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness (with the geometric stiffness of an axial force, tension positive) and
    consistent mass of a horizontal frame element on (u₁, w₁, θ₁, u₂, w₂, θ₂)."""
    h = length
    k, m = np.zeros((6, 6)), np.zeros((6, 6))
    ax, bd = [0, 3], [1, 2, 4, 5]
    k[np.ix_(ax, ax)] = ea / h * np.array([[1, -1], [-1, 1]])
    k[np.ix_(bd, bd)] = ei / h**3 * np.array([
        [12, 6 * h, -12, 6 * h], [6 * h, 4 * h**2, -6 * h, 2 * h**2],
        [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h**2, -6 * h, 4 * h**2]])
    k[np.ix_(bd, bd)] += axial_force / (30 * h) * np.array([
        [36, 3 * h, -36, 3 * h], [3 * h, 4 * h**2, -3 * h, -h**2],
        [-36, -3 * h, 36, -3 * h], [3 * h, -h**2, -3 * h, 4 * h**2]])
    m[np.ix_(ax, ax)] = RHO * AREA * h / 6 * np.array([[2, 1], [1, 2]])
    m[np.ix_(bd, bd)] = transverse_consistent(RHO * AREA, h)
    return k, m


def transverse_consistent(per_length: float, h: float) -> np.ndarray:
    """∫ q NᵀN dx of a Hermite element on (w₁, θ₁, w₂, θ₂): consistent mass (q = ρA) or a
    Winkler foundation (q = its stiffness per length)."""
    return per_length * h / 420 * np.array([
        [156, 22 * h, 54, -13 * h], [22 * h, 4 * h**2, 13 * h, -3 * h**2],
        [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h**2, -22 * h, 4 * h**2]])


def node_dofs(node: str, fixed: bool) -> list[str | None]:
    return [None if fixed else f"{node}.{d}" for d in ("ux", "uy", "rz")]


def beam(seed: int, stiffness: Callable[[float], float] = lambda x: 1.0,
         axial_force: float = 0.0, root: tuple[str, ...] = (), omit: int | None = None
         ) -> tuple[Beam, list[tuple[float, float]]]:
    """The cantilever with seeded element deviations, and each element's (stiffness factor,
    damping β). ``stiffness(x)`` scales EI and EA of the element centred at x; ``root``: root
    DOFs left free (for a flexible clamp); ``omit``: an element (0-based) left out."""
    rng = np.random.default_rng(seed)
    out = Beam(np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), [])
    h = LENGTH / N_ELEMENTS
    factors = []
    for e in range(N_ELEMENTS):
        s = (1 + rng.normal(0, 0.01)) * stiffness((e + 0.5) * h)
        beta = BETA * (1 + rng.normal(0, 0.2))
        factors.append((s, beta))
        if e == omit:
            continue
        k, m = frame_element(h, s * E * INERTIA, s * E * AREA, axial_force)
        left = [f"n0.{d}" if d in root else None for d in ("ux", "uy", "rz")] if e == 0 \
            else node_dofs(f"n{e}", False)
        names = left + node_dofs(f"n{e + 1}", False)
        out.add("K", names, k)
        out.add("C", names, beta * k)
        out.add("M", names, m)
    return out, factors


def plain(seed: int, **options) -> Beam:
    return beam(seed, **options)[0]


def condense(b: Beam, name: str) -> Beam:
    """Static condensation of DOF ``name`` (it carries no inertia or damping)."""
    i = b.dofs.index(name)
    keep = [k for k in range(len(b.dofs)) if k != i]
    K = b.K[np.ix_(keep, keep)] - np.outer(b.K[keep, i], b.K[i, keep]) / b.K[i, i]
    return Beam(K, b.C[np.ix_(keep, keep)], b.M[np.ix_(keep, keep)],
                [b.dofs[k] for k in keep])


def bending_modes(b: Beam, dofs: list[str], n_modes: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The lowest ``n_modes`` bending modes — complex modes moving more along y than along x
    (scipy's state-space eigensolver; a high bending mode's rotations outweigh its
    translations, so the share of uy in the whole vector does not tell it) — eigenvalues and
    shapes at ``dofs``."""
    n = len(b.dofs)
    A = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(b.M, b.K), -np.linalg.solve(b.M, b.C)]])
    lam, vec = sl.eig(A)
    up = lam.imag > 0
    lam, vec = lam[up], vec[:n, up]
    order = np.argsort(np.abs(lam))
    lam, vec = lam[order], vec[:, order]
    ux = [k for k, d in enumerate(b.dofs) if d.endswith(".ux")]
    uy = [k for k, d in enumerate(b.dofs) if d.endswith(".uy")]
    bend = [k for k in range(len(lam))
            if np.linalg.norm(vec[uy, k]) > np.linalg.norm(vec[ux, k])][:n_modes]
    return lam[bend], vec[np.ix_([b.dofs.index(d) for d in dofs], bend)]


@dataclass(frozen=True)
class Truth:
    """A true structure and the answer the diagnosis should give.

    ``answer``: (effect, location, value, dof) in the library's vocabulary for effects it has
    (value for scoring, approximate where the truth's form is not the library's), or for
    out-of-library effects (``in_library`` False) the places it should be located at.
    """

    name: str
    build: Callable[[int], Beam]
    answer: tuple[tuple[str, str, float, str | None], ...] = ()
    in_library: bool = True
    note: str = ""
    places: tuple[str, ...] = ()  # the nodes an out-of-library effect acts on


def _spring(b: Beam, a: str, c: str | None, k: float, matrix: str = "K") -> Beam:
    names = [a] if c is None else [a, c]
    block = np.array([[k]]) if c is None else k * np.array([[1.0, -1.0], [-1.0, 1.0]])
    b.add(matrix, names, block)
    return b


def clamp_rotation(seed: int, kr: float = 2e6) -> Beam:
    """The clamp's rotation on a spring kr, condensed statically (no inertia at the DOF)."""
    b = plain(seed, root=("rz",))
    return condense(_spring(b, "n0.rz", None, kr), "n0.rz")


def clamp_translation(seed: int, ky: float = 1e9) -> Beam:
    b = plain(seed, root=("uy",))
    return _spring(b, "n0.uy", None, ky)


def soft_joint(seed: int, at: int = 5, length: float = 0.005, ei_factor: float = 0.2) -> Beam:
    """A short element of reduced EI (a bolted splice) at node ``at``: the element after it
    starts at a new node ``j``, shorter by ``length``."""
    b, factors = beam(seed, omit=at)
    s, beta = factors[at]
    h = LENGTH / N_ELEMENTS
    here, joint, nxt = ([f"{n}.{d}" for d in ("ux", "uy", "rz")]
                        for n in (f"n{at}", "j", f"n{at + 1}"))
    for names, k, m in ((here + joint, *frame_element(length, ei_factor * E * INERTIA,
                                                      E * AREA)),
                        (joint + nxt, *frame_element(h - length, s * E * INERTIA,
                                                     s * E * AREA))):
        b.add("K", names, k)
        b.add("C", names, beta * k)
        b.add("M", names, m)
    return b


def foundation(seed: int, k_per_m: float = 2e5, elements: tuple[int, ...] = (9, 10)) -> Beam:
    """A Winkler foundation (consistent, N/m per m) under the given elements."""
    b = plain(seed)
    h = LENGTH / N_ELEMENTS
    for e in elements:
        names = [f"n{e - 1}.uy", f"n{e - 1}.rz", f"n{e}.uy", f"n{e}.rz"]
        b.add("K", names, transverse_consistent(k_per_m, h))
    return b


def tuned_mass(seed: int, node: int = 8, mass: float = 0.3, tuning_hz: float = 150.0,
               zeta: float = 0.02) -> Beam:
    b = plain(seed)
    w = 2 * np.pi * tuning_hz
    _spring(b, "tmd.uy", f"n{node}.uy", mass * w**2)
    _spring(b, "tmd.uy", f"n{node}.uy", 2 * zeta * mass * w, "C")
    b.add("M", ["tmd.uy"], np.array([[mass]]))
    return b


def point_mass(seed: int, node: int = 10, mass: float = 0.3, inertia: float = 0.0) -> Beam:
    b = plain(seed)
    b.add("M", [f"n{node}.ux", f"n{node}.uy", f"n{node}.rz"], np.diag([mass, mass, inertia]))
    return b


def damper(seed: int, node: int = 5, c: float = 20.0) -> Beam:
    return _spring(plain(seed), f"n{node}.uy", None, c, "C")


def tie(seed: int, a: int = 3, c: int = 8, k: float = 5e4) -> Beam:
    return _spring(plain(seed), f"n{a}.uy", f"n{c}.uy", k)


def mass_damping(seed: int, a: float = 3.0) -> Beam:
    b = plain(seed)
    b.C = b.C + a * b.M
    return b


def suite() -> list[Truth]:
    """Twelve effects, each in a form of its own, and two structures without missing physics."""
    T = Truth
    return [
        T("none", plain),
        T("temperature-gradient", lambda s: plain(s, stiffness=lambda x: 1.03 - 0.06 * x),
          note="E +3 % at the root to −3 % at the tip: the element-wise α absorb it"),
        T("clamp-condensed-rz", clamp_rotation, (("support-spring", "n0", 2e6, "rz"),)),
        T("clamp-uy", clamp_translation, (("support-spring", "n0", 1e9, "uy"),)),
        T("joint-short-element", soft_joint, (("joint-spring", "n5",
                                               0.2 * E * INERTIA / (0.8 * 0.005), "rz"),),
          note="a 5 mm element of 0.2 EI after n5: the compliance it adds, l/(0.2 EI) − l/EI, "
               "is a rotational spring of 0.2 EI/(0.8 l)"),
        T("sensor-mass-n10", point_mass, (("lumped-mass", "n10", 0.3, None),)),
        T("mass-n7", lambda s: point_mass(s, 7, 0.6), (("lumped-mass", "n7", 0.6, None),),
          note="0.6 kg mid-span: f₁ 41.2 → 39.5 Hz"),
        T("mass-with-inertia-n6", lambda s: point_mass(s, 6, 0.5, 2e-4),
          (("lumped-mass", "n6", 0.5, None),),
          note="0.5 kg with 2e-4 kg·m² of rotary inertia (a 5 cm block)"),
        T("damper-n5", damper, (("damper", "n5", 20.0, "uy"),)),
        T("tension", lambda s: plain(s, axial_force=2e4), (("axial-force", "e1..e10", 2e4, None),)),
        T("mass-damping", mass_damping, (("mass-proportional-damping", "structure", 3.0, None),)),
        T("tuned-mass-n8", tuned_mass, (("tuned-mass", "n8", 0.3, "uy"),), in_library=False,
          places=("n8",)),
        T("foundation-e9-e10", foundation, (("foundation", "n9", 2e5, "uy"),), in_library=False,
          note="a Winkler foundation of 0.2 MN/m² under e9 and e10", places=("n8", "n9", "n10")),
        T("tie-n3-n8", tie, (("tie-spring", "n3", 5e4, "uy"),), in_library=False,
          places=("n3", "n8")),
    ]
