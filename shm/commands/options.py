"""Checks of command-line values that argparse's ``type=`` lets through: the range of a number
(``--significance 2``, ``-n -3``) and a choice with a "did you mean" (``--family bendng``).

A value out of range is bad input: one :class:`~shm.errors.ShmError` naming the option, which
the command line prints on one line with exit status 2 — as for every other mistake, rather
than argparse's usage text or a traceback from deep inside the computation.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from typing import TypeVar

from shm.engine.document import range_problem
from shm.errors import ShmError

Number = TypeVar("Number", int, float)


def in_range(value: Number | None, option: str, lo: float | None = None,
             hi: float | None = None, open_lo: bool = False,
             open_hi: bool = False) -> Number | None:
    """``value`` when finite and within [lo, hi] (``open_*``: that end excluded); None (the
    option not given) passes. Else the error naming ``option``."""
    if value is None:
        return None
    problem = range_problem(float(value), lo, hi, open_lo, open_hi)
    if problem:
        raise ShmError(problem, option)
    return value


def one_of(value: str | None, choices: Sequence[str], option: str) -> str | None:
    """``value`` when one of ``choices`` (None passes); else the error naming ``option`` and
    the closest choice."""
    if value is None or value in choices:
        return value
    close = difflib.get_close_matches(value, list(choices), n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise ShmError(f"unknown value {value!r} ({hint}use {', '.join(choices)})", option)
