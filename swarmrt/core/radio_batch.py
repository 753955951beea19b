"""The radio for many (sender, receiver) pairs at once (docs/architecture.md, "Radio").

The same splitmix64 hashes and the same floating-point steps as `channel.Radio`, in numpy
uint64 and float64 arithmetic, so every decision equals the scalar one bit for bit; and
`Radios`, every receiver's `Radio` with its memories and queue as arrays, so the medium
steps all receivers of a tick in a few array operations instead of Python calls per
receiver and per message. The distance model's probability and distance stay the scalar
functions per pair: C's `pow` and `math.hypot` round differently from numpy's.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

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
_delay_window = functools.lru_cache(maxsize=16)(delay_window)  # the same few settings every tick
_GOLDEN, _MUL1, _MUL2, _S30, _S27, _S31, _S11 = (  # 0-d arrays: cheaper operands than numpy scalars
    np.array(k, dtype=np.uint64) for k in (0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 30, 27, 31, 11)
)
_STREAMS = {k: np.array(k, dtype=np.uint64) for k in (_LOSS, _GE_START, _GE_STEP, _DELAY, _CAPACITY)}


def _mix_many(x: np.ndarray) -> np.ndarray:
    """`channel._mix` on a uint64 array (wrapping arithmetic)."""
    x = x + _GOLDEN
    x ^= x >> _S30
    x *= _MUL1
    x ^= x >> _S27
    x *= _MUL2
    x ^= x >> _S31
    return x


def _u64(values) -> np.ndarray:
    return np.asarray(values, dtype=np.int64).view(np.uint64)  # two's complement: `& _M64`


def sender_keys(seed: int, senders) -> np.ndarray:
    """`channel.link_hash`'s state after the seed and the sender, the same for all its links."""
    return _mix_many(np.uint64(_mix(seed & _M64)) ^ _u64(senders))


def keyed_hashes(keys: np.ndarray, receivers, seqs, stream: int) -> np.ndarray:
    """`channel.link_hash` of every pair, from its sender's key (`sender_keys`), as uint64."""
    h = _mix_many(keys ^ _u64(receivers))
    h = _mix_many(h ^ _u64(seqs))
    return _mix_many(h ^ _STREAMS[stream])


def uniforms(hashes: np.ndarray) -> np.ndarray:
    """`channel.link_uniform` of the hashes, as float64 (53-bit integers convert exactly)."""
    return (hashes >> _S11).astype(np.float64) * _UNIT


def link_hashes(seed: int, senders, receivers, seqs, stream: int) -> np.ndarray:
    """`channel.link_hash` of every pair, as uint64."""
    return keyed_hashes(sender_keys(seed, senders), receivers, seqs, stream)


def link_uniforms(seed: int, senders, receivers, seqs, stream: int) -> np.ndarray:
    """`channel.link_uniform` of every pair, as float64."""
    return uniforms(link_hashes(seed, senders, receivers, seqs, stream))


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
    keys: np.ndarray | None = None  # the senders' `sender_keys` (else made from the seed)


@dataclass
class Verdicts:
    causes: np.ndarray  # int8: DELIVERED, BANDWIDTH or LOSS
    dues: np.ndarray  # int64 delivery tick, -1 if dropped
    ge_judged: np.ndarray | None = None  # bool: pairs whose Gilbert-Elliott state was walked
    ge_bad: np.ndarray | None = None  # bool: that state


