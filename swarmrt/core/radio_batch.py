"""The radio for many (sender, receiver) pairs at once (docs/architecture.md, "Radio").

The same splitmix64 hashes and the same floating-point steps as `channel.Radio`, in numpy
uint64 and float64 arithmetic, so every decision equals the scalar one bit for bit; and
`Radios`, every receiver's `Radio` with its memories and queue as arrays, so the medium
steps all receivers of a tick in a few array operations instead of Python calls per
receiver and per message. The distance model's probability and distance stay the scalar
functions per pair: C's `pow` and `math.hypot` round differently from numpy's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmrt.core.channel import (
    _CAPACITY,
    _DELAY,
    _GE_START,
    _GE_STEP,
    _LOSS,
    _M64,
    _UNIT,
    GE_BLOCK,
    MEMORY,
    RadioCounters,
    _mix,
    delay_window,
    distance_loss,
    frame_size,
    gilbert_elliott_rates,
    validated_comms,
)
from swarmrt.core.messages import Nbr
from swarmrt.core.physics import RadioLinks
from swarmrt.core.schema import CommsSection

DELIVERED, BANDWIDTH, LOSS = 0, 1, 2
CAUSE_NAMES = (None, "bandwidth", "loss")
NO_MEMO = np.iinfo(np.int64).min  # a Gilbert-Elliott memo that never applies


def _mix_many(x: np.ndarray) -> np.ndarray:
    """`channel._mix` on a uint64 array (wrapping arithmetic)."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def link_hashes(seed: int, senders: np.ndarray, receivers: np.ndarray, seqs: np.ndarray, stream: int) -> np.ndarray:
    """`channel.link_hash` of every pair, as uint64."""
    h = np.full(len(senders), _mix(seed & _M64), dtype=np.uint64)
    for part in (senders, receivers, seqs):
        h = _mix_many(h ^ np.asarray(part, dtype=np.int64).astype(np.uint64))
    return _mix_many(h ^ np.uint64(stream))


def link_uniforms(seed: int, senders: np.ndarray, receivers: np.ndarray, seqs: np.ndarray, stream: int) -> np.ndarray:
    """`channel.link_uniform` of every pair, as float64 (53-bit integers convert exactly)."""
    return (link_hashes(seed, senders, receivers, seqs, stream) >> np.uint64(11)).astype(np.float64) * _UNIT


@dataclass
class Pairs:
    """Broadcasts to judge, one per (sender, receiver) pair, in the order a radio offers them."""

    senders: np.ndarray  # int64
    receivers: np.ndarray  # int64
    seqs: np.ndarray  # int64
    ticks: np.ndarray  # int64, the broadcast ticks
    sizes: np.ndarray | None = None  # int64 frame sizes (needed if the bandwidth is finite)
    distances: list[float] | None = None  # needed by the distance loss model
    memo_at: np.ndarray | None = None  # int64 Gilbert-Elliott memo per pair (NO_MEMO: none)
    memo_bad: np.ndarray | None = None  # bool


@dataclass
class Verdicts:
    causes: np.ndarray  # int8: DELIVERED, BANDWIDTH or LOSS
    dues: np.ndarray  # int64 delivery tick, -1 if dropped
    ge_judged: np.ndarray | None = None  # bool: pairs whose Gilbert-Elliott state was walked
    ge_bad: np.ndarray | None = None  # bool: that state


