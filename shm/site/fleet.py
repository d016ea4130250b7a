"""Several service processes sharing a fleet of structures: each structure owned by exactly one
live member, a liveliness-based view of who owns what, hand-over when members come and go.

Keys (``p`` the prefix): every member holds the liveliness token ``p/@fleet/<member>``; the
owner of structure ``s`` holds ``p/<s>/owner/<member>`` (and ``p/<s>/service``) and is the only
one subscribed to ``p/<s>/modal`` and answering ``p/<s>/state``. ``shm owners`` prints the view.

Every member runs the same pure :func:`assign` on the members it sees (bounded-load rendezvous
hashing: balanced, and a member joining or leaving moves only the structures it must), so they
agree once their views agree. A member gives up a structure the plan no longer gives it (stop
intake, finish and commit what is queued, then drop the owner token) and claims one the plan
gives it only when no other member's owner token for it is left — never two owners from the
plan's point of view. A new owner restores the structure's detector and counters from the
shared store and, through the advanced subscriber's history, gets whatever was published while
nobody owned it (duplicates of stored estimates are dropped). The members must share the store
(one SQLite file on one host; see deploy/OPERATIONS.md).

Liveliness is the fast path, the store's leases the ground truth: a member whose every lease of
these structures ran out more than one lease ago is presumed gone (:func:`presumed_gone`) even
while zenoh still shows its tokens — a router that never drops a member cut off must not keep
its structures unwatched (a member's tokens can outlive its pulled cable long after its lease
expired: tests/test_multihost.py).
"""

from __future__ import annotations

import hashlib
import logging
import threading
import time
from collections.abc import Iterable

log = logging.getLogger(__name__)


def member_key(prefix: str, member: str = "*") -> str:
    return f"{prefix}/@fleet/{member}"


def owner_key(prefix: str, structure: str = "*", member: str = "*") -> str:
    return f"{prefix}/{structure}/owner/{member}"


def _weight(member: str, structure: str) -> int:
    return int.from_bytes(hashlib.sha256(f"{member}\0{structure}".encode()).digest()[:8], "big")


def assign(members: Iterable[str], structures: Iterable[str]) -> dict[str, set[str]]:
    """Structures per member: each structure (in name order) to the member of highest weight
    that still has room — ⌊n/m⌋ each, and ⌊n/m⌋ + 1 for the first n mod m to get there.
    Deterministic and balanced; no member → {}."""
    members, structures = sorted(set(members)), sorted(set(structures))
    if not members:
        return {}
    low, extra = divmod(len(structures), len(members))
    plan: dict[str, set[str]] = {m: set() for m in members}
    for s in structures:
        for m in sorted(members, key=lambda m: (-_weight(m, s), m)):
            load = len(plan[m])
            if load < low or (load == low and extra > 0):
                extra -= load == low
                plan[m].add(s)
                break
    return plan


def presumed_gone(leases: dict[str, tuple[str, int, float]], structures: Iterable[str],
                  lease: float, member: str) -> set[str]:
    """Members other than ``member`` holding leases of ``structures`` in the store
    (``{structure: (owner, token, seconds left)}``), all of them run out more than ``lease``
    seconds ago: neither renewed nor taken over since — gone, whatever zenoh says."""
    rows = [leases[s] for s in structures if s in leases]
    live = {owner for owner, _, left in rows if left > -lease}
    return {owner for owner, _, _ in rows} - live - {member}


