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


@functools.lru_cache(maxsize=4)
def _first_ids(k: int) -> np.ndarray:
    """0, 1, ..., k - 1 as int64, read-only: the senders of an offer from every agent, every tick."""
    ids = np.arange(k, dtype=np.int64)
    ids.setflags(write=False)
    return ids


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


def link_keys(keys: np.ndarray, receivers) -> np.ndarray:
    """`channel.link_hash`'s state after the receiver too, from the senders' `sender_keys`:
    the same for all the link's messages."""
    return _mix_many(keys ^ _u64(receivers))


def seq_hashes(links: np.ndarray, seqs, stream: int) -> np.ndarray:
    """`channel.link_hash` of every message, from its link's `link_keys`, as uint64."""
    return _mix_many(_mix_many(links ^ _u64(seqs)) ^ _STREAMS[stream])


def uniforms(hashes: np.ndarray) -> np.ndarray:
    """`channel.link_uniform` of the hashes, as float64 (53-bit integers convert exactly)."""
    return (hashes >> _S11).astype(np.float64) * _UNIT


def link_hashes(seed: int, senders, receivers, seqs, stream: int) -> np.ndarray:
    """`channel.link_hash` of every pair, as uint64."""
    return seq_hashes(link_keys(sender_keys(seed, senders), receivers), seqs, stream)


def link_uniforms(seed: int, senders, receivers, seqs, stream: int) -> np.ndarray:
    """`channel.link_uniform` of every pair, as float64."""
    return uniforms(link_hashes(seed, senders, receivers, seqs, stream))


@dataclass(slots=True)
class Pairs:
    """Broadcasts to judge, one per (sender, receiver) pair, in the order a radio offers them."""

    senders: np.ndarray  # int64
    receivers: np.ndarray  # int64
    seqs: np.ndarray  # int64
    ticks: np.ndarray | int  # int64, the broadcast ticks (one int: the same for all)
    sizes: np.ndarray | None = None  # int64 frame sizes (needed if the bandwidth is finite)
    distances: list[float] | None = None  # needed by the distance loss model
    memo_at: np.ndarray | None = None  # int64 Gilbert-Elliott memo per pair (NO_MEMO: none)
    memo_bad: np.ndarray | None = None  # bool
    keys: np.ndarray | None = None  # the senders' `sender_keys` (else made from the seed)
    links: np.ndarray | None = None  # the pairs' `link_keys` (else made from the keys when first needed)
    loss_draws: np.ndarray | None = None  # the pairs' loss uniforms (else drawn from the hash)


@dataclass(slots=True)
class Verdicts:
    """The pairs refused for bandwidth, the delivered ones and their due ticks; the rest
    are lost."""

    n: int
    refused: np.ndarray | None  # bool: the pairs the bandwidth refused (None: none)
    kept: np.ndarray | None  # the delivered pairs' indices (None: all)
    kept_dues: np.ndarray | int  # their delivery ticks (one int: the same for all)
    ge_judged: np.ndarray | None = None  # bool: pairs whose Gilbert-Elliott state was walked
    ge_bad: np.ndarray | None = None  # bool: that state

    @property
    def causes(self) -> np.ndarray:
        """int8 DELIVERED, BANDWIDTH or LOSS of every pair."""
        causes = np.full(self.n, LOSS, dtype=np.int8)
        if self.refused is not None:
            causes[self.refused] = BANDWIDTH
        causes[slice(None) if self.kept is None else self.kept] = DELIVERED
        return causes

    @property
    def dues(self) -> np.ndarray:
        """int64 delivery tick of every pair, -1 if dropped."""
        dues = np.full(self.n, -1, dtype=np.int64)
        dues[slice(None) if self.kept is None else self.kept] = self.kept_dues
        return dues


