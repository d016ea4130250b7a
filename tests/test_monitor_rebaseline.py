"""``shm rebaseline``: an operator restarts a structure's charts after a repair (real zenoh
sessions on 127.0.0.1). Active alarms are cleared and published as such, the rebaseline is
recorded, published and drawn; the charts learn the repaired-but-different structure as normal
and still catch a later loss; a restart continues from the new baseline; bad requests get one
clear error and change nothing."""

from __future__ import annotations

import json

from monitor_support import Collector, column, rrd_entities, running

from shm.cli import main
from shm.monitor.store import open_store
from shm.simulate.estimates import Damage, Scenario, first_index_after, publish
from shm.site.control import REBASELINE
from shm.site.service import Service

FIRST = Scenario(count=260, seed=21, damage=(Damage(12.0, "e4", -0.10, 0.02),))
# after the repair e4 is stiffer than designed but the model is not changed: a new normal;
# three weeks later it loses stiffness again
AFTER = Scenario(count=300, seed=22, first_sequence=FIRST.count,
                 start=FIRST.start + FIRST.interval * FIRST.count,
                 damage=(Damage(0.0, "e4", 0.06), Damage(21.0, "e4", -0.06)))


def endpoint(cfg) -> str:
    return cfg.zenoh.listen[0]


def test_rebaseline_clears_alarms_learns_the_new_normal_and_still_detects(tmp_path, capsys):
    with running(tmp_path) as (service, client, cfg):
        alerts = Collector(client, cfg.key("*", "alerts"))
        advisories = Collector(client, cfg.key("*", "advisories"))
        publish(client, FIRST, cfg.key_prefix, rate=300)
        assert service.wait_idle(60)
        before = service.state("paper-beam")
        assert ("e4", "alpha") in {(a["element"], a["parameter"])
                                   for a in before["active_alarms"]}

        capsys.readouterr()
        assert main(["rebaseline", "paper-beam", "--connect", endpoint(cfg), "--reason",
                     "e4 bearing replaced", "--by", "on-call"]) == 0
        reply = json.loads(capsys.readouterr().out)
        assert reply["kind"] == "rebaseline" and reply["reason"] == "e4 bearing replaced"
        assert reply["by"] == "on-call" and reply["sequence"][0] == FIRST.count - 1
        assert {(a["element"], a["parameter"]) for a in reply["cleared_alarms"]} == {
            (a["element"], a["parameter"]) for a in before["active_alarms"]}
        now = service.state("paper-beam")
        assert now["learning"] and now["estimates_charted"] == 0 and not now["active_alarms"]
        assert now["counters"]["rebaselines"] == 1

        publish(client, AFTER, cfg.key_prefix, rate=300)
        assert service.wait_idle(60)
        state = service.state("paper-beam")

    cleared = [a for a in alerts.items if a["state"] == "cleared" and
               a.get("reason") == "rebaseline"]
    assert {(a["element"], a["parameter"], a["kind"]) for a in cleared} == {
        (a["element"], a["parameter"], a["kind"]) for a in before["active_alarms"]}
    assert [v["kind"] for v in advisories.items] == ["rebaseline"]
    # after the rebaseline: the +6 % repaired state is normal, the later −12 % step is not
    onset = AFTER.first_sequence + first_index_after(AFTER, 21.0)
    learned = AFTER.first_sequence + cfg.structures["paper-beam"].detection.baseline_estimates
    raised = [a for a in alerts.items if a["state"] == "raised" and a["sequence"] >= FIRST.count]
    assert raised and {(a["element"], a["parameter"]) for a in raised} == {("e4", "alpha")}
    assert learned < onset <= min(a["sequence"] for a in raised) <= onset + 10
    assert not state["learning"]

    store = open_store(cfg.store, readonly=True)
    try:
        (row,) = [v for v in store.advisories("paper-beam") if v["kind"] == "rebaseline"]
        assert row["kind"] == "rebaseline" and row["reason"] == "e4 bearing replaced"
        kept = [a for a in store.alerts("paper-beam") if a.get("reason") == "rebaseline"]
        assert len(kept) == len(cleared)
    finally:
        store.db.close()
    rows, batches = rrd_entities(cfg.rerun.file)
    texts = [t for r in column(batches["/paper-beam/advisories"], "TextLog:text") for t in r]
    assert any(t.startswith("rebaseline by on-call: e4 bearing replaced") for t in texts)

    rebuilt = tmp_path / "history.rrd"  # the rebuilt history holds it too
    assert main(["history", "--store", cfg.store, "--rrd", str(rebuilt)]) == 0
    _, batches = rrd_entities(str(rebuilt))
    texts = [t for r in column(batches["/paper-beam/advisories"], "TextLog:text") for t in r]
    assert any(t.startswith("rebaseline by on-call") for t in texts)

    service = Service(cfg)  # a restart continues from the new baseline
    try:
        service.start()
        again = service.state("paper-beam")
        assert not again["learning"] and again["counters"]["rebaselines"] == 1
        assert again["estimates_charted"] == state["estimates_charted"]
        assert {(a["element"], a["parameter"]) for a in again["active_alarms"]} == {
            ("e4", "alpha")}
        capsys.readouterr()  # and a rebaseline after the restart stands at the last estimate
        assert main(["rebaseline", "paper-beam", "--connect", endpoint(cfg), "--reason",
                     "sensor moved"]) == 0
        reply = json.loads(capsys.readouterr().out)
        assert reply["sequence"][0] == AFTER.first_sequence + AFTER.count - 1
        assert reply["time"] == state_time(cfg)
        assert [a["element"] for a in reply["cleared_alarms"]] == ["e4"]
    finally:
        service.stop()


