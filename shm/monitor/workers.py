"""Where the service's side computations run: a thread with a bounded queue (:class:`Worker`),
the service's own worker thread between rounds (:class:`IdleWorker`), or inline for tests
(:class:`InlineWorker`). ``submit`` never blocks (a full queue drops the job, counted); results
wait in ``take()`` for the service's worker thread."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)


class Results:
    """Where a worker's finished results wait for the service's worker thread (``take``)."""

    _done: deque

    def take(self) -> list[Any]:
        out = []
        while self._done:
            out.append(self._done.popleft())
        return out


class Worker(Results):
    """One thread working through a bounded queue of jobs; results wait in ``take()``."""

    def __init__(self, name: str, handler: Callable[[Any], Any], size: int):
        self.name, self.handler = name, handler
        self._jobs: queue.Queue = queue.Queue(maxsize=size)
        self._done: deque = deque()
        self._stop = threading.Event()
        self.submitted = self.dropped = self.finished = 0
        self.running = False
        self.on_result: Callable[[], None] = lambda: None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, job: Any) -> bool:
        """Queue ``job``; False (and counted as dropped) when the queue is full or closed."""
        if self._stop.is_set():
            self.dropped += 1
            return False
        try:
            self._jobs.put_nowait(job)
        except queue.Full:
            self.dropped += 1
            return False
        self.submitted += 1
        return True

    @property
    def waiting(self) -> int:
        return self._jobs.qsize()

    @property
    def idle(self) -> bool:
        """Every accepted job finished and its result taken."""
        return self.finished >= self.submitted and not self._done

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                job = self._jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            self.running = True
            try:
                self._done.append(self.handler(job))
            except Exception:
                log.exception("%s: job failed", self.name)
            finally:
                self.running = False
                self.finished += 1
            self.on_result()

    def close(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def counters(self) -> dict[str, int]:
        return {"submitted": self.submitted, "dropped": self.dropped,
                "finished": self.finished, "waiting": self.waiting}


class IdleWorker(Results):
    """Jobs computed on the service's worker thread when no estimate is waiting
    (:meth:`run_idle`), or at once (:meth:`run_now`): routine misfit checks never compete
    with the updates for the interpreter, and never delay a queued estimate."""

    def __init__(self, name: str, handler: Callable[[Any], Any], size: int,
                 max_wait: float = 0.1):
        self.name, self.handler, self.size, self.max_wait = name, handler, size, max_wait
        self._jobs: deque = deque()  # (job, time.monotonic() when submitted)
        self._done: deque = deque()
        self.submitted = self.dropped = self.finished = 0
        self.on_result: Callable[[], None] = lambda: None

    def submit(self, job: Any) -> bool:
        if len(self._jobs) >= self.size:
            self.dropped += 1
            return False
        self._jobs.append((job, time.monotonic()))
        self.submitted += 1
        return True

    def run_now(self, job: Any) -> bool:
        self.submitted += 1
        self._compute(job)
        return True

    def run_idle(self, busy: bool = False) -> bool:
        """Compute the oldest waiting job (True when one ran) — when nothing else waits, or,
        ``busy``, once it has waited ``max_wait`` seconds (so a steady stream cannot starve
        the checks: they then take at most one slot per ``max_wait``)."""
        if not self._jobs or (busy and time.monotonic() - self._jobs[0][1] < self.max_wait):
            return False
        self._compute(self._jobs.popleft()[0])
        return True

    def _compute(self, job: Any) -> None:
        try:
            self._done.append(self.handler(job))
        except Exception:
            log.exception("%s: job failed", self.name)
        finally:
            self.finished += 1

    @property
    def waiting(self) -> int:
        return len(self._jobs)

    @property
    def idle(self) -> bool:
        return not self._jobs and not self._done

    def close(self, timeout: float = 0.0) -> None:
        self._jobs.clear()

    def counters(self) -> dict[str, int]:
        return {"submitted": self.submitted, "dropped": self.dropped,
                "finished": self.finished, "waiting": self.waiting}


class InlineWorker:
    """The :class:`Worker` interface, computing at ``submit`` (a pipeline without threads)."""

    def __init__(self, name: str, handler: Callable[[Any], Any]):
        self.name, self.handler = name, handler
        self._done: list[Any] = []
        self.submitted = self.finished = 0
        self.on_result: Callable[[], None] = lambda: None

    def submit(self, job: Any) -> bool:
        self.submitted += 1
        self._done.append(self.handler(job))
        self.finished += 1
        return True

    def take(self) -> list[Any]:
        out, self._done = self._done, []
        return out

    def run_now(self, job: Any) -> bool:
        return self.submit(job)

    def run_idle(self, busy: bool = False) -> bool:
        return False  # nothing ever waits: every job ran at submit

    @property
    def idle(self) -> bool:
        return not self._done

    def close(self, timeout: float = 0.0) -> None:
        pass

    def counters(self) -> dict[str, int]:
        return {"submitted": self.submitted, "finished": self.finished}
