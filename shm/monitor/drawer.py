"""The Rerun drawing thread of the service: accepted records are drawn in batches (one call per
series per batch) away from the worker, so drawing never delays an alarm."""

from __future__ import annotations

import logging
import threading
from typing import Any

from shm.monitor.viz import RerunSink

log = logging.getLogger(__name__)
DRAW_EVERY = 0.5  # s: accepted records are drawn in Rerun in batches at most this old
DRAW_MOST = 512


class Drawer:
    """Draws accepted records in Rerun on its own thread, in batches (one call per series
    per batch), so drawing never delays an alarm."""

    def __init__(self, viz: RerunSink):
        self.viz = viz
        self._records: list[dict[str, Any]] = []
        self._counts: dict[str, tuple[str | None, dict[str, int]]] = {}
        self._cv = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="shm-rerun", daemon=True)
        self._thread.start()

    def add(self, records: list[dict[str, Any]],
            counts: dict[str, tuple[str | None, dict[str, int]]]) -> None:
        with self._cv:
            self._records.extend(records)
            self._counts.update(counts)
            if len(self._records) >= DRAW_MOST:
                self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                if not self._closing:
                    self._cv.wait(DRAW_EVERY)
                records, counts = self._records, self._counts
                self._records, self._counts = [], {}
                closing = self._closing
            try:
                self.viz.records(records)
                for s, (t, c) in counts.items():
                    self.viz.counts(s, t, c)
            except Exception:
                log.exception("Rerun logging failed")
            if closing:
                return

    def close(self) -> None:
        """Draw what is waiting, then stop."""
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._thread.join()
