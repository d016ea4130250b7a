"""Concealed-physics scenarios: truth = baseline + hidden effects + element deviations + noise.

A :class:`Scenario` names a structure (the paper's beam and 4-DOF chain, a portal frame, a
three-span girder), the effects hidden in its truth (library effects built with the same
:mod:`shm.diagnosis.physics` terms the diagnosis tries — releases with the released DOF kept, so
with its mass and damping — and effects outside the library: a tuned mass on a spring, a tie spring
between distant nodes, a diagonal brace), small random stiffness and damping deviations of every
element, which measured modes on which DOFs, and the noise. :func:`estimates` turns it into
``shm.modal/1`` estimates; :func:`suite` is the benchmark's list (see
``benchmarks/bench_diagnose.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from functools import cache

import numpy as np
import scipy.sparse as sp

from shm.diagnosis import physics
from shm.diagnosis.adopt import find_candidate, with_effect
from shm.engine import elements as el
from shm.engine import generate
from shm.engine.basis import Block, Family
from shm.engine.modal import Modes, model_modes, pair_modes
from shm.engine.model import FAMILIES, Model, load_model, model_from_dict
from shm.estimates import ModalEstimate, make_estimate

OUTSIDE = ("tuned-mass", "tie-spring", "brace")


# ----------------------------------------------------------------------------- structures

def portal_frame_document() -> dict:
    """A 6 m × 4 m steel portal frame, 4 elements per member, 400 kg at each beam node.

    Nodes L0…L4 (left column, L0 fixed), R0…R4 (right column), B1…B3 (beam); elements cl1…cl4,
    cr1…cr4, b1…b4. The same document as ``config/portal-frame.yaml``.
    """
    doc = generate.plane_frame(1, 1, bay_width=6.0, storey_height=4.0, divisions=4,
                               column={"A": 1.2e-2, "I": 2.0e-4},
                               beam={"A": 8.0e-3, "I": 1.5e-4},
                               damping={"type": "element-proportional", "factor": 1.5e-4,
                                        "baseline": 1.0}, name="portal-frame")
    names = {}
    for key, (x, y) in doc["nodes"].items():
        names[key] = f"L{round(y)}" if x == 0 else f"R{round(y)}" if x == 6 else \
            f"B{round(x / 1.5)}"
    prefix = {"c1_1": "cl", "c1_2": "cr", "b1_1": "b"}
    doc["nodes"] = {names[k]: v for k, v in doc["nodes"].items()}
    doc["elements"] = {f"{prefix[k.rsplit('_', 1)[0]]}{k.rsplit('_', 1)[1]}":
                       {**v, "nodes": [names[n] for n in v["nodes"]]}
                       for k, v in doc["elements"].items()}
    doc["supports"] = {names[k]: v for k, v in doc["supports"].items()}
    doc["masses"] = {n: 400.0 for n in ("L4", "B1", "B2", "B3", "R4")}
    doc["parameters"] = {"stiffness": "each", "damping": "each", "mass": "each"}
    return doc


def girder_document() -> dict:
    """A steel girder over spans of 20, 25 and 20 m, 4 elements per span (g0 pinned)."""
    doc = generate.girder([20.0, 25.0, 20.0], 4, damping={
        "type": "element-proportional", "factor": 1.0e-3, "baseline": 1.0}, name="girder-3span")
    doc["parameters"] = {"stiffness": "each", "damping": "each", "mass": "each"}
    return doc


@dataclass(frozen=True)
class Structure:
    """A model and how it is measured: which modes (family) and how many test vectors."""

    model: Model
    family: str | None
    test_modes: int
    dof_sets: dict[str, tuple[str, ...] | None]  # named measured-DOF sets (None: all)
    deviation: tuple[float, float]  # std of α, relative std of damping (around ``damping0``)
    damping0: float  # γ every element has in the truth (the beam's undamped baseline)


@cache
def structure(name: str) -> Structure:
    """A named structure, its DOF sets with 'xy' — every translation, what accelerometers
    measure — beside 'all' and the scenario-specific ones."""
    st = _structure(name)
    xy = tuple(d for d in st.model.dofs if not d.endswith(".rz"))
    sets = {**st.dof_sets, "xy": None if len(xy) == len(st.model.dofs) else xy}
    return replace(st, dof_sets=sets)


def _structure(name: str) -> Structure:
    if name == "paper-beam":
        m = load_model("paper-beam")
        uy = tuple(f"n{k}.uy" for k in range(1, 11))
        return Structure(m, "bending", 10, {"all": None, "uy": uy,
                                            "uy+rz": uy + ("n1.rz", "n5.rz", "n10.rz")},
                         (0.02, 0.2), 0.02)
    if name == "paper-4dof":
        m = load_model("paper-4dof")
        return Structure(m, None, 4, {"all": None, "m1-m3": ("m1.ux", "m2.ux", "m3.ux")},
                         (0.02, 0.1), 0.0)
    if name == "portal-frame":
        m = model_from_dict(portal_frame_document(), "portal-frame")
        xy = tuple(d for d in m.dofs if not d.endswith(".rz"))
        return Structure(m, None, 12, {"all": None, "ux+uy": xy}, (0.02, 0.1), 0.0)
    if name == "girder-3span":
        m = model_from_dict(girder_document(), "girder-3span")
        uy = tuple(d for d in m.dofs if d.endswith(".uy"))
        return Structure(m, "bending", 12, {"all": None, "uy": uy}, (0.02, 0.1), 0.0)
    raise KeyError(name)


# ----------------------------------------------------------------------------- effects

@dataclass(frozen=True)
class Concealed:
    """An effect hidden in the truth. ``value`` in the effect's units (see shm.diagnosis.physics).

    Outside the library: 'tuned-mass' (``value`` kg on a spring tuned to ``tuning`` Hz at
    ``location``.``dof``), 'tie-spring' (``value`` N/m between ``location`` and ``to`` along
    ``dof``), 'brace' (a steel bar of area ``value`` m² from ``location`` to ``to``).
    """

    effect: str
    location: str
    value: float
    dof: str | None = None
    element: str | None = None
    to: str | None = None
    tuning: float = 0.0
    around: tuple[str, ...] = ()  # further nodes an out-of-library effect acts on

    @property
    def in_library(self) -> bool:
        return self.effect in physics.EFFECTS


def truth_model(model: Model, effects: Sequence[Concealed]) -> Model:
    """The true structure: ``model`` with every concealed effect built in (as baseline)."""
    rows = {f: physics.element_rows(model, f) for f in FAMILIES}
    out = model
    for e in effects:
        if e.effect == "tuned-mass":
            out = _tuned_mass(out, e)
        elif e.effect == "tie-spring":
            pos = out.dof_position
            unit = el.two_node_spring(np.ones(1))[0]
            block = physics._unit_block([pos[f"{e.location}.{e.dof}"], pos[f"{e.to}.{e.dof}"]],
                                        unit)
            out = physics.with_fixed(out, "stiffness", [block], e.value)
        elif e.effect == "brace":
            out = _brace(out, e)
        else:
            c = find_candidate(model, e.effect, e.location, e.dof, e.element, e.to)
            out = with_effect(out, c, e.value, rows)
    return out


def _grown(model: Model, name: str) -> Model:
    """``model`` with one more (empty) DOF appended."""
    n = model.ndof + 1
    fams = {f: Family(model.family(f).names, model.family(f).blocks, n) for f in FAMILIES}
    energy = {k: sp.block_diag([v, sp.csr_array((1, 1))]).tocsr()
              for k, v in model.energy.items()}
    return replace(model, dofs=model.dofs + (name,), energy=energy, **fams)


def _tuned_mass(model: Model, e: Concealed) -> Model:
    at = model.dof_position[f"{e.location}.{e.dof}"]
    out = _grown(model, f"{e.location}.tmd")
    r = out.ndof - 1
    k = e.value * (2 * np.pi * e.tuning) ** 2
    unit = el.two_node_spring(np.ones(1))[0]
    out = physics.with_fixed(out, "mass", [physics._unit_block([r], [[1.0]])], e.value)
    out = physics.with_fixed(out, "stiffness", [physics._unit_block([at, r], unit)], k)
    c = 2 * 0.02 * np.sqrt(k * e.value)
    return physics.with_fixed(out, "damping", [physics._unit_block([at, r], unit)], c)


def _brace(model: Model, e: Concealed) -> Model:
    xy1, xy2 = np.array([model.nodes[e.location]]), np.array([model.nodes[e.to]])
    pos = model.dof_position
    dofs = np.array([[pos.get(f"{n}.{d}", -1) for n in (e.location, e.to) for d in el.TRUSS_DOFS]])
    k = el.truss2d_stiffness(xy1, xy2, generate.STEEL["E"], e.value)
    m = el.truss2d_mass(xy1, xy2, generate.STEEL["density"], e.value)
    one = np.zeros(1)
    out = physics.with_fixed(model, "stiffness", [Block(dofs, k, np.zeros(1, int), one, one)],
                             1.0)
    return physics.with_fixed(out, "mass", [Block(dofs, m, np.zeros(1, int), one, one)], 1.0)


# ----------------------------------------------------------------------------- scenarios

@dataclass(frozen=True)
class Scenario:
    """One concealed-physics case and what the diagnosis must answer."""

    name: str
    structure: str
    effects: tuple[Concealed, ...] = ()
    dofs: str = "all"  # a named DOF set of the structure
    n_modes: int = 4
    n_estimates: int = 1  # averaged (scatter noise) when > 1
    stated: bool = True  # estimates state their std (f, ζ and shape)
    noise: tuple[float, float, float] = (5e-4, 0.02, 2e-3)  # relative f, ζ, shape entry
    seed: int = 0
    temperatures: tuple[float, ...] = ()  # one estimate per temperature (a series)
    kappa: float = 0.0  # temperature-stiffness truth, 1/°C around ``t_ref``
    t_ref: float = 10.0
    damage: dict[str, float] = field(default_factory=dict)  # extra α in the truth

    @property
    def expected(self) -> str:
        if not self.effects and not self.kappa:
            return "none"
        return "explained" if all(e.in_library for e in self.effects) else "unexplained"


def deviations(s: Scenario, st: Structure) -> tuple[dict[str, float], dict[str, float]]:
    """Random α and γ of every element (seeded by the scenario)."""
    rng = np.random.default_rng(10_000 + s.seed)
    alpha = {n: float(rng.normal(0, st.deviation[0])) for n in st.model.stiffness.names}
    for k, v in s.damage.items():
        alpha[k] += v
    if st.damping0:
        gamma = {n: st.damping0 * float(1 + rng.normal(0, st.deviation[1]))
                 for n in st.model.damping.names}
    else:
        gamma = {n: float(rng.normal(0, st.deviation[1])) for n in st.model.damping.names}
    return alpha, gamma


def true_modes(s: Scenario, kappa_dt: float = 0.0) -> Modes:
    """The truth's modes paired with the baseline's first ``n_modes`` (on the model's DOFs)."""
    st = structure(s.structure)
    truth = truth_model(st.model, s.effects)
    alpha, gamma = deviations(s, st)
    alpha = {k: (1 + v) * (1 + kappa_dt) - 1 for k, v in alpha.items()}
    ref = model_modes(st.model, s.n_modes, family=st.family)
    n = min(truth.ndof, 3 * s.n_modes + 12)
    tm = model_modes(truth, n, alpha=alpha, gamma=gamma)
    idx = [truth.dof_position[d] for d in st.model.dofs]
    on_model = Modes(tm.eigenvalues, tm.shapes[idx], st.model.dofs, tm.residuals)
    p = pair_modes(ref.eigenvalues, ref.shapes, on_model, st.model.dofs, mac_min=0.3,
                   max_frequency_error=0.6)
    if len(p.measured) < s.n_modes:
        raise ValueError(f"{s.name}: only {len(p.measured)} truth modes pair with the model")
    return on_model.select(p.analytical)


def estimates(s: Scenario) -> list[ModalEstimate]:
    """The scenario's noisy estimates (one per temperature for a series)."""
    st = structure(s.structure)
    rng = np.random.default_rng(s.seed)
    dofs = st.model.dofs if st.dof_sets[s.dofs] is None else st.dof_sets[s.dofs]
    idx = [st.model.dof_position[d] for d in dofs]
    start = datetime(2026, 1, 1, tzinfo=UTC)
    temps = s.temperatures or (None,) * s.n_estimates
    out = []
    cached = true_modes(s) if not s.temperatures else None
    for k, t in enumerate(temps):
        modes = cached if t is None else true_modes(s, s.kappa * (t - s.t_ref))
        out.append(_noisy(s, modes, idx, dofs, rng, start + timedelta(hours=k), k, t))
    return out


def _noisy(s: Scenario, modes: Modes, idx, dofs, rng, time, k, t) -> ModalEstimate:
    sf, sz, sphi = s.noise
    f, z = modes.frequency_hz, modes.damping_ratio
    nf = f * (1 + sf * rng.standard_normal(len(f)))
    nz = z * (1 + sz * rng.standard_normal(len(z)))
    lam = 2 * np.pi * nf * (-nz + 1j * np.sqrt(1 - nz**2))
    phi = modes.shapes[idx]
    eps = sphi * (rng.standard_normal(phi.shape) + 1j * rng.standard_normal(phi.shape))
    phi = phi * (1 + eps / np.sqrt(2))
    extra = dict(std_frequency_hz=sf * f, std_damping_ratio=sz * z) if s.stated else {}
    est = make_estimate(structure(s.structure).model.name, dofs, lam, phi, time=time,
                        sequence=k, environment={} if t is None else {"temperature_c": t},
                        **extra)
    return replace(est, extra={"std_shape": sphi}) if s.stated else est


# ----------------------------------------------------------------------------- suite

SERIES = tuple(float(t) for t in (-8, -3, 0, 4, 9, 12, 16, 21, 25, 29))
SCATTER = dict(n_estimates=6, stated=False, noise=(1e-3, 0.03, 5e-3))


def suite() -> list[Scenario]:
    """The benchmark scenarios: every effect at several places and sizes, two at once, none,
    outside the library, complete and incomplete shapes, stated and scatter noise."""
    C, S = Concealed, Scenario
    beam = [
        S("beam-none", "paper-beam"),
        S("beam-none-uy", "paper-beam", dofs="uy", seed=1),
        S("beam-none-scatter", "paper-beam", seed=2, **SCATTER),
        S("beam-clamp-rz", "paper-beam", (C("support-spring", "n0", 2e6, "rz"),), seed=3),
        S("beam-clamp-rz-stiff-uy", "paper-beam", (C("support-spring", "n0", 8e6, "rz"),),
          dofs="uy", seed=4),
        S("beam-clamp-uy", "paper-beam", (C("support-spring", "n0", 1e9, "uy"),), seed=5),
        S("beam-joint-n5", "paper-beam", (C("joint-spring", "n5", 2e6, "rz", "e6"),), seed=6),
        S("beam-joint-n3-uyrz", "paper-beam", (C("joint-spring", "n3", 8e5, "rz", "e4"),),
          dofs="uy+rz", seed=7),
        S("beam-mass-n6", "paper-beam", (C("lumped-mass", "n6", 0.5),), seed=8),
        S("beam-mass-n10-uy", "paper-beam", (C("lumped-mass", "n10", 0.3),), dofs="uy",
          seed=9),
        S("beam-mass-n3-scatter", "paper-beam", (C("lumped-mass", "n3", 0.8),), seed=10,
          **SCATTER),
        S("beam-rotary-n10", "paper-beam", (C("rotary-inertia", "n10", 2e-3),), seed=11),
        S("beam-damper-n10", "paper-beam", (C("damper", "n10", 20.0, "uy"),), seed=12),
        S("beam-damper-n7-uy", "paper-beam", (C("damper", "n7", 15.0, "uy"),), dofs="uy",
          seed=13),
        S("beam-tension", "paper-beam", (C("axial-force", "e1..e10", 2e4),), seed=14),
        S("beam-compression-uy", "paper-beam", (C("axial-force", "e1..e10", -2e4),),
          dofs="uy", seed=15),
        S("beam-massdamping", "paper-beam", (C("mass-proportional-damping", "structure", 3.0),),
          seed=16),
        S("beam-clamp+mass", "paper-beam", (C("support-spring", "n0", 3e6, "rz"),
                                            C("lumped-mass", "n8", 0.4)), seed=17),
        S("beam-damper+tension", "paper-beam", (C("damper", "n10", 20.0, "uy"),
                                                C("axial-force", "e1..e10", 2e4)), seed=18),
        S("beam-out-tmd", "paper-beam", (C("tuned-mass", "n8", 0.3, "uy", tuning=150.0),),
          seed=19),
        S("beam-out-tie", "paper-beam", (C("tie-spring", "n3", 2e6, "uy", to="n8"),), seed=20),
    ]
    chain = [
        S("chain-none", "paper-4dof", seed=21),
        S("chain-none-scatter", "paper-4dof", seed=22, **SCATTER),
        S("chain-mass-m2", "paper-4dof", (C("lumped-mass", "m2", 1.0),), seed=23),
        S("chain-mass-m4-partial", "paper-4dof", (C("lumped-mass", "m4", 0.5),), dofs="m1-m3",
          seed=24),
        S("chain-damper-m3", "paper-4dof", (C("damper", "m3", 0.02, "ux"),), seed=25),
        S("chain-damper-m1-m3", "paper-4dof", (C("damper", "m1", 0.03, "ux", to="m3"),),
          seed=26),
        S("chain-massdamping", "paper-4dof", (C("mass-proportional-damping", "structure",
                                                1e-3),), seed=27),
        S("chain-mass+damper", "paper-4dof", (C("lumped-mass", "m3", 1.0),
                                              C("damper", "m4", 0.02, "ux")), seed=28),
        S("chain-out-tmd", "paper-4dof", (C("tuned-mass", "m4", 0.5, "ux", tuning=0.08),),
          seed=29),
        S("chain-out-tie", "paper-4dof", (C("tie-spring", "m1", 0.2, "ux", to="m3"),),
          seed=30),
    ]
    frame = [
        S("frame-none", "portal-frame", seed=31),
        S("frame-none-xy", "portal-frame", dofs="ux+uy", seed=32),
        S("frame-base-rz", "portal-frame", (C("support-spring", "L0", 3e7, "rz"),), seed=33),
        S("frame-joint-L4", "portal-frame", (C("joint-spring", "L4", 2e7, "rz", "b1"),),
          seed=34),
        S("frame-mass-B2", "portal-frame", (C("lumped-mass", "B2", 300.0),), seed=35),
        S("frame-rotary-B2-xy", "portal-frame", (C("rotary-inertia", "B2", 300.0),),
          dofs="ux+uy", seed=36),
        S("frame-damper-L4", "portal-frame", (C("damper", "L4", 4e3, "ux"),), seed=37),
        S("frame-gravity", "portal-frame", (C("axial-force", "structure", -1e6),), seed=38),
        S("frame-massdamping", "portal-frame", (C("mass-proportional-damping", "structure",
                                                  0.4),), seed=39),
        S("frame-base+mass-xy", "portal-frame", (C("support-spring", "R0", 3e7, "rz"),
                                                 C("lumped-mass", "B1", 300.0)),
          dofs="ux+uy", seed=40),
        S("frame-out-brace", "portal-frame", (C("brace", "L0", 3e-4, to="R4"),), seed=41),
    ]
    girder = [
        S("girder-none", "girder-3span", seed=42),
        S("girder-bearing-g4", "girder-3span", (C("support-spring", "g4", 3e7, "uy"),),
          seed=43),
        S("girder-pin-g0", "girder-3span", (C("support-spring", "g0", 2e8, "rz"),), seed=44),
        S("girder-tension-uy", "girder-3span", (C("axial-force", "e1..e12", 5e5),), dofs="uy",
          seed=45),
    ]
    series = [
        S("beam-temperature", "paper-beam", temperatures=SERIES, kappa=-3e-3, seed=46),
        S("beam-temperature-none", "paper-beam", temperatures=SERIES, seed=47),
        S("beam-temperature+damage", "paper-beam", temperatures=SERIES, kappa=-3e-3,
          damage={"e4": -0.05}, seed=48),
        S("chain-temperature-scatter", "paper-4dof", temperatures=SERIES, kappa=-2e-3,
          stated=False, seed=49),
    ]
    return beam + chain + frame + girder + series


@dataclass(frozen=True)
class Outcome:
    """How a diagnosis of a scenario compares with its truth."""

    scenario: Scenario
    verdict: str
    right: bool  # the right answer: effects and places, or none, or unexplained + place
    values_ok: bool | None  # every identifiable value within 10 % (None: nothing to check)
    named_false: int  # effects named that are not in the truth
    held_out_better: bool | None  # in an accepted explanation
    found: tuple[str, ...]
    errors: tuple[float, ...]  # relative value errors of the matched effects
    seconds: float
    diagnosis: object = field(repr=False, default=None)


def _key(effect: str, location: str, dof: str | None) -> tuple:
    return (effect, location, dof if effect in ("support-spring", "damper") else None)


def judge(s: Scenario, d) -> Outcome:
    """Compare a :class:`~shm.diagnosis.search.Diagnosis` with the scenario's truth."""
    truth = {_key(e.effect, e.location, e.dof): e for e in s.effects if e.in_library}
    if s.kappa:
        truth[_key("temperature-stiffness", "structure", None)] = Concealed(
            "temperature-stiffness", "structure", s.kappa)
    found = {}
    for e in d.effects:  # a truth among the places the data cannot tell apart counts
        places = [e.location, *e.equivalent]
        hit = next((p for p in places if _key(e.effect, p, e.dof) in truth), e.location)
        found[_key(e.effect, hit, e.dof)] = e
    errors, ok_values = [], []
    for k, e in found.items():
        if k in truth:
            err = (e.value - truth[k].value) / abs(truth[k].value)
            errors.append(err)
            if e.identifiable:
                ok_values.append(abs(err) <= 0.10)
    false = len(set(found) - set(truth))
    if s.expected == "none":
        right = not d.mismatch
    elif s.expected == "explained":
        right = d.explained and set(found) == set(truth)
    else:
        nodes = [x.id for x in d.location if x.kind == "node"][:3]  # where the best terms act
        places = {n for e in s.effects for n in (e.location, e.to, *e.around) if n}
        right = d.verdict == "unexplained" and not d.effects and bool(places & set(nodes))
    better = None
    if d.explained and d.fit_after is not None and d.fit_after.held_out:
        better = d.fit_after.held_out_score < d.fit_before.held_out_score
    return Outcome(s, d.verdict, bool(right), all(ok_values) if ok_values else None, false,
                   better, tuple(e.text() for e in d.effects), tuple(errors), d.seconds, d)


def run(s: Scenario, **options) -> Outcome:
    """Generate the scenario's estimates, diagnose them and judge the answer."""
    from shm.diagnosis.search import diagnose
    st = structure(s.structure)
    d = diagnose(st.model, estimates(s), n_modes=st.test_modes, family=st.family, **options)
    return judge(s, d)


def concealed_demo(name: str = "beam-clamp-rz", rrd: str | None = None) -> str:
    """The story of one concealed scenario, as text (for ``shm demo --concealed``).

    Naive update (the false alarm) → diagnosis (located, named, modelled) → fit before and
    after. ``rrd``: also write the diagnosis's Rerun recording there.
    """
    s = next((x for x in suite() if x.name == name), None)
    if s is None:
        from shm.errors import ShmError
        raise ShmError(f"no scenario {name!r} (see shm.simulate.scenarios.suite())", "--concealed")
    o = run(s)
    d = o.diagnosis
    truth = "; ".join(f"{e.effect} at {e.location}{'.' + e.dof if e.dof else ''} = {e.value:g}"
                      for e in s.effects) or "nothing"
    worst = sorted(d.alpha_before.items(), key=lambda kv: kv[1])[:2]
    lines = [f"== concealed physics on {structure(s.structure).model.name}: {truth} "
             "(hidden from the model)",
             "1. the usual stiffness + damping update reports "
             + ", ".join(f"{k} {v:+.0%}" for k, v in worst) + " — a false alarm",
             f"2. diagnosis: {d.verdict}", d.text()]
    if rrd:
        from shm.diagnosis.report import write_rrd
        write_rrd(d, structure(s.structure).model, rrd)
    return "\n".join(lines)
