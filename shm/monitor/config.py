"""The monitoring service's YAML configuration, validated at start into frozen dataclasses.

Every problem raises one :class:`ShmError` naming the file and the dotted field, e.g.
``config/monitor.yaml: structures.paper-beam.mac_min: must be in (0, 1], got 1.5``. The file is
read as model files are (:mod:`shm.engine.document`): a duplicate key or an unknown field is
refused (with the closest known field), and ``1e-3`` is a number.
See ``config/monitor.yaml`` for a commented example.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from shm.engine.document import as_number, check_keys, range_problem, read_yaml
from shm.errors import ShmError
from shm.monitor.store import URL_SCHEMES, redact

MODES = ("peer", "client", "router")
EXPANSIONS = ("auto", "complete", "guyan", "serep", "dynamic")
SYNCHRONOUS = ("normal", "full")
QUEUE_POLICIES = ("spool", "block", "drop-oldest")
KEY_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


@dataclass(frozen=True)
class TlsConfig:
    """TLS files for zenoh links (all optional; ``mtls`` needs certificate and key)."""

    root_ca: str | None = None
    certificate: str | None = None
    private_key: str | None = None
    mtls: bool = False


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    tls: TlsConfig = field(default_factory=TlsConfig)
    wait_for_router: bool = True  # client mode: keep trying to open until the router is up
    retry_initial_ms: int = 200  # reconnection back-off after the router went away ...
    retry_max_ms: int = 2000  # ... doubling up to this
    lease_ms: int | None = None  # the session lease this end announces (zenoh's default 10 s):
    # a peer that hears nothing from it for this long drops it, and its liveliness tokens


@dataclass(frozen=True)
class RecoveryConfig:
    """zenoh's advanced subscriber on the estimates: history from the publishers' caches at
    start and take-over, sample-miss detection and recovery (see :mod:`shm.site.intake`)."""

    enabled: bool = True
    history: int = 10_000  # samples asked of each publisher's cache: also the most recovered
    #                        after an outage (beyond: counted as missed)
    max_age: float | None = 86400.0  # s: older cached samples are not asked for


@dataclass(frozen=True)
class FleetConfig:
    """Several service processes sharing the structures (see :mod:`shm.site.fleet`)."""

    member: str | None = None  # None: one process owns every structure
    settle: float = 1.0  # s to learn the other members before claiming structures
    lease: float = 10.0  # s a structure's lease in the store lasts unless renewed: a member
    #                      cut off (not stopped) is taken over after this, and then fenced out


@dataclass(frozen=True)
class Limits:
    """Absolute limits on the smoothed coefficients: α below ``alpha_min``, γ above
    ``gamma_max`` (None: no absolute limit)."""

    alpha_min: float | None = -0.2
    gamma_max: float | None = 0.1


@dataclass(frozen=True)
class DetectionConfig:
    """EWMA control charts per element coefficient (see :mod:`shm.monitor.detect`)."""

    baseline_estimates: int = 100  # estimates (with every mode paired) that learn μ and σ
    ewma_lambda: float = 0.25
    control_limit: float = 6.0  # L: the chart limit is μ ∓ L·σ·√(λ/(2−λ))
    persistence: int = 3  # consecutive estimates beyond a limit before an alarm is raised
    clear_after: int = 5  # consecutive estimates back inside before it is cleared
    min_sigma_alpha: float = 1e-3
    min_sigma_gamma: float = 1e-4
    min_change_alpha: float = 0.02  # dead band: smaller changes of the EWMA never alarm
    min_change_gamma: float = 0.01
    limits: Limits = field(default_factory=Limits)
    element_limits: Mapping[str, Limits] = field(default_factory=dict)
    partial_estimates: bool = True  # chart estimates one mode short (shm.monitor.partial)

    def limits_for(self, element: str) -> Limits:
        return self.element_limits.get(element, self.limits)


@dataclass(frozen=True)
class AdvisoryConfig:
    """Model-form advisories (see :mod:`shm.monitor.advisor`): misfit checks of every estimate
    against its stated noise, the diagnosis of a persistent misfit, and alarms it explains."""

    enabled: bool = True
    significance: float = 1e-3  # a misfit check (or the diagnosis) is beyond noise below this p
    persistence: int = 3  # consecutive checks beyond noise before the diagnosis runs
    clear_after: int = 10  # checks within noise before an advisory is resolved
    window: int = 6  # estimates diagnosed together (the latest, since the misfit rose)
    check_interval: float = 0.05  # s between routine checks of a structure (alarms: at once)
    rediagnose_every: int = 500  # charted estimates between diagnoses of a standing misfit,
    #                              and of the latest window (0: only after the baseline period)
    hold_seconds: float = 30.0  # alarms raised while the misfit is in question wait this long
    adopt: bool = False  # adopt the augmented model of an explained advisory automatically
    queue: int = 2  # diagnoses waiting for their worker; more are dropped (counted)
    process: bool = True  # diagnoses in a child process (else a thread, sharing the GIL)
    shape_noise: float | None = None  # relative std of a shape entry when estimates state none


@dataclass(frozen=True)
class TemperatureConfig:
    """Stiffness–temperature compensation (see :mod:`shm.monitor.compensate`)."""

    compensate: bool = True  # learn κ over the baseline period and chart α at T_ref
    channel: str = "temperature_c"  # the estimates' environment channel
    min_range_c: float = 2.0  # the baseline period must span this much to learn κ


@dataclass(frozen=True)
class StructureConfig:
    name: str
    model: str  # a model file (relative to the config file) or a built-in model name
    family: str | None = "bending"
    test_modes: int = 10  # baseline modes used as CMCM test vectors
    modes: tuple[int, ...] = (1, 2, 3, 4)  # analytical modes (1-based, of family) to pair with
    min_modes: int = 2  # fewer paired modes: the estimate is unusable
    mac_min: float = 0.9
    max_frequency_error: float = 0.15
    expansion: str = "auto"
    detection: DetectionConfig = field(default_factory=DetectionConfig)
    advisories: AdvisoryConfig = field(default_factory=AdvisoryConfig)
    temperature: TemperatureConfig = field(default_factory=TemperatureConfig)


@dataclass(frozen=True)
class RerunConfig:
    file: str | None = "monitor-{run}.rrd"  # {run}: start time of the run; None: no file
    connect: str | None = None  # e.g. rerun+http://127.0.0.1:9876/proxy
    history: bool = True  # start each run's recording with the stored history


@dataclass(frozen=True)
class Retention:
    """What the store keeps (None: everything): raw payloads for ``payload_days`` after their
    receipt, each result's details (detector values, per-mode fit) for ``detail_days`` (α, γ,
    std, fit test, alarms and advisories forever), the last ``rejected_keep`` rejections (their
    counts forever); applied every ``every_s`` seconds."""

    payload_days: float | None = 90.0
    detail_days: float | None = 365.0
    rejected_keep: int | None = 10_000
    every_s: float = 3600.0


@dataclass(frozen=True)
class MonitorConfig:
    structures: Mapping[str, StructureConfig]
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    key_prefix: str = "shm"
    store: str = "monitor-store/monitor.sqlite"
    synchronous: str = "full"
    retention: Retention = field(default_factory=lambda: Retention())
    queue_size: int = 1024
    queue_policy: str = "block"  # what outruns us is slowed, never dropped; spool keeps the
    #                              overflow on disk first; drop-oldest keeps only the freshest
    spool: str | None = None  # the spool file (None: beside the store, one per fleet member)
    spool_mb: float = 1024.0  # payload the spool holds before the queue blocks
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    max_message_bytes: int = 1_000_000
    # s one message may take to decode and validate (None: no limit); linear in its size, so
    # a message at max_message_bytes takes a tenth of this: only the unforeseen exceed it
    max_decode_seconds: float | None = 0.25
    fit: bool = True  # per-estimate fit of the updated model (one small eigen-solve)
    max_future: float | None = 86_400.0  # s an estimate's time may lie after its receipt
    backfill: bool = False  # chart estimates measured before the last charted one
    rerun: RerunConfig = field(default_factory=RerunConfig)
    source: str = "<config>"

    def key(self, structure: str, leaf: str) -> str:
        return f"{self.key_prefix}/{structure}/{leaf}"

    def with_(self, **changes: Any) -> MonitorConfig:
        return replace(self, **changes)


# ----------------------------------------------------------------------------- reading

class _Fields:
    """Typed, checked access to one YAML mapping; errors name ``source`` and the field."""

    def __init__(self, obj: Any, where: str, source: str, known: set[str]):
        self.source, self.where = source, where
        if obj is None:
            obj = {}
        if not isinstance(obj, Mapping):
            raise ShmError("must be a mapping", source, where or None)
        check_keys(obj, known, source, where)
        self.obj = obj

    def _name(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, key: str, message: str) -> ShmError:
        return ShmError(message, self.source, self._name(key))

    def has(self, key: str) -> bool:
        return self.obj.get(key) is not None

    def raw(self, key: str, default: Any = None) -> Any:
        value = self.obj.get(key)
        return default if value is None else value

    def number(self, key: str, default: float | None, lo: float | None = None,
               hi: float | None = None, integer: bool = False, open_lo: bool = False,
               optional: bool = False) -> Any:
        if key in self.obj and self.obj[key] is None and optional:
            return None
        value = self.raw(key, default)
        if value is None:
            if optional:
                return None
            raise self.fail(key, "missing")
        number = as_number(value)
        if number is None or integer and not isinstance(number, int):
            raise self.fail(key, f"must be {'an integer' if integer else 'a number'}, "
                            f"got {value!r}")
        problem = range_problem(number, lo, hi, open_lo=open_lo)
        if problem:
            raise self.fail(key, problem)
        return number

    def text(self, key: str, default: str | None, choices: tuple[str, ...] | None = None,
             optional: bool = False) -> Any:
        value = self.raw(key, default)
        if value is None:
            if optional:
                return None
            raise self.fail(key, "missing")
        if not isinstance(value, str) or not value.strip():
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        if choices and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def flag(self, key: str, default: bool) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def strings(self, key: str) -> tuple[str, ...]:
        value = self.raw(key, [])
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise self.fail(key, "must be a list of strings")
        return tuple(value)


def load_config(path: str | Path, check_files: bool = True) -> MonitorConfig:
    """Read and validate a monitor configuration file (``check_files``: that the TLS files
    exist — not wanted when only generating the router's configuration elsewhere)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", str(path)) from None
    data = read_yaml(text, str(path))
    return config_from_dict(data, str(path), base=path.parent, check_files=check_files)


def config_from_dict(data: Any, source: str = "<config>", base: Path | None = None,
                     check_files: bool = True) -> MonitorConfig:
    """Validate a decoded configuration; relative paths are resolved against ``base``."""
    base = base or Path(".")
    top = _Fields(data, "", source, {"zenoh", "key_prefix", "structures", "detection", "store",
                                     "queue", "max_message_bytes", "max_decode_seconds", "fit",
                                     "rerun", "recovery", "fleet", "advisories", "temperature",
                                     "max_future", "backfill"})
    prefix = top.text("key_prefix", "shm")
    if not all(KEY_CHUNK.match(c) for c in prefix.split("/")):
        raise top.fail("key_prefix", f"{prefix!r} is not a zenoh key of plain chunks")
    detection = _detection(top.raw("detection"), "detection", source, DetectionConfig())
    advisories = _advisories(top.raw("advisories"), "advisories", source, AdvisoryConfig())
    temperature = _temperature(top.raw("temperature"), "temperature", source,
                               TemperatureConfig())
    raw_structures = top.raw("structures")
    if not isinstance(raw_structures, Mapping) or not raw_structures:
        raise top.fail("structures", "must map at least one structure name to its settings")
    structures = {str(n): _structure(str(n), s, source, base, detection, advisories,
                                     temperature) for n, s in raw_structures.items()}
    store = _Fields(top.raw("store"), "store", source,
                    {"path", "url", "synchronous", "retention"})
    location = _store_location(store, base)
    retention = _Fields(store.raw("retention"), "store.retention", source,
                        {"payload_days", "detail_days", "rejected_keep", "every_s"})
    queue = _Fields(top.raw("queue"), "queue", source, {"size", "policy", "spool", "spool_mb"})
    return MonitorConfig(
        structures=structures,
        zenoh=_zenoh(top.raw("zenoh"), source, base, check_files),
        key_prefix=prefix,
        store=location,
        synchronous=store.text("synchronous", "full", SYNCHRONOUS),
        retention=Retention(
            payload_days=retention.number("payload_days", 90.0, lo=0, optional=True),
            detail_days=retention.number("detail_days", 365.0, lo=0, optional=True),
            rejected_keep=retention.number("rejected_keep", 10_000, lo=0, integer=True,
                                           optional=True),
            every_s=retention.number("every_s", 3600.0, lo=1)),
        queue_size=queue.number("size", 1024, lo=1, integer=True),
        queue_policy=queue.text("policy", "block", QUEUE_POLICIES),
        spool=_path(spool, base) if (spool := queue.text("spool", None, optional=True))
        else _spool_beside(location, queue),
        spool_mb=queue.number("spool_mb", 1024.0, lo=1),
        recovery=_recovery(top.raw("recovery"), source),
        fleet=_fleet(top.raw("fleet"), source),
        max_message_bytes=top.number("max_message_bytes", 1_000_000, lo=1, integer=True),
        max_decode_seconds=top.number("max_decode_seconds", 0.25, lo=0, open_lo=True,
                                      optional=True),
        fit=top.flag("fit", True),
        max_future=top.number("max_future", 86_400.0, lo=0, optional=True),
        backfill=top.flag("backfill", False),
        rerun=_rerun(top.raw("rerun"), source, base),
        source=source,
    )


def _path(value: str, base: Path) -> str:
    p = Path(value)
    return os.path.normpath(p if p.is_absolute() else base / p)


def _store_location(store: _Fields, base: Path) -> str:
    """``store.url`` (``postgresql://user@host:port/db``: a site on several machines) or
    ``store.path`` (an SQLite file, the default)."""
    if store.has("url") and store.has("path"):
        raise store.fail("url", "give either url (PostgreSQL) or path (SQLite), not both")
    if store.has("url"):
        url = store.text("url", None)
        if not url.startswith(URL_SCHEMES):
            raise store.fail("url", f"{redact(url)!r} is not a postgresql:// URL (an SQLite "
                                    "file is store.path)")
        return url
    return _path(store.text("path", "monitor-store/monitor.sqlite"), base)


def _spool_beside(location: str, queue: _Fields) -> None:
    """No spool file given: beside an SQLite store (chosen at run time); a database URL has no
    'beside'."""
    if queue.text("policy", "block", QUEUE_POLICIES) == "spool" and location.startswith(
            URL_SCHEMES):
        raise queue.fail("spool", "give a spool file: the store is a database URL")
    return None


def _zenoh(obj: Any, source: str, base: Path, check_files: bool = True) -> ZenohConfig:
    z = _Fields(obj, "zenoh", source, {"mode", "listen", "connect", "multicast_scouting",
                                       "tls", "wait_for_router", "retry", "lease_ms"})
    endpoints = {k: z.strings(k) for k in ("listen", "connect")}
    for k, eps in endpoints.items():
        for e in eps:
            if "/" not in e:
                raise z.fail(k, f"{e!r} is not a zenoh endpoint such as tcp/127.0.0.1:7447")
    t = _Fields(z.raw("tls"), "zenoh.tls", source, {"root_ca", "certificate", "private_key",
                                                   "mtls"})
    files = {}
    for key in ("root_ca", "certificate", "private_key"):
        value = t.text(key, None, optional=True)
        if value is not None:
            value = _path(value, base)
            if check_files and not Path(value).is_file():
                raise t.fail(key, f"no such file {value!r}")
        files[key] = value
    tls = TlsConfig(**files, mtls=t.flag("mtls", False))
    if tls.mtls and not (tls.certificate and tls.private_key):
        raise t.fail("mtls", "needs certificate and private_key")
    uses_tls = any(e.startswith(("tls/", "quic/")) for eps in endpoints.values() for e in eps)
    if uses_tls and not tls.root_ca and endpoints["connect"]:
        raise t.fail("root_ca", "a tls/ endpoint to connect to needs the CA certificate")
    mode = z.text("mode", "peer", MODES)
    if mode == "client" and not endpoints["connect"]:
        raise z.fail("connect", "a client needs the router's endpoint, e.g. [tls/router:7447]")
    r = _Fields(z.raw("retry"), "zenoh.retry", source, {"initial_ms", "max_ms"})
    initial = r.number("initial_ms", 200, lo=10, integer=True)
    return ZenohConfig(mode=mode, listen=endpoints["listen"], connect=endpoints["connect"],
                       multicast_scouting=z.flag("multicast_scouting", False), tls=tls,
                       wait_for_router=z.flag("wait_for_router", True),
                       retry_initial_ms=initial,
                       retry_max_ms=r.number("max_ms", max(2000, initial), lo=initial,
                                             integer=True),
                       lease_ms=z.number("lease_ms", None, lo=500, integer=True, optional=True))


def _recovery(obj: Any, source: str) -> RecoveryConfig:
    r = _Fields(obj, "recovery", source, {"enabled", "history", "max_age"})
    return RecoveryConfig(enabled=r.flag("enabled", True),
                          history=r.number("history", 10_000, lo=0, integer=True),
                          max_age=r.number("max_age", 86400.0, lo=0, open_lo=True,
                                           optional=True) if "max_age" in r.obj else 86400.0)


def _fleet(obj: Any, source: str) -> FleetConfig:
    f = _Fields(obj, "fleet", source, {"member", "settle", "lease_s"})
    member = f.text("member", None, optional=True)
    if member is not None and (not KEY_CHUNK.match(member) or "." in member):
        raise f.fail("member", f"{member!r} is not one zenoh key chunk (letters, digits, _ -)")
    return FleetConfig(member=member, settle=f.number("settle", 1.0, lo=0),
                       lease=f.number("lease_s", 10.0, lo=0.5))


def _limits(obj: Any, where: str, source: str, default: Limits) -> Limits:
    f = _Fields(obj, where, source, {"alpha_min", "gamma_max"})
    a = f.number("alpha_min", default.alpha_min, lo=-1, hi=0, open_lo=True, optional=True) \
        if "alpha_min" in f.obj else default.alpha_min
    g = f.number("gamma_max", default.gamma_max, optional=True) \
        if "gamma_max" in f.obj else default.gamma_max
    return Limits(a, g)


def _detection(obj: Any, where: str, source: str, default: DetectionConfig) -> DetectionConfig:
    d = _Fields(obj, where, source, {"baseline_estimates", "ewma_lambda", "control_limit",
                                     "persistence", "clear_after", "min_sigma_alpha",
                                     "min_sigma_gamma", "min_change_alpha", "min_change_gamma",
                                     "limits", "element_limits", "partial_estimates"})
    limits = _limits(d.raw("limits"), f"{where}.limits", source, default.limits) \
        if d.has("limits") else default.limits
    raw_el = d.raw("element_limits", {})
    if not isinstance(raw_el, Mapping):
        raise d.fail("element_limits", "must map element ids to limits")
    element = dict(default.element_limits)
    element.update({str(e): _limits(v, f"{where}.element_limits.{e}", source, limits)
                    for e, v in raw_el.items()})
    return DetectionConfig(
        baseline_estimates=d.number("baseline_estimates", default.baseline_estimates, lo=2,
                                    integer=True),
        ewma_lambda=d.number("ewma_lambda", default.ewma_lambda, lo=0, hi=1, open_lo=True),
        control_limit=d.number("control_limit", default.control_limit, lo=0, open_lo=True),
        persistence=d.number("persistence", default.persistence, lo=1, integer=True),
        clear_after=d.number("clear_after", default.clear_after, lo=1, integer=True),
        min_sigma_alpha=d.number("min_sigma_alpha", default.min_sigma_alpha, lo=0),
        min_sigma_gamma=d.number("min_sigma_gamma", default.min_sigma_gamma, lo=0),
        min_change_alpha=d.number("min_change_alpha", default.min_change_alpha, lo=0),
        min_change_gamma=d.number("min_change_gamma", default.min_change_gamma, lo=0),
        limits=limits, element_limits=element,
        partial_estimates=d.flag("partial_estimates", default.partial_estimates),
    )


def _advisories(obj: Any, where: str, source: str, default: AdvisoryConfig) -> AdvisoryConfig:
    a = _Fields(obj, where, source, {"enabled", "significance", "persistence", "clear_after",
                                     "window", "check_interval", "rediagnose_every",
                                     "hold_seconds", "adopt", "queue", "process",
                                     "shape_noise"})
    d = default
    shape = a.number("shape_noise", d.shape_noise, lo=0, open_lo=True, optional=True) \
        if "shape_noise" in a.obj else d.shape_noise
    return AdvisoryConfig(
        enabled=a.flag("enabled", d.enabled),
        significance=a.number("significance", d.significance, lo=0, hi=0.5, open_lo=True),
        persistence=a.number("persistence", d.persistence, lo=1, integer=True),
        clear_after=a.number("clear_after", d.clear_after, lo=1, integer=True),
        window=a.number("window", d.window, lo=1, hi=100, integer=True),
        check_interval=a.number("check_interval", d.check_interval, lo=0),
        rediagnose_every=a.number("rediagnose_every", d.rediagnose_every, lo=0, integer=True),
        hold_seconds=a.number("hold_seconds", d.hold_seconds, lo=0),
        adopt=a.flag("adopt", d.adopt),
        queue=a.number("queue", d.queue, lo=1, integer=True),
        process=a.flag("process", d.process), shape_noise=shape)


def _temperature(obj: Any, where: str, source: str,
                 default: TemperatureConfig) -> TemperatureConfig:
    t = _Fields(obj, where, source, {"compensate", "channel", "min_range_c"})
    return TemperatureConfig(compensate=t.flag("compensate", default.compensate),
                             channel=t.text("channel", default.channel),
                             min_range_c=t.number("min_range_c", default.min_range_c, lo=0))


def _structure(name: str, obj: Any, source: str, base: Path, detection: DetectionConfig,
               advisories: AdvisoryConfig = AdvisoryConfig(),
               temperature: TemperatureConfig = TemperatureConfig()) -> StructureConfig:
    where = f"structures.{name}"
    if not KEY_CHUNK.match(name) or "." in name:
        raise ShmError("a structure name must be one zenoh key chunk (letters, digits, _ -)",
                       source, where)
    s = _Fields(obj, where, source, {"model", "family", "test_modes", "modes", "min_modes",
                                     "mac_min", "max_frequency_error", "expansion",
                                     "detection", "advisories", "temperature"})
    model = s.text("model", None)
    if Path(model).suffix:  # a file, not a built-in name
        model = _path(model, base)
        if not Path(model).is_file():
            raise s.fail("model", f"no such model file {model!r}")
    family = s.raw("family", "bending")
    if family in ("all", "none"):
        family = None
    elif family not in ("bending", "axial"):
        raise s.fail("family", f"must be bending, axial or all, got {family!r}")
    modes = s.raw("modes", 4)
    if isinstance(modes, int) and not isinstance(modes, bool) and modes >= 1:
        modes = tuple(range(1, modes + 1))
    elif (isinstance(modes, list) and modes and all(isinstance(m, int) and not
                                                    isinstance(m, bool) and m >= 1
                                                    for m in modes)
          and len(set(modes)) == len(modes)):
        modes = tuple(sorted(modes))
    else:
        raise s.fail("modes", "must be a count or a list of distinct mode numbers (1-based)")
    test_modes = s.number("test_modes", max(10, max(modes)), lo=1, integer=True)
    if max(modes) > test_modes:
        raise s.fail("modes", f"mode {max(modes)} is beyond test_modes ({test_modes})")
    min_modes = s.number("min_modes", min(2, len(modes)), lo=1, hi=len(modes), integer=True)
    det = _detection(s.raw("detection"), f"{where}.detection", source, detection) \
        if s.has("detection") else detection
    adv = _advisories(s.raw("advisories"), f"{where}.advisories", source, advisories) \
        if s.has("advisories") else advisories
    temp = _temperature(s.raw("temperature"), f"{where}.temperature", source, temperature) \
        if s.has("temperature") else temperature
    return StructureConfig(
        name=name, model=model, family=family, test_modes=test_modes, modes=modes,
        min_modes=min_modes, mac_min=s.number("mac_min", 0.9, lo=0, hi=1, open_lo=True),
        max_frequency_error=s.number("max_frequency_error", 0.15, lo=0, open_lo=True),
        expansion=s.text("expansion", "auto", EXPANSIONS), detection=det,
        advisories=adv, temperature=temp,
    )


def _rerun(obj: Any, source: str, base: Path) -> RerunConfig:
    r = _Fields(obj, "rerun", source, {"file", "connect", "history"})
    if "file" in r.obj and r.obj["file"] is None:
        file = None
    else:
        file = _path(r.text("file", "monitor-{run}.rrd"), base)
    connect = r.text("connect", None, optional=True)
    if connect and not connect.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise r.fail("connect", f"must be a rerun+http://host:port/proxy URL, got {connect!r}")
    return RerunConfig(file=file, connect=connect,
                       history=r.flag("history", True))
