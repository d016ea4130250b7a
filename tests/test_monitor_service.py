"""The service end to end over real zenoh sessions on 127.0.0.1 (free ports, no multicast
scouting): damage found on exactly the damaged element, silence on healthy data, the state
queryable, rejections, the drop policy, liveliness, and the .rrd files read back."""

from __future__ import annotations

import time

import pytest
import zenoh
from monitor_support import (
    Collector,
    alive,
    column,
    latest,
    query_state,
    rrd_entities,
    running,
    wait_token,
)

from shm.monitor.store import open_store
from shm.simulate.demo import demo_scenario, run_demo
from shm.simulate.estimates import BAD_KINDS, Scenario, Simulator, first_index_after, publish
from shm.site.transport import loopback, open_session

# Stated detection bound: an alarm comes within this many estimates after the truth passes
# the threshold (measured: 3–6 with the default chart, λ = 0.25, L = 6, persistence 3).
DETECTION_BOUND = 10


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    result = run_demo(rrd=str(tmp / "demo.rrd"), store=str(tmp / "demo.sqlite"),
                      scenario=demo_scenario(days=126))
    return result, tmp


def test_damage_raises_alarms_on_exactly_the_damaged_element(demo):
    result, _ = demo
    summary = result.to_dict()
    raised = [a for a in summary["alerts"] if a["state"] == "raised"]
    assert {a["element"] for a in summary["alerts"]} == {"e4"}
    assert {(a["parameter"], a["kind"]) for a in raised} == {
        ("alpha", "statistical"), ("gamma", "statistical"),
        ("alpha", "absolute"), ("gamma", "absolute")}
    assert all(a["state"] == "raised" for a in summary["alerts"])  # the damage persists
    sc = result.scenario
    onset = [first_index_after(sc, d.day) for d in sorted(sc.damage, key=lambda d: d.day)]
    by = {(a["parameter"], a["kind"]): a["sequence"] for a in raised}
    # 5 % stiffness loss (and γ 0.002 → 0.02) passes the statistical limits at step 1
    assert 0 <= by["alpha", "statistical"] - onset[0] <= DETECTION_BOUND
    assert 0 <= by["gamma", "statistical"] - onset[0] <= DETECTION_BOUND
    # the absolute limits (α −0.2, γ 0.1) are passed by the truth at step 3
    assert 0 <= by["alpha", "absolute"] - onset[2] <= DETECTION_BOUND
    assert 0 <= by["gamma", "absolute"] - onset[2] <= DETECTION_BOUND
    bad = sum(n for kind, n in summary["published"].items() if kind != "estimate")
    unknown = summary["published"].get("unknown-structure", 0)
    assert summary["rejected_published"] == bad == summary["counters"]["rejected"] + unknown
    assert summary["dropped"] == 0
    assert set(summary["alerts"][0]) >= {"element", "parameter", "state", "time"}


def test_demo_recording_holds_series_alarms_and_damage_map(demo):
    result, tmp = demo
    rows, batches = rrd_entities(tmp / "demo.rrd")
    updated = result.state["counters"]["updated"]
    for e in ("e1", "e4", "e10"):
        for p in ("alpha", "gamma"):
            values = column(batches[f"/paper-beam/elements/{e}/{p}"], "Scalars:scalars")
            assert len(values) == updated and all(len(v) == 4 for v in values)
    value, ewma, control, absolute = latest(batches["/paper-beam/elements/e4/alpha"],
                                            "Scalars:scalars")
    assert ewma < absolute == -0.2 and ewma < control  # the EWMA past both limits
    texts = [t for row in column(batches["/paper-beam/alarms"], "TextLog:text") for t in row]
    assert any(t.startswith("e4 alpha statistical alarm raised") for t in texts)
    assert any(t.startswith("e4 gamma absolute alarm raised") for t in texts)
    last = latest(batches["/paper-beam/map"], "LineStrips2D:colors")
    names = latest(batches["/paper-beam/map"], "LineStrips2D:labels")
    assert len(last) == 10 and names[3].startswith("e4") and "ALARM" in names[3]
    rgba = [((c >> 24) & 255, (c >> 16) & 255) for c in last]  # (red, green)
    assert rgba[3][0] > 200 and rgba[3][1] < 100  # e4 red
    assert all(g > 150 for k, (_r, g) in enumerate(rgba) if k != 3)  # the others green
    macs = column(batches["/paper-beam/fit/mac"], "Scalars:scalars")
    assert len(macs) == updated and min(min(v) for v in macs if all(x == x for x in v)) > 0.9
    for entity in ("/paper-beam/fit/residual", "/paper-beam/fit/frequency_error",
                   "/paper-beam/fit/modes", "/paper-beam/fit/chi2",
                   "/paper-beam/input/counts"):
        assert rows[entity] > 0, entity
    band = column(batches["/paper-beam/elements/e4/alpha/band"], "Scalars:scalars")
    alpha = column(batches["/paper-beam/elements/e4/alpha"], "Scalars:scalars")
    assert len(band) == len(alpha) == updated  # ±2σ around every α of the update
    assert all(lo < a[0] < hi for (lo, hi), a in zip(band, alpha, strict=True))


