"""Run metrics from the message stream (truth, goal, event, stats), live or from a log.

The supervisor feeds it the bus while a run goes; `swarmrt analyze` feeds it a log.
Both then build the same run summary (docs/architecture.md, "Run summary").
"""

from __future__ import annotations

import math
from typing import TypedDict, cast

import numpy as np

from swarmrt.core.channel import DROP_CAUSES
from swarmrt.core.geometry import Obstacles
from swarmrt.core.messages import Event, Goal, Stats, Truth, WorldInfo
from swarmrt.core.missions import figure_worst, final_goal_of, kind_of, no_figures
from swarmrt.core.summary import AgentRow, Behaviour, Collisions, Dropped, Messages, RunFigures

BEHAVIOUR_SAMPLE_S = 0.5  # s of sim time between samples of the swarm-behaviour figures
SETTLED_FRACTION = 0.2  # the "settled" figures cover the last fifth of the run
BOUND_MARGIN = 1e-6  # m: a lower bound's slack, far above a distance's rounding error
OBSTACLE_REACH = 1.0  # m beyond the running minima up to which obstacle distances are looked for
CLOSURE_AGENTS = 32  # agents up to which `largest_linked` squares the links matrix (faster there)


def largest_group(pos: np.ndarray, reach: float) -> int:
    """Agents in the largest group connected by links no longer than `reach`."""
    return largest_linked(square_distances_all(pos) <= reach * reach)


def square_distances_all(pos: np.ndarray) -> np.ndarray:
    """Squared distances (N, N) between every two agents."""
    diff = pos[:, None, :] - pos[None, :, :]
    return np.einsum("ijk,ijk->ij", diff, diff)


def largest_linked(near: np.ndarray) -> int:
    """Agents in the largest group connected by the links `near` (N, N)."""
    n = len(near)
    if n <= CLOSURE_AGENTS:
        return largest_closed(near)
    seen = np.zeros(n, dtype=bool)
    best = 0
    for start in range(n):
        if seen[start]:
            continue
        group = np.zeros(n, dtype=bool)
        group[start] = True
        frontier = group.copy()
        while frontier.any():
            frontier = near[frontier].any(axis=0) & ~group
            group |= frontier
        seen |= group
        best = max(best, int(group.sum()))
    return best


def largest_closed(near: np.ndarray) -> int:
    """`largest_linked` from the links' transitive closure, by squaring: a few boolean matrix
    products (cubic in N) instead of a search of the links per group and step."""
    reach = near | np.eye(len(near), dtype=bool)
    while True:
        wider = reach @ reach
        if (wider == reach).all():
            return int(reach.sum(axis=1).max()) if len(reach) else 0
        reach = wider