def judge_pairs(comms: CommsSection, seed: int, dt: float, period: int, pairs: Pairs) -> Verdicts:
    """`Radio.judge` of every pair, for receivers sharing `comms` (Gilbert-Elliott from the given memo)."""
    n = len(pairs.senders)
    causes = np.zeros(n, dtype=np.int8)
    if np.isfinite(comms.bandwidth):  # `bandwidth_admits`, step for step
        assert pairs.sizes is not None
        rho = (comms.bandwidth * (period * dt)) / np.maximum(pairs.sizes, 1).astype(np.float64)
        q = pairs.seqs
        refused = (rho < 1.0) & ~(np.floor(q * rho) > np.floor((q - 1) * rho))
        causes[refused] = BANDWIDTH
    verdicts = Verdicts(causes, np.full(n, -1, dtype=np.int64))
    live = causes == DELIVERED
    if comms.loss > 0.0:
        idx = np.flatnonzero(live)
        s, r, q = pairs.senders[idx], pairs.receivers[idx], pairs.seqs[idx]
        if comms.loss_model == "gilbert_elliott":
            bad = _ge_bad(comms, seed, s, r, q, pairs.memo_at[idx], pairs.memo_bad[idx])  # type: ignore[index]
            verdicts.ge_judged, verdicts.ge_bad = live.copy(), np.zeros(n, dtype=bool)
            verdicts.ge_bad[idx] = bad
            lost = bad
        else:
            if comms.loss_model == "distance":
                assert pairs.distances is not None
                p = np.array([distance_loss(comms.loss, pairs.distances[i], comms.range) for i in idx.tolist()])
            else:
                p = np.full(len(idx), comms.loss)
            lost = link_uniforms(seed, s, r, q, _LOSS) < p
        causes[idx[lost]] = LOSS
        live = causes == DELIVERED
    lo, hi = delay_window(comms.latency, comms.jitter, dt)
    idx = np.flatnonzero(live)
    delay = np.full(len(idx), lo, dtype=np.int64)
    if hi != lo:
        u = link_uniforms(seed, pairs.senders[idx], pairs.receivers[idx], pairs.seqs[idx], _DELAY)
        delay += (u * (hi - lo + 1)).astype(np.int64)
    verdicts.dues[idx] = pairs.ticks[idx] + delay
    return verdicts


