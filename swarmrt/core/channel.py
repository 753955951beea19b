"""The radio: which neighbour broadcasts reach a receiver, and when.

Every decision is a pure function of (seed, sender, receiver, sequence number) — a
splitmix64 hash, never a shared random stream — plus the configuration, so lockstep runs
are reproducible however the transport schedules delivery, and the in-process backend
decides exactly what the distributed runtime decides.

What happens to a broadcast `m` (sender `s`, sequence `q`, tick `k`) on its way to a
receiver `r`; the first cause that applies is the one counted:

1. **range** — `r` was not within `comms.range` of `s` at tick `k` (the world's in-range
   set, from true positions). Counted once per broadcast by the *sender*, as the number
   of other agents it did not reach (`agents - 1 - len(in_range)`), so the figure does
   not depend on which out-of-range broadcasts a receiver's cell subscriptions happened
   to carry: those are a transport artefact, discarded and counted only as `overheard`.
2. **bandwidth** — the sender's radio has a token bucket of `comms.bandwidth` bytes/s,
   one message deep, that starts empty. Broadcasts come at a fixed period, so the bucket
   admits broadcast `q` of size `S` iff `floor(q ρ) > floor((q-1) ρ)` with `ρ = B T / S`
   (`T` the broadcast period): the fraction `min(1, ρ)` of broadcasts, evenly spread, and
   never more than `B t` bytes in the first `t` seconds. A broadcast costs its
   `frame_size`: the encoded size with seq and tick at full 32-bit width, like a radio
   frame's fixed header, so the cost of a sender's broadcasts stays constant while its
   counters grow. This is the sender's own decision, and every receiver reproduces it
   from the message alone (sender, seq, size), so all agree without any extra field on
   the wire. It assumes the sender's earlier broadcasts cost what this one costs (exact
   for `nbr` messages without a payload; a payload that changes size can overshoot by a
   message per change); a broadcast suppressed for bandwidth is suppressed for everyone.
3. **loss** on the directed link:
   `bernoulli` — lost with probability `loss`;
   `gilbert_elliott` — a two-state Markov chain per link over the sender's sequence
   numbers: every message in the Bad state is lost, none in the Good state; Bad→Good
   with probability `1/burst` (mean burst length `burst`), Good→Bad chosen so the
   stationary loss is `loss` (if `loss > burst/(1+burst)` that is impossible, and bursts
   get longer instead: `loss/(1-loss)`). The chain restarts from its stationary law every
   `GE_BLOCK` sequence numbers so that any message's state costs at most `GE_BLOCK` hash
   steps (a bias of ~0.5 % on the burst length);
   `distance` — lost with probability `loss * (d / range)^2`, `d` the distance between
   the position the sender broadcast and the receiver's own position at tick `k`: no loss
   next to the sender, `loss` at the edge of range.
4. **latency** — a surviving message is held for `n` ticks, `n` uniform over the whole
   ticks in `[latency, latency + jitter]` (if that window holds no whole tick, the tick
   nearest its middle), and at least 1: in lockstep a broadcast of tick `k` can be used
   at tick `k+1` at the earliest. Messages may overtake each other when the jitter
   exceeds the broadcast period.
5. **capacity** — at its delivery tick a receiver takes at most `comms.capacity`
   messages; if more are due it keeps those with the lowest hash rank (a fair,
   seeded lottery), the rest are dropped.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol

import msgspec

from swarmrt.core.messages import Nbr, encode
from swarmrt.core.schema import CommsSection

DROP_CAUSES = ("range", "loss", "bandwidth", "capacity")
LIVE_KEYS = ("loss", "loss_model", "burst", "latency", "jitter", "bandwidth", "capacity")
"""`[comms]` keys a running radio can change (`swarmrt ctl RUN set comms.KEY VALUE`).
`range` is the world's medium, `rate` the broadcast schedule every receiver relies on
and `transport` the way broadcasts travel; they stay fixed for a run."""
FIXED_KEYS = ("range", "rate", "transport")

GE_BLOCK = 256  # sequence numbers after which a Gilbert-Elliott chain restarts
MEMORY = 64  # ticks of own in-range sets and positions kept for judging late messages
FULL_WIDTH = (1 << 32) - 1  # msgpack packs it in 5 bytes, the most an int of a run needs

_M64 = (1 << 64) - 1
_LOSS, _GE_START, _GE_STEP, _DELAY, _CAPACITY = 1, 2, 3, 4, 5
_UNIT = 1.0 / (1 << 53)
_BY_TICK_ID_SEQ = operator.attrgetter("tick", "id", "seq")
_BY_ID_SEQ = operator.attrgetter("id", "seq")


def broadcast_period(rate: float, dt: float) -> int:
    """Ticks between one agent's broadcasts at `rate` per second (at least 1)."""
    return max(1, round(1.0 / (rate * dt)))


