"""What runs on board one agent, without any transport: radio, knowledge, controller.

The agent process feeds it bus messages; the in-process backend feeds it the same
messages directly. Both therefore compute the same commands. With the direct transport
the agent's own `Radio` judges what it heard; with the medium the world judged it, and
the broadcasts due arrive inside the `sense` (docs/architecture.md, "Radio").
"""

from __future__ import annotations

import math
from collections import defaultdict, deque
from collections.abc import Iterable, Mapping, Sequence

from agents.interface import Body, Command, Knowledge, Neighbour
from swarmrt.core.channel import Radio, broadcast_period, broadcasts_at, radio_stats
from swarmrt.core.messages import Cmd, Goal, Nbr, Sense
from swarmrt.core.missions import goal_of, slot_of
from swarmrt.core.programs import load_program
from swarmrt.core.schema import WorldConfig

NEIGHBOUR_TIMEOUT = 0.5  # s: a neighbour not heard from for this long is forgotten
BODY_MATCH = 0.5  # a sensed point within this many radii of a heard neighbour's surface is that neighbour


class Records:
    """Neighbour records made from broadcasts, for the brains of one process. In the
    in-process backend one broadcast reaches every receiver as the same message; made into
    a record once (per tick) it is shared, as a `Neighbour` is immutable. A broadcast is
    known by (sender, seq), which no other broadcast of the run repeats. A brain alone in
    its process (an agent process) has none: each broadcast it hears is a record for it alone."""

    def __init__(self) -> None:
        self.tick = -1
        self.by_key: dict[tuple[int, int], Neighbour] = {}

    def at(self, tick: int) -> dict[tuple[int, int], Neighbour]:
        """The records of `tick` (those of earlier ticks are let go)."""
        if tick != self.tick:
            self.tick, self.by_key = tick, {}
        return self.by_key


def unexplained_points(points, neighbours, tick: int, dt: float, radius: float) -> tuple[tuple[float, float], ...]:
    """The sensed points no heard neighbour's body explains: a return within BODY_MATCH of
    a neighbour's surface, where its broadcast (moved on by its velocity to `tick`: the
    floats of `centres_at`) puts it, is that neighbour; walls, obstacles and bodies whose
    broadcasts did not arrive are not. A neighbour is moved on only once a point needs
    it: most points are explained by one of the first, or there are none."""
    if not neighbours or not points:
        return tuple(points)
    reach2 = (radius + max(BODY_MATCH * radius, 0.02)) ** 2
    centres: list[tuple[float, float]] = []  # those of the neighbours moved on so far, in order
    rest = iter(neighbours)
    out = []
    for px, py in points:
        for cx, cy in centres:
            if (px - cx) * (px - cx) + (py - cy) * (py - cy) <= reach2:
                break
        else:
            for nb in rest:
                age = (tick - nb.tick) * dt
                cx, cy = nb.x + nb.vx * age, nb.y + nb.vy * age
                centres.append((cx, cy))
                if (px - cx) * (px - cx) + (py - cy) * (py - cy) <= reach2:
                    break
            else:
                out.append((px, py))
    return tuple(out)


def body_of(cfg: WorldConfig) -> Body:
    a = cfg.agents
    return Body(
        a.radius,
        a.model,
        a.max_speed,
        a.max_accel,
        a.wheelbase,
        a.max_steer,
        cfg.world.dt,
        cfg.world.seed,
        cfg.sensors.range,
        cfg.sensors.count,
        a.axle,
    )