class FleetView:
    """Members and owners as seen through liveliness (updated by zenoh's callbacks)."""

    def __init__(self, session, prefix: str):
        self.prefix = prefix
        self._lock = threading.Lock()
        self.members: set[str] = set()
        self.owners: dict[str, set[str]] = {}
        self.changed = threading.Event()
        live = session.liveliness()
        self._subs = [live.declare_subscriber(member_key(prefix), self._on_member, history=True),
                      live.declare_subscriber(owner_key(prefix), self._on_owner, history=True)]

    def _alive(self, sample) -> bool:
        import zenoh

        return sample.kind == zenoh.SampleKind.PUT

    def _on_member(self, sample) -> None:
        member = str(sample.key_expr).rsplit("/", 1)[1]
        with self._lock:
            (self.members.add if self._alive(sample) else self.members.discard)(member)
        self.changed.set()

    def _on_owner(self, sample) -> None:
        parts = str(sample.key_expr).split("/")
        structure, member = parts[-3], parts[-1]
        with self._lock:
            owners = self.owners.setdefault(structure, set())
            (owners.add if self._alive(sample) else owners.discard)(member)
        self.changed.set()

    def snapshot(self) -> tuple[set[str], dict[str, set[str]]]:
        with self._lock:
            return set(self.members), {s: set(o) for s, o in self.owners.items() if o}

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []


class Fleet:
    """This process as one member: its token, the view, and the decisions what to give up and
    what to claim (the service carries them out)."""

    def __init__(self, session, prefix: str, member: str, structures: Iterable[str],
                 settle: float = 1.0):
        self.session, self.prefix, self.member = session, prefix, member
        self.structures = tuple(structures)
        self._token = session.liveliness().declare_token(member_key(prefix, member))
        self._claims: dict[str, object] = {}
        self.view = FleetView(session, prefix)
        self._ready_at = time.monotonic() + settle

    def plan(self, gone: Iterable[str] = ()) -> set[str]:
        members, _ = self.view.snapshot()
        members = (members - set(gone)) | {self.member}
        return assign(members, self.structures).get(self.member, set())

    def decide(self, owned: set[str], gone: Iterable[str] = ()) -> tuple[set[str], set[str]]:
        """(structures to give up, structures to claim now) given those ``owned``; ``gone``:
        members presumed gone (:func:`presumed_gone`), their tokens ignored."""
        if time.monotonic() < self._ready_at:
            return set(), set()
        self.view.changed.clear()
        gone = set(gone) - {self.member}
        want = self.plan(gone)
        _, owners = self.view.snapshot()
        claim = {s for s in want - owned if not owners.get(s, set()) - gone - {self.member}}
        return owned - want, claim

    def claim(self, structure: str) -> None:
        self._claims[structure] = self.session.liveliness().declare_token(
            owner_key(self.prefix, structure, self.member))
        log.warning("fleet member %s now owns %s", self.member, structure)

    def release(self, structure: str) -> None:
        token = self._claims.pop(structure, None)
        if token is not None:
            token.undeclare()
            log.warning("fleet member %s gave up %s", self.member, structure)

    def close(self) -> None:
        for s in list(self._claims):
            self.release(s)
        self.view.close()
        self._token.undeclare()


def owners_view(session, prefix: str, timeout: float = 2.0) -> dict[str, list[str]]:
    """Who owns what, from a liveliness query: structure → members (``shm owners``)."""
    out: dict[str, list[str]] = {}
    for reply in session.liveliness().get(owner_key(prefix), timeout=timeout):
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")
        out.setdefault(parts[-3], []).append(parts[-1])
    return {s: sorted(m) for s, m in sorted(out.items())}


def served_view(session, prefix: str, timeout: float = 2.0) -> list[str]:
    """The structures some service process watches (its ``p/<s>/service`` token), fleet
    member or not (``shm owners`` shows those no member owns as a lone service's)."""
    return sorted({str(r.ok.key_expr).split("/")[-2]
                   for r in session.liveliness().get(f"{prefix}/*/service", timeout=timeout)
                   if r.ok is not None})


def members_view(session, prefix: str, timeout: float = 2.0) -> list[str]:
    return sorted(str(r.ok.key_expr).rsplit("/", 1)[1]
                  for r in session.liveliness().get(member_key(prefix), timeout=timeout)
                  if r.ok is not None)