def _ge_bad(comms, seed, s, r, q, memo_at, memo_bad) -> np.ndarray:
    """`Radio._ge_bad` of every pair: the walk from the memo or the block start, all at once."""
    fall, recover = gilbert_elliott_rates(comms.loss, comms.burst)
    start = np.where(q >= 1, ((q - 1) // GE_BLOCK) * GE_BLOCK + 1, q)
    memo = (start <= memo_at) & (memo_at <= q)
    at = np.where(memo, memo_at, start)
    bad = np.where(memo, memo_bad, link_uniforms(seed, s, r, at, _GE_START) < comms.loss)
    walking = np.flatnonzero(at < q)
    while len(walking):
        at[walking] += 1
        u = link_uniforms(seed, s[walking], r[walking], at[walking], _GE_STEP)
        bad[walking] = np.where(bad[walking], u >= recover, u < fall)
        walking = walking[at[walking] < q[walking]]
    return bad


# --- every receiver's radio ----------------------------------------------------------------


@dataclass
class Held:
    """Judged broadcasts waiting for their delivery tick, one entry per (message, receiver)."""

    receivers: np.ndarray  # int64
    dues: np.ndarray  # int64, never before the tick they were judged at
    senders: np.ndarray  # int64
    seqs: np.ndarray  # int64
    ticks: np.ndarray  # int64, the broadcast ticks
    msgs: np.ndarray  # object: the `Nbr`

    @staticmethod
    def none() -> Held:
        empty = np.empty(0, dtype=np.int64)
        return Held(empty, empty, empty, empty, empty, np.empty(0, dtype=object))

    def __len__(self) -> int:
        return len(self.receivers)

    def where(self, mask: np.ndarray) -> Held:
        return Held(*(a[mask] for a in self.columns()))

    def joined(self, other: Held) -> Held:
        if not len(self):
            return other
        return Held(*(np.concatenate((a, b)) for a, b in zip(self.columns(), other.columns())))

    def columns(self) -> tuple[np.ndarray, ...]:
        return self.receivers, self.dues, self.senders, self.seqs, self.ticks, self.msgs


@dataclass
class Offer:
    """One tick's broadcasts for the receivers' radios: by sender, and who heard whom then
    (the world's links of that tick; None once it no longer keeps them)."""

    tick: int
    by_sender: dict[int, Nbr]
    links: RadioLinks | None


@dataclass
class _Stepped:
    """Which receivers stepped at a tick, and where they were (their radios' own memory)."""

    stepped: np.ndarray  # bool
    x: np.ndarray  # float64
    y: np.ndarray


class Radios:
    """Every receiver's `channel.Radio` in arrays, stepped all at once: the same rules, the
    same memories (own positions and in-range sets of the last MEMORY ticks, the
    Gilbert-Elliott walks, the queue of held messages) and the same counters, kept summed.

    The in-range set a receiver's radio would remember for tick `t` is the world's links
    of `t` (`Offer.links`), known to it if it stepped at `t + 1`."""

    def __init__(self, comms: CommsSection, n: int, seed: int, dt: float, period: int):
        self.comms, self.n, self.seed, self.dt, self.period = comms, n, seed, dt, period
        self.counters = RadioCounters()
        self.held = Held.none()
        self.sent_ticks = np.full((2, n), -1, dtype=np.int64)  # every agent's last two broadcast ticks
        self.steps: dict[int, _Stepped] = {}
        self.ge: dict[int, tuple[int, bool]] = {}  # receiver * n + sender -> (seq, bad) memo of the chain

    def set(self, key: str, value) -> None:
        """`Radio.set` for every receiver (ValueError if not allowed)."""
        self.comms = validated_comms(self.comms, key, value)

    def sent(self, senders: np.ndarray, tick: int) -> None:
        """`Radio.sent` for each of `senders`, who broadcast at `tick`."""
        self.sent_ticks[0, senders] = self.sent_ticks[1, senders]
        self.sent_ticks[1, senders] = tick

    @property
    def in_flight(self) -> int:
        return len(self.held)

    def step(
        self, tick: int, ids: list[int], xs: list[float], ys: list[float], links: RadioLinks, offers: list[Offer]
    ) -> tuple[list[Nbr], list[int]]:
        """`Radio.step` at `tick` of the receivers `ids` at (`xs`, `ys`), `links` the world's
        in-range sets of `tick - 1`, hearing every broadcast of `offers` from the senders in
        range of them (older ticks first). Returns the due messages of all, by receiver then
        (id, seq), and bounds: receiver r's are `out[bounds[r]:bounds[r + 1]]`."""
        n, comms = self.n, self.comms
        stepping = np.zeros(n, dtype=bool)
        x, y = np.full(n, np.nan), np.full(n, np.nan)
        stepping[ids], x[ids], y[ids] = True, xs, ys
        heard_by = np.diff(links.starts)
        if tick >= 1:  # `Radio._arrive`: a receiver that broadcast at tick - 1 counts who it missed
            missed = np.maximum(0, n - 1 - heard_by[stepping & (self.sent_ticks == tick - 1).any(axis=0)])
            self.counters.dropped["range"] += int(missed.sum())
        now = _Stepped(stepping, x, y)
        for offer in offers:
            self._offer(comms, tick, offer, now, links)
        self.steps[tick] = now
        while len(self.steps) > MEMORY:
            del self.steps[next(iter(self.steps))]
        return self._due(comms, tick, stepping)

    def _offer(self, comms: CommsSection, tick: int, offer: Offer, now: _Stepped, links: RadioLinks) -> None:
        """`Radio.offer` of one tick's broadcasts to every stepping receiver in range of their sender."""
        n, t, c = self.n, offer.tick, self.counters
        senders = np.fromiter(offer.by_sender, dtype=np.int64, count=len(offer.by_sender))
        present = np.zeros(n, dtype=bool)
        present[senders] = True
        heard = offer.links if offer.links is not None else links
        rec = np.repeat(np.arange(n), np.diff(heard.starts))
        keep = now.stepped[rec] & present[heard.ids]
        rec, snd = rec[keep], heard.ids[keep]
        c.received += len(rec)
        if t < tick - 1:  # a late broadcast: its tick's in-range set, if the radio stepped just after it
            after = self.steps.get(t + 1)
            knows = after.stepped[rec] if offer.links is not None and after is not None else np.zeros(len(rec), bool)
            c.late += int(np.count_nonzero(~knows))
            current = np.repeat(np.arange(n), np.diff(links.starts)) * n + links.ids
            inside = knows | np.isin(rec * n + snd, current)  # else judged against its present set
            c.overheard += int(np.count_nonzero(~inside))
            rec, snd = rec[inside], snd[inside]
        if not len(rec):
            return
        c.judged += len(rec)
        msg_of = np.empty(n, dtype=object)
        msg_of[senders] = np.fromiter(offer.by_sender.values(), dtype=object, count=len(senders))
        seq_of = np.zeros(n, dtype=np.int64)
        seq_of[senders] = [m.seq for m in offer.by_sender.values()]
        pairs = Pairs(snd, rec, seq_of[snd], np.full(len(rec), t, dtype=np.int64))
        if math.isfinite(comms.bandwidth):
            size_of = np.zeros(n, dtype=np.int64)
            size_of[senders] = [frame_size(m) for m in offer.by_sender.values()]
            pairs.sizes = size_of[snd]
        lossy = comms.loss > 0.0
        if lossy and comms.loss_model == "distance":
            then = self.steps.get(t, now)  # own position at t, or the present one
            mine = then.stepped[rec]
            px, py = np.where(mine, then.x[rec], now.x[rec]), np.where(mine, then.y[rec], now.y[rec])
            mx, my = np.zeros(n), np.zeros(n)
            mx[senders] = [m.x for m in offer.by_sender.values()]
            my[senders] = [m.y for m in offer.by_sender.values()]
            pairs.distances = list(map(math.hypot, (mx[snd] - px).tolist(), (my[snd] - py).tolist()))
        ge = lossy and comms.loss_model == "gilbert_elliott"
        if ge:
            links_of = (rec * n + snd).tolist()
            memos = [self.ge.get(k) for k in links_of]
            pairs.memo_at = np.array([m[0] if m is not None else NO_MEMO for m in memos], dtype=np.int64)
            pairs.memo_bad = np.array([m is not None and m[1] for m in memos], dtype=bool)
        verdicts = judge_pairs(comms, self.seed, self.dt, self.period, pairs)
        if ge:
            assert verdicts.ge_judged is not None and verdicts.ge_bad is not None
            walked = verdicts.ge_judged.tolist()
            for k, q, bad, w in zip(links_of, pairs.seqs.tolist(), verdicts.ge_bad.tolist(), walked):
                if w:
                    self.ge[k] = (q, bad)
        causes = verdicts.causes
        for code, name in enumerate(CAUSE_NAMES):
            if name is not None:
                c.dropped[name] += int(np.count_nonzero(causes == code))
        kept = np.flatnonzero(causes == DELIVERED)
        arrived = Held(
            rec[kept],
            np.maximum(verdicts.dues[kept], tick),
            snd[kept],
            pairs.seqs[kept],
            pairs.ticks[kept],
            msg_of[snd[kept]],
        )
        self.held = self.held.joined(arrived)

    def _due(self, comms: CommsSection, tick: int, stepping: np.ndarray) -> tuple[list[Nbr], list[int]]:
        """`Radio.due` of every stepping receiver: capacity applied, by receiver then (id, seq)."""
        n, c, held = self.n, self.counters, self.held
        now = (held.dues <= tick) & stepping[held.receivers]
        ready, self.held = held.where(now), held.where(~now)
        if len(ready) > comms.capacity:
            over = np.bincount(ready.receivers, minlength=n) > comms.capacity
            if over.any():  # the lottery: each such receiver keeps its lowest hash ranks
                idx = np.flatnonzero(over[ready.receivers])
                rec = ready.receivers[idx]
                rank = link_hashes(self.seed, ready.senders[idx], rec, ready.seqs[idx], _CAPACITY)
                order = np.lexsort((rank, rec))
                place = np.arange(len(order)) - np.searchsorted(rec[order], rec[order])
                dropped = idx[order[place >= max(0, int(comms.capacity))]]
                c.dropped["capacity"] += len(dropped)
                keep = np.ones(len(ready), dtype=bool)
                keep[dropped] = False
                ready = ready.where(keep)
        order = np.lexsort((ready.seqs, ready.senders, ready.receivers))
        c.delivered += len(ready)
        c.delay_ticks += int((tick - ready.ticks).sum())
        bounds = np.searchsorted(ready.receivers[order], np.arange(n + 1))
        return ready.msgs[order].tolist(), bounds.tolist()
