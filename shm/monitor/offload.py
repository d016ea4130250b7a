"""Jobs run in a child process, so that a long computation (a diagnosis: about a second) never
competes with the service's worker thread for the interpreter lock.

:class:`ProcessWorker` has the interface of :class:`shm.monitor.workers.Worker`: ``submit``
never blocks (at most ``size`` jobs in flight, more are dropped and counted), results wait in
``take()``. The child is ``python -m shm.monitor.offload MODULE:FUNCTION``, started at the first
job, fed pickled jobs on stdin and answering pickled results on stdout (length-prefixed); a
sender and a reader thread do the pipe I/O. When the child dies its jobs come back as failures
(``on_fail``) and the next job starts a new one. ``close`` terminates it.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
import pickle
import queue
import struct
import subprocess
import sys
import threading
from collections import deque
from collections.abc import Callable
from typing import Any, BinaryIO

from shm.monitor.workers import Results

log = logging.getLogger(__name__)
HEADER = struct.Struct("!Q")
NICENESS = 10  # the child process yields the CPU to the service


def write_frame(stream: BinaryIO, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(HEADER.pack(len(data)) + data)
    stream.flush()


def read_frame(stream: BinaryIO) -> Any:
    head = stream.read(HEADER.size)
    if len(head) < HEADER.size:
        raise EOFError
    size = HEADER.unpack(head)[0]
    data = stream.read(size)
    if len(data) < size:
        raise EOFError
    return pickle.loads(data)


class ProcessWorker(Results):
    """Jobs for ``target`` ('module:function') in one child process."""

    def __init__(self, name: str, target: str, size: int,
                 on_fail: Callable[[Any, str], Any]):
        self.name, self.target, self.size, self.on_fail = name, target, size, on_fail
        self._jobs: queue.Queue = queue.Queue()
        self._done: deque = deque()
        self._inflight: dict[int, Any] = {}
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._closed = False
        self._next = 0
        self.submitted = self.dropped = self.finished = self.restarts = 0
        self.on_result: Callable[[], None] = lambda: None
        self._sender = threading.Thread(target=self._send, name=f"{name}-send", daemon=True)
        self._sender.start()

    def submit(self, job: Any) -> bool:
        with self._lock:
            if self._closed or len(self._inflight) >= self.size:
                self.dropped += 1
                return False
            self._next += 1
            self._inflight[self._next] = job
            self.submitted += 1
        self._jobs.put((self._next, job))
        return True

    def warm(self) -> None:
        """Start the child now (it takes about a second to import what it needs)."""
        with self._lock:
            if not self._closed and self._proc is None:
                self._proc = self._start()

    @property
    def waiting(self) -> int:
        return len(self._inflight)

    @property
    def idle(self) -> bool:
        """Nothing in flight and every result taken."""
        return not self._inflight and not self._done

    def counters(self) -> dict[str, int]:
        return {"submitted": self.submitted, "dropped": self.dropped,
                "finished": self.finished, "waiting": self.waiting,
                "restarts": self.restarts}

    # -- the pipes --------------------------------------------------------------------------

    def _start(self) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-m", "shm.monitor.offload", self.target],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        threading.Thread(target=self._read, args=(proc,), name=f"{self.name}-read",
                         daemon=True).start()
        return proc

    def _send(self) -> None:
        while True:
            item = self._jobs.get()
            if item is None:
                return
            with self._lock:
                if self._closed:
                    return
                if self._proc is None or self._proc.poll() is not None:
                    self.restarts += self._proc is not None
                    self._proc = self._start()
                proc = self._proc
            try:
                write_frame(proc.stdin, item)
            except (OSError, ValueError):
                log.warning("%s: the child process went away", self.name)

    def _read(self, proc: subprocess.Popen) -> None:
        while True:
            try:
                key, result = read_frame(proc.stdout)
            except (EOFError, OSError, ValueError, pickle.UnpicklingError):
                break
            self._done.append(result)  # before leaving _inflight: never idle in between
            self.finished += 1
            with self._lock:
                self._inflight.pop(key, None)
            self.on_result()
        proc.wait()
        with self._lock:
            lost, closed = list(self._inflight.items()), self._closed
            if not closed:
                self._inflight.clear()
        if lost and not closed:
            log.error("%s: the child process ended (status %s) with %d job(s)", self.name,
                      proc.returncode, len(lost))
            for _, job in lost:
                self._done.append(self.on_fail(job, f"worker process ended ({proc.returncode})"))
            self.on_result()

    def close(self, timeout: float = 5.0) -> None:
        with self._lock:
            self._closed = True
            proc = self._proc
        self._jobs.put(None)
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._sender.join(timeout)


def serve(target: str) -> None:
    """The child: answer every job on stdin with ``target(job)`` on stdout."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when it ends
    module, _, name = target.partition(":")
    handler = getattr(importlib.import_module(module), name)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # stray prints must not corrupt the frames
    while True:
        try:
            key, job = read_frame(stdin)
        except EOFError:
            return
        result = handler(job)
        try:
            write_frame(stdout, (key, result))
        except (BrokenPipeError, ValueError):  # the parent is gone (killed): so is the answer
            os.dup2(os.open(os.devnull, os.O_WRONLY), stdout.fileno())  # (no flush error at
            return  # exit either, as Python's documentation on SIGPIPE advises)


if __name__ == "__main__":  # shm/__init__ (BLAS threads) ran as this module's parent
    with contextlib.suppress(OSError, AttributeError):  # background work: updates and alarms
        os.nice(NICENESS)                              # of the service come first

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    serve(sys.argv[1])