def test_history_rebuilds_the_same_series(demo, tmp_path):
    from shm.monitor.history import export_csv, rebuild_rrd

    _, tmp = demo
    store = open_store(tmp / "demo.sqlite", readonly=True)
    n = rebuild_rrd(store, str(tmp_path / "history.rrd"))
    csv = export_csv(store).splitlines()
    assert n == store.count() == len(csv) - 1
    rows, batches = rrd_entities(tmp_path / "history.rrd")
    texts = [t for row in column(batches["/paper-beam/alarms"], "TextLog:text") for t in row]
    assert sum("raised" in t for t in texts) == 4
    series = column(batches["/paper-beam/elements/e4/alpha"], "Scalars:scalars")
    assert len(series) == rows["/paper-beam/fit/residual"] > 1000


def test_healthy_estimates_raise_no_alarm_and_state_answers(tmp_path):
    with running(tmp_path) as (service, client, cfg):
        alerts = Collector(client, cfg.key("*", "alerts"))
        scenario = Scenario(count=720, seed=11, p_missing=0.02, p_spurious=0.05)
        publish(client, scenario, rate=500)
        assert service.wait_idle(60)
        state = query_state(client, cfg.key("paper-beam", "state"))
    assert alerts.items == []
    assert state["counters"]["accepted"] == 720
    charted = state["estimates_charted"]
    assert charted - service.cfg.structures["paper-beam"].detection.baseline_estimates >= 500
    assert set(state["elements"]) == {f"e{k}" for k in range(1, 11)}
    for e in state["elements"].values():
        for p in ("alpha", "gamma"):
            assert e[p]["control_limit"] is not None and not e[p]["alarms"]["statistical"][
                "active"]
    assert state["active_alarms"] == []
    latest = state["latest"]  # the last update: every coefficient with its std, its fit test
    assert set(latest["std"]["alpha"]) == set(latest["alpha"]) == set(state["elements"])
    assert 0 < latest["std"]["alpha"]["e4"] < latest["std"]["alpha"]["e10"] < 0.05
    assert latest["fit_test"]["noise"] == {"eigenvalues": "stated", "shapes": "stated"}
    assert state["counters"]["misfit"] <= 3  # the χ² test at 10⁻³ refuses ~1 in 1,000


