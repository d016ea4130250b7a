# shm run --config config/monitor.yaml
# A working example for the paper's beam. Relative paths are relative to this file.
# Try it:   shm run --config config/monitor.yaml &
#           shm simulate --config config/monitor.yaml --count 2000 --rate 200
zenoh:
  mode: peer                     # peer | client | router
  listen: [tcp/127.0.0.1:7447]   # loopback only; add tls/<host>:<port> with tls: below
  connect: []                    # e.g. [tcp/router.example:7447] in client mode
  multicast_scouting: false
  # tls: {root_ca: ca.pem, certificate: service.pem, private_key: service-key.pem, mtls: true}
  #                              # certificates: deploy/make-certs.sh; a site: deploy/monitor.yaml
  wait_for_router: true          # client mode: start before the router, connect once it is up
  retry: {initial_ms: 200, max_ms: 2000}   # reconnection back-off after the router went away
key_prefix: shm                  # subscribes shm/*/modal; publishes shm/<s>/alerts|rejected|updates

structures:
  paper-beam:
    model: paper-beam            # a model YAML file (e.g. paper-beam.yaml) or a built-in name
    family: bending              # modes of this family: bending | axial | all
    test_modes: 10               # baseline modes used as CMCM test vectors
    modes: [1, 2, 3, 4]          # analytical modes the estimates are paired with
    min_modes: 2                 # fewer paired: the estimate is recorded as unusable
    mac_min: 0.9                 # pairing: MAC at least this ...
    max_frequency_error: 0.15    # ... and |Δf|/f at most this
    expansion: auto              # complete | guyan | serep | dynamic | auto (dynamic on subsets)
    # detection: {...}           # per-structure overrides of the detection settings below

detection:
  baseline_estimates: 100        # charted estimates that learn each chart's mean and scatter
  ewma_lambda: 0.25
  control_limit: 6.0             # L, in standard deviations of the EWMA
  min_change_alpha: 0.02         # dead band: smaller stiffness changes never alarm
  min_change_gamma: 0.01
  persistence: 3                 # estimates beyond a limit before an alarm is raised
  clear_after: 5                 # estimates back inside before it is cleared
  limits: {alpha_min: -0.2, gamma_max: 0.1}   # absolute limits (critical alarms)
  # element_limits: {e10: {alpha_min: -0.3}}

store:
  path: ../monitor-store/monitor.sqlite
  synchronous: full              # full: each batch fsynced before its alarms go out

queue:
  size: 1024                     # estimates waiting for the worker
  policy: drop-oldest            # when full: drop-oldest (counted as dropped in the state) or
                                 # block (the publisher is slowed through zenoh; nothing dropped)

# zenoh's advanced subscriber: nothing published during a router outage is lost, as long as
# the publisher's cache (shm simulate --cache, default 10000) and `history` hold it; what cannot
# be recovered is counted (missed in the state), never silently lost.
recovery:
  enabled: true
  history: 10000                 # estimates asked of each publisher at start, at take-over and
                                 # after an outage (the most an outage can cost, then missed)
  max_age: 86400                 # s: older cached estimates are not asked for at start

fleet:                           # several `shm run` processes sharing these structures
  member: null                   # this process's name (or shm run --member NAME); null: owns all
  settle: 1.0                    # s to learn the other members before claiming structures
max_message_bytes: 1000000
fit: true                        # per-estimate fit of the updated model (frequency, ζ, MAC)

rerun:
  file: ../monitor-store/monitor-{run}.rrd   # one recording per run; null for none
  connect: null                  # or rerun+http://127.0.0.1:9876/proxy to stream to a viewer
  history: true                  # each run's recording starts with the stored history
