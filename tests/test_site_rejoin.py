"""The service's own ask of a (re)appearing publisher's cache (:class:`shm.site.intake.Rejoin`),
on real loopback sessions, with the race that zenoh's late-publisher query loses made
deterministic: the publisher's liveliness token is routed before its cache answers."""

from __future__ import annotations

import time

import pytest

from shm.site.intake import Rejoin
from shm.site.transport import free_port, loopback, open_session

KEY = "t/x/modal"


@pytest.fixture()
def sessions():
    port = free_port()
    service = open_session(loopback(port, listen=True))
    publisher = open_session(loopback(port, listen=False))
    yield service, publisher
    publisher.close()
    service.close()


def watch(service, deliver, retry: float = Rejoin.RETRY, **options):
    """A :class:`Rejoin` on ``KEY`` handing on to ``deliver``, and the live subscriber that
    offers it what arrives (as the intake's advanced subscriber does)."""
    rejoin = Rejoin(service, KEY, deliver, **options)
    rejoin.RETRY = retry
    return rejoin, service.declare_subscriber(KEY, rejoin.offer)


def sn(sample) -> int:
    return sample.source_info.source_sn


def wait(predicate, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.02)


def test_a_cache_routed_after_its_token_is_asked_again_and_its_backlog_comes_first(sessions):
    import zenoh

    service, publisher = sessions
    got: list[int] = []
    rejoin, live = watch(service, lambda s: got.append(int(s.payload.to_bytes())),
                         max_age=None, hold_limit=100, delay=0.3, retry=1.0)
    pub = publisher.declare_publisher(KEY)
    gid = pub.id
    token = publisher.liveliness().declare_token(f"{KEY}/@adv/pub/{gid.zid}/{gid.eid}/_")

    def cache(query) -> None:  # the backlog a cache holds: 0..9
        for k in range(10):
            query.reply(KEY, f"{k}".encode())

    time.sleep(0.1)
    for k in range(8, 15):  # live while the backlog is asked for: held
        pub.put(f"{k}".encode(), source_info=zenoh.SourceInfo(gid, k))
    time.sleep(0.5)  # the first ask (0.3 s after the token) found no cache: asked again
    assert got == []
    queryable = publisher.declare_queryable(f"{KEY}/@adv/pub/{gid.zid}/{gid.eid}/**", cache)
    wait(lambda: len(got) >= 17)
    time.sleep(0.2)
    # the backlog first, then what was live meanwhile; 8 and 9 twice (the pipeline drops
    # repeats: this fake cache's answers carry no source id to skip them by)
    assert got == list(range(10)) + list(range(8, 15))
    assert (rejoin.asked, rejoin.recovered) == (2, 10)
    pub.put(b"15", source_info=zenoh.SourceInfo(gid, 15))  # no ask pending: straight on
    wait(lambda: len(got) >= 18)
    assert got[-1] == 15
    rejoin.undeclare()
    for entity in (live, queryable, token, pub):
        entity.undeclare()


def test_answers_already_held_are_skipped_by_source_id_and_sequence(sessions):
    from shm.site.intake import estimate_publisher

    service, publisher = sessions
    got: list[int] = []
    rejoin, live = watch(service, lambda s: got.append(sn(s)), max_age=3600, hold_limit=100,
                         delay=0.8)
    pub = estimate_publisher(publisher, KEY, cache=100)
    time.sleep(0.3)
    for _ in range(5):  # live (held), and cached
        pub.put(b"x")
    wait(lambda: len(got) >= 5)
    time.sleep(0.3)
    assert got == list(range(5))
    assert (rejoin.asked, rejoin.recovered) == (1, 0)
    rejoin.undeclare()
    live.undeclare()
    pub.undeclare()


def test_held_samples_beyond_the_limit_are_handed_on_not_lost(sessions):
    import zenoh

    service, publisher = sessions
    got: list[int] = []
    rejoin, live = watch(service, lambda s: got.append(sn(s)), max_age=3600, hold_limit=3,
                         delay=0.5, retry=0.2)
    pub = publisher.declare_publisher(KEY)
    gid = pub.id
    token = publisher.liveliness().declare_token(f"{KEY}/@adv/pub/{gid.zid}/{gid.eid}/_")
    time.sleep(0.2)
    for k in range(5):
        pub.put(b"x", source_info=zenoh.SourceInfo(gid, k))
    wait(lambda: len(got) >= 5)
    assert sorted(got) == list(range(5))
    assert got[:2] == [3, 4]  # beyond the 3 held: handed on at once (out of order)
    rejoin.undeclare()
    for entity in (live, token, pub):
        entity.undeclare()