def test_every_bad_message_kind_is_rejected_counted_and_published(tmp_path):
    with running(tmp_path, max_message_bytes=200_000) as (service, client, cfg):
        rejected = Collector(client, cfg.key("*", "rejected"))
        updates = Collector(client, cfg.key("paper-beam", "updates"))
        sim = Simulator(Scenario(oversized_bytes=300_000))
        pubs = {}
        for kind in BAD_KINDS * 2:
            name, payload = sim.malformed(kind)
            key = cfg.key(name, "modal")
            pubs.setdefault(key, client.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK))
            pubs[key].put(payload)
        client.put(cfg.key("paper-beam", "modal"), sim.estimate(0).to_json())
        assert rejected.wait(2 * len(BAD_KINDS)) and updates.wait(1)
        state = query_state(client, cfg.key("paper-beam", "state"))
    reasons = [r["reason"] for r in rejected.items]
    assert len(reasons) == 2 * len(BAD_KINDS)
    assert state["counters"]["rejected"] == 2 * (len(BAD_KINDS) - 1)  # one names no structure
    assert state["counters"]["accepted"] == 1 and updates.items[0]["status"] == "updated"
    for needle in ("not valid JSON", "not UTF-8", "schema", "modes: missing", "NaN",
                   "oversized", "unknown structure", "unknown DOF", "has 29 entries",
                   "was published on the key", "imaginary part", "RFC 3339"):
        assert any(needle in r for r in reasons), needle
    assert "cfg" not in reasons[0] and "Traceback" not in "".join(reasons)


def test_a_burst_beyond_the_queue_drops_the_oldest_and_counts(tmp_path, caplog):
    with running(tmp_path, queue={"size": 8, "policy": "drop-oldest"}) as (service, client,
                                                                           cfg):
        notices = Collector(client, cfg.key("paper-beam", "rejected"))
        sim = Simulator(Scenario(count=300, seed=4))
        payloads = [sim.estimate(k).to_json().encode() for k in range(300)]
        pub = client.declare_publisher(cfg.key("paper-beam", "modal"),
                                       congestion_control=zenoh.CongestionControl.BLOCK)
        for p in payloads:
            pub.put(p)
        assert service.wait_idle(60)
        state = query_state(client, cfg.key("paper-beam", "state"))
        time.sleep(0.5)
    assert state["queue"]["policy"] == "drop-oldest"
    lost = [n for n in notices.items if n.get("lost")]
    assert lost and lost[-1]["lost"]["dropped"] == state["dropped"]  # said where users look
    assert "dropped by the full queue" in lost[-1]["reason"]
    assert state["dropped"] > 0
    assert state["counters"]["accepted"] + state["dropped"] == 300
    warned = [r for r in caplog.records if "dropped so far" in r.getMessage()]
    assert len(warned) == 1  # once a minute, with the count, not once per drop


def test_liveliness_token_lives_while_running(tmp_path):
    port_holder = {}
    with running(tmp_path) as (service, client, cfg):
        key = cfg.key("paper-beam", "service")
        assert alive(client, key)
        port_holder["port"] = int(cfg.zenoh.listen[0].rsplit(":", 1)[1])
        watcher = open_session(loopback(port_holder["port"], listen=False))
        try:
            wait_token(watcher, key)
        finally:
            watcher.close()
    other = open_session(loopback(port_holder["port"], listen=True))  # the port is free again
    try:
        time.sleep(0.1)
        assert not alive(other, key)
    finally:
        other.close()


def test_restart_continues_charts_and_alarm_states(tmp_path):
    """Alarms raised before a restart stay raised (no second 'raised'); the new run's
    recording starts with the stored history."""
    from shm.simulate.estimates import Damage

    damage = (Damage(12.0, "e4", -0.10, 0.05),)  # from estimate 144 on (two-hour interval)
    sc = Scenario(count=400, seed=8, damage=damage)
    with running(tmp_path) as (service, client, cfg):
        alerts = Collector(client, cfg.key("*", "alerts"))
        publish(client, sc.with_(count=200), rate=500)
        assert service.wait_idle(30)
        time.sleep(0.1)
    first = {(a["element"], a["parameter"], a["kind"], a["state"]) for a in alerts.items}
    assert ("e4", "alpha", "statistical", "raised") in first
    cfg2 = cfg.with_(rerun=cfg.rerun.__class__(file=str(tmp_path / "run2.rrd"), history=True))
    with running(tmp_path, cfg=cfg2) as (service, client, cfg):
        state = query_state(client, cfg.key("paper-beam", "state"))
        assert {"element": "e4", "parameter": "alpha", "kind": "statistical"} in \
            state["active_alarms"]
        assert state["counters"]["accepted"] == 200
        alerts = Collector(client, cfg.key("*", "alerts"))
        later = sc.with_(count=200, first_sequence=200, start=sc.start + 200 * sc.interval,
                         damage=(Damage(0.0, "e4", -0.10, 0.05),), seed=9)
        publish(client, later, rate=500)
        assert service.wait_idle(30)
        time.sleep(0.1)
        state = query_state(client, cfg.key("paper-beam", "state"))
    assert not [a for a in alerts.items if a["state"] == "raised" and
                (a["element"], a["parameter"], a["kind"]) in {(e, p, k) for e, p, k, _ in first}]
    assert state["counters"]["accepted"] == 400
    _rows, batches = rrd_entities(tmp_path / "run2.rrd")
    assert len(column(batches["/paper-beam/elements/e4/alpha"], "Scalars:scalars")) == 400