def judge_pairs(comms: CommsSection, seed: int, dt: float, period: int, pairs: Pairs) -> Verdicts:
    """`Radio.judge` of every pair, for receivers sharing `comms` (Gilbert-Elliott from the given memo)."""
    n = len(pairs.senders)
    keys = pairs.keys if pairs.keys is not None else sender_keys(seed, pairs.senders)
    causes = np.zeros(n, dtype=np.int8)
    live: np.ndarray | None = None  # the pairs not dropped yet, if not all of them
    ge_judged = ge_bad = None
    if math.isfinite(comms.bandwidth):  # `bandwidth_admits`, step for step
        assert pairs.sizes is not None
        rho = (comms.bandwidth * (period * dt)) / np.maximum(pairs.sizes, 1).astype(np.float64)
        q = pairs.seqs
        refused = (rho < 1.0) & ~(np.floor(q * rho) > np.floor((q - 1) * rho))
        if refused.any():
            causes[refused] = BANDWIDTH
            live = (~refused).nonzero()[0]
    if comms.loss > 0.0:
        k, r, q = _at(live, keys), _at(live, pairs.receivers), _at(live, pairs.seqs)
        if comms.loss_model == "gilbert_elliott":
            assert pairs.memo_at is not None and pairs.memo_bad is not None
            lost = _ge_bad(comms, k, r, q, _at(live, pairs.memo_at), _at(live, pairs.memo_bad))
            ge_judged, ge_bad = causes == DELIVERED, np.zeros(n, dtype=bool)
            ge_bad[ge_judged] = lost
        else:
            p: np.ndarray | float = comms.loss
            if comms.loss_model == "distance":
                assert pairs.distances is not None
                at = range(n) if live is None else live.tolist()
                p = np.array([distance_loss(comms.loss, pairs.distances[i], comms.range) for i in at])
            lost = uniforms(keyed_hashes(k, r, q, _LOSS)) < p
        if lost.any():
            causes[lost if live is None else live[lost]] = LOSS
            live = (causes == DELIVERED).nonzero()[0]
    lo, hi = _delay_window(comms.latency, comms.jitter, dt)
    due = _at(live, pairs.ticks) + lo
    if hi != lo:
        u = uniforms(keyed_hashes(_at(live, keys), _at(live, pairs.receivers), _at(live, pairs.seqs), _DELAY))
        due += (u * (hi - lo + 1)).astype(np.int64)
    if live is None:
        return Verdicts(causes, due, ge_judged, ge_bad)
    dues = np.full(n, -1, dtype=np.int64)
    dues[live] = due
    return Verdicts(causes, dues, ge_judged, ge_bad)


def _at(live: np.ndarray | None, column: np.ndarray) -> np.ndarray:
    """A column at the live pairs (all of them if None)."""
    return column if live is None else column[live]


