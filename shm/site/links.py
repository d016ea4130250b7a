"""The zenoh entities of one structure the service owns: its output publishers, the state
queryable, the liveliness token and — in a fleet — its own estimate subscriber.

Keys (``p`` the prefix, ``s`` the structure): publishes ``p/s/alerts``, ``p/s/rejected``,
``p/s/updates``; answers ``p/s/state`` and operator requests on ``p/s/control/rebaseline``
(:mod:`shm.site.control`); holds liveliness ``p/s/service``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from shm.site.control import REBASELINE
from shm.site.intake import Intake

log = logging.getLogger(__name__)
OUTPUTS = ("alerts", "rejected", "updates")


class Link:
    """Declared on :meth:`open`, undeclared on :meth:`close` (intake first, on its own)."""

    def __init__(self, session, prefix: str, structure: str):
        self.session, self.prefix, self.structure = session, prefix, structure
        self.publishers: dict[str, Any] = {}
        self.intake: Intake | None = None
        self._entities: list[Any] = []

    def key(self, leaf: str) -> str:
        return f"{self.prefix}/{self.structure}/{leaf}"

    def open(self, answer: Callable[[Any], None],
             intake: Callable[[], Intake] | None = None,
             control: Callable[[Any], None] | None = None) -> Link:
        import zenoh

        z, block = self.session, zenoh.CongestionControl.BLOCK
        for leaf in OUTPUTS:
            self.publishers[leaf] = z.declare_publisher(self.key(leaf), congestion_control=block)
        self._entities.append(z.declare_queryable(self.key("state"), answer))
        if control is not None:
            self._entities.append(z.declare_queryable(self.key(REBASELINE), control))
        self._entities.append(z.liveliness().declare_token(self.key("service")))
        if intake is not None:
            self.intake = intake()
        return self

    def close_intake(self) -> None:
        if self.intake is not None:
            self.intake.close()
            self.intake = None

    def close(self) -> None:
        self.close_intake()
        for entity in [*self.publishers.values(), *self._entities]:
            try:
                entity.undeclare()
            except Exception:
                log.debug("undeclare on %s failed", self.structure, exc_info=True)
        self.publishers, self._entities = {}, []
