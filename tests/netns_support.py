"""Hosts on one machine: network namespaces made by the test, each with one interface on a
private bridge (10.88.<net>.0/24, inside the test's own namespaces only — the machine's own
network is not touched), processes started inside them with ``ip netns exec``. A host's link
is cut with ``ip link set down`` (the process keeps running) and restored the same way.
Skipped, with the reason, where namespaces cannot be made (not root, no ``ip``)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True,
                          timeout=30)


class Site:
    """A bridge namespace and host namespaces joined to it."""

    def __init__(self, net: int = 88):
        if os.geteuid() != 0 or shutil.which("ip") is None:
            pytest.skip("network namespaces need root and iproute2's ip")
        self.tag = uuid.uuid4().hex[:6]
        self.net = net
        self.hub = f"shm{self.tag}-lan"
        self.hosts: dict[str, tuple[str, str]] = {}  # name → (namespace, address)
        self.procs: list[subprocess.Popen] = []
        try:
            _ip("netns", "add", self.hub)
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot make a network namespace here ({exc.stderr.strip()})")
        _ip("-n", self.hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.hub, "link", "set", "br0", "up")

    def host(self, name: str) -> str:
        """A host namespace on the bridge; its address."""
        ns, k = f"shm{self.tag}-{name}", len(self.hosts) + 1
        address = f"10.{self.net}.0.{k}"
        _ip("netns", "add", ns)
        outer, inner = f"v{self.tag}{k}", f"h{self.tag}{k}"
        _ip("link", "add", outer, "type", "veth", "peer", "name", inner)
        _ip("link", "set", outer, "netns", self.hub)
        _ip("link", "set", inner, "netns", ns)
        _ip("-n", ns, "link", "set", inner, "name", "eth0")
        _ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
        for dev in ("eth0", "lo"):
            _ip("-n", ns, "link", "set", dev, "up")
        _ip("-n", self.hub, "link", "set", outer, "master", "br0")
        _ip("-n", self.hub, "link", "set", outer, "up")
        self.hosts[name] = (ns, address)
        return address

    def cut(self, name: str, up: bool = False) -> None:
        """Pull (or put back) the host's cable: its processes keep running."""
        _ip("-n", self.hosts[name][0], "link", "set", "eth0", "up" if up else "down")

    def run(self, name: str, args: list[str], log: Path, user: str | None = None
            ) -> subprocess.Popen:
        """Start ``args`` on host ``name`` (as ``user``), output to ``log``."""
        prefix = ["ip", "netns", "exec", self.hosts[name][0]]
        if user:
            prefix += ["runuser", "-u", user, "--"]
        with log.open("ab") as out:
            proc = subprocess.Popen(prefix + args, stdout=out, stderr=subprocess.STDOUT,
                                    env=dict(os.environ, PYTHONPATH=str(ROOT)))
        self.procs.append(proc)
        return proc

    def python(self, name: str, script: str, *args: str, timeout: float = 60) -> str:
        """Run a Python script on host ``name``; its standard output."""
        out = subprocess.run(["ip", "netns", "exec", self.hosts[name][0], sys.executable,
                              "-c", script, *args], capture_output=True, text=True,
                             timeout=timeout, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        if out.returncode:
            raise AssertionError(f"script on {name} failed:\n{out.stderr[-3000:]}")
        return out.stdout

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
        for ns, _ in self.hosts.values():
            _ip("netns", "pids", ns, check=False)
            for pid in _ip("netns", "pids", ns, check=False).stdout.split():
                subprocess.run(["kill", "-9", pid], capture_output=True)
            _ip("netns", "del", ns, check=False)
        _ip("netns", "del", self.hub, check=False)
