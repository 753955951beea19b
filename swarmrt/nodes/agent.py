"""The agent process: its own `sense` and the `goal` in; `cmd` out.

It subscribes to nothing else — no `truth`, no `world/info` — so what it knows is what
its sensors and radio gave it. With the radio medium (the default) its broadcast rides
in its `cmd` and the broadcasts it receives in its `sense`. With the direct transport it
also publishes `nbr` and listens to the spatial cells that can be in range, moving the
subscriptions as the agent moves (docs/architecture.md, "Radio").
"""

from __future__ import annotations

import math
import threading
import time

from swarmrt.core.messages import Event, Goal, Nbr, Sense, encode
from swarmrt.core.onboard import Onboard
from swarmrt.nodes.runtime import Node
from swarmrt.transport.process import ProcessSpec

RADIO_WAIT = 1.0  # s: lockstep bound on waiting for neighbours' previous broadcasts
STATS_PERIOD = 1.0  # s of sim time between stats messages
LISTEN_MARGIN = 0.2  # m the agent may move before its neighbour cells are recomputed


def cell_size(comms_range: float, bounds) -> float:
    """Cells half the radio range wide: the disc in range covers few cells beyond it.

    Smaller cells mean fewer broadcasts from out of range reach a receiver (they cost
    the transport and the receiver, then get dropped) but more subscriptions to move.
    """
    span = max(bounds[2] - bounds[0], bounds[3] - bounds[1])
    return min(comms_range / 2, span) if math.isfinite(comms_range) else span


def cells_near(x: float, y: float, reach: float, size: float) -> set[tuple[int, int]]:
    """Every cell whose square intersects the disc of radius `reach` around (x, y)."""
    lo_x, hi_x = math.floor((x - reach) / size), math.floor((x + reach) / size)
    lo_y, hi_y = math.floor((y - reach) / size), math.floor((y + reach) / size)
    cells = set()
    for cx in range(lo_x, hi_x + 1):
        dx = max(cx * size - x, 0.0, x - (cx + 1) * size)
        for cy in range(lo_y, hi_y + 1):
            dy = max(cy * size - y, 0.0, y - (cy + 1) * size)
            if dx * dx + dy * dy <= reach * reach:
                cells.add((cx, cy))
    return cells


class Cells:
    """The direct transport: broadcasts on the sender's cell key, heard from the cells in reach.

    Neighbour broadcasts arrive tens of times per tick, so the transport's callback
    files them straight into the onboard radio under the agent's lock, and wakes the
    agent only when it is waiting for exactly the broadcast that just came.
    """

    def __init__(self, node: Node, brain: Onboard, lock: threading.Lock, cfg):
        self.bus, self.keys, self.brain, self.lock = node.bus, node.keys, brain, lock
        self.id = brain.id
        self.size = cell_size(cfg.comms.range, cfg.world.bounds)
        # Cover the range from wherever the agent can be by the next tick.
        x0, y0, x1, y1 = cfg.world.bounds
        arena = math.hypot(x1 - x0, y1 - y0)  # no neighbour is farther than this, whatever the limits
        self.reach = min(cfg.comms.range + 2 * cfg.agents.max_speed * cfg.world.dt + 1e-6, arena)
        self.subs: dict[tuple[int, int], object] = {}
        self.listen_center: tuple[float, float] | None = None  # where the cell set was last computed
        self.my_cell: tuple[int, int] | None = None
        self.heard_awaited = threading.Condition(lock)
        self.awaited: set[int] = set()  # senders of the tick the agent waits for
        self.awaited_tick = -1
        self.timeouts = 0
        self.received = 0  # broadcasts the transport delivered (messages in)

    def listen_around(self, x: float, y: float) -> None:
        """Subscribe to the cells that can hold a neighbour in range; drop the others.

        The cells cover the range plus a margin, so they are recomputed only after the
        agent moved farther than the margin (a few times a second, not every tick).
        """
        if (
            self.listen_center is not None
            and math.hypot(x - self.listen_center[0], y - self.listen_center[1]) <= LISTEN_MARGIN
        ):
            return
        self.listen_center = (x, y)
        wanted = cells_near(x, y, self.reach + LISTEN_MARGIN, self.size)
        for cell in wanted - self.subs.keys():
            self.subs[cell] = self.bus.subscribe(self.keys.nbr_cell(*cell), self.on_nbr)
        for cell in self.subs.keys() - wanted:
            self.bus.undeclare(self.subs.pop(cell))

    def publish(self, nbr: Nbr, sense: Sense) -> None:
        """Put the broadcast on the cell the agent stands in (dropping the old cell's publisher)."""
        cell = (math.floor(sense.x / self.size), math.floor(sense.y / self.size))
        if cell != self.my_cell and self.my_cell is not None:
            self.bus.drop_publisher(self.keys.nbr(*self.my_cell, self.id))
        self.my_cell = cell
        self.bus.put(self.keys.nbr(*cell, self.id), encode(nbr))

    def on_nbr(self, key: str, payload: bytes) -> None:
        """Transport thread: file a neighbour's broadcast; wake the agent if it waits for it."""
        msg = self.bus.decode(Nbr, payload)
        with self.lock:
            self.received += 1
            if msg is None:
                return
            self.brain.hear(msg)
            if msg.tick == self.awaited_tick and msg.id in self.awaited:
                self.awaited.discard(msg.id)
                if not self.awaited:
                    self.heard_awaited.notify()

    def wait_for_neighbours(self, sense: Sense) -> None:
        """Lockstep: hear every in-range sender's previous broadcast before deciding.

        Called with the lock held; the wait releases it so broadcasts can be filed.
        """
        prev = sense.tick - 1
        missing = self.brain.expected_senders(sense) - self.brain.heard_from(prev)
        if not missing:
            return
        self.awaited, self.awaited_tick = missing, prev
        if not self.heard_awaited.wait_for(lambda: not self.awaited, timeout=RADIO_WAIT):
            self.timeouts += 1
        self.awaited, self.awaited_tick = set(), -1