def running_sums(start: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(T + 1, ...): `start`, then the rows of `rows` added to it one after the other, the
    floats of adding them tick after tick."""
    return np.add.accumulate(np.concatenate((start[None], rows)), axis=0)


class _RunningMinimum:
    """A running minimum over the agents' distances, evaluating only the agents that could
    lower it, and those in batches: one numpy call over many ticks' due agents costs little
    more than one tick's, and a point's distance does not depend on its batch.

    Each agent keeps a lower bound on its distance: `base` (its value at its last evaluated
    tick) less `slack` (how much it can have shrunk since, see the subclasses). An agent
    whose bound lies above the running minimum cannot lower it this tick. Bounds and minima
    of the pending evaluations are not known yet: the last known ones are, and they are
    conservative (a bound is lower, a minimum higher), so no agent is wrongly skipped and
    the minima come out as if every agent were evaluated every tick. Ticks come in runs
    (`add`): the bounds of a run's ticks are the ones known at its start.
    """

    BATCH = 512  # the pending cost (points, or pairs / 8) that evaluates them

    def __init__(self, n: int):
        self.base = np.full(n, -np.inf)
        self.slack = np.zeros(n)
        self._agents: list[np.ndarray] = []  # pending: the due agents, tick after tick
        self._slack: list[np.ndarray] = []  # their slack then
        self._cost = 0

    def _grown(self, growth: np.ndarray | None) -> np.ndarray:
        """The slack (T, N) at each of T ticks that grew it by `growth` (T, N; None: one
        tick, no growth), added tick after tick as one tick at a time would."""
        if growth is None:
            return self.slack[None]
        slack = running_sums(self.slack, growth)[1:]
        self.slack = slack[-1].copy()
        return slack

    def _due(self, floor: np.ndarray | float, slack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tick, agent) of each agent whose bound does not lie above `floor`, kept as pending."""
        ticks, agents = (~(self.base - slack - BOUND_MARGIN > floor)).nonzero()
        if len(agents):
            self._agents.append(agents)
            self._slack.append(slack[ticks, agents])
        return ticks, agents

    def _pending(self, cost: int) -> None:
        self._cost += cost
        if self._cost >= self.BATCH:
            self.flush()

    def flush(self) -> None:
        """Evaluate the pending agents: the minimum lowered, their bounds renewed."""
        if not self._agents:
            return
        agents = np.concatenate(self._agents)
        values = self._evaluate(agents)
        last = len(agents) - 1 - np.unique(agents[::-1], return_index=True)[1]  # each agent's latest
        latest = agents[last]
        self.base[latest] = values[last]
        self.slack[latest] -= np.concatenate(self._slack)[last]  # the slack gathered since then
        self._agents, self._slack, self._cost = [], [], 0

    def _evaluate(self, agents: np.ndarray) -> np.ndarray:
        """Each pending agent's distance (in the order kept), its minimum folded in."""
        raise NotImplementedError


class ObstacleMinimum(_RunningMinimum):
    """Each agent's running minimum distance to the obstacles.

    The signed distance to the obstacles is 1-Lipschitz: it changes by at most how far the
    agent moved, so the slack is the agent's path. Distances are looked for only up to
    OBSTACLE_REACH beyond the largest minimum among the evaluated agents (a search of the
    obstacles near the points, several times cheaper than an unbounded one): a distance
    beyond cannot lower a minimum, and the reach is a lower bound on it.
    """

    BATCH = 128  # pending agents stay due until evaluated: past ~128 points more are evaluated than saved

    def __init__(self, obstacles: Obstacles, n: int):
        super().__init__(n)
        self.obstacles = obstacles
        self._minimum = np.full(n, np.inf)
        self._points: list[np.ndarray] = []

    @property
    def distance(self) -> np.ndarray:
        """The running minimum distance of each agent."""
        self.flush()
        return self._minimum

    def add(self, pos: np.ndarray, step: np.ndarray | None) -> None:
        """Ticks in a row: the positions (T, N, 2) and how far each agent moved to them (T, N;
        None for a first tick)."""
        ticks, agents = self._due(self._minimum, self._grown(step))
        if len(agents):
            self._points.append(pos[ticks, agents])
            self._pending(len(agents))

    def _evaluate(self, agents: np.ndarray) -> np.ndarray:
        reach = float(self._minimum[agents].max()) + OBSTACLE_REACH  # inf (unbounded) until all are known
        distance, _ = self.obstacles.surface_distance(np.concatenate(self._points), reach)  # inf beyond reach
        self._points = []
        np.minimum.at(self._minimum, agents, distance)
        return np.minimum(distance, reach)


def square_distances(rows: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Squared distances (len(rows), N) from the agents `rows` to every agent (inf to itself),
    `pos` (len(rows), N, 2) the positions of each row's tick."""
    each = np.arange(len(rows))
    diff = pos[each, rows][:, None, :] - pos
    d2 = np.einsum("ijk,ijk->ij", diff, diff)
    d2[each, rows] = np.inf
    return d2


class SeparationMinimum(_RunningMinimum):
    """The running minimum distance between two agents, computing only the rows of agents that
    could be in a pair closer than it.

    A pair's distance shrinks by at most the sum of both agents' moves, so an agent's nearest
    neighbour at its last evaluation, less its own path since and the largest step any agent
    took at each tick since (the slack), bounds its distance to every other agent from below.
    A pair below the running minimum has both agents' bounds below it, so the rows of the
    agents whose bound is not above it hold that pair: the minimum is the all-pairs one, bit
    for bit.
    """

    def __init__(self, n: int):
        super().__init__(n)
        self._minimum = math.inf
        self._rows: list[np.ndarray] = []  # pending: the positions (N, 2) of each due agent's tick
        self._ticks: list[np.ndarray] = []  # and that tick's number among all added
        self._added = 0

    @property
    def minimum(self) -> float:
        self.flush()
        return self._minimum

    def add(self, pos: np.ndarray, step: np.ndarray | None) -> None:
        """Ticks in a row: the positions (T, N, 2) and how far each agent moved to them (T, N;
        None for a first tick)."""
        n = pos.shape[1]
        if n < 2:
            return
        ticks, agents = self._due(
            self._minimum, self._grown(None if step is None else step + step.max(1, keepdims=True))
        )
        if len(agents):
            self._rows.append(pos[ticks])
            self._ticks.append(ticks + self._added)
            self._pending(len(agents) * n // 8)
        self._added += len(pos)

    def _evaluate(self, agents: np.ndarray) -> np.ndarray:
        d2 = square_distances(agents, np.concatenate(self._rows)).min(axis=1)
        ticks = np.concatenate(self._ticks)
        self._rows, self._ticks = [], []
        each_tick = np.minimum.reduceat(d2, np.flatnonzero(np.diff(ticks, prepend=-1)))
        known = each_tick[~np.isnan(each_tick)]  # a tick with a nan distance (a corrupt log) lowers nothing
        if len(known):
            self._minimum = min(self._minimum, float(np.sqrt(known.min())))
        return np.sqrt(d2)


class BehaviourFigures(TypedDict):
    """One instant's swarm-behaviour figures, unrounded; nan where a figure does not apply.
    The mission kinds add theirs (swarmrt.core.missions: these are the built-in kinds')."""

    diameter: float
    polarisation: float
    largest_group: int
    formation_error: float
    formation_rms: float
    leader_distance_min: float
    leader_distance_max: float


GENERAL_WORST = {"diameter": "max", "polarisation": "min", "largest_group": "min"}


def behaviour_figures(pos: np.ndarray, vel: np.ndarray, goal: Goal | None, reach: float) -> BehaviourFigures:
    """The swarm-behaviour metrics of one instant (the seed's survey).

    diameter: largest distance between two agents (aggregation: lim |x_i - x_j| <= eps);
    polarisation: |mean of the agents' unit velocities| (1 = all heading the same way;
    a standing agent counts as 0); largest_group: agents in the largest group linked by
    radio range; then every registered mission kind's figures, nan unless the goal's kind
    measures them (formation_error and formation_rms for `formation`, the followers'
    leader_distance_min/max for `formation` and `follow_leader`).
    """
    n = len(pos)
    d2 = square_distances_all(pos)
    dist = np.sqrt(d2)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    unit = np.where(speed[:, None] > 1e-9, vel / np.maximum(speed, 1e-9)[:, None], 0.0)
    out = {
        "diameter": float(dist.max()) if n > 1 else 0.0,
        "polarisation": float(np.hypot(*unit.mean(axis=0))) if n else 0.0,
        "largest_group": largest_linked(d2 <= reach * reach) if math.isfinite(reach) else n,
        **no_figures(),
    }
    if goal is not None:
        out.update(kind_of(goal).measure(goal, pos, dist))
    return cast(BehaviourFigures, out)


def obstacles_of(info: WorldInfo) -> Obstacles:
    return Obstacles.build(
        tuple(info.bounds), [tuple(c) for c in info.circles], [np.asarray(p, dtype=float) for p in info.polygons]
    )


def round_figure(value: float, digits: int = 4) -> float | None:
    """Summary figures are rounded for reading; non-finite ones become null."""
    return round(float(value), digits) if math.isfinite(value) else None


def usable(truth: Truth, n: int) -> bool:
    """Whether a truth is of `n` agents with a finite x, y, vx and vy each."""
    if not len(truth.x) == len(truth.y) == len(truth.vx) == len(truth.vy) == n:
        return False
    if math.isfinite(sum(truth.x) + sum(truth.y) + sum(truth.vx) + sum(truth.vy)):
        return True  # a sum stays inf or nan once it meets one: the values are all finite
    return bool(np.isfinite(np.array((truth.x, truth.y, truth.vx, truth.vy), dtype=float)).all())


class RunAnalysis:
    """Accumulates per-agent and swarm metrics tick by tick.

    Truths are measured in runs of ticks (a few numpy calls for many ticks: tiny swarms'
    ticks would cost numpy's per-call overhead many times over), and whenever a figure is
    read or the goal changes; every figure comes out as if measured tick by tick."""

    TRUTH_BATCH = 1024  # agent-ticks of truths measured at once

    def __init__(self, info: WorldInfo):
        self.info = info
        self.n = info.agents
        self.obstacles = obstacles_of(info)
        self.own_goals = {int(k): (v[0], v[1]) for k, v in info.goals.items()}
        self.goal: Goal | None = None
        self.goals = np.full((self.n, 2), np.nan)
        self.last_tick = -1
        self.last_t = 0.0
        self.prev_pos: np.ndarray | None = None
        self.path = np.zeros(self.n)
        self.path_to_goal = np.zeros(self.n)
        self._time_to_goal = np.full(self.n, np.nan)
        self.obstacle_minimum = ObstacleMinimum(self.obstacles, self.n)
        self.separation_minimum = SeparationMinimum(self.n)
        self.final = np.zeros((self.n, 2))
        self.pairs_in_contact: set[tuple[int, int]] = set()
        self.obstacle_contact: set[int] = set()
        self.collisions = Collisions(agent_agent=0, agent_obstacle=0)
        self.event_counts: dict[str, int] = {}
        self.stats: dict[tuple[str, int], dict] = {}
        self.samples: list[tuple[float, BehaviourFigures]] = []  # (t, behaviour_figures) every BEHAVIOUR_SAMPLE_S
        self.sample_every = max(1, round(BEHAVIOUR_SAMPLE_S / info.dt))
        self._final_vel = np.zeros((2, self.n))  # (2, N): transposed only when read
        self.unusable_truths = 0  # truths of the wrong size or with non-finite states: dropped, counted
        self._truths: list[Truth] = []  # usable, not measured yet
        self.batch_ticks = max(1, self.TRUTH_BATCH // max(1, self.n))  # ticks of truths measured at once
        self.set_goal(None)

    def set_goal(self, goal: Goal | None) -> None:
        self._measure()  # the truths so far, under the goal they came with
        if goal is not None and self.goal is not None and goal.goal_id < self.goal.goal_id:
            return
        self.goal = goal
        for i in range(self.n):
            g = final_goal_of(goal, i, self.own_goals.get(i))
            self.goals[i] = g if g is not None else (np.nan, np.nan)

    def add_truth(self, truth: Truth) -> None:
        if truth.tick <= self.last_tick:
            return
        if not usable(truth, self.n):
            self.unusable_truths += 1  # a rogue world's or a corrupt log's: nothing to measure in it
            return
        self.last_tick, self.last_t = truth.tick, truth.t
        self._truths.append(truth)
        if len(self._truths) >= self.batch_ticks:
            self._measure()
        if truth.contact_agent or self.pairs_in_contact:  # else no contact now or before
            pairs = {(a, b) for a, b in truth.contact_agent}
            self.collisions["agent_agent"] += len(pairs - self.pairs_in_contact)
            self.pairs_in_contact = pairs
        if truth.contact_obstacle or self.obstacle_contact:
            touching = set(truth.contact_obstacle)
            self.collisions["agent_obstacle"] += len(touching - self.obstacle_contact)
            self.obstacle_contact = touching

    def _measure(self) -> None:
        """Measure the truths added since the last time, all their ticks at once."""
        truths = self._truths
        if not truths:
            return
        self._truths = []
        state = np.array([(t.x, t.y, t.vx, t.vy) for t in truths], dtype=float)  # (T, 4, N)
        pos = np.ascontiguousarray(state[:, :2].transpose(0, 2, 1))  # (T, N, 2)
        first = self.prev_pos is None  # the first truth has no step
        before = np.concatenate((pos[:1] if self.prev_pos is None else self.prev_pos[None], pos[:-1]))
        move = pos - before
        step = np.hypot(move[..., 0], move[..., 1])  # (T, N); the first truth's all 0 (not added)
        waiting = np.isnan(self._time_to_goal)  # not arrived before these truths
        near = np.hypot(pos[..., 0] - self.goals[:, 0], pos[..., 1] - self.goals[:, 1]) <= self.info.goal_radius
        arrives = (near & waiting).any(axis=0)
        at = np.where(arrives, (near & waiting).argmax(axis=0), len(truths))  # the tick each arrives at
        self._time_to_goal[arrives] = np.array([t.t for t in truths])[at[arrives]]
        waits = waiting & (np.arange(len(truths))[:, None] <= at)  # (T, N): not arrived before each tick
        self.path = self._walked(self.path, step[first:])
        self.path_to_goal = self._walked(self.path_to_goal, np.where(waits, step, 0.0)[first:])
        for k, truth in enumerate(truths):
            if truth.tick % self.sample_every == 0:
                vel = np.ascontiguousarray(state[k, 2:].T)
                self.samples.append((truth.t, behaviour_figures(pos[k], vel, self.goal, self.info.comms_range)))
        if first:
            self.obstacle_minimum.add(pos[:1], None)
            self.separation_minimum.add(pos[:1], None)
        if len(truths) > first:
            self.obstacle_minimum.add(pos[first:], step[first:])
            self.separation_minimum.add(pos[first:], step[first:])
        self.prev_pos = self.final = pos[-1]
        self._final_vel = state[-1, 2:]

    @staticmethod
    def _walked(total: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """`total` with the rows of `steps` added one after the other."""
        return running_sums(total, steps)[-1]

    def add_event(self, event: Event) -> None:
        self.event_counts[event.kind] = self.event_counts.get(event.kind, 0) + 1

    def add_stats(self, stats: Stats) -> None:
        self.stats[(stats.role, stats.id)] = stats.counters

    @property
    def final_vel(self) -> np.ndarray:
        """The velocities (N, 2) of the last truth (kept as (2, N): most ticks never read it)."""
        self._measure()
        return np.ascontiguousarray(self._final_vel.T)

    @property
    def time_to_goal(self) -> np.ndarray:
        """Each agent's sim time at its goal (nan: not there yet)."""
        self._measure()
        return self._time_to_goal

    @property
    def min_obstacle_distance(self) -> np.ndarray:
        self._measure()
        return self.obstacle_minimum.distance

    @property
    def min_clearance(self) -> np.ndarray:
        """The running minimum of distance - radius: that of the distance, less the radius
        (rounding is monotone, so the two are the same floats)."""
        return self.min_obstacle_distance - self.info.agent_radius

    @property
    def min_separation(self) -> float:
        self._measure()
        return self.separation_minimum.minimum

    @property
    def reached(self) -> int:
        return int(np.count_nonzero(~np.isnan(self.time_to_goal)))

    def counter_total(self, name: str, role: str | None = None) -> int:
        return int(sum(c.get(name, 0) for (r, _), c in self.stats.items() if role is None or r == role))

    def message_figures(self) -> Messages:
        """Radio figures. `dropped.range` counts, per broadcast, the other agents out of range;
        `delivered_ratio` is delivered over judged in-range messages (delivered + dropped
        for loss, bandwidth or capacity); `mean_delay` is in seconds from broadcast to use."""
        # An agent's radio counts in its stats; the medium's radios count in the world's.
        total = lambda name: self.counter_total(name, "agent") + self.counter_total(name, "world")  # noqa: E731
        delivered = total("nbr_delivered")
        dropped = cast(Dropped, {cause: total(f"dropped_{cause}") for cause in DROP_CAUSES})
        judged = delivered + dropped["loss"] + dropped["bandwidth"] + dropped["capacity"]
        return {
            "nbr_sent": total("nbr_sent"),
            "nbr_delivered": delivered,
            "dropped": dropped,
            "delivered_ratio": round_figure(delivered / judged) if judged else None,
            "mean_delay": round_figure(total("nbr_delay_ticks") * self.info.dt / delivered) if delivered else None,
            "in_flight": total("nbr_in_flight"),
        }

    def behaviour(self) -> Behaviour:
        """Swarm-behaviour figures: at the last tick, and settled over the run's last fifth
        (the worst value there: largest diameter and errors, smallest polarisation and group)."""
        self._measure()
        final = (
            behaviour_figures(self.final, self.final_vel, self.goal, self.info.comms_range)
            if self.last_tick >= 0
            else None
        )
        out: dict = {k: (round_figure(v) if isinstance(v, float) else v) for k, v in (final or {}).items()}
        since = (1.0 - SETTLED_FRACTION) * self.last_t
        tail = cast(
            list[dict], [f for t, f in self.samples if t >= since] + ([final] if final is not None else [])
        )  # read by key name below
        worst = {key: max if way == "max" else min for key, way in {**GENERAL_WORST, **figure_worst()}.items()}
        settled: dict = {"since": round_figure(since)}
        for key, pick in worst.items():
            values = [f[key] for f in tail if not (isinstance(f[key], float) and math.isnan(f[key]))]
            settled[key] = (
                (round_figure(pick(values)) if isinstance(values[0], float) else pick(values)) if values else None
            )
        out["settled"] = settled
        return cast(Behaviour, out)

    def summary(self) -> RunFigures:
        """The run summary's figures that the stream determines."""
        self._measure()
        roles, clearance = self.info.roles, self.min_clearance
        per_agent: list[AgentRow] = []
        for i in range(self.n):
            reached = not math.isnan(self.time_to_goal[i])
            per_agent.append(
                {
                    "id": i,
                    "role": roles[i],
                    "reached": reached,
                    "time_to_goal": round_figure(self.time_to_goal[i]) if reached else None,
                    "path_length": round_figure(self.path[i]),
                    "path_length_to_goal": round_figure(self.path_to_goal[i]) if reached else None,
                    "min_clearance": round_figure(clearance[i]),
                    "min_obstacle_distance": round_figure(self.min_obstacle_distance[i]),
                    "final": [round_figure(v) for v in self.final[i]],
                }
            )
        ticks = max(self.last_tick, 0)
        return {
            "world": self.info.name,
            "agents": self.n,
            "ticks": ticks,
            "sim_time": round_figure(self.last_t),
            "reached": self.reached,
            "success_rate": round_figure(self.reached / self.n),
            "collisions": self.collisions.copy(),
            "min_separation": round_figure(self.min_separation),
            "min_clearance": round_figure(float(clearance.min())),
            "messages": self.message_figures(),
            "late_ticks": self.counter_total("late_ticks", "world"),
            "agents_lost": self.event_counts.get("agent_lost", 0),
            "agents_respawned": self.event_counts.get("agent_respawned", 0),
            "rejected_messages": self.counter_total("rejected") + self.unusable_truths,
            "behaviour": self.behaviour(),
            "per_agent": per_agent,
        }
