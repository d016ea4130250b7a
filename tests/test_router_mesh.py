"""Two routers of one site connected as a mesh (``shm router-config --peer``), each enforcing
mutual TLS and the access rules on its own clients: a publisher at one router reaches the
service at the other, the service's outputs reach a dashboard at the first, and what a client
may not send is not forwarded by the mesh either."""

from __future__ import annotations

import json

from site_support import DEPLOY, Received, Router, client, make_certs, site_config, wait_until

from shm.monitor.config import load_config
from shm.simulate.estimates import Scenario, publish
from shm.site.fleet import members_view, owners_view
from shm.site.router import render, router_config
from shm.site.service import Service
from shm.site.transport import free_port


def meshed(tmp, certs) -> tuple[Router, Router]:
    """Router a, and router b connected to a (both from the site's monitor.yaml)."""
    cfg = load_config(DEPLOY / "monitor.yaml", check_files=False)
    port_a, port_b = free_port(), free_port()
    paths = []
    for name, peers in (("a", ()), ("b", (f"tls/localhost:{port_a}",))):
        path = tmp / f"zenohd-{name}.json5"
        path.write_text(render(router_config(cfg.key_prefix, cfg.structures,
                                             certs=str(certs), peers=peers), "monitor.yaml"))
        paths.append(path)
    return (Router(tmp, certs, paths[0], port_a).start(),
            Router(tmp, certs, paths[1], port_b).start())


def test_a_publisher_at_one_router_reaches_the_service_at_the_other(tmp_path):
    certs = make_certs(tmp_path / "certs")
    a, b = meshed(tmp_path, certs)
    service = Service(site_config(tmp_path, b, fleet={"member": "m", "settle": 0.5}))
    sessions = []
    try:
        service.start()
        dash = client(a, "dashboard")  # a dashboard at router a
        intruder = client(a, "intruder")  # a dashboard certificate: it may put nothing
        sessions += [dash, intruder]
        updates = Received(dash, "shm/paper-beam/updates")
        pub = client(a, "publisher-paper-beam")  # the publisher at router a
        sessions.append(pub)
        publish(pub, Scenario(count=40, seed=5), rate=100, wait=10)
        assert wait_until(lambda: service.processed >= 40, 30), service.processed
        assert wait_until(lambda: len(updates.items) >= 40, 10), len(updates.items)
        # the mesh is up: a bad message the publisher may send arrives (and is rejected), the
        # same from a certificate that may put nothing is not forwarded
        bad = json.dumps({"schema": "shm.modal/1"})
        intruder.put("shm/paper-beam/modal", bad)
        pub.put("shm/paper-beam/modal", bad)
        assert wait_until(lambda: service.processed >= 41, 10)
        wait_until(lambda: service.processed >= 42, 2)
        state = service.state("paper-beam")
        # the fleet's tokens cross the mesh too (verbatim @fleet chunks, named in the rules)
        seen = (members_view(dash, "shm"), owners_view(dash, "shm"))
    finally:
        for s in sessions:
            s.close()
        service.stop()
        b.stop()
        a.stop()
    assert state["counters"]["accepted"] == 40
    assert state["counters"]["rejected"] == 1  # the publisher's; the intruder's never arrived
    assert seen == (["m"], {"paper-beam": ["m"]}), seen
