"""Strict reading of the YAML documents a user writes: model files and the service's config.

A typo in a hand-written file must not change what is computed without a word: ``suports:``
would give a free-free beam, ``masess:`` a model without its masses. So both loaders

- refuse a duplicate mapping key (PyYAML keeps the last one silently): :func:`read_yaml`;
- refuse an unknown key, naming its path and the closest known key: :func:`unknown_key`;
- read ``1e-3`` as the number it is (YAML 1.1, PyYAML's dialect, wants a dot — ``1.0e-3`` —
  and reads ``1e-3`` as a string; YAML 1.2 and JSON do not): :class:`StrictLoader` and
  :func:`as_number`, one rule for both.

Every problem is one :class:`~shm.errors.ShmError` naming the file and the key or line.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable, Mapping
from typing import Any

import yaml

from shm.errors import ShmError

# A YAML 1.2 float with an exponent and no dot (1e-3, 2E5, -1e+10): YAML 1.1 reads it as text.
EXPONENT_FLOAT = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")


class DuplicateKey(yaml.YAMLError):
    """A mapping states ``key`` twice (lines are 1-based)."""

    def __init__(self, key: Any, line: int, first_line: int, path: str):
        self.key, self.line, self.first_line, self.path = key, line, first_line, path
        super().__init__(f"duplicate key {key!r}")


class StrictLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses duplicate mapping keys and reads ``1e-3`` as a float."""

    def get_single_node(self) -> yaml.Node | None:
        self.root = super().get_single_node()  # kept: a duplicate's path is found from it
        return self.root

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        first_line: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            try:
                if key in first_line:
                    raise DuplicateKey(key, line, first_line[key],
                                       _path_to(getattr(self, "root", None), node))
                first_line[key] = line
            except TypeError:  # an unhashable key: SafeLoader's own error says so
                break
        return super().construct_mapping(node, deep)


StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", EXPONENT_FLOAT,
                                   list("-+0123456789"))


def _path_to(root: yaml.Node | None, target: yaml.Node) -> str:
    """The dotted path of mapping ``target`` below ``root`` ('' at the top; '?' not found)."""
    stack: list[tuple[yaml.Node, str]] = [(root, "")] if root is not None else []
    seen: set[int] = set()
    while stack:
        node, path = stack.pop()
        if node is target:
            return path
        if id(node) in seen:  # an alias: already walked
            continue
        seen.add(id(node))
        if isinstance(node, yaml.MappingNode):
            stack += [(v, f"{path}.{k.value}" if path else str(k.value)) for k, v in node.value]
        elif isinstance(node, yaml.SequenceNode):
            stack += [(v, f"{path}[{i}]") for i, v in enumerate(node.value)]
    return "?"


def read_yaml(text: str, source: str) -> Any:
    """Decode one YAML document strictly (see the module docstring); errors name ``source``
    and the line."""
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except DuplicateKey as exc:
        where = f"{exc.path}.{exc.key}" if exc.path else str(exc.key)
        raise ShmError(f"duplicate key at line {exc.line} (first at line {exc.first_line})",
                       source, where) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ShmError(f"is not valid YAML{where}: {getattr(exc, 'problem', None) or exc}",
                       source) from None


def unknown_key(key: Any, known: Iterable[str], source: str, where: str) -> ShmError:
    """The error for ``key`` under ``where`` (dotted; '' at the top), not one of ``known``:
    the closest known key suggested when one is close."""
    names = sorted(map(str, known))
    close = difflib.get_close_matches(str(key), names, n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return ShmError(f"unknown field ({hint}known: {', '.join(names) or 'none'})", source,
                    f"{where}.{key}" if where else str(key))


def check_keys(obj: Mapping, known: Iterable[str], source: str, where: str) -> None:
    """Refuse the first key of ``obj`` not in ``known`` (in the file's order)."""
    known = set(known)
    for key in obj:
        if str(key) not in known:
            raise unknown_key(key, known, source, where)


def as_number(value: Any) -> float | int | None:
    """A YAML number (bool is not one), also written as ``1e-3`` (a string in YAML 1.1, read
    by a loader other than :class:`StrictLoader`); None for anything else."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return value
    if isinstance(value, str) and EXPONENT_FLOAT.match(value.strip()):
        return float(value.replace("_", ""))
    return None


def range_problem(value: float, lo: float | None = None, hi: float | None = None,
                  open_lo: bool = False, open_hi: bool = False) -> str | None:
    """What is wrong with ``value`` against [lo, hi] (``open_*``: that end excluded), or None:
    the one wording of a range error for files and command-line options alike."""
    if not math.isfinite(value):
        return "must be finite"
    if lo is not None and (value <= lo if open_lo else value < lo):
        return f"must be {'>' if open_lo else '≥'} {lo:g}, got {value:g}"
    if hi is not None and (value >= hi if open_hi else value > hi):
        return f"must be {'<' if open_hi else '≤'} {hi:g}, got {value:g}"
    return None