def judge_pairs(comms: CommsSection, seed: int, dt: float, period: int, pairs: Pairs) -> Verdicts:
    """`Radio.judge` of every pair, for receivers sharing `comms` (Gilbert-Elliott from the given memo)."""
    n = len(pairs.senders)
    live: np.ndarray | None = None  # the pairs not dropped yet, if not all of them
    refused = ge_judged = ge_bad = None
    if math.isfinite(comms.bandwidth):  # `bandwidth_admits`, step for step
        assert pairs.sizes is not None
        rho = (comms.bandwidth * (period * dt)) / np.maximum(pairs.sizes, 1).astype(np.float64)
        q = pairs.seqs
        over = (rho < 1.0) & ~(np.floor(q * rho) > np.floor((q - 1) * rho))
        if np.count_nonzero(over):
            refused = over
            live = (~over).nonzero()[0]
    if comms.loss > 0.0:
        q = _at(live, pairs.seqs)
        if comms.loss_model == "gilbert_elliott":
            assert pairs.memo_at is not None and pairs.memo_bad is not None
            lost = _ge_bad(
                comms, _at(live, _links(seed, pairs)), q, _at(live, pairs.memo_at), _at(live, pairs.memo_bad)
            )
            ge_judged, ge_bad = np.ones(n, dtype=bool) if refused is None else ~refused, np.zeros(n, dtype=bool)
            ge_bad[ge_judged] = lost
        else:
            p: np.ndarray | float = comms.loss
            if comms.loss_model == "distance":
                assert pairs.distances is not None
                at = range(n) if live is None else live.tolist()
                p = np.array([distance_loss(comms.loss, pairs.distances[i], comms.range) for i in at])
            if pairs.loss_draws is not None:
                draws = _at(live, pairs.loss_draws)
            else:
                draws = uniforms(seq_hashes(_at(live, _links(seed, pairs)), q, _LOSS))
            lost = draws < p
        heard = (~lost).nonzero()[0]
        if len(heard) < len(lost):
            live = heard if live is None else live[heard]
    lo, hi = _delay_window(comms.latency, comms.jitter, dt)
    due = pairs.ticks + lo if isinstance(pairs.ticks, int) else _at(live, pairs.ticks) + lo
    if hi != lo:
        u = uniforms(seq_hashes(_at(live, _links(seed, pairs)), _at(live, pairs.seqs), _DELAY))
        due = due + (u * (hi - lo + 1)).astype(np.int64)
    return Verdicts(n, refused, live, due, ge_judged, ge_bad)


def _links(seed: int, pairs: Pairs) -> np.ndarray:
    """The pairs' `link_keys`, made once when a decision first needs them."""
    if pairs.links is None:
        keys = pairs.keys if pairs.keys is not None else sender_keys(seed, pairs.senders)
        pairs.links = link_keys(keys, pairs.receivers)
    return pairs.links


def _at(live: np.ndarray | None, column: np.ndarray) -> np.ndarray:
    """A column at the live pairs (all of them if None)."""
    return column if live is None else column[live]