def broadcasts_at(sender: int, tick: int, period: int) -> bool:
    """Whether `sender` broadcasts at `tick`; senders are staggered to spread the load."""
    return (tick + sender) % period == 0


# --- the hash ---------------------------------------------------------------------------


def _mix(x: int) -> int:
    """splitmix64's finaliser: a bijection of 64-bit integers with good avalanche."""
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


def link_hash(seed: int, sender: int, receiver: int, seq: int, stream: int) -> int:
    """A 64-bit hash of one decision; `stream` separates the kinds of decision."""
    h = _mix(seed & _M64)
    h = _mix(h ^ (sender & _M64))
    h = _mix(h ^ (receiver & _M64))
    h = _mix(h ^ (seq & _M64))
    return _mix(h ^ stream)


def link_uniform(seed: int, sender: int, receiver: int, seq: int, stream: int) -> float:
    """A uniform number in [0, 1) for one decision."""
    return (link_hash(seed, sender, receiver, seq, stream) >> 11) * _UNIT


# --- the pieces of the model (pure) -----------------------------------------------------


def gilbert_elliott_rates(loss: float, burst: float) -> tuple[float, float]:
    """(P(Good→Bad), P(Bad→Good)) per message for stationary `loss` and mean burst `burst`."""
    if loss <= 0.0:
        return 0.0, 1.0
    if loss >= 1.0:
        return 1.0, 0.0
    recover = 1.0 / max(burst, 1.0)
    fall = recover * loss / (1.0 - loss)
    if fall > 1.0:  # bursts of `burst` cannot reach this loss: lengthen them
        return 1.0, (1.0 - loss) / loss
    return fall, recover


def distance_loss(loss: float, distance: float, comms_range: float) -> float:
    """Loss probability growing with the square of distance: 0 at the sender, `loss` at the edge."""
    if not math.isfinite(comms_range) or comms_range <= 0:
        return 0.0
    return min(1.0, loss * (distance / comms_range) ** 2)


def delay_window(latency: float, jitter: float, dt: float) -> tuple[int, int]:
    """The whole ticks a message may be held: [lo, hi], both >= 1."""
    eps = 1e-9
    lo = math.ceil(latency / dt - eps)
    hi = math.floor((latency + jitter) / dt + eps)
    if hi < lo:  # the window falls between two ticks: take the one nearest its middle
        lo = hi = max(0, round((latency + jitter / 2) / dt))
    return max(1, lo), max(1, hi)


def bandwidth_admits(seq: int, size: int, bandwidth: float, interval: float) -> bool:
    """The sender's token bucket (rate `bandwidth` B/s, depth one message) for broadcast `seq`.

    `interval` is the time between the sender's broadcasts. With a fixed period and size
    the bucket admits a fraction `rho = bandwidth * interval / size` of broadcasts; which
    ones is the Bresenham pattern below, so the first n broadcasts carry at most
    `bandwidth * n * interval` bytes, and any n in a row at most one message more.
    """
    if not math.isfinite(bandwidth):
        return True
    rho = bandwidth * interval / max(size, 1)
    if rho >= 1.0:
        return True
    return math.floor(seq * rho) > math.floor((seq - 1) * rho)


def frame_size(msg: Nbr) -> int:
    """Bytes a broadcast costs the sender's bandwidth: its encoding with seq and tick at full width."""
    return len(encode(msgspec.structs.replace(msg, seq=FULL_WIDTH, tick=FULL_WIDTH)))


def live_key(key) -> str:
    """The `[comms]` key of a `ctl set` order's `comms.KEY`; ValueError if it names none."""
    if not isinstance(key, str) or not key.startswith("comms."):
        raise ValueError(f"set {key!r}: only comms.* keys can change during a run")
    return key.removeprefix("comms.")


def validated_comms(comms: CommsSection, key: str, value) -> CommsSection:
    """`comms` with `key` set to `value`, checked like the world file; ValueError if not allowed."""
    if key not in LIVE_KEYS:
        fixed = " (fixed for a run)" if key in FIXED_KEYS else ""
        raise ValueError(
            f"comms.{key}{fixed}: can be changed live only for {', '.join('comms.' + k for k in LIVE_KEYS)}"
        )
    f = next(f for f in dataclasses.fields(CommsSection) if f.name == key)
    if key == "loss_model":
        if not isinstance(value, str) or value not in f.metadata["choices"]:
            raise ValueError(
                f"comms.loss_model = {value!r}: must be one of {', '.join(map(repr, f.metadata['choices']))}"
            )
    else:
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise ValueError(f"comms.{key} = {value!r}: expected a number") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise ValueError(f"comms.{key} = {value!r}: expected a number")
        value = float(value)
        problem = f.metadata["check"](value) if f.metadata.get("check") else None
        if problem:
            raise ValueError(f"comms.{key} = {value!r}: {problem}")
    return dataclasses.replace(comms, **{key: value})


