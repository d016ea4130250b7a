# shm run --config /etc/shm/monitor-fleet.yaml --member a   — one fleet member of a site on
# several machines: behind its nearest router (tls/localhost:7447), the store in PostgreSQL
# shared by every member (deploy/OPERATIONS.md, "Several machines"; containers: the "mesh"
# profile of deploy/compose.yaml). The password comes from libpq's PGPASSWORD or ~/.pgpass,
# never from this file. Otherwise as deploy/monitor.yaml. Certificates from deploy/make-certs.sh; the router's access rules
# (deploy/zenohd.json5) are generated from this file: shm router-config --config monitor.yaml
# Every option is described in config/monitor.yaml.
zenoh:
  mode: client                   # behind the router
  connect: [tls/localhost:7447]  # the router; its certificate names localhost (make-certs.sh)
  wait_for_router: true          # start before the router; connect when it is up
  retry: {initial_ms: 200, max_ms: 2000}   # reconnection back-off after the router went away
  tls:
    root_ca: /etc/shm/certs/ca.pem
    certificate: /etc/shm/certs/shm-service.pem      # CN shm-service: the router's service role
    private_key: /etc/shm/certs/shm-service-key.pem
    mtls: true
key_prefix: shm

structures:
  paper-beam:
    model: paper-beam
    family: bending
    modes: [1, 2, 3, 4]
  lab:
    model: paper-4dof
    family: all
    modes: 4
    test_modes: 4

recovery:                        # lose nothing published during a short outage
  enabled: true
  history: 10000                 # ≤ the publishers' cache; also the most recovered after an outage
  max_age: 86400

queue:
  size: 4096
  policy: block                  # a publisher that outruns the service is slowed, not dropped

store:
  url: postgresql://shm@db:5432/shm   # one database for every member

fleet:
  lease_s: 10                    # a cut-off member's structures move after this (fencing)

rerun:
  file: /var/lib/shm/rerun/monitor-{run}.rrd
  connect: null
  history: true