class AgentProcess:
    """Goal and control messages wake the node's loop; senses and broadcasts never do.

    In lockstep with the medium the agent answers its sense on the transport's thread,
    which then has nothing else to deliver until the next tick. Otherwise a reader thread
    of its own answers only the newest sense (a realtime agent that fell behind skips the
    ticks it missed; docs/architecture.md, "Tick"), with no hand-off through the inbox."""

    def __init__(self, spec: ProcessSpec):
        self.spec = spec
        cfg = spec.cfg
        self.id = spec.ident
        self.brain = Onboard(cfg, self.id)
        self.node = Node.join(spec, "agent")
        self.bus = self.node.bus
        self.keys = self.bus.keys
        self.radio_on = cfg.comms.range > 0
        self.lock = threading.Lock()  # the brain, between the node's thread and the transport's
        direct = self.radio_on and cfg.comms.transport == "direct"
        self.cells = Cells(self.node, self.brain, self.lock, cfg) if direct else None
        self.stats_every = max(1, round(STATS_PERIOD / cfg.world.dt))
        # Each agent reports at its own phase of the period: all at once, 200 agents' stats
        # arrived together at the recorder and the supervisor every period, on top of a tick.
        self.stats_phase = self.id % self.stats_every
        self.lockstep = spec.clock == "lockstep"
        self.cmd_sent = 0  # for stats: a log's cmd count must match it
        # What the transport delivered, each counted by the one thread that takes it: senses
        # (the sense reader, or zenoh's thread), goals (the node's thread); broadcasts: Cells.received.
        self.senses_in = 0
        self.goals_in = 0
        self.cpu_at_tick0: float | None = None  # CPU time when the first sense came: the ticks' own is what follows
        self.last_tick = -1
        # Declared before the first tick, not in it (stats go out at tick 0, in every agent at once).
        self.cmd_out = self.bus.publisher(self.keys.cmd(self.id))
        for key in (self.keys.stats("agent", self.id), self.keys.event):
            self.bus.publisher(key)

    def run(self) -> int:
        node, keys = self.node, self.keys
        if self.cells is None and self.lockstep:  # nothing else arrives per tick: answer from the transport's thread
            senses = self.bus.subscribe_payloads(keys.sense(self.id), self.on_sense_payload)
        else:
            senses = self.bus.subscribe_newest(keys.sense(self.id), self.on_sense_payload)
        node.listen(keys.goal, "goal")
        node.listen_ctl()
        node.on("goal", self.on_goal)
        node.order("stop", self.on_stop)
        if self.brain.radio is not None:  # with the medium the world applies live changes to its radios
            node.order("set", lambda ctl: self.on_set(ctl.args))
        if self.cells is not None and self.spec.start is not None:
            self.cells.listen_around(*self.spec.start)
        node.guard_world(on_gone=self.report_rejected)
        for payload in self.bus.fetch(keys.goal):
            self.on_goal(payload)
        self.bus.declare_alive("agent", self.id)
        with node:
            try:
                node.serve()
            finally:
                self.bus.undeclare(senses)  # no tick is answered after the final stats
                self.publish_stats(final=True)
        return 0

    def on_sense_payload(self, payload: bytes) -> None:
        self.senses_in += 1
        sense = self.bus.decode(Sense, payload)
        if sense is not None:
            self.on_sense(sense)

    def on_stop(self, ctl) -> None:
        self.report_rejected()
        self.node.stop()

    def on_set(self, args: dict) -> None:
        """`ctl set`: change one `[comms]` key of this agent's radio from its next tick on."""
        if self.brain.radio is not None:  # with the radio medium the world's radios apply it
            self.node.set_comms(args, self.brain.radio, self.lock, self.last_tick + 1)

    def report_rejected(self) -> None:
        """As it stops: what this agent dropped, by kind, in one `rejected` event.

        Its own `sense/{id}` reaches only it, so the run counts those from here; goal,
        ctl and neighbour broadcasts reach many agents and are counted by the supervisor."""
        if not self.bus.rejected:
            return
        t = max(self.last_tick, 0) * self.spec.cfg.world.dt
        by_type = self.bus.rejected_by_type()
        self.node.emit(
            Event(
                max(self.last_tick, 0),
                t,
                "rejected",
                f"agent/{self.id}",
                "warn",
                {"id": self.id, "by_type": by_type, "total": self.bus.rejected},
            )
        )

    def on_goal(self, payload: bytes) -> None:
        self.goals_in += 1
        goal = self.bus.decode(Goal, payload)
        if goal is not None:
            with self.lock:
                self.brain.set_goal(goal)

    def on_sense(self, sense: Sense) -> None:
        if sense.tick <= self.last_tick:
            return
        if self.cpu_at_tick0 is None:
            self.cpu_at_tick0 = time.process_time()
        self.last_tick = sense.tick
        brain, cells = self.brain, self.cells
        nbr = brain.broadcast(sense) if self.radio_on else None
        if cells is not None:
            cells.listen_around(sense.x, sense.y)
            if nbr is not None:
                cells.publish(nbr, sense)
        with self.lock:
            if cells is not None and self.lockstep:
                cells.wait_for_neighbours(sense)
            cmd, note = brain.decide(sense)
        if cells is None:
            cmd.nbr = nbr  # the medium: the world carries it
        self.cmd_out.put(encode(cmd))
        self.cmd_sent += 1
        if note:
            self.node.emit(Event(sense.tick, sense.t, note, f"agent/{self.id}", "info", {"id": self.id}))
        if sense.tick % self.stats_every == self.stats_phase:
            self.publish_stats(final=False)

    def publish_stats(self, final: bool) -> None:
        cells = self.cells
        counters = {
            **self.brain.counters(),
            "rejected": self.bus.rejected,
            "callback_errors": self.bus.callback_errors,
            "radio_timeouts": cells.timeouts if cells is not None else 0,
            "cells": len(cells.subs) if cells is not None else 0,
            "cmd_sent": self.cmd_sent,
            "msgs_in": self.senses_in + self.goals_in + (cells.received if cells is not None else 0),
            "cpu_s": round(time.process_time(), 4),
            "tick_cpu_s": round(time.process_time() - self.cpu_at_tick0, 4) if self.cpu_at_tick0 is not None else 0.0,
        }
        self.node.publish_stats(self.last_tick, final, counters)


def run(spec: ProcessSpec) -> int:
    return AgentProcess(spec).run()
