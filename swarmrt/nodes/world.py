"""The world process: owns ground truth and the clock; `cmd/*` in, everything physical out.

With the radio medium it is also the air: the broadcasts that ride in the commands are
judged by every receiver's radio here and delivered inside the senses (core/medium.py).
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np

from swarmrt.core.medium import Medium
from swarmrt.core.messages import Cmd, Event, Tick, encode
from swarmrt.core.world_model import WorldModel
from swarmrt.nodes.runtime import Node
from swarmrt.transport.process import ProcessSpec

LOCKSTEP_DEADLINE = 2.0  # s of wall time a tick waits for late agents before going on
STATS_PERIOD = 1.0  # s of wall time between stats messages


class WorldProcess:
    """Commands are filed into the model by the transport's callback, under a lock; the
    main loop wakes once per tick, when the last live agent answered (or at the deadline).
    """

    def __init__(self, spec: ProcessSpec):
        self.spec = spec
        self.cfg = spec.cfg
        self.model = WorldModel(spec.cfg)
        self.medium = Medium(spec.cfg) if spec.cfg.comms.transport == "medium" else None
        self.node = Node.join(spec, "world")
        self.bus = self.node.bus
        self.keys = self.bus.keys
        self.inbox = self.node.inbox
        self.started = False
        self.stopping = False
        self.paused = False
        self.late_ticks = 0
        self.late_commands = 0
        self.refused_commands = 0
        self.sent = {"truth": 0, "tick": 0, "sense": 0}  # per-topic puts, for stats (a log's counts must match them)
        self.sense_out = [self.bus.publisher(self.keys.sense(i)) for i in range(self.model.n)]
        self.last_stats = 0.0
        self.info_payload = encode(self.model.info())
        self.lock = threading.Lock()
        self.all_answered = threading.Condition(self.lock)
        self.unanswered = 0  # live agents yet to command the current tick
        self.tick_seconds: list[float] = []
        self.cpu_at_tick0: float | None = None  # CPU time as the first tick began: the ticks' own is what follows

    def run(self) -> int:
        node, bus, keys = self.node, self.bus, self.keys
        node.wake = self.wake
        bus.subscribe_payloads(keys.cmd_all, self.on_cmd)
        node.listen_ctl()
        node.order("start", lambda ctl: setattr(self, "started", True))
        node.order("stop", lambda ctl: setattr(self, "stopping", True))
        node.order("pause", lambda ctl: setattr(self, "paused", True))
        node.order("resume", lambda ctl: setattr(self, "paused", False))
        if self.medium is not None:
            node.order("set", lambda ctl: self.on_set(ctl.args))
        node.on("alive", self.on_alive)
        bus.watch_alive(lambda role, i, alive: node.post("alive", (i, alive)), f"{keys.prefix}/alive/agent/*")
        bus.serve(keys.world_info, lambda: self.info_payload)
        bus.put(keys.world_info, self.info_payload)
        bus.declare_alive("world", 0)
        with node:
            while not self.started and not self.stopping:
                self.handle(*self.inbox.get())
            if not self.stopping:
                self.loop()
            self.publish_stats(final=True)
            while not self.stopping:
                self.handle(*self.inbox.get())
        return 0

    def emit(self, event: Event) -> None:
        self.node.emit(event)

    def wake(self) -> None:
        """After a post from the transport's thread: wake the loop if it waits for commands."""
        with self.lock:
            self.all_answered.notify()

    def on_cmd(self, payload: bytes) -> None:
        """Transport thread: take a command for the current tick; wake the loop on the last."""
        cmd = self.bus.decode(Cmd, payload)
        if cmd is None:
            return
        with self.lock:
            if cmd.nbr is not None and self.medium is not None:
                self.medium.carry(cmd.nbr, cmd.id, self.model.tick)
            fresh = 0 <= cmd.id < self.model.n and not self.model.commanded[cmd.id]
            if not self.model.command(cmd, latest=self.spec.clock == "realtime"):
                self.refused_commands += 1
            elif fresh and self.model.commanded[cmd.id]:
                self.unanswered -= 1
                if self.unanswered <= 0:
                    self.all_answered.notify()

    def on_set(self, args: dict) -> None:
        """`ctl set comms.KEY VALUE`: the medium's radios judge with it from the next tick on."""
        if self.medium is not None:  # with the direct transport each agent's own radio applies it
            self.node.set_comms(args, self.medium, self.lock, self.model.tick + 1)

    def handle(self, kind: str, payload) -> None:
        # ctl orders without the run's secret are dropped by the node and counted once, by
        # the supervisor, which sees every ctl message; the `rejected` counter of the world
        # counts only what it alone receives (cmd/*).
        self.node.dispatch(kind, payload)

    def on_alive(self, payload: tuple[int, bool]) -> None:
        """An agent's liveliness token: gone when its process died (at once) or hung (after
        the lease). Its body stays where it stopped, at rest, an obstacle the others
        sense; a respawned agent takes it over from the next tick (it had no sense for
        this one, so this tick does not wait for it)."""
        ident, alive = payload
        m = self.model
        if (
            not (0 <= ident < m.n)
            or m.alive[ident] == alive
            or not self.started
            or self.stopping
            or m.tick >= self.cfg.ticks
        ):
            return
        with self.lock:
            m.alive[ident] = alive
            m.control[ident] = 0.0
            if alive:
                m.commanded[ident] = True
            else:
                m.state.vel[ident] = 0.0
                m.state.speed[ident] = 0.0
            self.unanswered = int(m.missing_commands().size)
            if self.unanswered <= 0:
                self.all_answered.notify()
        kind = "agent_respawned" if alive else "agent_lost"
        pos = m.state.pos[ident]
        self.emit(
            Event(
                m.tick,
                m.t,
                kind,
                "world",
                "warn",
                {"id": ident, "x": float(pos[0]), "y": float(pos[1]), "detected_ns": time.time_ns()},
            )
        )

    def publish_tick(self) -> None:
        m, bus, keys = self.model, self.bus, self.keys
        with self.lock:
            self.unanswered = int(np.count_nonzero(m.alive))
        bus.put(keys.truth, encode(m.truth()))
        bus.put(keys.tick, encode(Tick(m.tick, m.t)))
        senses = m.senses()
        medium = self.medium
        if medium is not None:
            with self.lock:  # commands carry into the medium from the transport's thread
                medium.open_tick(m.tick, m.in_range)
            medium.deliver(senses)  # every receiver's radio at once, a few array operations
        for sense in senses:  # each goes out as soon as it is ready: its agent starts while the others wait
            self.sense_out[sense.id].put(encode(sense))
        sent = self.sent
        sent["truth"] += 1
        sent["tick"] += 1
        sent["sense"] += len(senses)

    def drain(self, until: float, until_answered: bool = False) -> None:
        """Handle control messages until `until` (wall clock); with `until_answered`,
        return as soon as every live agent answered the current tick."""
        while not self.stopping:
            left = until - time.monotonic()
            if left <= 0:
                return
            if until_answered:
                with self.lock:
                    if (
                        self.all_answered.wait_for(lambda: self.unanswered <= 0 or not self.inbox.empty(), timeout=left)
                        and self.unanswered <= 0
                    ):
                        return
            try:
                self.handle(*self.inbox.get(timeout=0 if until_answered else left))
            except queue.Empty:
                if not until_answered:
                    return

    def loop(self) -> None:
        m, cfg = self.model, self.cfg
        dt = cfg.world.dt
        realtime = self.spec.clock == "realtime"
        pace = dt if realtime else (dt / self.spec.speed if self.spec.speed > 0 else 0.0)
        self.emit(Event(0, 0.0, "started", "world", "info", {"clock": self.spec.clock, "agents": m.n}))
        self.cpu_at_tick0 = time.process_time()
        t0 = time.monotonic()
        while m.tick < cfg.ticks and not self.stopping:
            while self.paused and not self.stopping:
                self.handle(*self.inbox.get())
                t0 = time.monotonic() - m.tick * pace
            cycle_start = time.monotonic()
            self.publish_tick()
            tick_start = time.monotonic()
            deadline = t0 + (m.tick + 1) * pace if realtime else tick_start + LOCKSTEP_DEADLINE
            self.drain(deadline, until_answered=not realtime)
            missing = m.missing_commands()
            if missing.size:
                self.late_ticks += 1
                self.late_commands += int(missing.size)
                if not realtime:
                    self.emit(
                        Event(
                            m.tick,
                            m.t,
                            "late_tick",
                            "world",
                            "warn",
                            {"missing": missing[:20].tolist(), "count": int(missing.size)},
                        )
                    )
            with self.lock:
                events = m.step()
            for event in events:
                self.emit(event)
            self.tick_seconds.append(time.monotonic() - cycle_start)
            if pace and not realtime:
                wait = t0 + m.tick * pace - time.monotonic()
                if wait > 0:
                    self.drain(time.monotonic() + wait)
            if time.monotonic() - self.last_stats > STATS_PERIOD:
                self.publish_stats(final=False)
        self.bus.put(self.keys.truth, encode(m.truth()))
        self.bus.put(self.keys.tick, encode(Tick(m.tick, m.t)))
        self.sent["truth"] += 1
        self.sent["tick"] += 1
        self.emit(
            Event(m.tick, m.t, "finished", "world", "info", {"ticks": m.tick, "wall_time": time.monotonic() - t0})
        )

    def tick_percentiles(self) -> dict:
        """Wall time of a tick (publish, wait for commands, integrate), without pacing."""
        if not self.tick_seconds:
            return {}
        p50, p99 = np.percentile(np.array(self.tick_seconds), [50, 99]) * 1000
        return {"tick_p50_ms": round(float(p50), 3), "tick_p99_ms": round(float(p99), 3)}

    def publish_stats(self, final: bool) -> None:
        self.last_stats = time.monotonic()
        counters = {
            "late_ticks": self.late_ticks,
            "late_commands": self.late_commands,
            "refused_commands": self.refused_commands,
            "rejected": self.bus.rejected,
            "callback_errors": self.bus.callback_errors,
            "alive_agents": int(np.count_nonzero(self.model.alive)),
            **{f"{topic}_sent": n for topic, n in self.sent.items()},
            **self.tick_percentiles(),
            **(self.medium.counters() if self.medium is not None else {}),
            "cpu_s": round(time.process_time(), 4),
            "tick_cpu_s": round(time.process_time() - self.cpu_at_tick0, 4) if self.cpu_at_tick0 is not None else 0.0,
        }
        self.node.publish_stats(self.model.tick, final, counters)


def run(spec: ProcessSpec) -> int:
    return WorldProcess(spec).run()
