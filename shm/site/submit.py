"""Send estimates to the service and hear its answer to each (``shm publish``, ``shm identify
--publish``): accepted (with the update's status), rejected (with the reason) or unanswered.

The service answers every estimate it processes on the structure's keys (``p`` the prefix,
``s`` the structure): an accepted one on ``p/s/updates`` (structure, sequence, time, status,
reason, charted, alarms), a rejected one on ``p/s/rejected`` (structure, key, reason, size). So
:func:`submit` subscribes to both *before* it publishes (a subscription declared after the answer
went out hears nothing), publishes each estimate once a subscriber matches its key, and matches
what comes back, in publication order (the service processes one key's estimates in the order
they arrive):

- an update by (structure, sequence, time) — the estimate's own, as the service formats them
  (no sequence: −1);
- a rejection by structure, key and payload size, and by sequence when its reason names one
  (``<s> estimate <sequence>: …``; a rejection carries no sequence field of its own).

A duplicate (same structure, sequence and time as an estimate the service already holds) gets
no answer at all; the service counts it. So while answers are outstanding :func:`submit` asks
the structure's state every ``POLL`` s: once the service has received at least as many messages
as were sent it, and its duplicate count rose by at least as many as are still outstanding, those
are duplicates (after ``GRACE`` s for answers still in flight). Whatever is left after
``answer_s`` is unanswered — never taken as accepted.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from shm.errors import ShmError
from shm.estimates import ModalEstimate, format_time

POLL = 0.5  # s between state queries while answers are outstanding
GRACE = 1.0  # s for answers in flight once the state shows everything processed
ACCEPTED, REJECTED, DUPLICATE, UNANSWERED = "accepted", "rejected", "duplicate", "unanswered"


@dataclass(frozen=True)
class Outgoing:
    """One estimate to send: where it came from (a file name, ``-``), parsed, and its bytes."""

    source: str
    estimate: ModalEstimate
    payload: bytes

    @property
    def structure(self) -> str:
        return self.estimate.structure

    @property
    def sequence(self) -> int:
        """The sequence as the service records it (−1: the estimate gives none)."""
        return -1 if self.estimate.sequence is None else self.estimate.sequence

    @property
    def time(self) -> str:
        return format_time(self.estimate.time)

    @classmethod
    def of(cls, estimate: ModalEstimate, source: str = "estimate") -> Outgoing:
        return cls(source, estimate, estimate.to_json().encode())


@dataclass
class Answer:
    """What the service said about one estimate."""

    sent: Outgoing
    outcome: str = UNANSWERED
    body: dict[str, Any] = field(default_factory=dict)  # the update or rejection as published
    note: str = ""  # why unanswered or a duplicate

    @property
    def ok(self) -> bool:
        """Accepted now, or before (a duplicate of an accepted estimate)."""
        return self.outcome in (ACCEPTED, DUPLICATE)

    def label(self) -> str:
        s = self.sent
        if s.estimate.sequence is None:
            return f"{s.structure} (no sequence, {s.time})"
        return f"{s.structure} {s.sequence}"

    def line(self) -> str:
        """One line: ``accepted: paper-beam 17 (updated, charted)``, ``rejected: … reason``."""
        b = self.body
        if self.outcome == ACCEPTED:
            parts = [str(b.get("status"))]
            if b.get("status") != "updated" and b.get("reason"):
                parts[0] += f": {b['reason']}"
            parts.append("charted" if b.get("charted") else "not charted")
            if b.get("alarms"):
                parts.append("active alarms: " + ", ".join(
                    " ".join(str(x) for x in a) for a in b["alarms"]))
            return f"{ACCEPTED}: {self.label()} ({', '.join(parts)})"
        if self.outcome == REJECTED:  # without the reason's own "<s> estimate <n>: " prefix
            reason = str(b.get("reason", "?"))
            for head in (f"{self.sent.structure} estimate {self.sent.sequence}: ",
                         f"{self.sent.structure} estimate: "):
                reason = reason.removeprefix(head)
            return f"{REJECTED}: {self.label()}: {reason}"
        return f"{self.outcome}: {self.label()} ({self.note})"

    def to_dict(self) -> dict[str, Any]:
        s = self.sent
        out: dict[str, Any] = {"source": s.source, "structure": s.structure,
                               "sequence": s.estimate.sequence, "time": s.time,
                               "answer": self.outcome}
        if self.outcome == ACCEPTED:
            out.update({k: self.body.get(k) for k in ("status", "reason", "charted", "alarms")})
        elif self.outcome == REJECTED:
            out["reason"] = self.body.get("reason")
        else:
            out["note"] = self.note
        return out


class _Ears:
    """Subscribers on each structure's ``updates`` and ``rejected`` keys, collecting bodies."""

    def __init__(self, session, prefix: str, structures: Sequence[str]):
        self.heard: list[tuple[str, dict[str, Any]]] = []
        self.cv = threading.Condition()
        self.subs = [session.declare_subscriber(f"{prefix}/{s}/{leaf}", self._on(leaf))
                     for s in structures for leaf in ("updates", "rejected")]

    def _on(self, leaf: str):
        def on_sample(sample) -> None:
            try:
                body = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            if isinstance(body, dict):
                with self.cv:
                    self.heard.append((leaf, body))
                    self.cv.notify_all()
        return on_sample

    def take(self, timeout: float) -> list[tuple[str, dict[str, Any]]]:
        with self.cv:
            if not self.heard:
                self.cv.wait(timeout)
            out, self.heard = self.heard, []
        return out

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def _match(leaf: str, body: dict[str, Any], pending: list[Answer], prefix: str) -> None:
    """Give ``body`` to the first pending estimate it answers (in publication order)."""
    structure = body.get("structure")
    for answer in pending:
        s = answer.sent
        if s.structure != structure:
            continue
        if leaf == "updates":
            hit = body.get("sequence") == s.sequence and body.get("time") == s.time
        else:
            reason = str(body.get("reason", ""))
            named = reason.startswith(f"{structure} estimate ") and reason[
                len(structure) + 10:].split(":", 1)[0].isdigit()
            hit = (body.get("key") == f"{prefix}/{structure}/modal"
                   and body.get("size") == len(s.payload)
                   and (not named or reason.startswith(f"{structure} estimate {s.sequence}:")))
        if hit:
            answer.outcome = ACCEPTED if leaf == "updates" else REJECTED
            answer.body = body
            pending.remove(answer)
            return


