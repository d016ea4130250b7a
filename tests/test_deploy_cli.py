"""The site commands against the site's router with the parties' certificates: a sensor
publishes with ``shm simulate``, a dashboard follows with ``shm watch``, asks ``shm state``
and ``shm owners``; the router file comes from ``shm router-config``."""

from __future__ import annotations

import json
import threading

import pytest
from site_support import DEPLOY, Router, make_certs, site_config, wait_until

from shm.cli import main
from shm.site.service import Service


def _tls(certs, cn: str) -> list[str]:
    return ["--ca", str(certs / "ca.pem"), "--cert", str(certs / f"{cn}.pem"),
            "--key", str(certs / f"{cn}-key.pem")]


def test_sensor_service_and_dashboard_through_the_router(tmp_path, capsys):
    certs = make_certs(tmp_path / "certs")
    with Router(tmp_path, certs) as router:
        service = Service(site_config(tmp_path, router,
                                      fleet={"member": "edge-1", "settle": 0.2}))
        try:
            service.start()
            assert wait_until(lambda: "paper-beam" in service.links, 10)
            where = ["--connect", router.endpoint]
            watched: list[int] = []
            watcher = threading.Thread(target=lambda: watched.append(main(
                ["watch", *where, *_tls(certs, "dashboard"), "--leaf", "updates",
                 "--count", "5", "--timeout", "60"])))
            watcher.start()
            updates = service.links["paper-beam"].publishers["updates"]
            assert wait_until(lambda: updates.matching_status.matching, 20)  # watcher is in
            assert main(["simulate", *where, "--mode", "client",
                         *_tls(certs, "publisher-paper-beam"), "--count", "20",
                         "--rate", "200", "--healthy"]) == 0
            watcher.join(60)
            assert watched == [0]
            assert wait_until(lambda: service.processed >= 20, 30)
            capsys.readouterr()
            assert main(["state", *where, *_tls(certs, "dashboard"),
                         "--structure", "paper-beam"]) == 0
            state = json.loads(capsys.readouterr().out)["paper-beam"]
            assert main(["owners", *where, *_tls(certs, "dashboard")]) == 0
            owners = json.loads(capsys.readouterr().out)
        finally:
            service.stop()
    assert state["counters"]["accepted"] == 20 and state["missed"] == 0
    assert state["fleet"] == {"member": "edge-1", "owned": ["paper-beam"],
                              "leases": {"paper-beam": 1}, "fenced": 0}
    assert owners == {"members": ["edge-1"], "owners": {"paper-beam": ["edge-1"]}, "lone": []}


def test_publisher_certificate_cannot_read_state(tmp_path, capsys):
    certs = make_certs(tmp_path / "certs")
    with Router(tmp_path, certs) as router:
        code = main(["state", "--connect", router.endpoint,
                     *_tls(certs, "publisher-paper-beam")])
    assert code == 2 and "no service answered" in capsys.readouterr().err


def test_router_config_command_writes_the_deployed_file(tmp_path):
    out = tmp_path / "zenohd.json5"
    assert main(["router-config", "--config", str(DEPLOY / "monitor.yaml"), "-o",
                 str(out)]) == 0
    assert out.read_text() == (DEPLOY / "zenohd.json5").read_text()


def test_run_rejects_a_bad_member_name(capsys):
    assert main(["run", "--config", "config/monitor.yaml", "--member", "a/b"]) == 2
    assert "--member" in capsys.readouterr().err


@pytest.fixture(autouse=True)
def _in_root(monkeypatch):
    monkeypatch.chdir(DEPLOY.parent)


def test_a_publisher_hears_the_answers_to_its_own_estimates(tmp_path, capsys):
    """``shm publish`` with the sensor's certificate through the site's router: the rules let
    publisher-paper-beam hear p/paper-beam/updates and /rejected, so it is told "accepted"."""
    certs = make_certs(tmp_path / "certs")
    example = DEPLOY.parent / "config" / "examples" / "paper-beam.json"
    with Router(tmp_path, certs) as router:
        service = Service(site_config(tmp_path, router))
        try:
            service.start()
            capsys.readouterr()
            code = main(["publish", str(example), "--connect", router.endpoint,
                         *_tls(certs, "publisher-paper-beam")])
            out = capsys.readouterr().out
        finally:
            service.stop()
    assert code == 0 and out == "accepted: paper-beam 17 (updated, charted)\n"
