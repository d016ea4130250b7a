"""The service on a site's network: zenoh sessions and keys, intake with recovery, each
structure's links, fleets, operator control, router rules, and the :class:`Service` process.

May import: :mod:`shm.monitor`, :mod:`shm.diagnosis`, :mod:`shm.engine`, :mod:`shm.errors`,
:mod:`shm.estimates` — never the simulators or the commands.
"""
