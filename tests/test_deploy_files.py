"""The deployment files: the systemd units pass ``systemd-analyze verify`` (and its offline
security review), the compose file passes ``docker compose config`` — each where the tool is
installed, skipped cleanly where not; the certificate script's output is what the router needs;
certificates can be rotated under the same CA."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest
from site_support import DEPLOY, make_certs

UNITS = ("shm-monitor.service", "shm-monitor@.service", "zenohd.service")


def _units(tmp_path) -> list[str]:
    """The units with their binaries pointed at /bin/true (verify wants them executable)."""
    paths = []
    for name in UNITS:
        text = (DEPLOY / name).read_text()
        text = text.replace("/opt/shm/venv/bin/shm", "/bin/true").replace("/usr/bin/zenohd",
                                                                            "/bin/true")
        path = tmp_path / name.replace("@.", "@a.")
        path.write_text(text)
        paths.append(str(path))
    return paths


def test_systemd_units_verify(tmp_path):
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    out = subprocess.run(["systemd-analyze", "verify", *_units(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and not out.stderr.strip(), out.stderr


def test_service_unit_is_hardened(tmp_path):
    text = (DEPLOY / "shm-monitor.service").read_text()
    for line in ("User=shm", "NoNewPrivileges=yes", "ProtectSystem=strict",
                 "ReadWritePaths=/var/lib/shm", "StateDirectory=shm", "Restart=always",
                 "CapabilityBoundingSet=", "PrivateTmp=yes", "ProtectHome=yes"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    out = subprocess.run(["systemd-analyze", "security", "--offline=yes",
                          _units(tmp_path)[0]], capture_output=True, text=True, timeout=60)
    if out.returncode != 0 and "offline" in out.stderr:
        pytest.skip("this systemd-analyze has no offline security review")
    level = re.search(r"Overall exposure level for \S+: ([\d.]+)", out.stdout)
    assert level and float(level.group(1)) <= 2.0, out.stdout[-500:]


def _compose() -> list[str] | None:
    for cmd in (["docker", "compose"], ["docker-compose"]):
        if shutil.which(cmd[0]) and subprocess.run([*cmd, "version"], capture_output=True,
                                                   timeout=60).returncode == 0:
            return cmd
    return None


def test_compose_file_is_valid():
    cmd = _compose()
    if cmd is None:
        pytest.skip("neither docker compose nor docker-compose is installed")
    for profile in ([], ["--profile", "smoke"], ["--profile", "mesh"]):
        out = subprocess.run([*cmd, "-f", str(DEPLOY / "compose.yaml"), *profile, "config"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
    assert all(s in out.stdout for s in ("router:", "service:", "simulator:", "watch:"))


def test_the_mesh_profile_is_two_routers_meshed_and_a_member_behind_each():
    """The compose file's site of two machines: router-b runs deploy/zenohd-b.json5, which
    connects to the name router a answers to (in its certificate too); each member sits in its
    router's network namespace, and both share PostgreSQL through a config without a
    password."""
    import yaml

    from shm.monitor.config import load_config

    services = yaml.safe_load((DEPLOY / "compose.yaml").read_text())["services"]
    mesh = {n for n, s in services.items() if "mesh" in s.get("profiles", [])}
    assert mesh == {"db", "router-b", "member-a", "member-b"}
    assert "./zenohd-b.json5:/etc/shm/zenohd.json5:ro" in services["router-b"]["volumes"]
    peer = json5_endpoints(DEPLOY / "zenohd-b.json5")
    assert peer == ["tls/router-a.site:7447"]
    assert "router-a.site" in services["router"]["networks"]["default"]["aliases"]
    assert "--host router-a.site" in services["certs"]["command"][0]
    assert "--host router-b.site" in services["certs"]["command"][0]
    for member, router in (("a", "router"), ("b", "router-b")):
        service = services[f"member-{member}"]
        assert service["network_mode"] == f"service:{router}"
        assert service["command"] == ["run", "--config", "/etc/shm/monitor-fleet.yaml",
                                      "--member", member]
    cfg = load_config(DEPLOY / "monitor-fleet.yaml", check_files=False)
    assert cfg.store.startswith("postgresql://shm@db:5432/")  # a user, no password


def json5_endpoints(path) -> list[str]:
    """The ``connect`` endpoints of a generated zenohd config (JSON with // comments)."""
    import json

    text = "\n".join(ln for ln in path.read_text().splitlines()
                     if not ln.lstrip().startswith("//"))
    return json.loads(text).get("connect", {}).get("endpoints", [])


def test_containerfile_copies_what_exists():
    root = DEPLOY.parent
    for line in (DEPLOY / "Containerfile").read_text().splitlines():
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (root / src).exists(), src


def _openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, check=True,
                          timeout=30).stdout


def test_site_certificates_chain_to_the_ca_and_name_the_router(tmp_path):
    certs = make_certs(tmp_path / "certs", "--host", "router.example", "--host", "10.0.0.5")
    for name in ("router", "shm-service", "publisher-paper-beam", "dashboard"):
        assert ": OK" in _openssl("verify", "-CAfile", str(certs / "ca.pem"),
                                  str(certs / f"{name}.pem"))
    text = _openssl("x509", "-in", str(certs / "router.pem"), "-noout", "-text")
    for san in ("DNS:localhost", "IP Address:127.0.0.1", "DNS:router.example",
                "IP Address:10.0.0.5"):
        assert san in text, san
    subject = _openssl("x509", "-in", str(certs / "publisher-lab.pem"), "-noout", "-subject")
    assert "CN = publisher-lab" in subject or "CN=publisher-lab" in subject
    assert oct((certs / "shm-service-key.pem").stat().st_mode & 0o777) == "0o600"


def test_rotation_reissues_under_the_same_ca(tmp_path):
    certs = make_certs(tmp_path / "certs")
    ca, old = (certs / "ca.pem").read_bytes(), (certs / "shm-service.pem").read_bytes()
    make_certs(certs)
    assert (certs / "ca.pem").read_bytes() == ca
    assert (certs / "shm-service.pem").read_bytes() != old
    assert ": OK" in _openssl("verify", "-CAfile", str(certs / "ca.pem"),
                              str(certs / "shm-service.pem"))
