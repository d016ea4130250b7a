"""``shm publish`` and ``shm identify --publish`` against a service started in the test (real
zenoh sessions on 127.0.0.1, free ports, no multicast scouting): each estimate's answer —
accepted, rejected with the reason, duplicate, unanswered — and the exit status (0 all
accepted, 1 any not, 2 bad input, nothing sent)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from monitor_support import Collector, running

from shm.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "config" / "examples"
GOOD, BAD = EXAMPLES / "paper-beam.json", EXAMPLES / "paper-beam-unknown-dof.json"


def _where(cfg) -> list[str]:
    return ["--connect", cfg.zenoh.listen[0], "--mode", "peer"]


def test_the_example_is_accepted_the_bad_one_rejected_a_repeat_is_a_duplicate(tmp_path,
                                                                              capsys):
    with running(tmp_path) as (service, _client, cfg):
        assert main(["publish", str(GOOD), str(BAD), *_where(cfg)]) == 1
        first = capsys.readouterr().out.splitlines()
        assert main(["publish", str(GOOD), *_where(cfg), "--json"]) == 0
        again = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
        state = service.state("paper-beam")
    assert first == ["accepted: paper-beam 17 (updated, charted)",
                     "rejected: paper-beam 18: dofs: unknown DOF 'n12.uy' for model "
                     "'paper-beam'"]
    assert [(a["answer"], a["sequence"], a["source"]) for a in again] == [
        ("duplicate", 17, str(GOOD))]
    assert state["counters"]["accepted"] == 1 and state["counters"]["duplicates"] == 1


def test_stdin_json_lines_and_json_answers(tmp_path, capsys, monkeypatch):
    doc = json.loads(GOOD.read_text())
    lines = [json.dumps({**doc, "sequence": k,
                         "time": f"2026-12-12T{k:02d}:00:00Z"}) for k in (5, 6)]
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(
        ("\n".join(lines) + "\n").encode())))
    with running(tmp_path) as (_service, _client, cfg):
        assert main(["publish", "-", *_where(cfg), "--json"]) == 0
    answers = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(a["answer"], a["sequence"], a["status"], a["source"]) for a in answers] == [
        ("accepted", 5, "updated", "<stdin>:1"), ("accepted", 6, "updated", "<stdin>:2")]


def test_an_estimate_nobody_answers_is_unanswered_exit_1(tmp_path, capsys):
    """A subscriber that is not the service: the put is heard, no answer comes."""
    from shm.site.transport import free_port, loopback, open_session

    port = free_port()
    with open_session(loopback(port)) as session:
        heard = Collector(session, "shm/*/modal")
        code = main(["publish", str(GOOD), "--connect", f"tcp/127.0.0.1:{port}",
                     "--mode", "peer", "--timeout", "1"])
        assert heard.wait(1, 5)
    assert code == 1
    assert capsys.readouterr().out == (
        "unanswered: paper-beam 17 (no answer within 1 s; nor could its state be read from "
        "here, so a duplicate (which gets no answer) cannot be told apart)\n")


@pytest.mark.parametrize("content, words", [
    (None, "cannot be read (No such file or directory)"),
    ('{"a":', "is not valid JSON"),
    ("", "is empty"),
    ('{"schema": "shm.modal/1"}', "structure: missing"),
    ("[]", "is an empty list"),
])
def test_bad_input_is_status_2_naming_the_file_and_nothing_is_sent(tmp_path, capsys,
                                                                   content, words):
    bad = tmp_path / "bad.json"
    if content is not None:
        bad.write_text(content)
    # a good file first: nothing of the batch goes out (no endpoint is even contacted)
    assert main(["publish", str(GOOD), str(bad), "--connect", "tcp/127.0.0.1:9"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith(f"shm publish: {bad}: ") and words in err


def test_publish_needs_an_endpoint(capsys):
    assert main(["publish", str(GOOD)]) == 2
    assert "--connect" in capsys.readouterr().err


@pytest.fixture(scope="module")
def beam_record(tmp_path_factory):
    """5 s of the beam's 10 transverse sensors at 4 kHz (lightly damped)."""
    path = tmp_path_factory.mktemp("rec") / "beam.npz"
    gamma = [f"--gamma=e{k}=0.005" for k in range(1, 11)]
    assert main(["simulate-recordings", "paper-beam", "-o", str(path), "--duration", "5",
                 "--sample-rate", "4000", "--dofs", *[f"n{k}.uy" for k in range(1, 11)],
                 "--excite", "n1.uy", "n4.uy", "n7.uy", "n10.uy", "--seed", "3",
                 *gamma]) == 0
    return path


def test_identify_publish_reports_the_answer_and_fails_on_a_rejection(tmp_path, capsys,
                                                                      beam_record):
    capsys.readouterr()
    with running(tmp_path) as (_service, _client, cfg):
        args = ["identify", str(beam_record), "--bootstrap", "0", "--structure", "paper-beam",
                "--publish", *_where(cfg)]
        future = main([*args, "--start-time", "2099-01-01T00:00:00Z"])
        future_err = capsys.readouterr().err
        past = main([*args, "--start-time", "2026-01-01T00:00:00Z"])
        past_err = capsys.readouterr().err
    assert future == 1 and "rejected: paper-beam 4070908800: time: 2099-01-01T00:00:00Z" \
        in future_err and "max_future" in future_err
    assert past == 0 and "accepted: paper-beam 1767225600 (updated, charted)" in past_err
