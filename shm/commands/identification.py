"""``shm simulate-recordings`` and ``shm identify``."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from pathlib import Path

from shm.errors import ShmError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate-recordings",
                       help="simulate ambient acceleration records of a truth model")
    p.add_argument("model", help="truth model: YAML file or built-in name (e.g. paper-beam)")
    p.add_argument("-o", "--output", required=True,
                   help="output file (.csv, .npz or .uff: UFF 58, needs pyuff)")
    p.add_argument("--duration", type=float, default=600.0, help="seconds (default 600)")
    p.add_argument("--sample-rate", type=float, default=100.0, help="Hz (default 100)")
    p.add_argument("--dofs", nargs="+", metavar="DOF",
                   help="recorded DOFs (default: all DOFs of the model)")
    p.add_argument("--excite", nargs="+", metavar="DOF",
                   help="DOFs driven by random forces (default: the recorded DOFs)")
    p.add_argument("--force-std", type=float, default=1.0,
                   help="standard deviation of each random force per sample, N (default 1)")
    p.add_argument("--lowpass", type=float, metavar="HZ",
                   help="colour the forces with a 4th-order Butterworth low-pass at HZ")
    p.add_argument("--noise", type=float, default=1.0,
                   help="sensor noise, %% of each channel's RMS (default 1)")
    p.add_argument("--seed", type=int, help="random seed (default: fresh entropy)")
    p.add_argument("--ideal-sampling", action="store_true",
                   help="sample the accelerations directly, without the anti-alias filters "
                        "(modes above Nyquist then fold into the band)")
    for coef, family in (("alpha", "stiffness"), ("beta", "mass"), ("gamma", "damping")):
        p.add_argument(f"--{coef}", action="append", default=[], metavar="ID=VALUE",
                       help=f"{family} correction of the truth model (repeatable)")
    p.add_argument("--corrections", metavar="FILE",
                   help="YAML/JSON file {alpha: {ID: VALUE}, beta: {...}, gamma: {...}}")
    p.set_defaults(func=cmd_simulate_recordings)

    p = sub.add_parser("identify", help="identify complex modes from acceleration records")
    p.add_argument("recordings", nargs="+", metavar="RECORDING",
                   help=".csv, .npz, .uff/.unv (UFF 58) or .asc file; several files are "
                        "setups of one survey, merged through the channels they share")
    p.add_argument("--dofs", nargs="+", metavar="CHANNEL", help="use only these channels")
    p.add_argument("--references", nargs="+", metavar="CHANNEL",
                   help="reference channels of the covariances (default: all)")
    p.add_argument("--channels", nargs="+", action="append", metavar="NAME",
                   help="names of the columns of an .asc file (once per .asc file, in order)")
    p.add_argument("--sample-rate", type=float, help="sample rate of .asc files (default 40)")
    p.add_argument("--structure", help="structure name in the estimate (default: file name)")
    p.add_argument("--max-order", type=int, help="largest model order (default 80)")
    p.add_argument("--block-rows", type=int, help="block rows of the Hankel matrix")
    p.add_argument("--max-damping", type=float, default=0.2,
                   help="largest admissible damping ratio (default 0.2)")
    p.add_argument("--min-frequency", type=float, default=0.0, help="Hz (default 0)")
    p.add_argument("--max-frequency", type=float,
                   help="Hz (default 0.8 × Nyquist, the passband of usual anti-alias filters)")
    p.add_argument("--segments", type=int, default=10,
                   help="segments for the bootstrap uncertainty (default 10)")
    p.add_argument("--bootstrap", type=int, default=40,
                   help="bootstrap replicates, 0 for none (default 40)")
    p.add_argument("--parts", type=int, default=2,
                   help="consecutive parts of the record in each of which every mode must be "
                        "found again (default 2; 1 for no such check)")
    p.add_argument("--json", action="store_true", help="print the shm.modal/1 estimate")
    p.add_argument("-o", "--output", help="also write the estimate to this JSON file")
    p.add_argument("--publish", action="store_true",
                   help="publish the estimate on zenoh, key <prefix>/<structure>/modal")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to publish to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--config", help="monitor config: publish to its zenoh endpoints and prefix")
    p.add_argument("--prefix", help="key prefix (default: the config's, else shm)")
    p.add_argument("--mode", default="client", choices=["client", "peer"],
                   help="zenoh session mode of the publisher (default client)")
    p.set_defaults(func=cmd_identify)


def parse_assignments(items: list[str], option: str) -> dict[str, float]:
    """``ID=VALUE`` strings as a dict; a malformed item is a ShmError naming the option."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            number = float(value)
            if not sep or not key.strip() or not math.isfinite(number):
                raise ValueError
        except ValueError:
            raise ShmError(f"{item!r} is not ID=VALUE with a finite number", option) from None
        out[key.strip()] = number
    return out


