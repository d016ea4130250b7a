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
  # lease_ms: 3000               # the session lease this end announces: its router drops it
  #                              # (and its tokens) after this long without a word. Default:
  #                              # zenoh's 10 s; a fleet member's fleet.lease_s when shorter
key_prefix: shm                  # subscribes shm/*/modal; publishes shm/<s>/alerts|advisories|
                                 # rejected|updates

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
    # advisories: {adopt: true}  # ... of the advisories, and temperature: {...}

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
  partial_estimates: true        # chart estimates one mode short, corrected by what leaving
                                 # that mode out did over the baseline period (well-determined
                                 # elements only; shm/monitor/partial.py)

# Model-form advisories (shm/monitor/advisor.py): every estimate's misfit with the model's own
# stiffness+damping fit is checked against the noise the estimate states (std_frequency_hz,
# std_damping_ratio, std_shape); when it stays beyond noise the service diagnoses recent
# estimates (as shm diagnose does) and publishes shm/<structure>/advisories — which physics the
# model leaves out, where and how large, the fit before and after — instead of the element
# alarms it explains (those are recorded as suppressed, never published). Alarms raised while
# the misfit is in question wait for the check (about 10 ms) or the diagnosis (about 1 s).
advisories:
  enabled: true
  significance: 0.001            # a check (and the diagnosis) is beyond noise below this p
  persistence: 3                 # checks beyond noise in a row before the diagnosis runs
  clear_after: 10                # checks within noise in a row resolve a standing advisory
  window: 6                      # estimates diagnosed together: the latest, since the misfit rose
  check_interval: 0.05           # s between routine checks (an estimate raising an alarm: at once)
  rediagnose_every: 500          # estimates between diagnoses of a standing misfit, and of the
                                 # latest window (0: only at the end of the baseline period)
  hold_seconds: 30               # alarms held for a diagnosis go out after this at the latest
  adopt: false                   # true: an explained advisory's augmented model becomes the
                                 # structure's baseline (recorded; the charts re-learn on it)
  queue: 2                       # diagnoses waiting for their worker; more are dropped (counted)
  process: true                  # diagnoses in a child process (false: a thread of this one)
  shape_noise: null              # relative std of a shape entry for estimates stating none
                                 # (null: 0.002)

# Stiffness–temperature compensation (shm/monitor/compensate.py): over the baseline period the
# service learns one κ (K(T) = (1 + κ(T − T_ref))·K) from the estimates' temperature channel and
# charts every α brought to T_ref, so a seasonal stiffness swing raises no alarm and a loss
# hidden inside it still does. A stream without the channel is charted as it comes.
temperature:
  compensate: true
  channel: temperature_c         # environment channel of the estimates (°C)
  min_range_c: 2.0               # the baseline period must span this much to learn κ

store:
  path: ../monitor-store/monitor.sqlite
  synchronous: full              # full: each batch fsynced before its alarms go out
  retention:                     # what stays on disk (null: everything, forever)
    payload_days: 90             # raw estimates, days after receipt
    detail_days: 365             # each result's details (detector values, per-mode fit); α, γ,
                                 # their std, the fit test, alarms and advisories stay forever
    rejected_keep: 10000         # the last rejections (their counts are kept forever)
    every_s: 3600                # how often retention runs (and returns freed pages)

queue:
  size: 1024                     # estimates waiting for the worker
  policy: block                  # when full: block (the publisher, or the backlog recovered
                                 # after an outage, is pulled at the worker's pace; nothing is
                                 # lost; state queries wait behind a flood), spool (what does
                                 # not fit waits in a file beside the store: queries stay
                                 # instant; lost estimates in one flood soak, see README) or
                                 # drop-oldest (only the freshest kept: counted as dropped in
                                 # the state, warned of in the log)
  spool_mb: 1024                 # payload the spool holds before the queue blocks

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
max_decode_seconds: 0.25         # s a message may take to decode and validate; slower ones are
                                 # rejected, counted over_budget (null: no limit). Linear in its
                                 # size: one at max_message_bytes takes ~0.03 s
max_future: 86400                # s an estimate's time may lie after its receipt (null: any)
backfill: false                  # true: chart estimates measured before the last charted one
                                 # (false: recorded, not charted — late or time going back)
fit: true                        # per-estimate fit of the updated model (frequency, ζ, MAC)

rerun:
  file: ../monitor-store/monitor-{run}.rrd   # one recording per run; null for none
  connect: null                  # or rerun+http://127.0.0.1:9876/proxy to stream to a viewer
  history: true                  # each run's recording starts with the stored history
