"""Helpers for the site tests: the site's certificates (deploy/make-certs.sh), a router process
from deploy/zenohd.json5 on a free loopback port (``shm router``, standing in for zenohd),
clients by certificate, and service configurations behind the router."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from shm.monitor.config import MonitorConfig, TlsConfig, ZenohConfig, config_from_dict
from shm.site.transport import free_port, open_session

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
SITE_PUBLISHERS = ("paper-beam", "lab")
LAB = {"model": "paper-4dof", "family": "all", "modes": 4, "test_modes": 4}


def make_certs(out: Path, *extra: str) -> Path:
    """The site's certificates in ``out`` (skips the test when openssl is missing)."""
    import pytest

    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    args = [str(DEPLOY / "make-certs.sh"), str(out), "--service", "shm-service",
            "--dashboard", "dashboard", "--dashboard", "intruder", "--operator", "operator",
            *extra]
    for s in SITE_PUBLISHERS:
        args += ["--publisher", s]
    subprocess.run(args, check=True, capture_output=True, timeout=60)
    return out


class Router:
    """``shm router`` on deploy/zenohd.json5 (or ``config``) as a child process."""

    def __init__(self, tmp: Path, certs: Path | None, config: Path | None = None,
                 port: int | None = None):
        self.port = port or free_port()
        self.tmp, self.certs = tmp, certs
        self.config = config or DEPLOY / "zenohd.json5"
        self.proc: subprocess.Popen | None = None
        self.log = tmp / f"router-{self.port}.log"
        self.up_at = 0.0  # time.time() when the router last came up

    @property
    def endpoint(self) -> str:
        return f"{'tls' if self.certs else 'tcp'}/localhost:{self.port}"

    def start(self, timeout: float = 30.0) -> Router:
        listen = f"{'tls' if self.certs else 'tcp'}/127.0.0.1:{self.port}"
        args = [sys.executable, "-m", "shm.cli", "router", "--config", str(self.config),
                "--listen", listen]
        if self.certs:
            args += ["--certs", str(self.certs)]
        mark = self.log.stat().st_size if self.log.exists() else 0
        with self.log.open("ab") as out:
            self.proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT,
                                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = re.search(rb"shm router: up .* at ([\d.]+)", self.log.read_bytes()[mark:])
            if line:
                self.up_at = float(line.group(1))
                return self
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"router did not come up:\n{self.log.read_text()}")

    def kill(self) -> None:
        """kill -9, as a crash or a power cut would."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()

    def __enter__(self) -> Router:
        return self.start()

    def __exit__(self, *_: Any) -> None:
        self.stop()


def client_zenoh(router: Router, cn: str | None, certs: Path | None = None,
                 mode: str = "client") -> ZenohConfig:
    """Client settings for the router, with the certificate of common name ``cn`` (None: no
    client certificate)."""
    certs = certs or router.certs
    tls = TlsConfig()
    if certs is not None:
        tls = TlsConfig(root_ca=str(certs / "ca.pem"),
                        certificate=str(certs / f"{cn}.pem") if cn else None,
                        private_key=str(certs / f"{cn}-key.pem") if cn else None,
                        mtls=cn is not None)
    return ZenohConfig(mode=mode, connect=(router.endpoint,), tls=tls, wait_for_router=False,
                       retry_initial_ms=100, retry_max_ms=500)


def client(router: Router, cn: str | None, certs: Path | None = None):
    return open_session(client_zenoh(router, cn, certs))


def site_config(tmp: Path, router: Router, structures: dict | None = None,
                **top: Any) -> MonitorConfig:
    """A service behind ``router`` with the shm-service certificate; no Rerun file."""
    return config_from_dict(site_dict(tmp, router, structures, **top), "site-test-config")


def site_dict(tmp: Path, router: Router, structures: dict | None = None,
              retry: tuple[int, int] = (100, 500), **top: Any) -> dict[str, Any]:
    """:func:`site_config` as the YAML data of a monitor config file."""
    z: dict[str, Any] = {"mode": "client", "connect": [router.endpoint],
                         "retry": {"initial_ms": retry[0], "max_ms": retry[1]}}
    if router.certs:
        c = router.certs
        z["tls"] = {"root_ca": str(c / "ca.pem"), "certificate": str(c / "shm-service.pem"),
                    "private_key": str(c / "shm-service-key.pem"), "mtls": True}
    data: dict[str, Any] = {
        "zenoh": z,
        "structures": structures or {"paper-beam": {"model": "paper-beam"}},
        "detection": {"baseline_estimates": 50},
        "store": {"path": str(tmp / "store.sqlite"), "synchronous": "normal"},
        "queue": {"size": 4096, "policy": "block"},
        "rerun": {"file": None, "history": False},
    }
    data.update(top)
    return data


class Received:
    """Payloads arriving on a key expression (thread-safe)."""

    def __init__(self, session, key: str):
        self.items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> set[bytes]:
        with self._lock:
            return {p for _k, p in self.items}

    def wait_for(self, payload: bytes, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if payload in self.payloads():
                return True
            time.sleep(0.02)
        return False


def wait_until(predicate, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return predicate()
