"""One message through the stages: decode → validate → dedupe → pair → update → detect.

:class:`Pipeline` holds the structures, their detectors and the counters; it does no I/O except
asking the store whether an estimate was already recorded. The worker turns its outcomes into a
store batch, then publishes and draws them.
"""

from __future__ import annotations

import logging
import time as _time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from shm.estimates import format_time
from shm.monitor.config import MonitorConfig
from shm.monitor.detect import Alert, Detector
from shm.monitor.stages import (
    Monitored,
    Rejected,
    UpdateOutcome,
    decode,
    pair,
    run_update,
    structure_of_key,
    validate,
)

log = logging.getLogger(__name__)
COUNTERS = ("received", "accepted", "updated", "unusable", "rejected", "duplicates")


@dataclass(frozen=True)
class Message:
    """A sample as the zenoh callback hands it over."""

    key: str
    payload: bytes
    received: float  # time.time() at arrival


@dataclass
class Accepted:
    """An estimate that passed validation: its record (updated or unusable) and alerts."""

    structure: str
    sequence: int
    time: str
    record: dict[str, Any]
    payload: str
    alerts: list[Alert] = field(default_factory=list)
    received: float = 0.0

    @property
    def status(self) -> str:
        return self.record["status"]

    def row(self) -> dict[str, Any]:
        return {"structure": self.structure, "sequence": self.sequence, "time": self.time,
                "received": self.record["received"], "status": self.status,
                "reason": self.record["reason"], "record": self.record,
                "payload": self.payload, "alerts": [a.to_dict() for a in self.alerts]}


@dataclass
class Refused:
    """A rejected message and why (``structure`` from its key, when the key names one)."""

    structure: str | None
    key: str
    reason: str
    size: int
    received: float = 0.0

    def row(self) -> dict[str, Any]:
        return {"structure": self.structure, "key": self.key, "reason": self.reason,
                "size": self.size, "received": iso(self.received)}


@dataclass
class Duplicate:
    structure: str
    sequence: int
    time: str


Outcome = Accepted | Refused | Duplicate


def iso(t: float) -> str:
    return format_time(datetime.fromtimestamp(t, UTC))