def read_corrections(path: str) -> dict[str, dict[str, float]]:
    """{alpha|beta|gamma: {ID: VALUE}} from a YAML or JSON file."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ShmError(f"cannot be read ({exc.strerror})", path) from None
    except yaml.YAMLError as exc:
        raise ShmError(f"is not valid YAML/JSON ({exc})", path) from None
    if not isinstance(data, Mapping):
        raise ShmError("must be a mapping {alpha: {...}, beta: {...}, gamma: {...}}", path)
    out: dict[str, dict[str, float]] = {}
    for coef, values in data.items():
        if coef not in ("alpha", "beta", "gamma"):
            raise ShmError("unknown key (expected alpha, beta, gamma)", path, str(coef))
        if not isinstance(values, Mapping):
            raise ShmError("must map parameter ids to numbers", path, coef)
        out[coef] = {}
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value):
                raise ShmError("must be a finite number", path, f"{coef}.{key}")
            out[coef][str(key)] = float(value)
    return out


def cmd_simulate_recordings(args) -> int:
    from shm.engine.model import load_model
    from shm.simulate.ambient import AntiAlias, ambient_model, simulate_to_file

    model = load_model(args.model)
    corrections = read_corrections(args.corrections) if args.corrections else {}
    for coef in ("alpha", "beta", "gamma"):
        corrections.setdefault(coef, {}).update(
            parse_assignments(getattr(args, coef), f"--{coef}"))
    K, C, M = model.matrices(**corrections)
    outputs = args.dofs or list(model.dofs)
    amb = ambient_model(K, C, M, model.dofs, args.sample_rate, inputs=args.excite or outputs,
                        outputs=outputs, force_std=args.force_std, lowpass_hz=args.lowpass,
                        anti_alias=None if args.ideal_sampling else AntiAlias())
    summary = simulate_to_file(amb, args.duration, args.output, args.noise, args.seed)
    print(f"wrote {summary.path}: {summary.n_samples} samples × {len(summary.channels)} "
          f"channels at {summary.sample_rate:g} Hz ({summary.n_samples / summary.sample_rate:g} s"
          f", noise {args.noise:g} % of RMS)")
    return 0


def cmd_identify(args) -> int:
    from shm.estimates import write_estimate
    from shm.identify import Criteria, identify, merge_setups
    from shm.identify.recordings import read_recording

    target = _publish_target(args) if args.publish else None
    names = _asc_channel_names(args.recordings, args.channels)
    criteria = Criteria(max_damping=args.max_damping, min_frequency_hz=args.min_frequency,
                        max_frequency_hz=args.max_frequency)
    results = []
    for path, channels in zip(args.recordings, names, strict=True):
        is_asc = Path(path).suffix.lower() == ".asc"
        recording = read_recording(path, channels, args.sample_rate if is_asc else None)
        dofs = None
        if args.dofs:
            dofs = [d for d in args.dofs if d in recording.channels]
            if not dofs:
                raise ShmError("none of the --dofs channels is in this recording", path)
        refs = None
        if args.references:
            refs = [r for r in args.references if r in (dofs or recording.channels)]
        results.append(identify(recording, dofs, refs or None, max_order=args.max_order,
                                block_rows=args.block_rows, criteria=criteria,
                                n_segments=args.segments, n_bootstrap=args.bootstrap,
                                n_parts=args.parts))
    notes = []
    if len(results) == 1:
        result = results[0]
    else:
        merged = merge_setups(results)
        result = merged.result
        notes = [f"not on every DOF: {m.frequency_hz:.4f} Hz, seen in setups "
                 f"{', '.join(str(k + 1) for k in m.seen_in)}, merged shape on "
                 f"{len(m.channels)} of {len(result.channels)} DOFs"
                 for m in merged.modes if len(m.channels) < len(result.channels)]
    structure = args.structure or Path(args.recordings[0]).stem
    if args.json or args.output or target:
        try:
            estimate = result.to_estimate(structure)
        except ShmError as exc:
            raise ShmError(f"{exc.message} (name the channels '<node>.<dof>', e.g. with "
                           f"--channels for .asc files)", exc.source, exc.field) from None
        if args.output:
            write_estimate(estimate, args.output)
        if args.json:
            print(estimate.to_json())
        if target:
            _publish(estimate, *target)
    if not args.json:
        print("\n".join([result.table(), *notes]))
    return 0


def _publish_target(args) -> tuple[tuple[str, ...], str, str]:
    """(endpoints, prefix, mode) from --connect/--config/--prefix, checked before the work."""
    connect, prefix = list(args.connect), args.prefix
    if args.config:
        from shm.monitor.config import load_config

        cfg = load_config(args.config)
        prefix = prefix or cfg.key_prefix
        connect = connect or [e.replace("0.0.0.0", "127.0.0.1") for e in cfg.zenoh.listen]
    if not connect:
        raise ShmError("give --connect ENDPOINT (e.g. tcp/127.0.0.1:7447) or --config",
                       "--publish")
    return tuple(connect), prefix or "shm", args.mode


def _publish(estimate, connect: tuple[str, ...], prefix: str, mode: str,
             wait_s: float = 10.0) -> None:
    """Put one estimate on ``<prefix>/<structure>/modal`` (congestion control BLOCK) once a
    subscriber matches the key; none within ``wait_s`` is an error, not a silent loss. (A
    one-shot process keeps no publisher cache: it is gone before anyone could ask it.)"""
    from shm.monitor.config import ZenohConfig
    from shm.site.intake import estimate_publisher, wait_for_subscriber
    from shm.site.transport import open_session

    key = f"{prefix}/{estimate.structure}/modal"
    session = open_session(ZenohConfig(mode=mode, connect=connect))
    try:
        if not wait_for_subscriber(session, key, wait_s):
            raise ShmError(f"no subscriber on {key} at {', '.join(connect)} within "
                           f"{wait_s:g} s (is the service running?)", "--publish")
        estimate_publisher(session, key, cache=0).put(estimate.to_json().encode())
        print(f"published to {key}", file=sys.stderr)
    finally:
        session.close()


def _asc_channel_names(paths: list[str], channels: list[list[str]] | None) \
        -> list[list[str] | None]:
    """--channels lists handed to the .asc files in order (None for other files)."""
    channels = list(channels or [])
    out: list[list[str] | None] = []
    for path in paths:
        if Path(path).suffix.lower() == ".asc":
            out.append(channels.pop(0) if channels else None)
        else:
            out.append(None)
    if channels:
        raise ShmError("more --channels lists than .asc files", "--channels")
    return out