class Onboard:
    """One agent's brain: hears broadcasts, decides commands, keeps radio counters."""

    def __init__(self, cfg: WorldConfig, agent_id: int, records: Records | None = None):
        self.id = agent_id
        self.records = records  # shared with the other brains of the process, if any
        self.role = cfg.role_of(agent_id)
        controller = cfg.controller_for(agent_id)
        self.ir_bodies = controller.ir_bodies
        self.body = body_of(cfg)
        override = cfg.override_for(agent_id)
        self.own_goal: tuple[float, float] | None = (
            (float(override.goal[0]), float(override.goal[1])) if override and override.goal else None
        )
        self.program = load_program(controller.program)
        self.params = self.program.params(controller.params)
        self.law = self.program.impl.control  # called straight, not through Program.control: every tick
        self.memory = self.program.initial_memory(self.params, self.body)
        self.period = broadcast_period(cfg.comms.rate, cfg.world.dt)
        # With the medium the world judges broadcasts: no radio on board.
        self.radio = (
            None
            if cfg.comms.transport == "medium"
            else Radio(cfg.comms, agent_id, cfg.world.seed, cfg.world.dt, cfg.agents.count, self.period)
        )
        self.ir_range = cfg.sensors.range if cfg.sensors.model == "ir_ring" else None
        self.ray_reach = None if self.ir_range is None else self.body.radius + self.ir_range  # a free ray's
        self.timeout_ticks = max(self.period, round(NEIGHBOUR_TIMEOUT / cfg.world.dt))
        self.received_at: dict[int, int] = {}  # the tick each neighbour's last broadcast arrived
        self.sweep_at = 0  # no neighbour is forgotten before this tick (the oldest arrival + the timeout, or less)
        self.goal: Goal | None = None  # the goal in force
        self.upcoming: list[Goal] = []  # goals received before the tick they apply from
        self.reported = -1  # goal_id whose arrival this agent reported
        self.notes: deque[str] = deque()  # events to emit, one per tick
        self.late_goals = 0  # goals that arrived after the tick they should have applied from
        self.last_tick = -1
        self.seq = 0
        self.nbr_sent = 0
        self.heard: dict[int, list[Nbr]] = defaultdict(list)  # by the sender's tick
        # By id: a record replaced keeps its place, one forgotten leaves the others', one new sorts them.
        self.neighbours: dict[int, Neighbour] = {}
        self.known: tuple[Neighbour, ...] = ()  # their records in that order (kept while none changes)
        # What the goal in force means for this agent, worked out when the goal changes:
        # (goal, its point, leader, mission kind, goal radius, slot).
        self.resolved: tuple = (None, goal_of(None, self.id, self.own_goal), None, "goal", 0.0, None)

    def set_goal(self, goal: Goal) -> None:
        """File a goal; it applies from the tick its goal_id names (see swarmrt.core.missions)."""
        newest = self.upcoming[-1] if self.upcoming else self.goal
        if newest is not None and goal.goal_id <= newest.goal_id:
            if goal.goal_id == newest.goal_id and newest is self.goal:
                self.goal = goal  # a repeat of the goal in force (e.g. answered to a late joiner)
            return
        if goal.goal_id <= self.last_tick and self.goal is not None:
            self.late_goals += 1
        self.upcoming.append(goal)
        if self.goal is None:
            self.activate(goal.goal_id)

    def activate(self, tick: int) -> None:
        """Put in force the newest goal that applies at `tick`."""
        while self.upcoming and (self.upcoming[0].goal_id <= tick or self.goal is None):
            self.goal = self.upcoming.pop(0)

    def broadcast(self, sense: Sense) -> Nbr | None:
        """This tick's radio broadcast, if the agent's schedule has one."""
        if not broadcasts_at(self.id, sense.tick, self.period):
            return None
        self.seq += 1
        self.nbr_sent += 1
        msg = Nbr(self.id, self.seq, sense.tick, sense.x, sense.y, sense.vx, sense.vy, sense.theta, self.role)
        if self.radio is not None:
            self.radio.sent(msg)
        return msg

    def expected_senders(self, sense: Sense) -> set[int]:
        """Senders in range whose previous-tick broadcast must be heard before deciding."""
        prev = sense.tick - 1
        return {s for s in sense.in_range if broadcasts_at(s, prev, self.period)}

    def heard_from(self, tick: int) -> set[int]:
        return {m.id for m in self.heard.get(tick, ())}

    def hear(self, msg: Nbr) -> None:
        if msg.id != self.id:
            self.heard[msg.tick].append(msg)

    def decide(self, sense: Sense) -> tuple[Cmd, str | None]:
        """The command for this tick from everything heard before it."""
        knowledge = self.know(sense)
        return self.act(knowledge, self.control(knowledge))

    def control(self, knowledge: Knowledge) -> Command:
        """The program's command for what the agent knows (its memory moves on)."""
        command, self.memory = self.law(self.params, self.body, knowledge, self.memory)
        return command

    def know(self, sense: Sense) -> Knowledge:
        """Everything the agent knows at this tick: the sense, the broadcasts due, the goal in force."""
        tick = sense.tick
        neighbours, received_at = self.neighbours, self.received_at
        due = sense.nbr if self.radio is None else self.due(sense)
        changed = came = False
        if due:
            records = self.records.at(tick) if self.records is not None else None
            for msg in due:
                sender = msg.id
                known = neighbours.get(sender)
                if known is None:
                    came = True
                elif known.tick >= msg.tick:
                    continue  # jitter reordered it behind a newer broadcast from the same sender
                record = records.get((sender, msg.seq)) if records is not None else None
                if record is None:
                    record = Neighbour(sender, msg.tick, msg.x, msg.y, msg.vx, msg.vy, msg.heading, msg.role)
                    if records is not None:
                        records[sender, msg.seq] = record
                neighbours[sender] = record
                received_at[sender] = tick
                changed = True
        # Forget a neighbour not heard from for a while, counted from when its last
        # broadcast arrived (not when it was sent: with latency everything is old). None is
        # that old before `sweep_at` (the oldest arrival's tick + the timeout, or less).
        timeout = self.timeout_ticks
        if tick + timeout < self.sweep_at:  # a tick before the last (never in a run): its arrivals keep the bound
            self.sweep_at = tick + timeout
        if tick >= self.sweep_at:
            stale = tick - timeout
            for i in [i for i, at in received_at.items() if at <= stale]:
                del neighbours[i], received_at[i]  # the others keep their order
                changed = True
            self.sweep_at = min(received_at.values(), default=tick) + timeout
        if changed:
            if came:
                self.neighbours = neighbours = dict(sorted(neighbours.items()))
            self.known = tuple(neighbours.values())
        self.last_tick = tick
        if self.upcoming:
            self.activate(tick)
        if self.resolved[0] is not self.goal:
            self.resolve()
        _, goal, leader, mission, goal_radius, slot = self.resolved
        known_now = self.known
        points, rays = self.readings(sense)
        if known_now and points:
            points = self.unexplained(points, known_now, tick)
        return Knowledge(  # positionally, in the order of its fields: this runs for every agent every tick
            self.id,
            self.role,
            tick,
            sense.t,
            sense.x,
            sense.y,
            sense.theta,
            sense.vx,
            sense.vy,
            points,
            goal,
            leader,
            known_now,
            mission,
            goal_radius,
            slot,
            tuple(sense.ranges),
            tuple(sense.bearings),
            rays,
        )

    def resolve(self) -> None:
        """Work out what the goal in force means for this agent (it changes rarely)."""
        g = self.goal
        self.resolved = (
            g,
            goal_of(g, self.id, self.own_goal),
            g.leader if g else None,
            g.kind if g else "goal",
            g.goal_radius if g else 0.0,
            slot_of(g, self.id),
        )

    def act(self, knowledge: Knowledge, command: Command) -> tuple[Cmd, str | None]:
        """The command message for a command (the program's, or a learner's), and the event
        this tick reports, if any."""
        # Progress report: the leader advances waypoints from these, never from truth.
        mission_goal, goal = self.goal, knowledge.goal
        if (
            goal is not None
            and mission_goal is not None
            and mission_goal.goal_id != self.reported
            and math.hypot(goal[0] - knowledge.x, goal[1] - knowledge.y) <= mission_goal.goal_radius
        ):
            self.reported = mission_goal.goal_id
            self.notes.appendleft("goal_reached")
        if command.note:
            self.notes.append(command.note)
        note = self.notes.popleft() if self.notes else None
        u = command.u
        return Cmd(knowledge.tick, self.id, [float(u[0]), float(u[1])]), note

    def due(self, sense: Sense) -> list[Nbr]:
        """The broadcasts that reach the controller at this tick, sorted by (id, seq)."""
        if self.radio is None:
            return sense.nbr
        heard = [m for tick in sorted(t for t in self.heard if t < sense.tick) for m in self.heard.pop(tick)]
        return self.radio.step(sense.tick, sense.x, sense.y, sense.in_range, heard)

    def unexplained(self, points, neighbours, tick: int) -> tuple[tuple[float, float], ...]:
        """The sensed points that no heard neighbour's body explains (with ir_bodies = "neighbour").

        A return within BODY_MATCH of a neighbour's surface, where its broadcast (moved on
        by its velocity) puts it, is that neighbour: the inter-agent law repels from it.
        Everything else (walls, obstacles, bodies whose broadcasts did not arrive) is left
        to the obstacle law, so avoidance still works from IR alone with the radio off.
        """
        if self.ir_bodies == "obstacle":
            return points
        return unexplained_points(points, neighbours, tick, self.body.dt, self.body.radius)

    def readings(self, sense: Sense) -> tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float, bool], ...]]:
        """The IR returns as world-frame points, placed with the agent's own odometry, and
        for the IR ring its rays in the world frame: (angle, reach from the centre,
        returned), a ray that returned nothing reaching the sensor's range. A returned
        ray's angle and reach are its point's bearing and distance."""
        radius, x, y, theta = self.body.radius, sense.x, sense.y, sense.theta
        cos, sin, inf = math.cos, math.sin, math.inf
        ranges, bearings = sense.ranges, sense.bearings
        free = self.ray_reach
        if free is None:
            hits = [(theta + b, r + radius) for r, b in zip(ranges, bearings) if r != inf]
            return tuple([(x + d * cos(a), y + d * sin(a)) for a, d in hits]), ()
        if ranges.count(inf) == len(ranges):  # no return (most ticks of most agents): every ray free
            return (), tuple([(theta + b, free, False) for b in bearings])
        rays, points = [], []  # one pass: both from each ray
        for r, b in zip(ranges, bearings):
            a = theta + b
            if r == inf:
                rays.append((a, free, False))
            else:
                d = r + radius
                rays.append((a, d, True))
                points.append((x + d * cos(a), y + d * sin(a)))
        return tuple(points), tuple(rays)

    def counters(self) -> dict:
        """What it sent, and with the direct transport what its radio did (the medium's radios are the world's)."""
        radio = radio_stats([self.radio]) if self.radio is not None else {}
        return {"nbr_sent": self.nbr_sent, **radio}


