"""The site commands say what they found or refuse what would destroy (issue #33): ``shm
owners`` shows a lone service (not in a fleet) instead of nothing, and says so when no service
answers; ``shm backup -o F`` does not overwrite an existing F without ``--force``."""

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


def test_backup_refuses_to_overwrite_without_force(tmp_path, capsys):
    with running(tmp_path) as (_service, _client, cfg):
        target = tmp_path / "copy.sqlite"
        target.write_text("an older backup")
        refused = main(["backup", "--store", cfg.store, "-o", str(target)])
        kept = target.read_text()
        forced = main(["backup", "--store", cfg.store, "-o", str(target), "--force"])
    err = capsys.readouterr().err
    assert refused == 2 and kept == "an older backup"
    assert f"shm backup: {target}: exists already (give --force to overwrite it)\n" in err
    assert forced == 0 and target.read_bytes().startswith(b"SQLite format 3")