def test_a_second_service_on_a_taken_port_fails_with_one_line(tmp_path):
    from shm.errors import ShmError
    from shm.site.service import Service

    with running(tmp_path) as (_service, _client, cfg):
        other = Service(cfg.with_(store=str(tmp_path / "other.sqlite")), rrd="")
        with pytest.raises(ShmError, match="cannot open a zenoh session"):
            other.start()


def test_bad_config_is_one_line_and_exit_2(tmp_path, capsys):
    from shm.cli import main

    bad = tmp_path / "m.yaml"
    bad.write_text("structures: {b: {model: paper-beam, modes: [1, 99]}}\n")
    assert main(["run", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "structures.b.modes" in err[0]


def test_one_process_watches_several_structures(tmp_path):
    from monitor_support import service_config

    from shm.site.transport import free_port

    port = free_port()
    cfg = service_config(tmp_path, port, structures={
        "paper-beam": {"model": "paper-beam"},
        "lab": {"model": "paper-4dof", "family": "all", "modes": 4, "test_modes": 4}})
    with running(tmp_path, cfg=cfg) as (service, client, cfg):
        updates = Collector(client, cfg.key("*", "updates"))
        publish(client, Scenario(count=30, seed=1), rate=500)
        publish(client, Scenario(structure="lab", model="paper-4dof", family=None, count=30,
                                 seed=2), rate=500)
        assert service.wait_idle(30) and updates.wait(60)
        states = {s: query_state(client, cfg.key(s, "state")) for s in ("paper-beam", "lab")}
        replies = [r.ok for r in client.get(cfg.key("*", "state"), timeout=5) if r.ok]
        assert sorted(str(r.key_expr) for r in replies) == ["shm/lab/state",
                                                            "shm/paper-beam/state"]
    assert {k.split("/")[1] for k in updates.keys} == {"paper-beam", "lab"}
    assert all(u["status"] == "updated" for u in updates.items)
    assert states["lab"]["counters"]["accepted"] == 30 and set(states["lab"]["elements"]) == \
        {"e1", "e2", "e3", "e4"}
    rows, _ = rrd_entities(tmp_path / "run.rrd")
    assert rows["/lab/elements/e3/gamma"] > 30 and rows["/lab/map"] > 0


def test_shm_simulate_defaults_are_charted_and_a_repeat_is_a_duplicate(tmp_path, capsys):
    """The default history ends now: after an estimate of last week it is charted, and the same
    command run again repeats its times with their sequences (duplicates, not conflicts)."""
    from shm.cli import main

    with running(tmp_path, advisories={"enabled": False}) as (service, _client, cfg):
        where = ["--connect", cfg.zenoh.listen[0], "--rate", "0", "--count", "6", "--healthy"]
        week = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time.time() - 7 * 86400))
        assert main(["simulate", *where[:-3], "--count", "1", "--healthy", "--start", week,
                     "--first-sequence", "1"]) == 0
        assert main(["simulate", *where]) == 0
        assert main(["simulate", *where]) == 0
        capsys.readouterr()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            counts = service.state("paper-beam")["counters"]
            if counts.get("accepted", 0) + counts.get("duplicates", 0) >= 13:
                break
            time.sleep(0.1)
    assert counts["accepted"] == 7 and counts["duplicates"] == 6, counts
    assert counts["charted"] == 7 and not any(k.startswith("not_charted") for k in counts)
    assert counts.get("rejected", 0) == 0