def same_laws(brains: Iterable[Onboard]) -> list[list[Onboard]]:
    """The brains grouped by what decides their commands: the same program with equal
    params (agents may have gains of their own) and body, in the order first met."""
    groups: list[list[Onboard]] = []
    for brain in brains:
        for group in groups:
            head = group[0]
            if brain.program is head.program and brain.params == head.params and brain.body == head.body:
                group.append(brain)
                break
        else:
            groups.append([brain])
    return groups


def control_together(brains: Sequence[Onboard], knowledges: Sequence[Knowledge]) -> list[Command]:
    """`Onboard.control` of brains that share a law (`same_laws`), each for its knowledge, in
    one call of the program's `control_batch`: the same commands and memories as one by one."""
    head = brains[0]
    decided = head.program.control_batch(head.params, head.body, knowledges, [b.memory for b in brains])
    commands = []
    for brain, (command, memory) in zip(brains, decided):
        brain.memory = memory
        commands.append(command)
    return commands


def decide_by_law(
    laws: list[list[Onboard]], knowledges: Sequence[Knowledge], given: Mapping[int, Command] | None = None
) -> dict[int, Command]:
    """Every agent's command for its knowledge, by id: `given`'s where it has one (a
    learner's), else its program's, the agents of one law (`same_laws`) decided together."""
    commands = dict(given) if given else {}
    known = {k.id: k for k in knowledges}
    for law in laws:
        brains = [b for b in law if b.id in known and b.id not in commands]
        if brains:
            commands.update(zip([b.id for b in brains], control_together(brains, [known[b.id] for b in brains])))
    return commands
