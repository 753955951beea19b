"""The batched radio decisions (core/radio_batch.py) equal the scalar `Radio`'s, element for
element, on random configurations (docs/architecture.md, "Radio"); the medium's batched
path delivers what every receiver's own radio delivers."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tracemalloc

import numpy as np
from conftest import CORRIDOR
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmrt.config.world import load_world
from swarmrt.core.channel import LIVE_KEYS, Radio, broadcast_period, link_hash, link_uniform, radio_stats
from swarmrt.core.medium import Medium
from swarmrt.core.messages import Nbr, Sense
from swarmrt.core.physics import RadioLinks
from swarmrt.core.radio_batch import (
    CAUSE_NAMES,
    NO_MEMO,
    Pairs,
    Radios,
    judge_pairs,
    link_hashes,
    link_uniforms,
    same_links,
)
from swarmrt.core.schema import CommsSection

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
u64 = st.integers(0, (1 << 64) - 1)
prob = st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0))
comms_st = st.builds(
    CommsSection,
    range=st.one_of(st.just(math.inf), st.just(0.0), st.floats(0.1, 20.0)),
    rate=st.floats(1.0, 40.0),
    loss=prob,
    loss_model=st.sampled_from(["bernoulli", "gilbert_elliott", "distance"]),
    burst=st.floats(0.5, 30.0),
    latency=st.one_of(st.just(0.0), st.floats(0.0, 0.5)),
    jitter=st.one_of(st.just(0.0), st.floats(0.0, 0.5)),
    bandwidth=st.one_of(st.just(math.inf), st.floats(10.0, 5000.0)),
    capacity=st.one_of(st.just(math.inf), st.integers(0, 6).map(float)),
)


@SETTINGS
@given(seed=u64, keys=st.lists(st.tuples(u64, u64, u64), min_size=1, max_size=30), stream=st.integers(1, 5))
def test_the_hashes_are_the_scalar_hashes(seed, keys, stream):
    s, r, q = (np.array(col, dtype=np.uint64) for col in zip(*keys))
    assert link_hashes(seed, s, r, q, stream).tolist() == [link_hash(seed, *k, stream) for k in keys]
    assert link_uniforms(seed, s, r, q, stream).tolist() == [link_uniform(seed, *k, stream) for k in keys]


def nbr(sender: int, seq: int, tick: int) -> Nbr:
    return Nbr(sender, seq, tick, 0.0, 0.0, 0.0, 0.0, 0.0, "follower")


@SETTINGS
@given(
    comms=comms_st,
    changed=comms_st,
    seed=u64,
    dt=st.sampled_from([0.01, 0.05, 0.1]),
    period=st.integers(1, 5),
    rounds=st.lists(
        st.lists(
            st.tuples(
                st.integers(0, 5), st.integers(0, 5), st.integers(0, 600), st.integers(20, 300), st.floats(0, 25)
            ),
            min_size=1,
            max_size=25,
            unique_by=lambda p: (p[0], p[1]),
        ),
        min_size=1,
        max_size=3,
    ),
)
def test_batched_verdicts_equal_the_scalar_radio_ones(comms, changed, seed, dt, period, rounds):
    """Rounds of pairs, the Gilbert-Elliott memo carried from round to round, and a live
    change of every key before the last round (the memo then outlives the old rates)."""
    radios = {r: Radio(comms, r, seed, dt, 6, period) for r in range(6)}
    for k, pairs in enumerate(rounds):
        if k and k == len(rounds) - 1:
            for radio in radios.values():
                for key in ("loss", "loss_model", "burst", "latency", "jitter", "bandwidth"):
                    radio.set(key, getattr(changed, key))
        c = radios[0].comms
        s, r, q, size, d = (list(col) for col in zip(*pairs))
        memos = [radios[ri]._ge.get(si) for si, ri in zip(s, r)]
        batch = Pairs(
            np.array(s),
            np.array(r),
            np.array(q),
            np.array(q) + 7,
            sizes=np.array(size),
            distances=d,
            memo_at=np.array([m[0] if m else NO_MEMO for m in memos], dtype=np.int64),
            memo_bad=np.array([bool(m and m[1]) for m in memos]),
        )
        verdicts = judge_pairs(c, seed, dt, period, batch)
        expected = [radios[ri].judge(nbr(si, qi, qi + 7), di, zi) for si, ri, qi, zi, di in zip(s, r, q, size, d)]
        got = list(zip([CAUSE_NAMES[x] for x in verdicts.causes.tolist()], verdicts.dues.tolist()))
        assert got == expected
        if verdicts.ge_judged is not None:
            assert verdicts.ge_bad is not None
            for i, (si, ri, qi) in enumerate(zip(s, r, q)):
                memo = radios[ri]._ge.get(si)
                assert (memo == (qi, bool(verdicts.ge_bad[i]))) if verdicts.ge_judged[i] else memo == memos[i]


def links(within: np.ndarray) -> RadioLinks:
    rows, cols = np.nonzero(within)
    return RadioLinks(np.searchsorted(rows, np.arange(len(within) + 1)), cols)


class ScalarMedium(Medium):
    """The reference: every receiver's own scalar `Radio`, handed the broadcasts from the
    senders in range of it at their tick (the world's links of then, or of now once forgotten)."""

    def __init__(self, cfg):
        super().__init__(cfg)
        period = broadcast_period(cfg.comms.rate, cfg.world.dt)
        self.scalar = [Radio(cfg.comms, i, cfg.world.seed, cfg.world.dt, self.n, period) for i in range(self.n)]

    def open_tick(self, tick, in_range):
        super().open_tick(tick, in_range)
        for offer in self.offers:
            for sender, msg in offer.by_sender.items():
                self.scalar[sender].sent(msg)

    def deliver(self, senses):
        for sense in senses:
            heard = []
            for offer in self.offers:
                senders = sense.in_range if offer.links is None else offer.links.of(sense.id)
                heard.extend(offer.by_sender[s] for s in senders if s in offer.by_sender)
            sense.nbr = self.scalar[sense.id].step(self.tick, sense.x, sense.y, sense.in_range, heard)

    def set(self, key, value):
        super().set(key, value)
        for radio in self.scalar:
            radio.set(key, value)

    def counters(self):
        return {**super().counters(), **radio_stats(self.scalar), "comms_changes": self.changes}


@SETTINGS
@given(comms=comms_st, changed=comms_st, seed=u64, data=st.data())
def test_the_medium_delivers_what_every_receivers_scalar_radio_delivers(comms, changed, seed, data):
    """Random ticks of positions, links, deaths and returns, broadcasts up to three ticks
    late and a live change of every key: the senses, the counters and the memos equal."""
    n = data.draw(st.integers(2, 7))
    cfg = load_world(CORRIDOR, agents=n)
    cfg = dataclasses.replace(cfg, comms=comms)
    cfg = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, seed=seed))
    fast, slow = Medium(cfg), ScalarMedium(cfg)
    ticks = data.draw(st.integers(1, 20))
    change_at = data.draw(st.integers(0, ticks))
    seq = [0] * n
    held: dict[int, list[Nbr]] = {}  # tick they come in -> broadcasts that come in late
    for tick in range(ticks):
        if tick == change_at:
            for medium in (fast, slow):
                for key in LIVE_KEYS:
                    with contextlib.suppress(ValueError):  # a capacity of 0 is refused live
                        medium.set(key, getattr(changed, key))
        within = np.array(data.draw(st.lists(st.booleans(), min_size=n * n, max_size=n * n))).reshape(n, n)
        within = (within | within.T) & ~np.eye(n, dtype=bool)
        alive = data.draw(st.lists(st.booleans(), min_size=n, max_size=n))
        pos = data.draw(st.lists(st.floats(-5, 5), min_size=2 * n, max_size=2 * n))
        for medium in (fast, slow):
            medium.open_tick(tick, links(within))
        senses = [
            Sense(tick, tick * 0.05, i, pos[2 * i], pos[2 * i + 1], 0, 0, 0, [], [], np.flatnonzero(within[i]).tolist())
            for i in range(n)
            if alive[i]
        ]
        twins = [dataclasses.replace(sense) for sense in senses]
        fast.deliver(senses)
        slow.deliver(twins)
        assert [s.nbr for s in senses] == [s.nbr for s in twins]
        for msg in held.pop(tick, []):
            for medium in (fast, slow):
                medium.carry(msg, msg.id, tick)
        for i in range(n):
            if alive[i] and data.draw(st.booleans()):
                seq[i] += 1
                msg = Nbr(i, seq[i], tick, pos[2 * i], pos[2 * i + 1], 0.0, 0.0, 0.0, "follower")
                late = data.draw(st.sampled_from([0, 0, 0, 1, 3]))
                if late:
                    held.setdefault(tick + late, []).append(msg)
                else:
                    for medium in (fast, slow):
                        medium.carry(msg, i, tick)
    assert fast.counters() == slow.counters()
    assert fast.radios.ge == {r * n + s: memo for r, radio in enumerate(slow.scalar) for s, memo in radio._ge.items()}


