"""From a recording to modal estimates: SSI-COV, automatic interpretation, uncertainty.

:func:`identify` computes the output covariances of ``n_segments`` consecutive segments of the
record, runs SSI-COV on their average, interprets the stabilization diagram automatically and
estimates the uncertainty of every mode by a bootstrap over the segments: resampled averages of
the segment covariances are identified again at the mode's model order, and the standard
deviation of the matched poles is reported.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, is_dataclass, replace
from datetime import datetime
from typing import Any

import numpy as np

from shm.engine.modal import mac, normalize_largest
from shm.errors import ShmError
from shm.estimates import ModalEstimate, estimate_from_dict, make_estimate
from shm.identify.health import ChannelReport, check_channels
from shm.identify.plan import Plan, band_above, condition, plan
from shm.identify.quantity import as_acceleration, check_quantities
from shm.identify.record import Recording, channel_indices
from shm.identify.ssi import SsiResult, poles_at, segment_covariances, ssi_cov
from shm.identify.stabilization import Criteria, StabilizationResult, interpret

DEFAULT_MAX_ORDER = 80
MAX_AUTO_BLOCK_ROWS = 150
MIN_PERIODS = 200  # record length, periods of the lowest mode: bench_identify (6–7 of 7 at 114)
NOT_A_MODE = 1.5  # a lowest peak this far below the lowest mode found did not set the lags
MIN_MPC = 0.5  # below: not published (a 5 s record's "modes" had 0.46)
MAX_FREQUENCY_CV = 0.02  # a frequency with a larger relative std is not determined
# a mode this close to a far better determined one with the same shape is its shadow (a split
# of one physical mode over orders): within SHADOW_SPACING in frequency, MAC ≥ SHADOW_MAC,
# frequency std ≥ SHADOW_RATIO × the other's (the paper beam's recordings: 17–107×; two real
# modes seen alike at the sensors have alike std)
SHADOW_SPACING, SHADOW_MAC, SHADOW_RATIO = 0.05, 0.95, 5.0


@dataclass(frozen=True)
class IdentifiedMode:
    """One physical mode: λ = −ζω + iω√(1−ζ²), shape normalised to its largest entry (1+0j)."""

    frequency_hz: float
    damping_ratio: float
    eigenvalue: complex
    shape: np.ndarray
    mpc: float
    std_frequency_hz: float | None = None
    std_damping_ratio: float | None = None
    std_shape: np.ndarray | None = field(default=None, repr=False)  # |δφ| per entry (1σ, on
    #   this normalisation), from the bootstrap
    order: int = 0  # model order the shape comes from
    n_orders: int = 0  # model orders at which the mode was stable
    orders: tuple[int, ...] = field(default=(), repr=False)  # those orders


@dataclass(frozen=True)
class IdentificationResult:
    """Modes identified from one recording, with the diagnostics that produced them."""

    channels: tuple[str, ...]
    references: tuple[str, ...]
    sample_rate: float
    duration: float
    modes: tuple[IdentifiedMode, ...]
    ssi: SsiResult | None = field(default=None, repr=False)
    stabilization: StabilizationResult | None = field(default=None, repr=False)
    settings: dict[str, Any] = field(default_factory=dict)
    refused: tuple[tuple[IdentifiedMode, str], ...] = ()  # found but not published, and why
    health: tuple[ChannelReport, ...] = ()  # every channel of the record, as checked
    warnings: tuple[str, ...] = ()  # what a user must know about this result

    @property
    def frequencies(self) -> np.ndarray:
        return np.array([m.frequency_hz for m in self.modes])

    @property
    def damping_ratios(self) -> np.ndarray:
        return np.array([m.damping_ratio for m in self.modes])

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.array([m.eigenvalue for m in self.modes], dtype=complex)

    @property
    def shapes(self) -> np.ndarray:
        """(channels, modes), each column normalised to its largest entry."""
        if not self.modes:
            return np.empty((len(self.channels), 0), complex)
        return np.column_stack([m.shape for m in self.modes])

    def to_estimate(self, structure: str, time: datetime | None = None,
                    sequence: int | None = None) -> ModalEstimate:
        """The ``shm.modal/1`` estimate (validated: channel names must be ``<node>.<dof>``)."""
        if not self.modes:
            raise ShmError("no mode was identified, so there is no estimate to write")
        estimate = make_estimate(
            structure, self.channels, self.eigenvalues, self.shapes, time=time,
            sequence=sequence, std_frequency_hz=[m.std_frequency_hz for m in self.modes],
            std_damping_ratio=[m.std_damping_ratio for m in self.modes],
            mpc=[min(1.0, m.mpc) for m in self.modes])
        doc = estimate.to_dict()
        doc["settings"] = self.settings_dict()
        if self.health:
            doc["channels"] = [c.as_dict() for c in self.health]
        if all(m.std_shape is not None for m in self.modes):  # relative, per mode and channel
            # exactly relative: the engine's std (relative × |φ|) is the bootstrap's, a near-
            # nodal entry's too (a floor of 1e-3 on |φ| stated an entry at 1e-5 100× too precise)
            doc["std_shape"] = [_relative(m.std_shape, m.shape).tolist() for m in self.modes]
        return estimate_from_dict(doc, "identified estimate")

    def settings_dict(self) -> dict[str, Any]:
        """The settings as plain JSON values (the plan's choices under ``"plan"``)."""
        out = {}
        for key, value in self.settings.items():
            if hasattr(value, "as_dict"):
                value = value.as_dict()
            elif is_dataclass(value):
                value = asdict(value)
            out[key] = value
        return out

    def table(self) -> str:
        """A plain-text table of the modes (and of the ones refused, with the reason)."""
        lines = [f"{len(self.modes)} modes from {len(self.channels)} channels, "
                 f"{self.duration:.1f} s at {self.sample_rate:g} Hz",
                 " mode  f (Hz)     ±std      zeta (%)  ±std     MPC    orders"]
        for k, m in enumerate(self.modes, 1):
            sf = "" if m.std_frequency_hz is None else f"{m.std_frequency_hz:.4f}"
            sz = "" if m.std_damping_ratio is None else f"{100 * m.std_damping_ratio:.3f}"
            lines.append(f" {k:4d}  {m.frequency_hz:9.4f}  {sf:>8s}  {100 * m.damping_ratio:8.3f}"
                         f"  {sz:>7s}  {m.mpc:5.3f}  {m.n_orders:6d}")
        lines += [f" not published: {m.frequency_hz:.4f} Hz, {why}" for m, why in self.refused]
        plan = self.settings.get("plan")
        if plan is not None:
            lines.append(f" band {plan.band_hz[0]:.3g}–{plan.band_hz[1]:.3g} Hz "
                         f"({plan.band_source}); decimated {plan.decimation}× to "
                         f"{plan.rate:.4g} Hz; {plan.block_rows} block rows "
                         f"({plan.block_rows_source})")
        above = self.settings.get("above")
        if above is not None:
            found = len(self.settings["above_hz"])
            lines.append(f" above it {above.band_hz[0]:.4g}–{above.band_hz[1]:.4g} Hz (to the "
                         f"anti-alias edge) identified too: {found} mode(s); "
                         f"{above.block_rows} block rows")
        return "\n".join(lines)


def identify_covariances(covariances: np.ndarray, sample_rate: float, channels: Sequence[str],
                         references: Sequence[str] | None = None, max_order: int | None = None,
                         block_rows: int | None = None, criteria: Criteria | None = None,
                         duration: float = math.nan,
                         parts: Sequence[np.ndarray] = ()) -> IdentificationResult:
    """Identify modes from output covariances R_0..R_L (lags, channels, references).

    ``parts``: covariances of independent parts of the record; a mode must reappear in each.
    """
    channels = tuple(channels)
    references = channels if references is None else tuple(references)
    max_order = max_order or DEFAULT_MAX_ORDER
    ssi = ssi_cov(covariances, sample_rate, max_order, block_rows)
    checks = [ssi_cov(part, sample_rate, max_order, ssi.block_rows) for part in parts]
    stab = interpret(ssi, criteria, checks)
    modes = tuple(IdentifiedMode(
        frequency_hz=c.frequency_hz, damping_ratio=c.damping_ratio, eigenvalue=c.eigenvalue,
        shape=normalize_largest(c.shape), mpc=c.mpc, order=c.order, n_orders=c.n_orders,
        orders=c.orders)
        for c in stab.modes)
    settings = {"max_order": max_order, "block_rows": ssi.block_rows,
                "criteria": criteria or Criteria()}
    return IdentificationResult(channels, references, float(sample_rate), duration, modes, ssi,
                                stab, settings)


def identify(recording: Recording, dofs: Sequence[str] | None = None,
             references: Sequence[str] | None = None, max_order: int | None = None,
             block_rows: int | None = None, criteria: Criteria | None = None,
             n_segments: int = 10, n_bootstrap: int = 40,
             seed: int | None = 0, n_parts: int = 2, band: tuple[float, float] | None = None,
             model_hz: Sequence[float] | None = None, decimate: bool | None = None,
             drop_bad: bool = False, quantities: Mapping[str, str] | None = None,
             progress: Callable[[str], None] | None = None) -> IdentificationResult:
    """Identify the physical modes of a recording (channels ``dofs``, default all).

    ``references``: channels on the right of the covariances (default all). ``n_segments``
    consecutive segments give the bootstrap uncertainty (``n_bootstrap`` replicates; 0 for none).
    A mode must also be found again in each of ``n_parts`` consecutive parts of the record
    (0 or 1: no such check).
    The band of interest (``band`` in Hz, else around the model's frequencies ``model_hz``, else
    the record's spectral peaks) sets the decimation and the time lags (:mod:`.plan`); the
    choices are in ``result.settings["plan"]``. ``block_rows`` fixes the lags instead (at the
    record's rate: then no decimation unless ``decimate`` or a ``band`` asks for it). Modes are
    reported inside the band only. Every channel's health is checked first (``result.health``,
    :mod:`.health`): dead channels are dropped, other bad ones too with ``drop_bad``, each with
    a line in ``result.warnings``. ``quantities`` ({channel or '*': 'displacement', 'velocity'
    or 'acceleration'}, default acceleration) puts every shape entry in acceleration
    (:mod:`.quantity`). ``progress(text)`` hears of the bootstrap as it goes.
    """
    if dofs is not None:
        recording = recording.select(dofs)
    source = recording.source or "recording"
    ref_names = recording.channels if references is None else tuple(references)
    ref_index = channel_indices(recording.channels, ref_names, source)
    max_order = max_order or DEFAULT_MAX_ORDER
    if decimate is None:
        decimate = block_rows is None or band is not None
    try:
        settings = plan(recording, band, None if model_hz is None else np.asarray(model_hz),
                        block_rows, max_order, len(ref_index), decimate)
    except ShmError as exc:
        raise exc.within(source) from None
    health, warnings, recording, ref_names = _screen(recording, settings, ref_names, drop_bad,
                                                     source)
    ref_index = channel_indices(recording.channels, ref_names, source)
    try:
        powers = check_quantities(quantities or {}, recording.channels)
    except ShmError as exc:
        raise exc.within(source) from None
    conditioned = condition(recording, settings)
    user_criteria = criteria or Criteria()
    user_max = user_criteria.max_frequency_hz
    criteria = _in_band(user_criteria, settings)
    p = settings.block_rows
    result, segments = _identify_with(conditioned, ref_names, ref_index, max_order, p, criteria,
                                      n_segments, n_parts)
    if settings.band_source == "whole record" and block_rows is None and result.modes:
        wanted = min(MAX_AUTO_BLOCK_ROWS,
                     math.ceil(conditioned.sample_rate / (2 * result.frequencies.min())),
                     conditioned.n_samples // 16)
        if wanted > p:  # no peak said where the modes are: lengthen for the lowest one found
            p = wanted
            settings = replace(settings, block_rows=p,
                               block_rows_source="half a period of the lowest mode found")
            result, segments = _identify_with(conditioned, ref_names, ref_index, max_order, p,
                                              criteria, n_segments, n_parts)
    if settings.band_source == "spectrum peaks" and block_rows is None and result.modes \
            and result.frequencies.min() > NOT_A_MODE * settings.lowest_hz:
        # the lowest peak, which set the lags, is no mode (a swell, a harmonic): size them for
        # the lowest mode found and high-pass below it, as for a band given
        lowest = float(result.frequencies.min())
        again = plan(recording, (0.7 * lowest, settings.band_hz[1]), None, None, max_order,
                     len(ref_index), decimate)
        warnings.append(f"the spectral peak at {settings.lowest_hz:.3g} Hz is no mode (a swell, "
                        f"a harmonic?): high-passed at {again.highpass_hz:.3g} Hz and the lags "
                        f"sized for {lowest:.4g} Hz, the lowest mode found")
        settings = replace(again, band_source=f"spectrum peaks; the lowest, "
                           f"{settings.lowest_hz:.3g} Hz, is no mode: below the lowest mode "
                           f"found", peaks_hz=settings.peaks_hz)
        conditioned = condition(recording, settings)
        criteria = _in_band(criteria, settings)
        result, segments = _identify_with(conditioned, ref_names, ref_index, max_order,
                                          settings.block_rows, criteria, n_segments, n_parts)
    n_used = segments.shape[0]
    result = _bootstrapped(result, segments, n_bootstrap, seed, progress)
    above = None if block_rows is not None else band_above(recording, settings, max_order,
                                                            len(ref_index))
    if above is not None and (user_max is None or user_max > above.band_hz[0]):
        upper, upper_segments = _identify_with(condition(recording, above), ref_names,
                                               ref_index, max_order, above.block_rows,
                                               _in_band(user_criteria, above), n_segments,
                                               n_parts)
        upper = _bootstrapped(upper, upper_segments, n_bootstrap, seed, progress)
        result = replace(result, modes=across_the_edge(result.modes, upper.modes))
        result.settings.update(above=above,
                               above_hz=[round(float(f), 4) for f in upper.frequencies])
    if powers:
        result = replace(result, modes=as_acceleration(result.modes, result.channels, powers))
    lowest = settings.lowest_hz if math.isfinite(settings.lowest_hz) else (
        float(result.frequencies.min()) if result.modes else math.nan)
    if lowest > 0 and recording.duration * lowest < MIN_PERIODS:
        warnings.append(f"the record ({recording.duration:.4g} s) holds "
                        f"{recording.duration * lowest:.0f} periods of {lowest:.4g} Hz, the "
                        f"lowest frequency of interest: below {MIN_PERIODS} modes go missing "
                        "and their std is not reliable (≈ 1,000 is common practice)")
    bootstrapped = bool(n_bootstrap)
    kept, refused = [], []
    for mode in result.modes:
        reason = refusal(mode, bootstrapped)
        if reason and n_used < 4 and mode.std_frequency_hz is None:
            reason = (f"no uncertainty: the record makes {n_used} segment(s) of its lags, a "
                      "bootstrap needs 4")
        (refused.append((mode, reason)) if reason else kept.append(mode))
    kept, shadows = drop_shadows(kept)
    refused += shadows
    warnings += [f"{m.frequency_hz:.4g} Hz is not published: {why}" for m, why in refused]
    if not bootstrapped:
        warnings.append("no mode states its uncertainty (bootstrap off)")
    result.settings.update(n_segments=n_used, n_bootstrap=n_bootstrap, n_parts=n_parts,
                           source=source, plan=settings,
                           quantities={c: q for c, q in (quantities or {}).items()})
    return replace(result, modes=tuple(kept), refused=tuple(refused), health=health,
                   warnings=tuple(warnings))


def _bootstrapped(result: IdentificationResult, segments: np.ndarray, n_bootstrap: int,
                  seed: int | None, progress: Callable[[str], None] | None
                  ) -> IdentificationResult:
    """``result`` with its bootstrap std, when there are replicates to draw and modes."""
    if n_bootstrap and segments.shape[0] >= 4 and result.modes:
        return with_bootstrap_std(result, segments, n_bootstrap, seed, progress=progress)
    return result


def _screen(recording: Recording, settings: Plan, references: tuple[str, ...], drop_bad: bool,
            source: str) -> tuple[tuple[ChannelReport, ...], list[str], Recording,
                                  tuple[str, ...]]:
    """Channel health (:mod:`.health`): the reports, a warning per channel not ok, and the
    recording and references without the dead channels (and the bad ones with ``drop_bad``)."""
    health = check_channels(recording, settings.lowest_hz, settings.peaks_hz,
                            settings.highpass_hz)
    drop = [c.name for c in health if c.status == "dead" or (drop_bad and c.bad)]
    warnings = [f"channel {c.name} is {c.status}: {c.reason}" + (
        " — dropped" if c.name in drop else " — kept (--drop-bad-channels drops it)" if c.bad
        else "") for c in health if c.status != "ok"]
    if not drop:
        return health, warnings, recording, references
    kept = [c for c in recording.channels if c not in drop]
    if not kept:
        raise ShmError("no channel is left after dropping the bad ones: " + "; ".join(warnings),
                       source)
    refs = tuple(r for r in references if r in kept) or tuple(kept)
    return health, warnings, recording.select(kept), refs


def drop_shadows(modes: list[IdentifiedMode]
                 ) -> tuple[list[IdentifiedMode], list[tuple[IdentifiedMode, str]]]:
    """The modes without their shadows (see :data:`SHADOW_RATIO`), and the shadows with the
    reason; modes without a std are kept as they are."""
    kept, shadows = [], []
    for m in modes:
        host = next((o for o in modes if o is not m and _shadows(m, o)), None)
        if host is None:
            kept.append(m)
            continue
        apart = abs(m.frequency_hz / host.frequency_hz - 1)
        ratio = m.std_frequency_hz / host.std_frequency_hz
        shadows.append((m, f"a shadow of the {host.frequency_hz:.4g} Hz mode (same shape, MAC "
                           f"{mac(m.shape, host.shape):.3f}, {apart:.1%} apart, its frequency "
                           f"std {ratio:.0f}× that mode's)"))
    return kept, shadows


def across_the_edge(below: Sequence[IdentifiedMode], above: Sequence[IdentifiedMode]
                    ) -> tuple[IdentifiedMode, ...]:
    """The modes of a band and of the band above it, a mode seen on both sides of their
    common edge (within ``SHADOW_SPACING``, MAC ≥ ``SHADOW_MAC``) once: the better determined
    estimate of it (the smaller frequency std; the band's own without stds)."""
    kept = list(below)
    for m in above:
        k = next((i for i, o in enumerate(kept)
                  if abs(m.frequency_hz / o.frequency_hz - 1) <= SHADOW_SPACING
                  and mac(m.shape, o.shape) >= SHADOW_MAC), None)
        if k is None:
            kept.append(m)
        elif m.std_frequency_hz is not None and (kept[k].std_frequency_hz is None
                                                 or m.std_frequency_hz
                                                 < kept[k].std_frequency_hz):
            kept[k] = m
    return tuple(kept)


def _shadows(m: IdentifiedMode, host: IdentifiedMode) -> bool:
    if m.std_frequency_hz is None or host.std_frequency_hz is None:
        return False
    return bool(abs(m.frequency_hz / host.frequency_hz - 1) <= SHADOW_SPACING
                and m.std_frequency_hz >= SHADOW_RATIO * host.std_frequency_hz
                and mac(m.shape, host.shape) >= SHADOW_MAC)


def refusal(mode: IdentifiedMode, bootstrapped: bool = True) -> str | None:
    """Why ``mode`` is not a mode to publish, or None: no std although the bootstrap ran (it
    was not found again in the resampled records), a frequency its own std does not determine,
    or a shape far from a normal mode's (MPC). A damping ratio its std does not determine is no
    reason: a lightly damped mode (ζ ≲ 0.1 %) has a well determined frequency and shape and an
    uncertain ζ, which its std states and the update weighs accordingly."""
    if mode.mpc < MIN_MPC:
        return f"its shape is not a mode's (MPC {mode.mpc:.2f} < {MIN_MPC:g})"
    if not bootstrapped:
        return None
    if mode.std_frequency_hz is None:
        return "not found again in the bootstrap replicates of the record (no uncertainty)"
    if mode.std_frequency_hz > MAX_FREQUENCY_CV * mode.frequency_hz:
        return (f"its frequency's std is {100 * mode.std_frequency_hz / mode.frequency_hz:.2g} "
                f"% (> {100 * MAX_FREQUENCY_CV:g} %)")
    return None


def _in_band(criteria: Criteria, settings: Plan) -> Criteria:
    """``criteria`` restricted to the plan's band (a user's tighter limits stay)."""
    lo, hi = settings.band_hz
    top = hi if criteria.max_frequency_hz is None else min(hi, criteria.max_frequency_hz)
    return replace(criteria, min_frequency_hz=max(lo, criteria.min_frequency_hz),
                   max_frequency_hz=top)


def _identify_with(recording: Recording, ref_names, ref_index, max_order: int, p: int,
                   criteria: Criteria | None, n_segments: int, n_parts: int) \
        -> tuple[IdentificationResult, np.ndarray]:
    """One identification with ``p`` block rows; also returns the segment covariances."""
    max_lag = 2 * p
    n_segments = max(1, n_segments, n_parts)
    while n_segments > 1 and recording.n_samples // n_segments <= 4 * max_lag:
        n_segments //= 2
    try:
        segments = segment_covariances(recording.data, max_lag, n_segments, ref_index)
        parts = [segments[idx].mean(axis=0) for idx in np.array_split(
            np.arange(len(segments)), n_parts)] if 2 <= n_parts <= len(segments) else []
        result = identify_covariances(segments.mean(axis=0), recording.sample_rate,
                                      recording.channels, ref_names, max_order, p, criteria,
                                      recording.duration, parts)
    except ShmError as exc:
        raise exc.within(recording.source or "recording") from None
    return result, segments


def with_bootstrap_std(result: IdentificationResult, segments: np.ndarray, n_bootstrap: int,
                       seed: int | None = 0, orders_per_mode: int = 8,
                       progress: Callable[[str], None] | None = None) -> IdentificationResult:
    """Standard deviations of frequency and damping from segment-bootstrap replicates.

    Each replicate averages a resample (with replacement) of the segment covariances and repeats
    the estimator: the median of the poles matching the mode at its stable orders among
    ``orders_per_mode`` orders spread over the diagram.
    """
    rng = np.random.default_rng(seed)
    ssi = result.ssi
    grid = set(_spread(sorted(set().union(*(m.orders for m in result.modes))), orders_per_mode))
    chosen = [tuple(o for o in m.orders if o in grid) or (m.order,) for m in result.modes]
    all_orders = sorted(set().union(*chosen))
    n_seg = segments.shape[0]
    samples: list[list[tuple[float, float]]] = [[] for _ in result.modes]
    shapes: list[list[np.ndarray]] = [[] for _ in result.modes]
    for rep in range(n_bootstrap):
        if progress is not None and rep % 10 == 0:
            progress(f"bootstrap replicate {rep + 1} of {n_bootstrap}")
        cov = segments[rng.integers(0, n_seg, n_seg)].mean(axis=0)
        poles = poles_at(cov, result.sample_rate, all_orders, ssi.block_rows, ssi.block_cols)
        for k, mode in enumerate(result.modes):
            found = [m for m in (_match(poles[o], mode) for o in chosen[k]) if m is not None]
            if len(found) > len(chosen[k]) // 2:
                samples[k].append(tuple(np.median(np.array([f[:2] for f in found]), axis=0)))
                shapes[k].append(np.mean([f[2] for f in found], axis=0))
    modes = []
    for mode, values, phis in zip(result.modes, samples, shapes, strict=True):
        if len(values) >= max(3, n_bootstrap // 2):
            f, z = np.array(values).T
            spread = np.array(phis) - np.mean(phis, axis=0)
            mode = replace(mode, std_frequency_hz=float(np.std(f, ddof=1)),
                           std_damping_ratio=float(np.std(z, ddof=1)),
                           std_shape=np.sqrt(np.sum(np.abs(spread) ** 2, axis=0)
                                             / (len(phis) - 1)))
        modes.append(mode)
    return replace(result, modes=tuple(modes))


def _relative(std: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Each entry's std over its |φ| (an exact zero: over 1e-12 of the largest)."""
    size = np.abs(shape)
    return std / np.maximum(size, 1e-12 * size.max(initial=0.0) + 1e-300)


def _spread(orders: Sequence[int], count: int) -> tuple[int, ...]:
    """Up to ``count`` orders evenly spread over ``orders``."""
    index = np.unique(np.linspace(0, len(orders) - 1, min(count, len(orders))).round().astype(int))
    return tuple(orders[i] for i in index)


def _match(poles, mode: IdentifiedMode, tolerance: float = 0.05
           ) -> tuple[float, float, np.ndarray] | None:
    """Frequency, damping and shape (scaled by the complex factor that best matches the mode's)
    of the pole nearest to ``mode`` (|Δλ|/|λ| + 1 − MAC)."""
    if poles.eigenvalues.size == 0:
        return None
    lam = poles.eigenvalues
    d = np.abs(lam - mode.eigenvalue) / abs(mode.eigenvalue)
    d = d + 1 - np.atleast_1d(mac(poles.shapes, mode.shape[:, None]).ravel())
    k = int(np.argmin(d))
    if d[k] > tolerance:
        return None
    phi = poles.shapes[:, k]
    phi = phi * (np.vdot(phi, mode.shape) / np.vdot(phi, phi))
    return float(abs(lam[k]) / (2 * math.pi)), float(-lam[k].real / abs(lam[k])), phi

