"""The radio medium: the world is the air (docs/architecture.md, "Radio").

With `comms.transport = "medium"` an agent's broadcast rides in its command, and the
world hands each receiver what reaches it inside that receiver's next `sense`: one
message in and one out per agent per tick, however many neighbours it hears.

The world holds every receiver's radio (`radio_batch.Radios`: the rules of the `Radio`
an agent's `Onboard` holds with the direct transport, in arrays) and feeds it the same
broadcasts: the ones from senders in range at their tick, judged at the receiver's next
tick. The decisions are hashes of the message alone, so both transports deliver the same
messages at the same ticks and count the same drops; the medium's radios never overhear
(the world knows who is in range, so nothing out of range is carried to a receiver).
"""

from __future__ import annotations

from swarmrt.core.channel import MEMORY, broadcast_period, radio_stats
from swarmrt.core.messages import Nbr, Sense
from swarmrt.core.physics import RadioLinks
from swarmrt.core.radio_batch import Offer, Radios
from swarmrt.core.schema import WorldConfig


class Medium:
    """Every receiver's radio, and the broadcasts carried since the last tick."""

    def __init__(self, cfg: WorldConfig):
        n = cfg.agents.count
        period = broadcast_period(cfg.comms.rate, cfg.world.dt)
        self.n = n
        self.radios = Radios(cfg.comms, n, cfg.world.seed, cfg.world.dt, period)
        self.air: dict[int, dict[int, Nbr]] = {}  # broadcast tick -> sender -> broadcast, not yet judged
        self.reach: dict[int, RadioLinks] = {}  # tick -> who was in range of whom (O(N·k), never changed once made)
        self.last_carried = [-1] * n  # the tick of each sender's last carried broadcast
        self.tick = -1  # the open tick, and the broadcasts its senses are judged from
        self.links = RadioLinks.none(n)  # the world's radio links at tick - 1
        self.offers: list[Offer] = []  # the broadcasts carried before the open tick, to judge at it
        self.carried = 0
        self.refused = 0  # broadcasts not the sender's own, for a tick to come, or repeated
        self.changes = 0

    def carry(self, msg: Nbr, sender: int, now: int) -> bool:
        """Take the broadcast that rode in `sender`'s command while the world is at tick `now`."""
        if msg.id != sender or not 0 <= sender < self.n or msg.tick > now or msg.tick <= self.last_carried[sender]:
            self.refused += 1
            return False
        self.last_carried[sender] = msg.tick
        on_air = self.air.get(msg.tick)
        if on_air is None:
            self.air[msg.tick] = on_air = {}
        on_air[sender] = msg
        self.carried += 1
        return True

    def open_tick(self, tick: int, in_range: RadioLinks) -> None:
        """Before the senses of `tick` go out: take what was carried before `tick` for
        judging (`in_range`: the world's radio links at `tick - 1`)."""
        if tick > 0:
            self.reach[tick - 1] = in_range  # for late broadcasts
            while len(self.reach) > MEMORY:
                del self.reach[next(iter(self.reach))]
        self.tick, self.links = tick, in_range
        self.offers = [Offer(t, self.air.pop(t), self.reach.get(t)) for t in sorted(t for t in self.air if t < tick)]
        for offer in self.offers:  # for the range count of its own broadcast
            self.radios.sent(offer)

    def deliver(self, senses: list[Sense]) -> None:
        """Put in every sense of the open tick the broadcasts due at its receiver.

        Touches only the receivers' radios, never what `carry` touches, so the world can
        judge while commands keep coming in."""
        ids = [s.id for s in senses]
        xs, ys = [s.x for s in senses], [s.y for s in senses]
        due, bounds = self.radios.step(self.tick, ids, xs, ys, self.links, self.offers)
        for sense, r in zip(senses, ids):
            sense.nbr = due[bounds[r] : bounds[r + 1]]

    def set(self, key: str, value) -> None:
        """A live change of one `[comms]` key, for every receiver (ValueError if not allowed)."""
        self.radios.set(key, value)
        self.changes += 1

    def counters(self) -> dict:
        """The receivers' radio counters summed, as the world's stats fields."""
        return {
            **radio_stats([self.radios]),
            "comms_changes": self.changes,
            "nbr_carried": self.carried,
            "nbr_refused": self.refused,
        }