def test_a_long_queue_with_silent_receivers_delivers_what_the_scalar_radios_deliver():
    """More held chunks than MEMORY (a delay of ~100 ticks) and receivers that stop stepping
    for a while, their due messages waiting: the order, the senses and the counters equal."""
    n = 4
    cfg = load_world(CORRIDOR, agents=n)
    cfg = dataclasses.replace(cfg, comms=CommsSection(latency=100 * cfg.world.dt, jitter=8 * cfg.world.dt, loss=0.2))
    fast, slow = Medium(cfg), ScalarMedium(cfg)
    within = ~np.eye(n, dtype=bool)
    for tick in range(260):
        for medium in (fast, slow):
            medium.open_tick(tick, links(within))
        alive = [i for i in range(n) if not (i == 1 and 90 <= tick < 150) and not (i == 2 and tick % 7 == 3)]
        senses = [
            Sense(tick, tick * 0.05, i, 0.0, 0.0, 0, 0, 0, [], [], np.flatnonzero(within[i]).tolist()) for i in alive
        ]
        twins = [dataclasses.replace(sense) for sense in senses]
        fast.deliver(senses)
        slow.deliver(twins)
        assert [s.nbr for s in senses] == [s.nbr for s in twins]
        for i in alive:
            for medium in (fast, slow):
                medium.carry(Nbr(i, tick + 1, tick, 0.0, 0.0, 0.0, 0.0, 0.0, "follower"), i, tick)
    assert fast.counters() == slow.counters()
    assert fast.counters()["nbr_delivered"] > 0 and fast.counters()["nbr_in_flight"] > 0


def test_a_big_swarms_radios_keep_nothing_per_pair():
    """The tables by agent pair are for small swarms only: at 3,000 agents, one int64 per pair
    would be 72 MB (10,000 agents' 800 MB once went unnoticed)."""
    tracemalloc.start()
    try:
        Radios(CommsSection(loss=0.3), 3000, 1, 0.05, 1)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 5_000_000, f"{peak / 1e6:.1f} MB"


def test_links_are_the_same_only_with_the_same_entries():
    """A small swarm's radios reuse the last links' entries for links of the same content;
    links that differ in any entry or bound, or whose bytes mean other numbers, are not the same."""
    a = RadioLinks(np.array([0, 1, 2]), np.array([1, 0]))
    assert same_links(a, RadioLinks(a.starts.copy(), a.ids.copy()))
    assert not same_links(a, RadioLinks(np.array([0, 2, 2]), np.array([1, 0])))
    assert not same_links(a, RadioLinks(a.starts, np.array([1, 1])))
    assert not same_links(a, RadioLinks(a.starts, np.array([1, 0, 0, 0], dtype=np.int32)))  # the same bytes
