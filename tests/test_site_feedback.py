"""The site commands say what they found or refuse what would destroy (issue #33): ``shm
owners`` shows a lone service (not in a fleet) instead of nothing, and says so when no service
answers."""

from __future__ import annotations

import json

from monitor_support import running

from shm.cli import main
from shm.site.transport import free_port


def test_owners_shows_a_lone_service(tmp_path, capsys):
    with running(tmp_path) as (_service, _client, cfg):
        code = main(["owners", "--connect", cfg.zenoh.listen[0], "--mode", "peer"])
    assert code == 0
    assert json.loads(capsys.readouterr().out) == {"members": [], "owners": {},
                                                   "lone": ["paper-beam"]}


def test_owners_without_any_service_is_an_error(tmp_path, capsys):
    from shm.site.transport import loopback, open_session

    port = free_port()
    with open_session(loopback(port)):  # a reachable peer that is no service
        code = main(["owners", "--connect", f"tcp/127.0.0.1:{port}", "--mode", "peer"])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert err == "shm owners: shm/*/service: no service answered (none running, or not " \
                  "reachable from here)\n"
