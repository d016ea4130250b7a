"""The monitor's stages one by one, without zenoh: config, detection, stages, store, queue."""

from __future__ import annotations

import json
import random
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from shm.errors import ShmError
from shm.monitor.config import DetectionConfig, config_from_dict, load_config
from shm.monitor.detect import Detector
from shm.monitor.pipeline import Accepted, Duplicate, Message, Pipeline, Refused
from shm.monitor.stages import Monitored, Rejected, decode, pair, structure_of_key, validate
from shm.monitor.store import Batch, open_store
from shm.simulate.estimates import BAD_KINDS, Scenario, Simulator
from shm.site.transport import HandOver

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def beam() -> Monitored:
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}}})
    return Monitored.build(cfg.structures["paper-beam"])


# ----------------------------------------------------------------------------- config

def test_example_config_loads():
    cfg = load_config(ROOT / "config" / "monitor.yaml")
    beam = cfg.structures["paper-beam"]
    assert beam.modes == (1, 2, 3, 4) and cfg.key_prefix == "shm"
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7447",) and not cfg.zenoh.multicast_scouting


@pytest.mark.parametrize("data, field", [
    ({"structures": {}}, "structures"),
    ({"structures": {"b": {"model": "paper-beam", "mac_min": 1.5}}}, "structures.b.mac_min"),
    ({"structures": {"b": {"model": "paper-beam", "modes": [0]}}}, "structures.b.modes"),
    ({"structures": {"b": {"model": "nope.yaml"}}}, "structures.b.model"),
    ({"structures": {"b": {"model": "paper-beam", "expansion": "magic"}}},
     "structures.b.expansion"),
    ({"structures": {"b": {"model": "paper-beam"}}, "zenoh": {"mode": "router2"}},
     "zenoh.mode"),
    ({"structures": {"b": {"model": "paper-beam"}}, "zenoh": {"tls": {"root_ca": "x.pem"}}},
     "zenoh.tls.root_ca"),
    ({"structures": {"b": {"model": "paper-beam"}}, "detection": {"persistence": 0}},
     "detection.persistence"),
    ({"structures": {"b": {"model": "paper-beam"}}, "detection": {"ewma_lambda": "x"}},
     "detection.ewma_lambda"),
    ({"structures": {"b": {"model": "paper-beam"}}, "bogus": 1}, "bogus"),
    ({"structures": {"b": {"model": "paper-beam"}}, "max_decode_seconds": 0},
     "max_decode_seconds"),
    ({"structures": {"b": {"model": "paper-beam"}}, "max_decode_seconds": "1s"},
     "max_decode_seconds"),
    ({"structures": {"b": {"model": "paper-beam"}}, "rerun": {"connect": "http://x"}},
     "rerun.connect"),
])
def test_config_errors_name_file_and_field(data, field):
    with pytest.raises(ShmError) as err:
        config_from_dict(data, "monitor.yaml")
    assert str(err.value).startswith(f"monitor.yaml: {field}: ")


def test_config_file_errors(tmp_path):
    bad = tmp_path / "m.yaml"
    bad.write_text("structures: [\n")
    with pytest.raises(ShmError, match="m.yaml: is not valid YAML"):
        load_config(bad)
    with pytest.raises(ShmError, match="cannot be read"):
        load_config(tmp_path / "missing.yaml")


# ----------------------------------------------------------------------------- detection

def _detector(**kw) -> Detector:
    return Detector("s", ("e1", "e2"), DetectionConfig(baseline_estimates=50, **kw))


def test_detector_noise_raises_nothing_and_step_raises_within_bound():
    rng = np.random.default_rng(0)
    det = _detector()
    for k in range(3000):
        alerts = det.observe({"alpha": {"e1": 0.01 * rng.standard_normal(),
                                        "e2": 0.01 * rng.standard_normal()},
                              "gamma": {"e1": 1e-3 * rng.standard_normal(),
                                        "e2": 1e-3 * rng.standard_normal()}}, "t", k)
        assert not alerts
    # a 10 σ stiffness drop on e1: raised within persistence + 3 estimates
    for k in range(10):
        alerts = det.observe({"alpha": {"e1": -0.1, "e2": 0.0},
                              "gamma": {"e1": 0.0, "e2": 0.0}}, "t", 3000 + k)
        if alerts:
            break
    assert k <= det.cfg.persistence + 3
    assert {(a.element, a.parameter, a.kind, a.state) for a in alerts} == \
        {("e1", "alpha", "statistical", "raised")}


