"""One error type for everything a user can get wrong: it names where and what."""

from __future__ import annotations


class ShmError(Exception):
    """A user-facing error: ``source`` (file, message or field) and what is wrong.

    The command line prints ``str(error)`` on one line and exits with status 2.
    """

    def __init__(self, message: str, source: str | None = None, field: str | None = None):
        self.message = message
        self.source = source
        self.field = field
        super().__init__(self._render())

    def _render(self) -> str:
        where = ": ".join(p for p in (self.source, self.field) if p)
        return f"{where}: {self.message}" if where else self.message

    def within(self, source: str) -> ShmError:
        """The same error attributed to ``source`` (e.g. a file name) when it had none."""
        if self.source is None:
            return ShmError(self.message, source, self.field)
        return self