class Pipeline:
    """Stages of every structure, with their detectors and counters."""

    def __init__(self, cfg: MonitorConfig, structures: Mapping[str, Monitored],
                 seen: Callable[[str, int, str], bool],
                 detectors: Mapping[str, Detector] | None = None,
                 counters: Mapping[str, Mapping[str, int]] | None = None):
        self.cfg = cfg
        self.structures = dict(structures)
        self.seen = seen
        self.detectors = dict(detectors or {})
        for name, m in self.structures.items():
            self.detectors.setdefault(name, Detector(name, m.elements, m.cfg.detection))
        self.counters: dict[str, Counter] = {n: Counter() for n in self.structures}
        for name, c in (counters or {}).items():
            if name in self.counters:
                self.counters[name].update(c)
        self.unknown = Counter()  # rejections whose key names no configured structure
        self._pending: set[tuple[str, int, str]] = set()  # accepted, not yet committed
        self._last: dict[str, UpdateOutcome] = {}  # last usable update: warm start

    def adopt(self, structure: str, detector: Detector, counters: Mapping[str, int]) -> None:
        """Continue ``structure`` from stored state (a fleet member taking it over)."""
        self.detectors[structure] = detector
        self.counters[structure] = Counter(counters)
        self._last.pop(structure, None)

    def committed(self) -> None:
        """The last batch is in the store: forget its keys."""
        self._pending.clear()

    def process(self, msg: Message) -> Outcome:
        """Run one message through every stage (never raises)."""
        structure = structure_of_key(msg.key, self.cfg.key_prefix)
        counts = self.counters.get(structure) if structure else None
        if counts is not None:
            counts["received"] += 1
        try:
            out = self._stages(msg, structure)
        except Rejected as exc:
            out = Refused(structure, msg.key, exc.reason, len(msg.payload), msg.received)
        except Exception as exc:  # a bug must not stop the service: reject and log
            log.exception("internal error on a message from %s", msg.key)
            out = Refused(structure, msg.key, f"internal error: {type(exc).__name__}: {exc}",
                          len(msg.payload), msg.received)
        if isinstance(out, Refused):
            if counts is not None:
                counts["rejected"] += 1
            else:
                self.unknown["rejected"] += 1
            log.info("rejected %s: %s", msg.key, out.reason)
        elif isinstance(out, Duplicate):
            counts["duplicates"] += 1
        else:
            counts["accepted"] += 1
            counts[out.status] += 1
        return out

    def _stages(self, msg: Message, structure: str | None) -> Outcome:
        if structure is None:
            raise Rejected(f"key {msg.key!r} is not {self.cfg.key_prefix}/<structure>/modal")
        monitored = self.structures.get(structure)
        if monitored is None:
            raise Rejected(f"unknown structure {structure!r} (monitored: "
                           f"{', '.join(sorted(self.structures))})")
        source = f"{structure} estimate"
        estimate = decode(msg.payload, source, self.cfg.max_message_bytes)
        if estimate.sequence is not None:
            source = f"{structure} estimate {estimate.sequence}"
        measurement = validate(estimate, structure, monitored, source)
        sequence = -1 if estimate.sequence is None else estimate.sequence
        time = format_time(estimate.time)
        key = (structure, sequence, time)
        if key in self._pending or self.seen(*key):
            return Duplicate(structure, sequence, time)
        self._pending.add(key)
        pairing = pair(measurement, estimate.dofs, monitored)
        result = run_update(monitored, measurement, pairing, self.cfg.fit,
                            self._last.get(structure))
        if result.usable:
            self._last[structure] = result
        record: dict[str, Any] = {
            "structure": structure, "sequence": sequence, "time": time,
            "received": iso(msg.received), "status": result.status, "reason": result.reason,
            "pairing": pairing.to_dict(), "alpha": result.alpha, "gamma": result.gamma,
            "residual": result.residual, "expansion": result.expansion, "fit": result.fit,
            "seconds": result.seconds,
        }
        alerts = self._detect(monitored, record, pairing.missing)
        return Accepted(structure, sequence, time, record, _text(msg.payload), alerts,
                        msg.received)

    def _detect(self, monitored: Monitored, record: dict[str, Any],
                missing: tuple[int, ...]) -> list[Alert]:
        det = self.detectors[monitored.name]
        alerts: list[Alert] = []
        if record["status"] != "updated":
            note = "not charted: unusable"
        elif missing:
            note = (f"not charted: mode(s) {list(missing)} did not pair; the charts are "
                    f"learned on modes {list(monitored.cfg.modes)}")
        else:
            alerts = det.observe({"alpha": record["alpha"], "gamma": record["gamma"]},
                                 record["time"], record["sequence"])
            note = None
        record["detection"] = {"charted": note is None, "note": note,
                               "learning": det.learning, "estimates_charted": det.used}
        record["charts"] = det.chart_values()
        record["alarms"] = [list(a) for a in det.active()]
        record["alerts"] = [a.to_dict() for a in alerts]
        for a in alerts:
            log.warning("%s %s %s %s alarm %s at %s (sequence %d): EWMA %.4g beyond %.4g",
                        a.structure, a.element, a.parameter, a.kind, a.state, a.time,
                        a.sequence, a.value, a.threshold)
        return alerts

    # -- state ----------------------------------------------------------------------------

    def state(self, structure: str, dropped: int = 0) -> dict[str, Any]:
        """Every element's current state, as the queryable answers it."""
        det = self.detectors[structure]
        return {"structure": structure, "time": iso(_time.time()),
                "counters": dict(self.counters[structure]), "dropped": dropped,
                "learning": det.learning, "estimates_charted": det.used,
                "elements": det.state(),
                "active_alarms": [{"element": e, "parameter": p, "kind": k}
                                  for e, p, k in det.active()]}

    def snapshot(self, structure: str) -> tuple[dict, dict]:
        """(detector state, counters) to store with the batch."""
        return self.detectors[structure].to_dict(), dict(self.counters[structure])


def _text(payload: bytes) -> str:
    return payload.decode("utf-8", errors="replace")
