# A site in containers: the zenohd router (mutual TLS, access control), the service, and — in
# the "smoke" profile — a simulated sensor and a dashboard client that checks the round trip.
# The "mesh" profile is the site of two machines (deploy/OPERATIONS.md, "Several machines"):
# a second router meshed with the first (deploy/zenohd-b.json5), PostgreSQL, and fleet members
# a and b each behind its own router, sharing the database (deploy/monitor-fleet.yaml).
#
#   docker compose -f deploy/compose.yaml -p shm-site up -d --build      # router + service
#   docker compose -f deploy/compose.yaml -p shm-site --profile smoke up --build \
#       --exit-code-from watch                                           # smoke test: exit 0
#   SHM_DB_PASSWORD=... docker compose -f deploy/compose.yaml -p shm-site --profile mesh \
#       up -d --build db router router-b member-a member-b                # two routers, a fleet
#
# Certificates are made once into the "certs" volume by deploy/make-certs.sh. The service,
# the simulator and the watcher share the router's network namespace, so the monitor config's
# tls/localhost:7447 is the router here as on a systemd host (deploy/monitor.yaml).

x-shm: &shm
  image: shm:latest
  network_mode: "service:router"
  read_only: true
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  tmpfs: [/tmp]

services:
  certs:
    image: shm:latest
    build: {context: .., dockerfile: deploy/Containerfile}
    user: "0"
    network_mode: none
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        test -f /certs/ca.pem ||
        /opt/shm/deploy/make-certs.sh /certs --host router --host router-a.site
        --host router-b.site --service shm-service
        --publisher paper-beam --publisher lab --dashboard dashboard --operator operator;
        chgrp -R 10001 /certs && chmod 750 /certs && chmod 640 /certs/*-key.pem
    volumes: ["certs:/certs"]

  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/shm/zenohd.json5"]
    environment: {RUST_LOG: info}
    volumes:
      - ./zenohd.json5:/etc/shm/zenohd.json5:ro
      - certs:/etc/shm/certs:ro
    ports: ["7447:7447"]
    networks: {default: {aliases: [router-a.site]}}
    depends_on:
      certs: {condition: service_completed_successfully}
    restart: unless-stopped

  service:
    <<: *shm
    command: ["run", "--config", "/etc/shm/monitor.yaml"]
    volumes:
      - ./monitor.yaml:/etc/shm/monitor.yaml:ro
      - certs:/etc/shm/certs:ro
      - store:/var/lib/shm
    depends_on: [router]
    restart: unless-stopped
    stop_grace_period: 90s

  simulator:
    <<: *shm
    profiles: [smoke]
    command: ["simulate", "--connect", "tls/localhost:7447", "--mode", "client",
              "--ca", "/etc/shm/certs/ca.pem",
              "--cert", "/etc/shm/certs/publisher-paper-beam.pem",
              "--key", "/etc/shm/certs/publisher-paper-beam-key.pem",
              "--count", "200", "--rate", "20", "--wait", "300", "--linger", "60"]
    volumes: ["certs:/etc/shm/certs:ro"]
    depends_on: [service]

  watch:
    <<: *shm
    profiles: [smoke]
    command: ["watch", "--connect", "tls/localhost:7447", "--ca", "/etc/shm/certs/ca.pem",
              "--cert", "/etc/shm/certs/dashboard.pem",
              "--key", "/etc/shm/certs/dashboard-key.pem",
              "--structure", "paper-beam", "--leaf", "updates",
              "--count", "20", "--timeout", "600"]
    volumes: ["certs:/etc/shm/certs:ro"]
    depends_on: [service]

  # -- the "mesh" profile: two routers meshed, PostgreSQL, a fleet of two members ------------
  db:
    image: postgres:15
    profiles: [mesh]
    environment:
      POSTGRES_USER: shm
      POSTGRES_DB: shm
      POSTGRES_PASSWORD: ${SHM_DB_PASSWORD:-}  # none set: the image refuses to start
    volumes: ["db:/var/lib/postgresql/data"]
    restart: unless-stopped

  router-b:  # the second machine's router: connects to router-a.site (zenohd-b.json5)
    image: eclipse/zenoh:1.10.2
    profiles: [mesh]
    command: ["-c", "/etc/shm/zenohd.json5"]
    environment: {RUST_LOG: info}
    volumes:
      - ./zenohd-b.json5:/etc/shm/zenohd.json5:ro
      - certs:/etc/shm/certs:ro
    networks: {default: {aliases: [router-b.site]}}
    depends_on: [router]
    restart: unless-stopped

  member-a:  # behind the first router
    <<: *shm
    profiles: [mesh]
    command: ["run", "--config", "/etc/shm/monitor-fleet.yaml", "--member", "a"]
    environment: {PGPASSWORD: "${SHM_DB_PASSWORD:-}"}
    volumes:
      - ./monitor-fleet.yaml:/etc/shm/monitor-fleet.yaml:ro
      - certs:/etc/shm/certs:ro
      - member-a:/var/lib/shm  # its Rerun recordings (the store is the database)
    depends_on: [router, db]
    restart: unless-stopped
    stop_grace_period: 90s

  member-b:  # behind the second router: its nearest
    <<: *shm
    network_mode: "service:router-b"
    profiles: [mesh]
    command: ["run", "--config", "/etc/shm/monitor-fleet.yaml", "--member", "b"]
    environment: {PGPASSWORD: "${SHM_DB_PASSWORD:-}"}
    volumes:
      - ./monitor-fleet.yaml:/etc/shm/monitor-fleet.yaml:ro
      - certs:/etc/shm/certs:ro
      - member-b:/var/lib/shm
    depends_on: [router-b, db]
    restart: unless-stopped
    stop_grace_period: 90s

volumes:
  certs: {}
  store: {}
  db: {}
  member-a: {}
  member-b: {}
