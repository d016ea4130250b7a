"""The monitoring service: zenoh in, CMCM per estimate, element alarms out, trends in Rerun.

Stages (each a small module): :mod:`~shm.monitor.config` (YAML, validated at start),
:mod:`~shm.monitor.stages` (decode → validate → pair → update), :mod:`~shm.monitor.detect`
(EWMA control charts, alarm lifecycle), :mod:`~shm.monitor.store` (SQLite history),
:mod:`~shm.monitor.viz` (Rerun), :mod:`~shm.monitor.pipeline` (one message through them),
:mod:`~shm.monitor.service` (threads, zenoh keys, shutdown), :mod:`~shm.monitor.simulate`,
:mod:`~shm.monitor.demo` and :mod:`~shm.monitor.history`.
"""