def test_alarm_lifecycle_and_restore():
    det = _detector(persistence=2, clear_after=3)
    for k in range(50):
        det.observe({"alpha": {"e1": 0.001 * (k % 3 - 1)}, "gamma": {}}, "t", k)
    states = []
    for k, x in enumerate([-0.5] * 8 + [0.0] * 30):
        states += [(a.kind, a.state) for a in det.observe({"alpha": {"e1": x}}, "t", 100 + k)]
    assert states == [("statistical", "raised"), ("absolute", "raised"),
                      ("absolute", "cleared"), ("statistical", "cleared")]
    copy = Detector.restore("s", ("e1", "e2"), det.cfg, json.loads(json.dumps(det.to_dict())))
    assert copy.to_dict() == det.to_dict()


# ----------------------------------------------------------------------------- stages

def test_structure_of_key():
    assert structure_of_key("shm/b1/modal", "shm") == "b1"
    assert structure_of_key("a/b/shm/b1/modal", "a/b/shm") == "b1"
    assert structure_of_key("shm/b1/x", "shm") is None
    assert structure_of_key("other/b1/modal", "shm") is None


def test_spurious_and_missing_modes_are_reported(beam):
    sim = Simulator(Scenario(p_spurious=1.0, seed=2))
    est = sim.estimate(0)
    assert len(est.modes) == 5
    m = validate(est, "paper-beam", beam, "x")
    p = pair(m, est.dofs, beam)
    assert p.modes == (1, 2, 3, 4) and len(p.unpaired) == 1 and p.missing == ()
    sub = Simulator(Scenario(seed=3, modes=2)).estimate(0)
    p = pair(validate(sub, "paper-beam", beam, "x"), sub.dofs, beam)
    assert p.missing == (3, 4)


def test_too_few_modes_is_unusable():
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam",
                                                          "min_modes": 3}}})
    beam = Monitored.build(cfg.structures["paper-beam"])
    pipe = Pipeline(cfg, {"paper-beam": beam}, lambda *a: False)
    est = Simulator(Scenario(modes=2)).estimate(0)
    out = pipe.process(Message("shm/paper-beam/modal", est.to_json().encode(), time.time()))
    assert isinstance(out, Accepted) and out.status == "unusable"
    assert "fewer than min_modes 3" in out.record["reason"]


def test_the_decode_budget_defaults_to_a_quarter_second_and_null_turns_it_off():
    base = {"structures": {"b": {"model": "paper-beam"}}}
    assert config_from_dict(base).max_decode_seconds == 0.25
    assert config_from_dict({**base, "max_decode_seconds": None}).max_decode_seconds is None
    assert config_from_dict({**base, "max_decode_seconds": 2}).max_decode_seconds == 2


def test_every_bad_kind_is_rejected(beam):
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}},
                            "max_message_bytes": 100_000})
    pipe = Pipeline(cfg, {"paper-beam": beam}, lambda *a: False)
    sim = Simulator(Scenario(oversized_bytes=200_000))
    for kind in BAD_KINDS:
        name, payload = sim.malformed(kind)
        out = pipe.process(Message(f"shm/{name}/modal", payload, time.time()))
        assert isinstance(out, Refused), kind
    with pytest.raises(Rejected, match="oversized"):
        decode(b"x" * 101, "s", 100)
    assert pipe.counters["paper-beam"]["rejected"] == len(BAD_KINDS) - 1
    assert pipe.unknown["rejected"] == 1


def test_pipeline_dedupes_within_a_batch(beam):
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}}})
    pipe = Pipeline(cfg, {"paper-beam": beam}, lambda *a: False)
    payload = Simulator(Scenario()).estimate(0).to_json().encode()
    first = pipe.process(Message("shm/paper-beam/modal", payload, time.time()))
    second = pipe.process(Message("shm/paper-beam/modal", payload, time.time()))
    assert isinstance(first, Accepted) and isinstance(second, Duplicate)


# ----------------------------------------------------------------------------- store, queue

