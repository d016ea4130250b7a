"""The site's zenoh router: its configuration with mutual TLS and access control, generated from
the monitor configuration (``shm router-config``), and a Python stand-in for ``zenohd``
(``shm router``) that loads the same file — a zenoh session opened in router mode is a complete
router (TLS, access control), used where no zenohd binary can be installed (tests).

Access control (default deny; subjects are the common names of the clients' certificates):

* ``publisher-<s>`` may put estimates on ``p/<s>/modal`` only (and run the advanced
  publisher's cache, heartbeats and token under ``p/<s>/modal/@adv/**``), and hear the
  service's answers to them — ``p/<s>/updates`` and ``p/<s>/rejected`` of its own structure,
  nothing else — so that ``shm publish`` and ``shm identify --publish`` can say whether an
  estimate was accepted;
* the service (``--service`` names, default ``shm-service``) may subscribe to estimates, put
  ``alerts``, ``advisories``, ``rejected`` and ``updates``, answer ``state`` and hold the
  ``service``, ``owner`` and ``@fleet`` liveliness tokens — nobody else may;
* a dashboard (``--dashboard`` names) may only subscribe to those outputs, query ``state`` and
  watch the liveliness tokens: it can put nothing;
* an operator (``--operator`` names, default ``operator``) may query ``state`` and send control
  requests (``p/<s>/control/**``: ``shm rebaseline``), which only the service answers;
* another router of the site's mesh (certificate ``zenohd``; ``--peer`` connects to it) may
  forward everything under the prefix: each router enforces the rules on its own clients.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from shm.errors import ShmError

log = logging.getLogger(__name__)
OUTPUT_LEAVES = ("alerts", "advisories", "rejected", "updates")
TLS_FILES = {"root_ca_certificate": "ca.pem", "listen_certificate": "router.pem",
             "listen_private_key": "router-key.pem"}
PEER_FILES = {"connect_certificate": "router.pem", "connect_private_key": "router-key.pem"}
MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
            "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


class _Acl:
    """Rules, subjects and policies being assembled."""

    def __init__(self) -> None:
        self.rules: list[dict[str, Any]] = []
        self.subjects: list[dict[str, Any]] = []
        self.policies: list[dict[str, Any]] = []

    def role(self, name: str, common_names: Sequence[str],
             grants: Iterable[tuple[str, list[str], str, list[str]]]) -> None:
        """``grants``: (rule suffix, messages, flow, key expressions)."""
        ids = []
        for suffix, messages, flow, keys in grants:
            rid = f"{name}-{suffix}"
            self.rules.append({"id": rid, "messages": messages, "flows": [flow],
                               "permission": "allow", "key_exprs": keys})
            ids.append(rid)
        self.subjects.append({"id": name, "cert_common_names": list(common_names)})
        self.policies.append({"id": name, "rules": ids, "subjects": [name]})

    def to_dict(self) -> dict[str, Any]:
        return {"enabled": True, "default_permission": "deny", "rules": self.rules,
                "subjects": self.subjects, "policies": self.policies}


def access_control(prefix: str, structures: Iterable[str], services: Sequence[str],
                   dashboards: Sequence[str], operators: Sequence[str] = (),
                   routers: Sequence[str] = ()) -> dict[str, Any]:
    """The router's ``access_control`` section (see the module docstring)."""
    p, acl = prefix, _Acl()
    if routers:  # the other routers of a mesh forward what their own clients may send
        # (chunks starting with @ are verbatim: ** does not match them, so they are named)
        every = [f"{p}/**", f"{p}/@fleet/*", f"{p}/*/modal/@adv/**"]
        acl.role("router", routers, [("forward", MESSAGES, "ingress", every),
                                     ("forwarded", MESSAGES, "egress", every)])
    any_est, any_adv = f"{p}/*/modal", f"{p}/*/modal/@adv/**"
    for s in sorted(structures):
        est, adv = f"{p}/{s}/modal", f"{p}/{s}/modal/@adv/**"
        answers = [f"{p}/{s}/updates", f"{p}/{s}/rejected"]
        acl.role(f"publisher-{s}", [f"publisher-{s}"], [
            ("put", ["put", "reply"], "ingress", [est, adv]),
            ("cache", ["declare_queryable", "liveliness_token"], "ingress", [adv]),
            ("recovery-queries", ["query"], "egress", [adv]),
            ("see-subscribers", ["declare_subscriber"], "egress", [any_est, any_adv]),
            ("answers", ["declare_subscriber"], "ingress", answers),
            ("hear-answers", ["put"], "egress", answers),
        ])
    outputs = [f"{p}/*/{leaf}" for leaf in OUTPUT_LEAVES]
    state = [f"{p}/*/state"]
    control = [f"{p}/*/control/**"]
    tokens = [f"{p}/*/service", f"{p}/*/owner/*", f"{p}/@fleet/*"]
    watch = ["declare_liveliness_subscriber", "liveliness_query"]
    if services:
        acl.role("service", services, [
            ("subscribe", ["declare_subscriber", "query", *watch], "ingress", [any_est, any_adv]),
            ("estimates", ["put", "reply", "liveliness_token"], "egress", [any_est, any_adv]),
            ("publish", ["put"], "ingress", outputs),
            ("see-readers", ["declare_subscriber"], "egress", outputs),
            ("state", ["declare_queryable", "reply"], "ingress", state),
            ("state-queries", ["query"], "egress", state),
            ("control", ["declare_queryable", "reply"], "ingress", control),
            ("control-queries", ["query"], "egress", control),
            ("tokens", ["liveliness_token", *watch], "ingress", tokens),
            ("see-tokens", ["liveliness_token"], "egress", tokens),
        ])
    if dashboards:
        acl.role("dashboard", dashboards, [
            ("subscribe", ["declare_subscriber"], "ingress", outputs),
            ("receive", ["put"], "egress", outputs),
            ("query", ["query"], "ingress", state),
            ("replies", ["reply"], "egress", state),
            ("watch", watch, "ingress", tokens),
            ("see-tokens", ["liveliness_token"], "egress", tokens),
        ])
    if operators:
        acl.role("operator", operators, [
            ("query", ["query"], "ingress", state + control),
            ("replies", ["reply"], "egress", state + control),
        ])
    return acl.to_dict()


