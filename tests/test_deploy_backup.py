"""Backing up the live store (``shm backup``: SQLite's online backup API, safe while the
service writes) and restoring it: a service started on the restored copy continues the
counters and charts where the backup left them."""

from __future__ import annotations

import shutil
import sqlite3
import threading

from monitor_support import query_state, running, service_config

from shm.cli import main
from shm.monitor.store import open_store
from shm.simulate.estimates import Scenario, publish
from shm.site.transport import free_port


def test_backup_while_writing_then_restore(tmp_path, capsys):
    copies = []
    with running(tmp_path) as (service, client, cfg):
        sender = threading.Thread(target=publish, args=(client, Scenario(count=200, seed=6)),
                                  kwargs={"rate": 400})
        sender.start()
        while sender.is_alive() or len(copies) < 2:  # copies taken mid-stream
            out = tmp_path / f"copy-{len(copies)}.sqlite"
            assert main(["backup", "--store", cfg.store, "--output", str(out)]) == 0
            copies.append(out)
        sender.join()
        assert service.wait_idle(30)
        final = tmp_path / "backup.sqlite"
        assert main(["backup", "--store", cfg.store, "-o", str(final)]) == 0
    assert "integrity ok" in capsys.readouterr().err
    counts = []
    for c in copies:
        db = sqlite3.connect(c)
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        counts.append(db.execute("SELECT COUNT(*) FROM estimates").fetchone()[0])
        db.close()
    assert counts == sorted(counts) and counts[-1] <= 200
    assert open_store(final, readonly=True).count() == 200

    restored = tmp_path / "restored"
    restored.mkdir()
    shutil.copy(final, restored / "store.sqlite")
    cfg2 = service_config(restored, free_port())
    with running(restored, cfg=cfg2) as (_service, client, cfg2):
        state = query_state(client, cfg2.key("paper-beam", "state"))
    assert state["counters"]["accepted"] == 200
    assert state["estimates_charted"] > 0
