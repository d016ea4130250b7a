"""What runs inside the service, one estimate at a time: config, the pipeline's stages, detection,
advisories, temperature compensation, the store and Rerun — testable without a network.

May import: :mod:`shm.diagnosis`, :mod:`shm.engine`, :mod:`shm.errors`, :mod:`shm.estimates`
— never zenoh, :mod:`shm.site`, the simulators or the commands.

Stages (each a small module): :mod:`~shm.monitor.config` (YAML, validated at start),
:mod:`~shm.monitor.stages` (decode → validate → pair → update), :mod:`~shm.monitor.detect`
(EWMA control charts, alarm lifecycle), :mod:`~shm.monitor.partial` (estimates one mode short),
:mod:`~shm.monitor.compensate` (temperature), :mod:`~shm.monitor.advisor` with
:mod:`~shm.monitor.checks` (advisories: misfit checks, diagnoses, adoption),
:mod:`~shm.monitor.pipeline` (one message through them), :mod:`~shm.monitor.deliver` (commit,
then send), :mod:`~shm.monitor.store` (SQLite history), :mod:`~shm.monitor.viz` and
:mod:`~shm.monitor.drawer` (Rerun), :mod:`~shm.monitor.history` (export, rebuild a recording),
:mod:`~shm.monitor.jsonsafe` (strict JSON out: null, never NaN).
"""