# --- one receiver's radio ---------------------------------------------------------------


@dataclass
class RadioCounters:
    received: int = 0  # broadcasts the transport delivered (in range or not)
    judged: int = 0  # of those, from senders in range: judged by the channel model
    delivered: int = 0
    dropped: dict = field(default_factory=lambda: dict.fromkeys(DROP_CAUSES, 0))
    overheard: int = 0  # out-of-range broadcasts the transport carried (an artefact)
    late: int = 0  # judged after their tick's in-range set was known (transport lateness)
    delay_ticks: int = 0  # sum over delivered messages of (delivery tick - broadcast tick)
    changes: int = 0  # live changes of the channel parameters


class Radio:
    """One receiver's end of the channel: judges each heard broadcast, holds it until due."""

    def __init__(self, comms: CommsSection, receiver: int, seed: int, dt: float, agents: int = 0, period: int = 1):
        self.comms = comms
        self.receiver = receiver
        self.seed = seed
        self.dt = dt
        self.agents = agents
        self.period = period
        self.counters = RadioCounters()
        self._pending: dict[int, list[Nbr]] = {}  # delivery tick -> messages
        self._ge: dict[int, tuple[int, bool]] = {}  # sender -> (seq, bad) memo of the chain
        self._in_range: dict[int, frozenset] = {}  # tick -> senders in range at that tick
        self._position: dict[int, tuple[float, float]] = {}  # tick -> own position
        self._sent_ticks = (-1, -1)  # ticks of this agent's last two broadcasts
        self._configure()

    def _configure(self) -> None:
        c = self.comms
        self._ge_rates = gilbert_elliott_rates(c.loss, c.burst)
        self._window = delay_window(c.latency, c.jitter, self.dt)
        self._interval = self.period * self.dt

    def set(self, key: str, value) -> None:
        """A live change of one `[comms]` key (ValueError if not allowed); applies from now on."""
        self.comms = validated_comms(self.comms, key, value)
        self._configure()
        self.counters.changes += 1

    # --- decisions (pure in (seed, sender, receiver, seq) and the configuration) -------

    def lost(self, sender: int, seq: int, distance: float = 0.0) -> bool:
        c = self.comms
        if c.loss <= 0.0:
            return False
        if c.loss_model == "gilbert_elliott":
            return self._ge_bad(sender, seq)
        p = distance_loss(c.loss, distance, c.range) if c.loss_model == "distance" else c.loss
        return link_uniform(self.seed, sender, self.receiver, seq, _LOSS) < p

    def _ge_bad(self, sender: int, seq: int) -> bool:
        """The Gilbert–Elliott state of the link from `sender` at `seq` (memoised walk)."""
        fall, recover = self._ge_rates
        start = ((seq - 1) // GE_BLOCK) * GE_BLOCK + 1 if seq >= 1 else seq
        memo = self._ge.get(sender)
        if memo is not None and start <= memo[0] <= seq:
            at, bad = memo
        else:
            at = start
            bad = link_uniform(self.seed, sender, self.receiver, at, _GE_START) < self.comms.loss
        while at < seq:
            at += 1
            u = link_uniform(self.seed, sender, self.receiver, at, _GE_STEP)
            bad = (u >= recover) if bad else (u < fall)
        self._ge[sender] = (seq, bad)
        return bad

    def delay(self, sender: int, seq: int) -> int:
        """Ticks from broadcast to delivery (>= 1)."""
        lo, hi = self._window
        if hi == lo:
            return lo
        return lo + int(link_uniform(self.seed, sender, self.receiver, seq, _DELAY) * (hi - lo + 1))

    def judge(self, msg: Nbr, distance: float = 0.0, size: int | None = None) -> tuple[str | None, int]:
        """(cause of the drop or None, delivery tick) of an in-range broadcast."""
        if math.isfinite(self.comms.bandwidth):
            if size is None:
                size = frame_size(msg)
            if not bandwidth_admits(msg.seq, size, self.comms.bandwidth, self._interval):
                return "bandwidth", -1
        if self.lost(msg.id, msg.seq, distance):
            return "loss", -1
        return None, msg.tick + self.delay(msg.id, msg.seq)

    # --- the receiver's tick ---------------------------------------------------------

    def sent(self, msg: Nbr) -> None:
        """This agent broadcast `msg` (for the range count of its own broadcasts)."""
        self._sent_ticks = (self._sent_ticks[1], msg.tick)

    def offer(self, msg: Nbr, now: int, distance: float = 0.0) -> None:
        """An in-range broadcast, judged and held until its delivery tick (or now, if later)."""
        self.counters.judged += 1
        cause, due = self.judge(msg, distance)
        if cause is not None:
            self.counters.dropped[cause] += 1
            return
        self._pending.setdefault(max(due, now), []).append(msg)

    def step(self, tick: int, x: float, y: float, in_range, heard) -> list[Nbr]:
        """Everything the radio does before the controller runs at `tick`.

        `in_range`: the world's senders in range at `tick - 1` (from `sense`);
        `heard`: broadcasts the transport delivered since the last step (any order).
        Returns the messages due at `tick`, sorted by sender id and sequence number.
        """
        current = self._arrive(tick, in_range)
        for msg in sorted(heard, key=_BY_TICK_ID_SEQ):
            self.counters.received += 1
            senders = self._in_range.get(msg.tick)
            if senders is None:
                self.counters.late += 1
                senders = current
            if msg.id not in senders:
                self.counters.overheard += 1
                continue
            px, py = self._position.get(msg.tick, (x, y))
            self.offer(msg, tick, math.hypot(msg.x - px, msg.y - py))
        return self._leave(tick, x, y)

    def _arrive(self, tick: int, in_range) -> frozenset:
        """The start of a step: the in-range set of `tick - 1` kept, the range drops counted."""
        prev = tick - 1
        current = frozenset(in_range)
        if prev >= 0:
            self._in_range[prev] = current
            if prev in self._sent_ticks:  # it broadcast at tick - 1 (and maybe already at tick)
                self.counters.dropped["range"] += max(0, self.agents - 1 - len(current))
        return current

    def _leave(self, tick: int, x: float, y: float) -> list[Nbr]:
        """The end of a step: own position kept, old memories forgotten, the due messages out."""
        self._position[tick] = (x, y)
        for memo in (self._in_range, self._position):
            while len(memo) > MEMORY:
                del memo[next(iter(memo))]
        return self.due(tick)

    def due(self, tick: int) -> list[Nbr]:
        """Messages whose delivery tick has come (capacity applied), sorted by sender id."""
        ready: list[Nbr] = []
        for t in [t for t in self._pending if t <= tick]:
            ready.extend(self._pending.pop(t))
        capacity = self.comms.capacity
        if len(ready) > capacity:
            keep = max(0, int(capacity))
            ready = self.lottery(ready)
            self.counters.dropped["capacity"] += len(ready) - keep
            ready = ready[:keep]
        ready.sort(key=_BY_ID_SEQ)
        self.counters.delivered += len(ready)
        self.counters.delay_ticks += sum(tick - m.tick for m in ready)
        return ready

    def lottery(self, ready: list[Nbr]) -> list[Nbr]:
        """`ready` in the order of the capacity lottery: lowest hash rank first (stable)."""
        return sorted(ready, key=lambda m: link_hash(self.seed, m.id, self.receiver, m.seq, _CAPACITY))

    @property
    def in_flight(self) -> int:
        return sum(len(v) for v in self._pending.values())


class Counted(Protocol):
    """A receiver's radio, or many: their counters and the messages they hold."""

    counters: RadioCounters

    @property
    def in_flight(self) -> int: ...


def radio_stats(radios: Iterable[Counted]) -> dict:
    """The counters of some receivers' radios, summed, as stats fields: one radio in an
    agent (direct transport), every receiver's in the world (the medium, in arrays)."""
    out = dict.fromkeys(("nbr_received", "nbr_in_range", "nbr_delivered", *(f"dropped_{k}" for k in DROP_CAUSES)), 0)
    out.update(nbr_overheard=0, nbr_late=0, nbr_delay_ticks=0, nbr_in_flight=0, comms_changes=0)
    for radio in radios:
        c = radio.counters
        out["nbr_received"] += c.received  # what the transport carried, in range or not
        out["nbr_in_range"] += c.judged
        out["nbr_delivered"] += c.delivered
        for cause, n in c.dropped.items():
            out[f"dropped_{cause}"] += n
        out["nbr_overheard"] += c.overheard
        out["nbr_late"] += c.late
        out["nbr_delay_ticks"] += c.delay_ticks
        out["nbr_in_flight"] += radio.in_flight
        out["comms_changes"] += c.changes
    return out