def state_time(cfg) -> str:
    store = open_store(cfg.store, readonly=True)
    try:
        return store.latest("paper-beam")[0]
    finally:
        store.db.close()


BAD_REQUESTS = [
    (None, "needs a JSON payload"),
    (b"not json", "payload is not JSON"),
    (b'["reason"]', "must be a JSON object"),
    (b'{"reason": ""}', "reason: must be a non-empty string"),
    (b'{"reason": "x", "force": true}', "unknown field 'force'"),
    (b'{"reason": "x", "by": 3}', "by: must be a string"),
]


def test_a_bad_request_gets_one_error_and_changes_nothing(tmp_path):
    """Each bad request in turn, on one service (one per request cost 5 s each in CI): each
    gets one error naming what is wrong, and after all of them nothing has changed."""
    with running(tmp_path) as (service, client, cfg):
        publish(client, Scenario(count=20, seed=2), cfg.key_prefix, rate=0)
        assert service.wait_idle(30)
        key = cfg.key("paper-beam", REBASELINE)
        for payload, message in BAD_REQUESTS:
            replies = list(client.get(key, payload=payload, timeout=5))
            assert len(replies) == 1 and replies[0].ok is None, payload
            error = json.loads(replies[0].err.payload.to_bytes())["error"]
            assert error.startswith(f"{key}: ") and message in error, (payload, error)
            state = service.state("paper-beam")
            assert state["estimates_charted"] == 20, payload
            assert "rebaselines" not in state["counters"], payload


def test_the_cli_names_what_failed(tmp_path, capsys):
    with running(tmp_path) as (_service, _client, cfg):
        assert main(["rebaseline", "bridge-9", "--connect", endpoint(cfg), "--reason", "x",
                     "--timeout", "1"]) == 2
        err = capsys.readouterr().err
        assert "shm/bridge-9/control/rebaseline" in err and "no service answered" in err
        assert main(["rebaseline", "paper-beam", "--connect", endpoint(cfg),
                     "--reason", "x" * 600]) == 2
        assert "refused" in capsys.readouterr().err
        assert main(["rebaseline", "*", "--connect", endpoint(cfg), "--reason", "x"]) == 2
        assert "no wildcards" in capsys.readouterr().err