def test_store_dedupes_and_keeps_state(tmp_path):
    store = open_store(tmp_path / "s.sqlite")
    row = {"structure": "b", "sequence": 1, "time": "2027-01-01T00:00:00Z",
           "received": "r", "status": "updated", "reason": None, "record": {"x": 1},
           "payload": "{}", "alerts": []}
    assert store.write(Batch([row], [], {"b": ({"used": 1}, {"accepted": 1})}))[0] == 1
    assert store.write(Batch([row]))[0] is None
    assert store.seen("b", 1, "2027-01-01T00:00:00Z") and store.count() == 1
    store.close()
    again = open_store(tmp_path / "s.sqlite")
    assert again.state("b") == ({"used": 1}, {"accepted": 1})


def test_handover_drops_oldest_and_counts():
    q = HandOver(3, "drop-oldest")
    for k in range(5):
        q.put(k)
    assert q.dropped == 2 and q.take(10, 0.0) == [2, 3, 4]


def test_pipeline_never_raises_on_random_input(beam):
    cfg = config_from_dict({"structures": {"paper-beam": {"model": "paper-beam"}}})
    pipe = Pipeline(cfg, {"paper-beam": beam}, lambda *a: False)
    rng = random.Random(0)
    good = Simulator(Scenario()).estimate(0).to_dict()
    for _ in range(300):
        doc = json.loads(json.dumps(good))
        target = rng.choice(["modes", "dofs", "time", "sequence", "structure", "schema"])
        doc[target] = rng.choice([None, -1, 1e308, "x", [], {}, [[1, 2]], True])
        out = pipe.process(Message("shm/paper-beam/modal", json.dumps(doc).encode(), time.time()))
        assert isinstance(out, Accepted | Refused | Duplicate)


def test_dof_subsets_use_the_configured_expansion():
    from shm.simulate.estimates import Damage, subset_dofs

    cfg = config_from_dict({"structures": {
        "paper-beam": {"model": "paper-beam"},  # expansion auto: on subsets, the maximum-
        # likelihood update starts from the one-shot SEREP answer (dynamic only if that fails)
        "strict": {"model": "paper-beam", "expansion": "complete"}}})
    built = {n: Monitored.build(s) for n, s in cfg.structures.items()}
    pipe = Pipeline(cfg, built, lambda *a: False)
    dofs = subset_dofs(built["paper-beam"].model.dofs, "uy")
    sim = Simulator(Scenario(dofs=dofs, seed=6, damage=(Damage(0, "e4", -0.1, None),)))
    est = sim.estimate(0)
    out = pipe.process(Message("shm/paper-beam/modal", est.to_json().encode(), time.time()))
    assert isinstance(out, Accepted) and out.status == "updated"
    assert out.record["expansion"] == "serep"
    assert abs(out.record["alpha"]["e4"] + 0.1) < 0.03
    strict = json.loads(est.to_json())
    strict["structure"] = "strict"
    out = pipe.process(Message("shm/strict/modal", json.dumps(strict).encode(), time.time()))
    assert isinstance(out, Refused) and "expansion is 'complete'" in out.reason


def test_store_retention_empties_old_payloads_and_keeps_the_last_rejections(tmp_path):
    store = open_store(tmp_path / "s.sqlite")
    big = json.dumps({"modes": [[0.1] * 2000]})
    rows = [{"structure": "b", "sequence": k, "time": f"2026-01-01T00:00:{k:02d}Z",
             "received": f"2026-0{1 + k // 20}-01T00:00:00Z", "status": "updated",
             "reason": None, "record": {"alpha": {"e1": k}, "charts": {"e1": [k] * 50},
                                        "fit": [[0.99, 0.01]]}, "payload": big, "alerts": []}
            for k in range(40)]  # half received in January, half in February
    rejected = [{"structure": "b", "key": "shm/b/modal", "received": "2026-01-01T00:00:00Z",
                 "reason": f"bad {k}", "size": 10} for k in range(30)]
    store.write(Batch(rows, rejected))
    before = store.size()
    done = store.prune(payload_days=30, rejected_keep=5,
                       now=datetime(2026, 2, 15, tzinfo=UTC), detail_days=40)
    assert done == {"payloads": 20, "rejected": 25, "details": 20}
    assert [r["reason"] for r in store.rejected("b")] == [f"bad {k}" for k in range(25, 30)]
    records = list(store.records("b"))
    assert [r["alpha"]["e1"] for r in records] == list(range(40))  # results stay
    assert ["charts" in r for r in records] == [False] * 20 + [True] * 20  # details go
    assert store.payloads("b", 0, 39).count("") == 20
    assert store.size() < before
    assert store.prune(None, None) == {"payloads": 0, "rejected": 0, "details": 0}
