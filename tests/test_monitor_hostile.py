"""Hostile input, bounded: every number range-checked, time monotonic per structure, a
sequence reused with another time refused, and internal errors logged once per kind per minute
— never a traceback per message. Each case leaves the charts and the baseline untouched."""

from __future__ import annotations

import copy
import json
import logging
import time

import pytest

import shm.monitor.pipeline as pipeline_module
from shm.estimates import MAX_DOFS, Budget
from shm.monitor.config import config_from_dict
from shm.monitor.pipeline import Accepted, Message, Pipeline, Refused
from shm.monitor.stages import Monitored
from shm.simulate.estimates import Scenario, Simulator


@pytest.fixture()
def pipe():
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}},
                            "advisories": {"enabled": False}})
    p = Pipeline(cfg, {"paper-beam": Monitored.build(cfg.structures["paper-beam"])},
                 lambda *a: False)
    sim = Simulator(Scenario(count=20, seed=1))
    good = [sim.estimate(k).to_dict() for k in range(8)]
    for doc in good[:4]:
        assert isinstance(send(p, doc), Accepted)
    return p, good


def send(pipe, doc):
    payload = doc if isinstance(doc, bytes) else json.dumps(doc).encode()
    return pipe.process(Message("shm/paper-beam/modal", payload, time.time()))


def _with(doc, sequence, **changes):
    out = copy.deepcopy(doc)
    out["sequence"] = sequence
    out.update(changes)
    return out


def _mode(doc, sequence, **changes):
    out = _with(doc, sequence)
    out["modes"][0].update(changes)
    return out


HUGE = str(10**400)


@pytest.mark.parametrize(("make", "reason"), [
    (lambda g: _with(g[4], 2**63), "sequence: must be an integer from 0 to 2⁶³ − 1"),
    (lambda g: _with(g[4], 50, time="0001-01-01T00:00:00+01:00"), "not a plausible time"),
    (lambda g: _with(g[4], 51, time="9999-12-31T23:59:59Z"), "not a plausible time"),
    (lambda g: _with(g[4], 52, time="2099-01-01T00:00:00Z"), "after its receipt"),
    (lambda g: _with(g[1], 1, time="2020-01-01T05:00:00Z"), "1 was received with time"),
    (lambda g: _mode(g[4], 53, eigenvalue=[-1.0, 1e300]), "out of range"),
    (lambda g: _mode(g[4], 54, eigenvalue=[-1.0, 1e20]), "outside"),
    (lambda g: _mode(g[4], 55, eigenvalue=[-1.0, 1e-3]), "outside"),
    (lambda g: _mode(g[4], 58, eigenvalue=[3.1, 268.5]), "modes[0].eigenvalue: real part +3.1 > 0 "
     "means negative damping"),
    (lambda g: _with(g[4], 56, modes=g[4]["modes"][:1] * 40), "40 modes, more than"),
    (lambda g: json.dumps(_with(g[4], 57)).replace(
        str(g[4]["modes"][0]["eigenvalue"][1]), HUGE, 1).encode(), "out of range"),
])
def test_hostile_estimates_are_refused_with_a_reason_and_leave_the_charts(pipe, make, reason):
    p, good = pipe
    used = p.detectors["paper-beam"].used
    out = send(p, make(good))
    assert isinstance(out, Refused) and reason in out.reason, out
    assert "internal error" not in out.reason
    assert p.detectors["paper-beam"].used == used
    assert isinstance(send(p, good[4]), Accepted)  # and the stream goes on


def test_an_absurd_shape_entry_is_refused(pipe):
    p, good = pipe
    doc = _with(good[4], 60)
    doc["modes"][0]["shape"][0] = [1e300, 0.0]
    out = send(p, doc)
    assert isinstance(out, Refused) and "shape[0]" in out.reason and "out of range" in out.reason


def test_time_going_backwards_is_recorded_not_charted(pipe):
    p, good = pipe
    used = p.detectors["paper-beam"].used
    counts = dict(p.counters["paper-beam"])
    out = send(p, _with(good[4], 70, time="1990-01-01T00:00:00Z"))
    assert isinstance(out, Accepted) and out.status == "updated"
    assert not out.record["detection"]["charted"]
    assert "before the last charted estimate" in out.record["detection"]["note"]
    assert p.detectors["paper-beam"].used == used
    late = send(p, _with(good[2], 71, time=good[2]["time"].replace("04:00", "04:30")))
    assert isinstance(late, Accepted) and not late.record["detection"]["charted"]
    assert send(p, good[4]).record["detection"]["charted"]  # in order again: charted
    after = p.counters["paper-beam"]  # each estimate not charted is counted by its reason
    assert after["not_charted_late"] - counts.get("not_charted_late", 0) == 2
    assert after["charted"] - counts.get("charted", 0) == 1
    assert p.state("paper-beam")["counters"]["not_charted_late"] == after["not_charted_late"]


def test_a_backfill_charts_late_estimates_when_asked():
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}},
                            "advisories": {"enabled": False}, "backfill": True})
    p = Pipeline(cfg, {"paper-beam": Monitored.build(cfg.structures["paper-beam"])},
                 lambda *a: False)
    sim = Simulator(Scenario(count=4, seed=1))
    docs = [sim.estimate(k).to_dict() for k in range(3)]
    for doc in (docs[2], docs[0], docs[1]):
        assert send(p, doc).record["detection"]["charted"]