def router_config(prefix: str, structures: Iterable[str], certs: str = "/etc/shm/certs",
                  listen: Sequence[str] = ("tls/0.0.0.0:7447",),
                  services: Sequence[str] = ("shm-service",),
                  dashboards: Sequence[str] = ("dashboard",),
                  operators: Sequence[str] = ("operator",),
                  peers: Sequence[str] = (),
                  routers: Sequence[str] = ("zenohd",)) -> dict[str, Any]:
    """A zenohd configuration: router mode, TLS with client certificates, no multicast
    scouting, and :func:`access_control`. ``peers``: the other routers of a mesh
    (``tls/host:7447``), connected with this router's certificate; ``routers``: the common
    names of routers' certificates, which may forward everything (default ``zenohd``, what
    ``make-certs.sh`` issues)."""
    tls = {k: f"{certs.rstrip('/')}/{v}" for k, v in TLS_FILES.items()}
    if peers:
        tls.update({k: f"{certs.rstrip('/')}/{v}" for k, v in PEER_FILES.items()})
    tls.update(enable_mtls=True, verify_name_on_connect=True)
    out: dict[str, Any] = {"mode": "router", "listen": {"endpoints": list(listen)}}
    if peers:
        out["connect"] = {"endpoints": list(peers)}
    out.update({"scouting": {"multicast": {"enabled": False}},
                "transport": {"link": {"tls": tls}},
                "access_control": access_control(prefix, structures, services, dashboards,
                                                 operators, routers)})
    return out


def render(config: dict[str, Any], source: str) -> str:
    """The configuration as a commented JSON5 (JSON is valid JSON5) file."""
    head = ("// zenohd configuration for a shm site: mutual TLS and access control.\n"
            f"// Generated by `shm router-config` from {source}; regenerate, do not edit.\n"
            "// Run: zenohd -c zenohd.json5   (deploy/OPERATIONS.md)\n")
    return head + _dump(config, 0) + "\n"


def _dump(obj: Any, depth: int) -> str:
    """Indented JSON with each element of a list (rule, subject, policy) on one line."""
    pad, inner = "  " * depth, "  " * (depth + 1)
    if isinstance(obj, list) and obj:
        body = ",\n".join(inner + json.dumps(v) for v in obj)
        return f"[\n{body}\n{pad}]"
    if isinstance(obj, dict) and obj:
        body = ",\n".join(f"{inner}{json.dumps(k)}: {_dump(v, depth + 1)}"
                           for k, v in obj.items())
        return f"{{\n{body}\n{pad}}}"
    return json.dumps(obj)


def load(path: str | Path, listen: Sequence[str] = (), certs: str | None = None):
    """A ``zenoh.Config`` from a zenohd file, with the listen endpoints and the directory of
    the router's TLS files optionally replaced (tests and the stand-in)."""
    import zenoh

    try:
        c = zenoh.Config.from_file(str(path))
    except Exception as exc:
        from shm.site.transport import _clean

        raise ShmError(f"not a zenoh configuration ({_clean(exc)})", str(path)) from None
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if certs:
        for key in [*TLS_FILES, *PEER_FILES]:
            old = json.loads(c.get_json(f"transport/link/tls/{key}") or "null")
            if old:
                c.insert_json5(f"transport/link/tls/{key}",
                               json.dumps(str(Path(certs) / Path(old).name)))
    return c


def serve(config, stop: threading.Event, ready=None) -> None:
    """Run a router from ``config`` until ``stop`` is set."""
    import zenoh

    try:
        session = zenoh.open(config)
    except Exception as exc:
        from shm.site.transport import _clean

        raise ShmError(f"cannot start the router ({_clean(exc)})", "router") from None
    try:
        if ready:
            ready(session)
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
