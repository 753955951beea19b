"""Ground truth of a run without any transport: bodies, sensing, radio medium, clock.

The world process and the in-process backend both drive this one model.
"""

from __future__ import annotations

import math
import typing
from itertools import repeat

import numpy as np

from swarmrt.core.messages import Cmd, Event, Sense, Truth, WorldInfo
from swarmrt.core.physics import (
    BodyLimits,
    BodyState,
    Neighbours,
    RadioLinks,
    integrate,
    radio_links,
    resolve_contacts,
)
from swarmrt.core.schema import SENSING_STREAM, WorldConfig
from swarmrt.core.sensing import SensorSpec, sense_all
from swarmrt.core.spawn import initial_poses


class WorldModel:
    """The swarm's physical state at tick `tick`, advanced one dt at a time."""

    def __init__(self, cfg: WorldConfig):
        self.cfg = cfg
        a = cfg.agents
        self.n = a.count
        self.obstacles = cfg.build_obstacles()
        self.limits = BodyLimits(
            a.model, a.radius, a.max_speed, a.max_accel, a.wheelbase, a.max_steer, cfg.world.dt, a.axle
        )
        s = cfg.sensors
        self.sensor = SensorSpec(
            s.model,
            s.count,
            s.range,
            s.noise,
            s.dropout,
            a.radius,
            tuple(map(math.radians, s.angles)),
            math.radians(s.cone),
            tuple(map(math.radians, s.ultrasonic_angles)),
            s.ultrasonic_range,
            math.radians(s.ultrasonic_cone),
        )
        self.rng = np.random.default_rng([cfg.world.seed, SENSING_STREAM])
        pos, theta = initial_poses(cfg)
        self.state = BodyState(pos, np.zeros((self.n, 2)), theta, np.zeros(self.n))
        self.control = np.zeros((self.n, 2))
        self.commanded = np.zeros(self.n, dtype=bool)  # a command for this tick arrived
        self.command_tick = [-1] * self.n  # the tick each agent's last command answered
        self.alive = np.ones(self.n, dtype=bool)
        self.in_range = RadioLinks.none(self.n)  # at tick - 1
        self.tick = 0
        self.contact_pairs: list[tuple[int, int]] = []
        self.contact_obstacle: list[int] = []
        self.roles = [cfg.role_of(i) for i in range(self.n)]
        # One neighbour search per tick serves the radio, the sensors and the contacts.
        self.body_reach = self.sensor.body_reach()
        self.reach = max(cfg.comms.range, self.body_reach, 2 * a.radius)
        self._near: tuple[np.ndarray, Neighbours] | None = None  # (the positions, their Neighbours)

    @property
    def t(self) -> float:
        return self.tick * self.cfg.world.dt

    def info(self) -> WorldInfo:
        cfg, ob = self.cfg, self.obstacles
        goals = {str(o.id): list(o.goal) for o in cfg.agents.override if o.goal}
        return WorldInfo(
            name=cfg.world.name,
            bounds=list(cfg.world.bounds),
            dt=cfg.world.dt,
            ticks=cfg.ticks,
            agents=self.n,
            agent_radius=cfg.agents.radius,
            model=cfg.agents.model,
            circles=ob.circles.tolist(),
            polygons=[p.tolist() for p in ob.polygons],
            sensor_model=cfg.sensors.model,
            sensor_range=cfg.sensors.range,
            comms_range=cfg.comms.range,
            goal_radius=cfg.mission.goal_radius,
            roles=self.roles,
            goals=goals,
        )

    def neighbours(self) -> Neighbours:
        """Neighbours of the current positions within self.reach, searched once for them: each
        step replaces state.pos, and nothing writes into it."""
        pos = self.state.pos
        if self._near is None or self._near[0] is not pos:
            self._near = (pos, Neighbours.of(pos, self.reach))
        return self._near[1]

    def senses(self) -> list[Sense]:
        """Every live agent's sense message for this tick, built column by column: one list
        per field in C (tolist), then one constructor call per agent."""
        st = self.state
        bodies = self.neighbours().within(self.body_reach, inclusive=True)
        ranges, bearings = sense_all(self.sensor, self.obstacles, st.pos, st.theta, self.rng, bodies).lists()
        x, y = st.pos.T.tolist()
        vx, vy = st.vel.T.tolist()
        columns = [x, y, st.theta.tolist(), vx, vy, ranges, bearings, self.in_range.lists()]
        ids: typing.Iterable[int] = range(self.n)
        if not self.alive.all():
            ids = np.flatnonzero(self.alive).tolist()
            columns = [[column[i] for i in ids] for column in columns]
        return list(map(Sense, repeat(self.tick), repeat(self.t), ids, *columns))

    def truth(self) -> Truth:
        st = self.state
        x, y = st.pos.T.tolist()
        vx, vy = st.vel.T.tolist()
        return Truth(
            tick=self.tick,
            t=self.t,
            ids=list(range(self.n)),
            x=x,
            y=y,
            theta=st.theta.tolist(),
            vx=vx,
            vy=vy,
            contact_agent=[list(p) for p in self.contact_pairs],
            contact_obstacle=list(self.contact_obstacle),
        )

    def command(self, cmd: Cmd, latest: bool = False) -> bool:
        """Take an agent's command for the current tick; anything else is refused.

        With `latest` (the realtime clock) a command answering an earlier tick is taken
        too, unless a newer one already arrived: the world integrates with the last
        command received, like a robot's motor controller.
        """
        i, tick, u = cmd.id, cmd.tick, cmd.u
        if not (0 <= i < self.n) or not self.alive[i] or len(u) != 2:
            return False
        if tick > self.tick or (tick < self.tick and not latest) or tick < self.command_tick[i]:
            return False
        if not (math.isfinite(u[0]) and math.isfinite(u[1])):
            return False
        control = self.control
        control[i, 0] = u[0]
        control[i, 1] = u[1]
        self.command_tick[i] = tick
        self.commanded[i] = tick == self.tick
        return True

    def missing_commands(self) -> np.ndarray:
        return np.flatnonzero(self.alive & ~self.commanded)

    def step(self) -> list[Event]:
        """Integrate to the next tick; a late agent keeps its last command."""
        self.in_range = radio_links(self.state.pos, self.cfg.comms.range, self.alive, self.neighbours())
        previous_pairs, previous_obstacle = set(self.contact_pairs), set(self.contact_obstacle)
        moved = integrate(self.state, self.control, self.limits, self.alive)
        near = Neighbours.of(moved.pos, self.reach)
        self.state, self.contact_pairs, self.contact_obstacle = resolve_contacts(
            moved, self.obstacles, self.limits.radius, near=near
        )
        if not (self.contact_pairs or self.contact_obstacle):  # no contact moved a body
            self._near = (self.state.pos, near)
        self.tick += 1
        self.commanded[:] = False
        events = [
            Event(self.tick, self.t, "collision", "world", "warn", {"kind": "agent_agent", "a": a, "b": b})
            for a, b in self.contact_pairs
            if (a, b) not in previous_pairs
        ]
        events += [
            Event(self.tick, self.t, "collision", "world", "warn", {"kind": "agent_obstacle", "a": a})
            for a in self.contact_obstacle
            if a not in previous_obstacle
        ]
        return events
