"""``shm simulate-recordings`` and ``shm identify``."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from pathlib import Path

from shm.commands.options import in_range
from shm.commands.site import tls_arguments
from shm.errors import ShmError
from shm.estimates import DOF_PATTERN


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
                   help="channel names, one list per file in order: NAME=DOF items rename "
                        "the file's channels (.asc columns are ch1 … chN), plain names name "
                        "the columns in order; one list of NAME=DOF items serves every file")
    p.add_argument("--sample-rate", type=float,
                   help="sample rate in Hz, for any format (.asc default 40; a CSV without a "
                        "time column needs it)")
    p.add_argument("--band", metavar="LOW:HIGH",
                   help="band of interest in Hz, e.g. 0.5:20: sets the decimation and lags, "
                        "high-passes below LOW; modes are reported inside it (default: from "
                        "--model, else the record's spectral peaks)")
    p.add_argument("--model", help="model (YAML or built-in name) whose modes set the band")
    p.add_argument("--quantity", nargs="+", metavar="[NAME=]QUANTITY",
                   help="what channels measure: acceleration (default), velocity or "
                        "displacement, for all (one word) or per channel (NAME=QUANTITY); "
                        "shapes are given in acceleration")
    p.add_argument("--drop-bad-channels", action="store_true",
                   help="drop clipped, spiky and incoherent channels (default: warn, keep; "
                        "dead ones are always dropped)")
    p.add_argument("--start-time", metavar="ISO8601",
                   help="when the record started (default: the file's time column or header; "
                        "else the processing time, with a warning)")
    p.add_argument("--sequence", type=int,
                   help="sequence number of the estimate (default: the record's start, in "
                        "whole seconds since 1970, when known)")
    p.add_argument("--structure", help="structure name in the estimate (default: file name)")
    p.add_argument("--max-order", type=int, help="largest model order (default 80)")
    p.add_argument("--block-rows", type=int,
                   help="block rows of the Hankel matrix, at the record's rate (default: "
                        "from the band: lags over one period of its lowest frequency)")
    p.add_argument("--max-damping", type=float, default=0.2,
                   help="largest admissible damping ratio (default 0.2)")
    p.add_argument("--min-frequency", type=float, default=0.0, help="Hz (default 0)")
    p.add_argument("--max-frequency", type=float,
                   help="Hz (default: the band's top, at most 0.8 × Nyquist)")
    p.add_argument("--segments", type=int, default=10,
                   help="segments for the bootstrap uncertainty (default 10)")
    p.add_argument("--bootstrap", type=int, default=40,
                   help="bootstrap replicates, 0 for none (default 40)")
    p.add_argument("--parts", type=int, default=2,
                   help="consecutive parts of the record in each of which every mode must be "
                        "found again (default 2; 1 for no such check)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw each record's stabilization diagram (needs the plot extra; "
                        "several records: FILE-1.png, FILE-2.png, …)")
    p.add_argument("--rerun", metavar="FILE.rrd",
                   help="write each record's stabilization diagram to a Rerun recording")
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
    p.add_argument("--answer-timeout", type=float, default=30.0,
                   help="--publish: seconds to wait for the service's answer (default 30)")
    tls_arguments(p)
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


def check_identify_options(args) -> None:
    """The counts of ``shm identify`` within their ranges, before any recording is read:
    bootstrap replicates ≥ 0 (0: none), segments, parts, model order and block rows ≥ 1."""
    in_range(args.bootstrap, "--bootstrap", lo=0)
    in_range(args.segments, "--segments", lo=1)
    in_range(args.parts, "--parts", lo=1)
    in_range(args.max_order, "--max-order", lo=1)
    in_range(args.block_rows, "--block-rows", lo=1)


def cmd_identify(args) -> int:
    from shm.estimates import write_estimate
    from shm.identify import Criteria, identify, merge_setups
    from shm.identify.recordings import read_recording

    check_identify_options(args)
    target = _publish_target(args) if args.publish else None
    in_range(args.answer_timeout, "--answer-timeout", lo=0)
    band = _band(args.band)
    model_hz = _model_frequencies(args.model) if args.model else None
    start = _start_time(args.start_time)
    names = _channel_lists(args.recordings, args.channels)
    criteria = Criteria(max_damping=args.max_damping, min_frequency_hz=args.min_frequency,
                        max_frequency_hz=args.max_frequency)
    recordings = []
    for path, channels in zip(args.recordings, names, strict=True):
        recording = read_recording(path, channels, args.sample_rate)
        dofs = None
        if args.dofs:
            dofs = [d for d in args.dofs if d in recording.channels]
            if not dofs:
                raise ShmError("none of the --dofs channels is in this recording", path)
        recordings.append((path, recording, dofs))
    if args.json or args.output or target:  # before the work: the estimate needs DOF names
        for path, recording, dofs in recordings:
            bad = [c for c in (dofs or recording.channels) if not DOF_PATTERN.fullmatch(c)]
            if bad:
                raise ShmError(f"channel {bad[0]!r} is not named '<node>.<dof>' (e.g. n3.ux); "
                               f"name them with --channels {bad[0]}=n3.ux …", path)
    results = []
    for k, (path, recording, dofs) in enumerate(recordings, 1):
        refs = None
        if args.references:
            refs = [r for r in args.references if r in (dofs or recording.channels)]
        _progress(f"identifying {Path(path).name} ({k} of {len(recordings)}): "
                  f"{recording.n_samples} samples × {len(dofs or recording.channels)} channels")
        result = identify(recording, dofs, refs or None, max_order=args.max_order,
                          block_rows=args.block_rows, criteria=criteria,
                          n_segments=args.segments, n_bootstrap=args.bootstrap,
                          n_parts=args.parts, band=band, model_hz=model_hz,
                          drop_bad=args.drop_bad_channels,
                          quantities=_quantities(args.quantity, recording.channels),
                          progress=_progress)
        for line in result.warnings:
            print(f"warning: {Path(path).name}: {line}", file=sys.stderr)
        _diagrams(result, args, k, len(recordings))
        results.append(result)
    notes = []
    if len(results) == 1:
        result = results[0]
    else:
        _progress(f"merging {len(results)} setups")
        merged = merge_setups(results)
        result = merged.result
        notes = [f"not on every DOF: {m.frequency_hz:.4f} Hz, seen in setups "
                 f"{', '.join(str(k + 1) for k in m.seen_in)}, merged shape on "
                 f"{len(m.channels)} of {len(result.channels)} DOFs"
                 for m in merged.modes if len(m.channels) < len(result.channels)]
    structure = args.structure or Path(args.recordings[0]).stem
    starts = [r.start for _, r, _ in recordings if r.start is not None]
    when = start or (min(starts) if starts else None)
    if args.json or args.output or target:
        if when is None:
            print("warning: the record does not say when it was taken: the estimate is "
                  "stamped with the processing time (give --start-time)", file=sys.stderr)
        sequence = args.sequence if args.sequence is not None else (
            None if when is None else int(when.timestamp()))
        estimate = result.to_estimate(structure, time=when, sequence=sequence)
        if args.output:
            write_estimate(estimate, args.output)
        if args.json:
            print(estimate.to_json())
    if not args.json:
        print("\n".join([result.table(), *notes]))
    if target:  # the service's answer on stderr: stdout holds the table or the estimate
        from shm.commands.publish import send_and_report
        from shm.site.submit import Outgoing

        return send_and_report([Outgoing.of(estimate, structure)], target, 10.0,
                               args.answer_timeout, out=sys.stderr)
    return 0


def _quantities(items: list[str] | None, channels) -> dict[str, str] | None:
    """--quantity items as {channel or '*': quantity} (channels of other files are skipped)."""
    if not items:
        return None
    out = {}
    for item in items:
        name, sep, quantity = item.rpartition("=")
        if sep and not name:
            raise ShmError(f"{item!r} is not NAME=QUANTITY", "--quantity")
        if not sep or name in channels:
            out[name or "*"] = quantity
    return out


def _diagrams(result, args, k: int, n: int) -> None:
    """--plot and --rerun for the k-th of n records."""
    from shm.identify.diagram import log_diagram, plot_diagram

    def numbered(path: str) -> Path:
        p = Path(path)
        return p if n == 1 else p.with_name(f"{p.stem}-{k}{p.suffix}")

    if args.plot:
        plot_diagram(result, numbered(args.plot))
    if args.rerun:
        log_diagram(result, numbered(args.rerun))


def _progress(text: str) -> None:
    """A progress line on stderr when it is a terminal."""
    if sys.stderr.isatty():
        print(text, file=sys.stderr, flush=True)


def _band(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    lo, sep, hi = text.partition(":")
    try:
        band = (float(lo), float(hi))
        if not sep or not all(math.isfinite(v) for v in band) or not 0 <= band[0] < band[1]:
            raise ValueError
    except ValueError:
        raise ShmError(f"{text!r} is not LOW:HIGH in Hz with 0 ≤ LOW < HIGH (e.g. 0.5:20)",
                       "--band") from None
    return band


def _model_frequencies(name: str):
    """Undamped natural frequencies of the model (enough of them to cover any band)."""
    import numpy as np

    from shm.engine.modal import real_modes
    from shm.engine.model import load_model

    model = load_model(name)
    K, _, M = model.matrices()
    return np.sqrt(np.maximum(real_modes(K, M, min(model.ndof, 30)).omega2, 0)) / (2 * np.pi)


def _start_time(text: str | None):
    from datetime import UTC, datetime

    if text is None:
        return None
    try:
        when = datetime.fromisoformat(text)
    except ValueError:
        raise ShmError(f"{text!r} is not an ISO 8601 time (e.g. 2026-05-01T12:00:00Z)",
                       "--start-time") from None
    return when if when.tzinfo else when.replace(tzinfo=UTC)


def _publish_target(args):
    """--publish: where to (zenoh settings and prefix), checked before the work."""
    from shm.commands.publish import publish_target

    if not args.connect and not args.config:
        raise ShmError("give --connect ENDPOINT (e.g. tcp/127.0.0.1:7447) or --config",
                       "--publish")
    return publish_target(args)


def _channel_lists(paths: list[str], channels: list[list[str]] | None) \
        -> list[list[str] | None]:
    """--channels lists handed to the files in order; one list of NAME=DOF items serves every
    file (each takes the items that name its channels)."""
    from shm.identify.recordings import channel_names

    channels = list(channels or [])
    if len(channels) == 1 and len(paths) > 1 and isinstance(channel_names(channels[0]), dict):
        return [channels[0]] * len(paths)
    if len(channels) > len(paths):
        raise ShmError(f"{len(channels)} --channels lists for {len(paths)} files", "--channels")
    return channels + [None] * (len(paths) - len(channels))