def test_internal_errors_are_logged_once_per_kind_per_minute(pipe, monkeypatch, caplog):
    p, good = pipe

    def broken(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(pipeline_module, "pair", broken)
    with caplog.at_level(logging.ERROR, logger="shm.monitor.pipeline"):
        outs = [send(p, _with(good[4], 100 + k)) for k in range(200)]
    assert all(isinstance(o, Refused) and "internal error: RuntimeError" in o.reason
               for o in outs)
    lines = [r for r in caplog.records if "internal error" in r.getMessage()]
    assert len(lines) == 1 and lines[0].exc_info is not None  # one traceback, then silence
    p._errors["RuntimeError"] = (time.monotonic() - 61, 199)  # a minute later: one line
    with caplog.at_level(logging.ERROR, logger="shm.monitor.pipeline"):
        send(p, _with(good[4], 400))
    last = [r for r in caplog.records if "internal error" in r.getMessage()][-1]
    assert "199 more since the last report" in last.getMessage() and last.exc_info is None


LIMIT = 1_000_000  # max_message_bytes' default, the pipe's


def largest(make, limit: int = LIMIT) -> bytes:
    """``make(n)`` for the largest n whose message fits in ``limit`` bytes (sizes grow
    linearly in n)."""
    small, big = len(make(1000)), len(make(2000))
    n = 1000 + int((limit - small) * 1000 / (big - small))
    while len(make(n)) > limit:
        n -= 1 + n // 1000
    out = make(n)
    assert 0.99 * limit < len(out) <= limit
    return out


def many_dofs(doc, sequence: int, last: str | None = None, shape_tail=None,
              names: str = "x{}.uy"):
    """``doc`` measured at n DOFs (each mode's shape with them), its last DOF ``last``
    (None: a new name) and its last shape entry ``shape_tail`` (None: a number pair)."""
    def make(n: int) -> bytes:
        out = _with(doc, sequence)
        out["dofs"] = [names.format(k) for k in range(n)]
        if last is not None:
            out["dofs"][-1] = last if last != "repeat" else out["dofs"][-2]
        for mode in out["modes"]:
            mode["shape"] = [[0.1, -0.02]] * n
            if shape_tail is not None:
                mode["shape"][-1] = shape_tail
        return json.dumps(out, separators=(",", ":")).encode()
    return make


def names_only(doc, sequence: int):
    """The most DOF names a message may hold (MAX_DOFS), the last a repeat, no modes, and
    ``n`` bytes of an extra field."""
    def make(n: int) -> bytes:
        out = _with(doc, sequence, dofs=[f"{k}.x" for k in range(MAX_DOFS)], modes=[])
        out["dofs"][-1] = out["dofs"][-2]
        out["note"] = "x" * n
        return json.dumps(out, separators=(",", ":")).encode()
    return make


@pytest.mark.parametrize(("make", "reason"), [
    (lambda g: largest(many_dofs(g[4], 80, "repeat")), "appears more than once (first as dofs["),
    (lambda g: largest(names_only(g[4], 81)), "appears more than once (first as dofs["),
    (lambda g: largest(many_dofs(g[4], 82, "x.u-y")), "'x.u-y' is not a DOF name"),
    (lambda g: largest(many_dofs(g[4], 83, shape_tail=[0.1, "0"])), "must be a number"),
    (lambda g: largest(many_dofs(g[4], 84, shape_tail=[0.1])), "must be a pair"),
    (lambda g: largest(many_dofs(g[4], 85)), "unknown DOF 'x0.uy'"),
    (lambda g: largest(many_dofs(g[4], 86, names="n1.u{}")), "unknown DOF 'n1.u0'"),
])
def test_messages_at_the_size_limit_are_refused_naming_the_field(pipe, make, reason):
    """Bad at their very end, the most a message can hold (each check linear in its size:
    benchmarks/bench_parse.py measures how long they take)."""
    p, good = pipe
    used = p.detectors["paper-beam"].used
    rejected = p.counters["paper-beam"]["rejected"]
    out = send(p, make(good))
    assert isinstance(out, Refused) and reason in out.reason, out.reason[:300]
    assert "internal error" not in out.reason and len(out.reason) < 300
    assert p.counters["paper-beam"]["rejected"] == rejected + 1
    assert p.detectors["paper-beam"].used == used
    assert isinstance(send(p, good[4]), Accepted)


def test_a_message_over_the_decode_budget_is_refused_and_counted(pipe, monkeypatch):
    p, good = pipe
    now = [0.0]

    def clock() -> float:  # a second passes at every reading: the budget (0.25 s) is spent
        now[0] += 1.0
        return now[0]

    monkeypatch.setattr(pipeline_module, "Budget", lambda s: Budget(s, clock=clock))
    assert p.cfg.max_decode_seconds == 0.25
    used = p.detectors["paper-beam"].used
    out = send(p, _with(good[4], 90))
    assert isinstance(out, Refused), out
    assert out.reason == ("paper-beam estimate: took 1000 ms to decode and validate (at JSON "
                          "decoding), more than the budget of 250 ms (max_decode_seconds)")
    counts = p.counters["paper-beam"]
    assert counts["over_budget"] == 1 and p.state("paper-beam")["counters"]["over_budget"] == 1
    assert p.detectors["paper-beam"].used == used
    monkeypatch.undo()
    assert isinstance(send(p, _with(good[4], 90)), Accepted)  # refused, not recorded as seen
