"""A throw-away PostgreSQL server for the tests: ``initdb`` into a temporary folder, a free
loopback port, trust authentication, fsync off; run as the ``postgres`` user when the tests run
as root (the server refuses root). Skipped, with the reason, where the binaries or psycopg are
missing — ``.ci/run`` installs both."""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

from shm.site.transport import free_port


def binaries() -> Path | None:
    """The folder holding initdb and pg_ctl (PATH, else Debian's /usr/lib/postgresql/*/bin)."""
    found = shutil.which("initdb")
    if found and shutil.which("pg_ctl"):
        return Path(found).parent
    for folder in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if Path(folder, "initdb").exists() and Path(folder, "pg_ctl").exists():
            return Path(folder)
    return None


@dataclass
class Server:
    folder: Path
    port: int
    bin: Path
    user: str | None
    address: str = "127.0.0.1"
    namespace: str | None = None  # a network namespace to run in (tests/netns_support.py)

    def url(self, database: str = "postgres") -> str:
        return f"postgresql://shm@{self.address}:{self.port}/{database}"

    def command(self, *args: str) -> list[str]:
        cmd = [str(self.bin / args[0]), *args[1:]]
        if self.namespace:  # ip netns exec needs root: drop to the user after it
            prefix = ["ip", "netns", "exec", self.namespace]
            return prefix + (["runuser", "-u", self.user, "--"] if self.user else []) + cmd
        return cmd

    def run(self, *args: str) -> None:
        subprocess.run(self.command(*args), check=True, capture_output=True, timeout=120,
                       user=None if self.namespace else self.user)

    def database(self, name: str) -> str:
        """A fresh, empty database; its URL (from this namespace: not in another's)."""
        import psycopg

        with psycopg.connect(self.url(), autocommit=True) as db:
            db.execute(f'DROP DATABASE IF EXISTS "{name}"')
            db.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def stop(self) -> None:
        subprocess.run(self.command("pg_ctl", "-D", str(self.folder / "data"), "-m",
                                    "immediate", "stop"),
                       user=None if self.namespace else self.user, capture_output=True,
                       timeout=60)
        shutil.rmtree(self.folder, ignore_errors=True)


def start(durable: bool = False, address: str = "127.0.0.1", namespace: str | None = None,
          port: int | None = None) -> Server:
    """Start a server, or skip the test with the reason. Not ``durable`` (the tests): fsync
    and synchronous commits off. ``address`` it listens on, in network ``namespace``."""
    pytest.importorskip("psycopg", reason="psycopg 3 is not installed (pip install "
                                          "'shm[postgresql]')")
    folder_bin = binaries()
    if folder_bin is None:
        pytest.skip("PostgreSQL's server binaries (initdb, pg_ctl) are not installed "
                    "(Debian: apt-get install postgresql)")
    user = None
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and no 'postgres' user to run the server as")
        user = "postgres"
    folder = Path(tempfile.mkdtemp(prefix="shm-pg-"))
    if user:
        entry = pwd.getpwnam(user)
        os.chown(folder, entry.pw_uid, entry.pw_gid)
    server = Server(folder, port or free_port(), folder_bin, user, address, namespace)
    data = folder / "data"
    server.run("initdb", "-D", str(data), "-A", "trust", "-U", "shm", "--no-sync",
               "-E", "UTF8")
    if address != "127.0.0.1":  # clients on the hosts of the test's own network
        with (data / "pg_hba.conf").open("a") as hba:
            hba.write("host all all samenet trust\n")
    fast = "" if durable else " -c fsync=off -c synchronous_commit=off -c full_page_writes=off"
    server.run("pg_ctl", "-D", str(data), "-l", str(folder / "log"), "-w", "-o",
               f"-c listen_addresses={address} -p {server.port} -k {folder}{fast}", "start")
    return server