def _ge_bad(comms, links, q, memo_at, memo_bad) -> np.ndarray:
    """`Radio._ge_bad` of every pair: the walk from the memo or the block start, all at once."""
    fall, recover = gilbert_elliott_rates(comms.loss, comms.burst)
    start = np.where(q >= 1, ((q - 1) // GE_BLOCK) * GE_BLOCK + 1, q)
    memo = (start <= memo_at) & (memo_at <= q)
    at = np.where(memo, memo_at, start)
    bad = memo & memo_bad
    fresh = (~memo).nonzero()[0]
    if len(fresh):
        bad[fresh] = uniforms(seq_hashes(links[fresh], at[fresh], _GE_START)) < comms.loss
    walking = (at < q).nonzero()[0]
    while len(walking):
        at[walking] += 1
        u = uniforms(seq_hashes(links[walking], at[walking], _GE_STEP))
        bad[walking] = np.where(bad[walking], u >= recover, u < fall)
        walking = walking[at[walking] < q[walking]]
    return bad


# --- every receiver's radio ----------------------------------------------------------------

LINK_TABLE = 1 << 16  # pairs of agents up to which a run keeps every link's `link_keys`
DRAW_BLOCK = 64  # a link's loss uniforms drawn at once, for this many sequence numbers
DRAW_TABLE = 1 << 18  # links times DRAW_BLOCK up to which a run keeps them


@dataclass(slots=True)
class Held:
    """Judged broadcasts waiting for their delivery tick, one column per (message, receiver)."""

    cols: np.ndarray  # int64 (5, K): receiver, due tick (never before the tick judged at), sender, seq, broadcast tick
    msgs: np.ndarray  # object (K,): the `Nbr`
    first_due: int  # the earliest due tick
    last_due: int  # the latest
    in_order: bool  # by receiver, then sender (as one tick's links list them)
    sent: int  # the broadcast ticks summed (for the delay counter)

    @staticmethod
    def of(cols: np.ndarray, msgs: np.ndarray, in_order: bool = False) -> Held:
        if not len(msgs):
            return Held(cols, msgs, -1, -1, True, 0)
        return Held(cols, msgs, int(cols[1].min()), int(cols[1].max()), in_order, int(cols[4].sum()))

    @staticmethod
    def joined(parts: list[Held]) -> Held:
        if len(parts) == 1:
            return parts[0]
        cols, msgs = np.concatenate([p.cols for p in parts], axis=1), np.concatenate([p.msgs for p in parts])
        return Held(
            cols,
            msgs,
            min(p.first_due for p in parts),
            max(p.last_due for p in parts),
            False,
            sum(p.sent for p in parts),
        )

    def __len__(self) -> int:
        return len(self.msgs)

    def where(self, mask: np.ndarray) -> Held:
        return Held.of(self.cols[:, mask], self.msgs[mask], self.in_order)

    @property
    def receivers(self) -> np.ndarray:
        return self.cols[0]

    @property
    def senders(self) -> np.ndarray:
        return self.cols[2]

    @property
    def seqs(self) -> np.ndarray:
        return self.cols[3]


@dataclass(slots=True)
class Offer:
    """One tick's broadcasts for the receivers' radios: by sender, and who heard whom then
    (the world's links of that tick; None once it no longer keeps them)."""

    tick: int
    by_sender: dict[int, Nbr]
    links: RadioLinks | None
    senders: np.ndarray = field(init=False)  # int64, `by_sender`'s keys in its order
    msgs: np.ndarray = field(init=False)  # object, its values
    seqs: np.ndarray = field(init=False)  # int64, their sequence numbers
    by_id: bool = field(init=False)  # the senders are 0, 1, 2, ...: the arrays are by id too

    def __post_init__(self) -> None:
        k, senders = len(self.by_sender), list(self.by_sender)
        self.by_id = senders == list(range(k))
        self.senders = _first_ids(k) if self.by_id else np.array(senders, dtype=np.int64)
        self.msgs = np.fromiter(self.by_sender.values(), dtype=object, count=k)
        self.seqs = np.array([m.seq for m in self.by_sender.values()], dtype=np.int64)


@dataclass(slots=True)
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


def same_links(a: RadioLinks, b: RadioLinks) -> bool:
    """Whether two links lists hold the same entries (their bytes compared: cheaper than a numpy call)."""
    return (
        a.starts.dtype == b.starts.dtype
        and a.ids.dtype == b.ids.dtype
        and a.ids.tobytes() == b.ids.tobytes()
        and a.starts.tobytes() == b.starts.tobytes()
    )


@dataclass(slots=True)
class _Entries:
    """A links list's entries: its receivers and senders, the entries' link numbers
    (receiver * n + sender) and each receiver's count of the agents it does not hear."""

    links: RadioLinks
    receivers: np.ndarray
    senders: np.ndarray
    codes: np.ndarray
    unheard: np.ndarray
    unheard_total: int  # summed
    keys: np.ndarray | None = None  # the entries' `link_keys`, once looked up

    def table_keys(self, table: np.ndarray) -> np.ndarray:
        """The entries' `link_keys` from a run's table of them (looked up once for these links)."""
        if self.keys is None:
            self.keys = table[self.codes]
        return self.keys


class Radios:
    """Every receiver's `channel.Radio` in arrays, stepped all at once: the same rules, the
    same memories (own positions and in-range sets of the last MEMORY ticks, the
    Gilbert-Elliott walks, the queue of held messages) and the same counters, kept summed.

    The in-range set a receiver's radio would remember for tick `t` is the world's links
    of `t` (`Offer.links`), known to it if it stepped at `t + 1`. Held messages are kept in
    the chunks they were judged in: a chunk not due yet costs nothing at a tick. A small
    swarm's link keys are made once for the run, and its loss uniforms for blocks of
    sequence numbers (a tick's few pairs would pay numpy's per-call cost for every step of
    the hash)."""

    def __init__(self, comms: CommsSection, n: int, seed: int, dt: float, period: int):
        self.comms, self.n, self.seed, self.dt, self.period = comms, n, seed, dt, period
        self.counters = RadioCounters()
        self.keys = sender_keys(seed, np.arange(n))
        self.table = link_keys(np.tile(self.keys, n), np.repeat(np.arange(n), n)) if n * n <= LINK_TABLE else None
        # A small swarm's loss uniforms by link, and the block of sequence numbers each link's are of.
        self.draws = (
            (np.empty((n * n, DRAW_BLOCK)), np.full(n * n, NO_MEMO, dtype=np.int64))
            if n * n * DRAW_BLOCK <= DRAW_TABLE
            else None
        )
        self.held: list[Held] = []
        self.sent_ticks = np.full((2, n), -1, dtype=np.int64)  # every agent's last two broadcast ticks
        self.all_sent: int | None = None  # the tick of every agent's last broadcast, if it is one tick
        self.steps: dict[int, _Stepped] = {}
        self.ge: dict[int, tuple[int, bool]] = {}  # receiver * n + sender -> (seq, bad) memo of the chain
        self._ids = list(range(n))
        self._everyone = np.ones(n, dtype=bool)
        self._edges = np.arange(n + 1)
        self._entries_of: _Entries | None = None

    def set(self, key: str, value) -> None:
        """`Radio.set` for every receiver (ValueError if not allowed)."""
        self.comms = validated_comms(self.comms, key, value)

    def sent(self, offer: Offer) -> None:
        """`Radio.sent` for each sender of `offer`, who broadcast at its tick."""
        ticks, senders = self.sent_ticks, offer.senders
        if offer.by_id and len(senders) == self.n:  # every agent: whole rows, not by index
            ticks[0] = ticks[1]
            ticks[1] = offer.tick
            self.all_sent = offer.tick
        else:
            ticks[0, senders] = ticks[1, senders]
            ticks[1, senders] = offer.tick
            self.all_sent = None

    @property
    def in_flight(self) -> int:
        return sum(map(len, self.held))

    def _entries(self, links: RadioLinks) -> _Entries:
        """`links`' entries (kept for the links last asked about: links never change once made,
        and a small swarm's are often the same as the last tick's, kept then too)."""
        kept = self._entries_of
        if kept is not None and kept.links is not links and self.table is not None and same_links(kept.links, links):
            kept.links = links
        if kept is None or kept.links is not links:
            counts = links.starts[1:] - links.starts[:-1]
            receivers = self._edges[:-1].repeat(counts)
            unheard = np.maximum(0, self.n - 1 - counts)
            codes = receivers * self.n + links.ids
            self._entries_of = kept = _Entries(links, receivers, links.ids, codes, unheard, int(unheard.sum()))
        return kept

    def _link_keys(self, receivers: np.ndarray, senders: np.ndarray, codes: np.ndarray) -> np.ndarray:
        """The `link_keys` of the links `codes` (receiver * n + sender)."""
        return self.table[codes] if self.table is not None else link_keys(self.keys[senders], receivers)

    def _loss_draws(self, codes: np.ndarray, seqs: np.ndarray) -> np.ndarray | None:
        """The loss uniforms of the messages `seqs` on the links `codes`, from the run's
        draws (None if it keeps none); a link's drawn for a block of sequence numbers the
        first time one of them comes by."""
        if self.draws is None:
            return None
        draws, drawn = self.draws
        assert self.table is not None  # DRAW_TABLE / DRAW_BLOCK links are within LINK_TABLE
        block, at = np.divmod(seqs, DRAW_BLOCK)
        stale = drawn[codes] != block
        if np.count_nonzero(stale):
            stale = stale.nonzero()[0]
            rows, blocks = codes[stale], block[stale]
            q = blocks[:, None] * DRAW_BLOCK + np.arange(DRAW_BLOCK)
            draws[rows] = uniforms(seq_hashes(self.table[rows][:, None], q, _LOSS))
            drawn[rows] = blocks
        return draws[codes, at]

    def step(
        self, tick: int, ids: list[int], xs: list[float], ys: list[float], links: RadioLinks, offers: list[Offer]
    ) -> tuple[list[Nbr], list[int]]:
        """`Radio.step` at `tick` of the receivers `ids` at (`xs`, `ys`), `links` the world's
        in-range sets of `tick - 1`, hearing every broadcast of `offers` from the senders in
        range of them (older ticks first). Returns the due messages of all, by receiver then
        (id, seq), and bounds: receiver r's are `out[bounds[r]:bounds[r + 1]]`."""
        n, comms = self.n, self.comms
        if ids == self._ids:
            now = _Stepped(self._everyone, True, ids, xs, ys)
        else:
            stepping = np.zeros(n, dtype=bool)
            stepping[ids] = True
            now = _Stepped(stepping, len(ids) == n and bool(stepping.all()), ids, xs, ys)
        if tick >= 1:  # `Radio._arrive`: a receiver that broadcast at tick - 1 counts who it missed
            if now.everyone and self.all_sent == tick - 1:  # every receiver did (a small swarm's usual tick)
                self.counters.dropped["range"] += self._entries(links).unheard_total
            else:
                sent = (self.sent_ticks[0] == tick - 1) | (self.sent_ticks[1] == tick - 1)
                if not now.everyone:
                    sent &= now.stepped
                self.counters.dropped["range"] += int(self._entries(links).unheard @ sent)
        for offer in offers:
            self._offer(comms, tick, offer, now, links)
        self.steps[tick] = now
        while len(self.steps) > MEMORY:
            del self.steps[next(iter(self.steps))]
        return self._due(comms, tick, now)

    def _offer(self, comms: CommsSection, tick: int, offer: Offer, now: _Stepped, links: RadioLinks) -> None:
        """`Radio.offer` of one tick's broadcasts to every stepping receiver in range of their sender."""
        n, t, c, by_sender, senders = self.n, offer.tick, self.counters, offer.by_sender, offer.senders
        heard = self._entries(offer.links if offer.links is not None else links)
        rec, snd, codes = heard.receivers, heard.senders, heard.codes
        if not (now.everyone and len(senders) == n):  # else every entry is a stepping receiver's, from a sender
            present = np.zeros(n, dtype=bool)
            present[senders] = True
            keep = now.stepped[rec] & present[snd]
            rec, snd, codes = rec[keep], snd[keep], codes[keep]
        c.received += len(rec)
        if t < tick - 1:  # a late broadcast: its tick's in-range set, if the radio stepped just after it
            after = self.steps.get(t + 1)
            knows = after.stepped[rec] if offer.links is not None and after is not None else np.zeros(len(rec), bool)
            c.late += int(np.count_nonzero(~knows))
            inside = knows | np.isin(codes, self._entries(links).codes)  # else judged against its present set
            c.overheard += int(np.count_nonzero(~inside))
            rec, snd, codes = rec[inside], snd[inside], codes[inside]
        if not len(rec):
            return
        c.judged += len(rec)
        if offer.by_id:
            msg_of, seq_of = offer.msgs, offer.seqs
        else:
            msg_of, seq_of = np.empty(n, dtype=object), np.zeros(n, dtype=np.int64)
            msg_of[senders], seq_of[senders] = offer.msgs, offer.seqs
        pairs = Pairs(snd, rec, seq_of[snd], t)
        if self.table is not None:
            pairs.links = heard.table_keys(self.table) if codes is heard.codes else self.table[codes]
        else:
            pairs.keys = self.keys[snd]
        if math.isfinite(comms.bandwidth):
            size_of = np.zeros(n, dtype=np.int64)
            size_of[senders] = [frame_size(m) for m in by_sender.values()]
            pairs.sizes = size_of[snd]
        lossy = comms.loss > 0.0
        if lossy and comms.loss_model != "gilbert_elliott":
            pairs.loss_draws = self._loss_draws(codes, pairs.seqs)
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
            links_of = codes.tolist()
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
        kept, dues = verdicts.kept, verdicts.kept_dues
        cols = np.empty((5, len(rec)), dtype=np.int64)
        cols[0], cols[2], cols[3], cols[4] = rec, snd, pairs.seqs, t
        if kept is not None:
            refused = 0 if verdicts.refused is None else int(np.count_nonzero(verdicts.refused))
            c.dropped["bandwidth"] += refused
            c.dropped["loss"] += len(rec) - len(kept) - refused
            if not len(kept):
                return
            cols = cols.take(kept, axis=1)  # the kept pairs' columns at once
        held = cols.shape[1]
        if isinstance(dues, int):  # the same for all
            due = max(dues, tick)
            cols[1] = due
            self.held.append(Held(cols, msg_of[cols[2]], due, due, True, t * held))
        else:
            cols[1] = np.maximum(dues, tick)
            self.held.append(Held.of(cols, msg_of[cols[2]], True))

    def _due(self, comms: CommsSection, tick: int, now: _Stepped) -> tuple[list[Nbr], list[int]]:
        """`Radio.due` of every stepping receiver: capacity applied, by receiver then (id, seq)."""
        n, c = self.n, self.counters
        parts: list[Held] = []
        waiting: list[Held] = []
        for chunk in self.held:
            if chunk.first_due > tick:
                waiting.append(chunk)
                continue
            if chunk.last_due <= tick and now.everyone:
                parts.append(chunk)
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
                rank = seq_hashes(self._link_keys(rec, senders, rec * n + senders), ready.seqs[idx], _CAPACITY)
                order = np.lexsort((rank, rec))
                place = np.arange(len(order)) - np.searchsorted(rec[order], rec[order])
                dropped = idx[order[place >= max(0, int(comms.capacity))]]
                c.dropped["capacity"] += len(dropped)
                keep = np.ones(len(ready), dtype=bool)
                keep[dropped] = False
                ready = ready.where(keep)
        cols, msgs = ready.cols, ready.msgs
        c.delivered += len(ready)
        c.delay_ticks += tick * len(ready) - ready.sent
        receivers = cols[0]
        if not ready.in_order:
            link = receivers * n + cols[2]
            if not (link[1:] > link[:-1]).all():  # else in order already (as one tick's links list them)
                order = np.lexsort((cols[3], cols[2], receivers))
                receivers, msgs = receivers[order], msgs[order]
        return msgs.tolist(), receivers.searchsorted(self._edges).tolist()