def _ge_bad(comms, keys, r, q, memo_at, memo_bad) -> np.ndarray:
    """`Radio._ge_bad` of every pair: the walk from the memo or the block start, all at once."""
    fall, recover = gilbert_elliott_rates(comms.loss, comms.burst)
    start = np.where(q >= 1, ((q - 1) // GE_BLOCK) * GE_BLOCK + 1, q)
    memo = (start <= memo_at) & (memo_at <= q)
    at = np.where(memo, memo_at, start)
    bad = memo & memo_bad
    fresh = (~memo).nonzero()[0]
    if len(fresh):
        bad[fresh] = uniforms(keyed_hashes(keys[fresh], r[fresh], at[fresh], _GE_START)) < comms.loss
    walking = (at < q).nonzero()[0]
    while len(walking):
        at[walking] += 1
        u = uniforms(keyed_hashes(keys[walking], r[walking], at[walking], _GE_STEP))
        bad[walking] = np.where(bad[walking], u >= recover, u < fall)
        walking = walking[at[walking] < q[walking]]
    return bad


# --- every receiver's radio ----------------------------------------------------------------


@dataclass
class Held:
    """Judged broadcasts waiting for their delivery tick, one column per (message, receiver)."""

    cols: np.ndarray  # int64 (5, K): receiver, due tick (never before the tick judged at), sender, seq, broadcast tick
    msgs: np.ndarray  # object (K,): the `Nbr`
    first_due: int  # the earliest due tick

    @staticmethod
    def of(cols: np.ndarray, msgs: np.ndarray) -> Held:
        return Held(cols, msgs, int(cols[1].min()) if len(msgs) else -1)

    @staticmethod
    def joined(parts: list[Held]) -> Held:
        if len(parts) == 1:
            return parts[0]
        return Held.of(np.concatenate([p.cols for p in parts], axis=1), np.concatenate([p.msgs for p in parts]))

    def __len__(self) -> int:
        return len(self.msgs)

    def where(self, mask: np.ndarray) -> Held:
        return Held.of(self.cols[:, mask], self.msgs[mask])

    @property
    def receivers(self) -> np.ndarray:
        return self.cols[0]

    @property
    def senders(self) -> np.ndarray:
        return self.cols[2]

    @property
    def seqs(self) -> np.ndarray:
        return self.cols[3]


@dataclass
class Offer:
    """One tick's broadcasts for the receivers' radios: by sender, and who heard whom then
    (the world's links of that tick; None once it no longer keeps them)."""

    tick: int
    by_sender: dict[int, Nbr]
    links: RadioLinks | None
    senders: np.ndarray = field(init=False)  # int64, `by_sender`'s keys in its order

    def __post_init__(self) -> None:
        self.senders = np.fromiter(self.by_sender, dtype=np.int64, count=len(self.by_sender))


@dataclass
class _Stepped:
    """Which receivers stepped at a tick, and where they were (their radios' own memory)."""

    stepped: np.ndarray  # bool
    everyone: bool  # all of them
    ids: list[int]
    xs: list[float]
    ys: list[float]

    def positions(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every receiver, nan for those that did not step."""
        x, y = np.full(n, np.nan), np.full(n, np.nan)
        x[self.ids], y[self.ids] = self.xs, self.ys
        return x, y


class Radios:
    """Every receiver's `channel.Radio` in arrays, stepped all at once: the same rules, the
    same memories (own positions and in-range sets of the last MEMORY ticks, the
    Gilbert-Elliott walks, the queue of held messages) and the same counters, kept summed.

    The in-range set a receiver's radio would remember for tick `t` is the world's links
    of `t` (`Offer.links`), known to it if it stepped at `t + 1`. Held messages are kept in
    the chunks they were judged in: a chunk not due yet costs nothing at a tick."""

    def __init__(self, comms: CommsSection, n: int, seed: int, dt: float, period: int):
        self.comms, self.n, self.seed, self.dt, self.period = comms, n, seed, dt, period
        self.counters = RadioCounters()
        self.keys = sender_keys(seed, np.arange(n))
        self.held: list[Held] = []
        self.sent_ticks = np.full((2, n), -1, dtype=np.int64)  # every agent's last two broadcast ticks
        self.steps: dict[int, _Stepped] = {}
        self.ge: dict[int, tuple[int, bool]] = {}  # receiver * n + sender -> (seq, bad) memo of the chain
        self._edges = np.arange(n + 1)
        self._links: tuple[RadioLinks, np.ndarray, np.ndarray] | None = None

    def set(self, key: str, value) -> None:
        """`Radio.set` for every receiver (ValueError if not allowed)."""
        self.comms = validated_comms(self.comms, key, value)

    def sent(self, offer: Offer) -> None:
        """`Radio.sent` for each sender of `offer`, who broadcast at its tick."""
        before, last = self.sent_ticks
        before[offer.senders] = last[offer.senders]
        last[offer.senders] = offer.tick

    @property
    def in_flight(self) -> int:
        return sum(map(len, self.held))

    def _entries(self, links: RadioLinks) -> tuple[np.ndarray, np.ndarray]:
        """How many each receiver hears in `links` and the receiver of each entry (kept for
        the links last asked about: links never change once made)."""
        if self._links is None or self._links[0] is not links:
            counts = links.starts[1:] - links.starts[:-1]
            self._links = (links, counts, np.repeat(self._edges[:-1], counts))
        return self._links[1], self._links[2]

    def step(
        self, tick: int, ids: list[int], xs: list[float], ys: list[float], links: RadioLinks, offers: list[Offer]
    ) -> tuple[list[Nbr], list[int]]:
        """`Radio.step` at `tick` of the receivers `ids` at (`xs`, `ys`), `links` the world's
        in-range sets of `tick - 1`, hearing every broadcast of `offers` from the senders in
        range of them (older ticks first). Returns the due messages of all, by receiver then
        (id, seq), and bounds: receiver r's are `out[bounds[r]:bounds[r + 1]]`."""
        n, comms = self.n, self.comms
        stepping = np.zeros(n, dtype=bool)
        stepping[ids] = True
        if tick >= 1:  # `Radio._arrive`: a receiver that broadcast at tick - 1 counts who it missed
            sent = stepping & ((self.sent_ticks[0] == tick - 1) | (self.sent_ticks[1] == tick - 1))
            missed = np.maximum(0, n - 1 - self._entries(links)[0][sent])
            self.counters.dropped["range"] += int(missed.sum())
        now = _Stepped(stepping, len(ids) == n and bool(stepping.all()), ids, xs, ys)
        for offer in offers:
            self._offer(comms, tick, offer, now, links)
        self.steps[tick] = now
        while len(self.steps) > MEMORY:
            del self.steps[next(iter(self.steps))]
        return self._due(comms, tick, now)

    def _offer(self, comms: CommsSection, tick: int, offer: Offer, now: _Stepped, links: RadioLinks) -> None:
        """`Radio.offer` of one tick's broadcasts to every stepping receiver in range of their sender."""
        n, t, c, by_sender, senders = self.n, offer.tick, self.counters, offer.by_sender, offer.senders
        heard = offer.links if offer.links is not None else links
        rec, snd = self._entries(heard)[1], heard.ids
        if not (now.everyone and len(senders) == n):  # else every entry is a stepping receiver's, from a sender
            present = np.zeros(n, dtype=bool)
            present[senders] = True
            keep = now.stepped[rec] & present[snd]
            rec, snd = rec[keep], snd[keep]
        c.received += len(rec)
        if t < tick - 1:  # a late broadcast: its tick's in-range set, if the radio stepped just after it
            after = self.steps.get(t + 1)
            knows = after.stepped[rec] if offer.links is not None and after is not None else np.zeros(len(rec), bool)
            c.late += int(np.count_nonzero(~knows))
            current = self._entries(links)[1] * n + links.ids
            inside = knows | np.isin(rec * n + snd, current)  # else judged against its present set
            c.overheard += int(np.count_nonzero(~inside))
            rec, snd = rec[inside], snd[inside]
        if not len(rec):
            return
        c.judged += len(rec)
        msg_of = np.empty(n, dtype=object)
        msg_of[senders] = np.fromiter(by_sender.values(), dtype=object, count=len(senders))
        seq_of = np.zeros(n, dtype=np.int64)
        seq_of[senders] = [m.seq for m in by_sender.values()]
        pairs = Pairs(snd, rec, seq_of[snd], np.full(len(rec), t, dtype=np.int64), keys=self.keys[snd])
        if math.isfinite(comms.bandwidth):
            size_of = np.zeros(n, dtype=np.int64)
            size_of[senders] = [frame_size(m) for m in by_sender.values()]
            pairs.sizes = size_of[snd]
        lossy = comms.loss > 0.0
        if lossy and comms.loss_model == "distance":
            then = self.steps.get(t, now)  # own position at t, or the present one
            mine = then.stepped[rec]
            (tx, ty), (nx, ny) = then.positions(n), now.positions(n)
            px, py = np.where(mine, tx[rec], nx[rec]), np.where(mine, ty[rec], ny[rec])
            mx, my = np.zeros(n), np.zeros(n)
            mx[senders] = [m.x for m in by_sender.values()]
            my[senders] = [m.y for m in by_sender.values()]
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
        cols = np.array((rec, np.maximum(verdicts.dues, tick), snd, pairs.seqs, pairs.ticks))
        msgs = msg_of[snd]
        causes = verdicts.causes
        dropped = int(np.count_nonzero(causes))
        if dropped:
            refused = int(np.count_nonzero(causes == BANDWIDTH))
            c.dropped["bandwidth"] += refused
            c.dropped["loss"] += dropped - refused
            kept = causes == DELIVERED
            cols, msgs = cols[:, kept], msgs[kept]
        if len(msgs):
            self.held.append(Held.of(cols, msgs))

    def _due(self, comms: CommsSection, tick: int, now: _Stepped) -> tuple[list[Nbr], list[int]]:
        """`Radio.due` of every stepping receiver: capacity applied, by receiver then (id, seq)."""
        n, c = self.n, self.counters
        parts: list[Held] = []
        waiting: list[Held] = []
        for chunk in self.held:
            if chunk.first_due > tick:
                waiting.append(chunk)
                continue
            due = chunk.cols[1] <= tick
            if not now.everyone:
                due &= now.stepped[chunk.receivers]
            if due.all():
                parts.append(chunk)
            elif due.any():
                parts.append(chunk.where(due))
                waiting.append(chunk.where(~due))
            else:  # due, but for receivers not stepping
                waiting.append(chunk)
        self.held = waiting if len(waiting) <= MEMORY else [Held.joined(waiting)]  # in the order judged
        if not parts:
            return [], [0] * (n + 1)
        ready = Held.joined(parts)
        if len(ready) > comms.capacity:
            over = np.bincount(ready.receivers, minlength=n) > comms.capacity
            if over.any():  # the lottery: each such receiver keeps its lowest hash ranks
                idx = np.flatnonzero(over[ready.receivers])
                rec = ready.receivers[idx]
                senders = ready.senders[idx]
                rank = keyed_hashes(self.keys[senders], rec, ready.seqs[idx], _CAPACITY)
                order = np.lexsort((rank, rec))
                place = np.arange(len(order)) - np.searchsorted(rec[order], rec[order])
                dropped = idx[order[place >= max(0, int(comms.capacity))]]
                c.dropped["capacity"] += len(dropped)
                keep = np.ones(len(ready), dtype=bool)
                keep[dropped] = False
                ready = ready.where(keep)
        cols, msgs = ready.cols, ready.msgs
        c.delivered += len(ready)
        c.delay_ticks += tick * len(ready) - int(cols[4].sum())
        receivers = cols[0]
        link = receivers * n + cols[2]
        if not (link[1:] > link[:-1]).all():  # else in order already (as one tick's links list them)
            order = np.lexsort((cols[3], cols[2], receivers))
            receivers, msgs = receivers[order], msgs[order]
        return msgs.tolist(), np.searchsorted(receivers, self._edges).tolist()