def _counters(session, prefix: str, structure: str) -> dict[str, int] | None:
    """The structure's counters from the service's state queryable (None: no reply)."""
    for reply in session.get(f"{prefix}/{structure}/state", timeout=2.0):
        if reply.ok is not None:
            try:
                return dict(json.loads(reply.ok.payload.to_bytes())["counters"])
            except (ValueError, KeyError, TypeError):
                return None
    return None


def submit(session, prefix: str, estimates: Sequence[Outgoing], wait_s: float = 10.0,
           answer_s: float = 30.0, where: str = "zenoh") -> list[Answer]:
    """Publish ``estimates`` on ``<prefix>/<structure>/modal`` and return the service's answer
    to each, in order. No subscriber on a key within ``wait_s`` is an error (ShmError naming
    ``where``): a one-shot process keeps no publisher cache, so a put nobody hears is lost."""
    from shm.site.intake import estimate_publisher, wait_for_subscriber

    structures = list(dict.fromkeys(o.structure for o in estimates))
    answers = [Answer(o) for o in estimates]
    ears = _Ears(session, prefix, structures)
    publishers: list = []
    before: dict[str, dict[str, int] | None] = {}
    try:
        for s in structures:
            key = f"{prefix}/{s}/modal"
            if not wait_for_subscriber(session, key, wait_s):
                raise ShmError(f"no subscriber on {key} within {wait_s:g} s (is the service "
                               "running?)", where)
        before = {s: _counters(session, prefix, s) for s in structures}
        pubs = {s: estimate_publisher(session, f"{prefix}/{s}/modal", cache=0)
                for s in structures}
        publishers = list(pubs.values())
        for o in estimates:
            pubs[o.structure].put(o.payload)
        _collect(session, prefix, ears, answers, before, answer_s)
    finally:
        for pub in publishers:
            pub.undeclare()
        ears.close()
    for a in answers:
        if a.outcome == UNANSWERED and not a.note:
            a.note = f"no answer within {answer_s:g} s"
            if before.get(a.sent.structure) is None:  # e.g. a publisher's certificate
                a.note += "; nor could its state be read from here, so a duplicate " \
                          "(which gets no answer) cannot be told apart"
    return answers


def _collect(session, prefix: str, ears: _Ears, answers: list[Answer],
             before: dict[str, dict[str, int] | None], answer_s: float) -> None:
    pending = list(answers)
    sent = {s: sum(a.sent.structure == s for a in answers) for s in before}
    deadline = time.monotonic() + answer_s
    polled, settled = time.monotonic(), {}  # structure → when its state showed all processed
    while pending and time.monotonic() < deadline:
        for leaf, body in ears.take(min(POLL, max(0.0, deadline - time.monotonic()))):
            _match(leaf, body, pending, prefix)
        if not pending or time.monotonic() - polled < POLL:
            continue
        polled = time.monotonic()
        for s in {a.sent.structure for a in pending}:
            start = before.get(s)
            now = _counters(session, prefix, s) if start is not None else None
            if now is None:
                continue
            pending_s = [a for a in pending if a.sent.structure == s]
            done = now.get("received", 0) - start.get("received", 0) >= sent[s]
            dups = now.get("duplicates", 0) - start.get("duplicates", 0)
            if not (done and dups >= len(pending_s)):
                settled.pop(s, None)
                continue
            settled.setdefault(s, polled)
            if polled - settled[s] >= GRACE:
                for a in pending_s:
                    a.outcome = DUPLICATE
                    a.note = "the service already holds an estimate of this structure, " \
                             "sequence and time: it kept that one and ignored this"
                    pending.remove(a)
