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


class _RunningMinimum:
    """A running minimum over the agents' distances, evaluating only the agents that could
    lower it, and those in batches: one numpy call over many ticks' due agents costs little
    more than one tick's, and a point's distance does not depend on its batch.

    Each agent keeps a lower bound on its distance: `base` (its value at its last evaluated
    tick) less `slack` (how much it can have shrunk since, see the subclasses). An agent
    whose bound lies above the running minimum cannot lower it this tick. Bounds and minima
    of the pending evaluations are not known yet: the last known ones are, and they are
    conservative (a bound is lower, a minimum higher), so no agent is wrongly skipped and
    the minima come out as if every agent were evaluated every tick.
    """

    BATCH = 512  # the pending cost (points, or pairs / 8) that evaluates them

    def __init__(self, n: int):
        self.base = np.full(n, -np.inf)
        self.slack = np.zeros(n)
        self._agents: list[np.ndarray] = []  # pending: the due agents of each tick
        self._slack: list[np.ndarray] = []  # their slack then
        self._cost = 0

    def _due(self, floor: np.ndarray | float) -> np.ndarray:
        """The agents whose bound does not lie above `floor`, kept as pending."""
        due = (~(self.base - self.slack - BOUND_MARGIN > floor)).nonzero()[0]
        if len(due):
            self._agents.append(due)
            self._slack.append(self.slack[due])
        return due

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
    agent moved, so the slack is the agent's path.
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
        if step is not None:
            self.slack += step
        due = self._due(self._minimum)
        if len(due):
            self._points.append(pos[due])
            self._pending(len(due))

    def _evaluate(self, agents: np.ndarray) -> np.ndarray:
        distance, _ = self.obstacles.surface_distance(np.concatenate(self._points))
        self._points = []
        np.minimum.at(self._minimum, agents, distance)
        return distance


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
        self._ticks: list[np.ndarray] = []  # pending: the positions (N, 2) of each tick

    @property
    def minimum(self) -> float:
        self.flush()
        return self._minimum

    def add(self, pos: np.ndarray, step: np.ndarray | None) -> None:
        n = len(pos)
        if n < 2:
            return
        if step is not None:
            self.slack += step + step.max()
        due = self._due(self._minimum)
        if len(due):
            self._ticks.append(pos)
            self._pending(len(due) * n // 8)

    def _evaluate(self, agents: np.ndarray) -> np.ndarray:
        counts = np.array([len(due) for due in self._agents])
        d2 = square_distances(agents, np.repeat(np.stack(self._ticks), counts, axis=0)).min(axis=1)
        self._ticks = []
        each_tick = np.minimum.reduceat(d2, np.cumsum(counts) - counts)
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


def usable_state(truth: Truth, n: int) -> np.ndarray | None:
    """A truth's x, y, vx, vy (4, N) in one conversion; None if it is not of `n` agents or
    not finite."""
    if not len(truth.x) == len(truth.y) == len(truth.vx) == len(truth.vy) == n:
        return None
    state = np.array((truth.x, truth.y, truth.vx, truth.vy))
    return state if np.isfinite(state).all() else None


class RunAnalysis:
    """Accumulates per-agent and swarm metrics tick by tick."""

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
        self.time_to_goal = np.full(self.n, np.nan)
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
        self.set_goal(None)

    def set_goal(self, goal: Goal | None) -> None:
        if goal is not None and self.goal is not None and goal.goal_id < self.goal.goal_id:
            return
        self.goal = goal
        for i in range(self.n):
            g = final_goal_of(goal, i, self.own_goals.get(i))
            self.goals[i] = g if g is not None else (np.nan, np.nan)

    def add_truth(self, truth: Truth) -> None:
        if truth.tick <= self.last_tick:
            return
        state = usable_state(truth, self.n)
        if state is None:
            self.unusable_truths += 1  # a rogue world's or a corrupt log's: nothing to measure in it
            return
        pos = np.ascontiguousarray(state[:2].T)
        waiting = np.isnan(self.time_to_goal)
        step = None
        if self.prev_pos is not None:
            step = np.hypot(*(pos - self.prev_pos).T)
            self.path += step
            self.path_to_goal += np.where(waiting, step, 0.0)
        self.prev_pos = pos
        self.final = pos
        self._final_vel = state[2:]
        if truth.tick % self.sample_every == 0:
            self.samples.append((truth.t, behaviour_figures(pos, self.final_vel, self.goal, self.info.comms_range)))
        self.last_tick, self.last_t = truth.tick, truth.t
        to_goal = np.hypot(*(pos - self.goals).T)
        arrived = waiting & (to_goal <= self.info.goal_radius)
        self.time_to_goal[arrived] = truth.t
        self.obstacle_minimum.add(pos, step)
        self.separation_minimum.add(pos, step)
        pairs = {(a, b) for a, b in truth.contact_agent}
        self.collisions["agent_agent"] += len(pairs - self.pairs_in_contact)
        self.pairs_in_contact = pairs
        touching = set(truth.contact_obstacle)
        self.collisions["agent_obstacle"] += len(touching - self.obstacle_contact)
        self.obstacle_contact = touching

    def add_event(self, event: Event) -> None:
        self.event_counts[event.kind] = self.event_counts.get(event.kind, 0) + 1

    def add_stats(self, stats: Stats) -> None:
        self.stats[(stats.role, stats.id)] = stats.counters

    @property
    def final_vel(self) -> np.ndarray:
        """The velocities (N, 2) of the last truth (kept as (2, N): most ticks never read it)."""
        return np.ascontiguousarray(self._final_vel.T)

    @property
    def min_obstacle_distance(self) -> np.ndarray:
        return self.obstacle_minimum.distance

    @property
    def min_clearance(self) -> np.ndarray:
        """The running minimum of distance - radius: that of the distance, less the radius
        (rounding is monotone, so the two are the same floats)."""
        return self.obstacle_minimum.distance - self.info.agent_radius

    @property
    def min_separation(self) -> float:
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
