"""The Artificial Potential Field law (Khatib-style), as a pure function.

Forces on agent i at p with velocity v (docs/apf.md):
  goal        k_goal (g - p) / |g - p|                 U = k r; quadratic within goal_switch
  obstacles   k_obs (p - o) / |p - o|^3  per sensed o  U = k / r, within obs_influence
  agents      2 k_agent (p - p_j) / |p - p_j|^4        neighbours whose role repels
  damping     -k_damp v
  leader      k_leader (R - R_d) (p_L - p) / R         follower spring, R = |p_L - p|
  formation   k_formation (s - p)                      s = p_L + slot offset
  cohesion    k_cohesion (mean p_j - p)                neighbours heard on the radio
  alignment   k_align (mean v_j - v)                   velocity matching
  wander      N(0, k_wander^2) per axis, every tick     Vicsek's noise (seeded)
The double integrator applies F as acceleration (x'' = F); the seed's car steers toward
F: alpha = atan2(F_y, F_x), phi = k_steer wrap(alpha - theta), clipped to max_steer.

Everything the law uses comes from `Knowledge` (odometry, sensed points, goal, heard
neighbours); the only state is the returned `Memory`, which holds the stall detector
and the escape in progress. Randomness (the perturb escape) is drawn from
`default_rng([seed, ESCAPE_STREAM, id, stall number])`, a generator made for that one
stall, so a run is reproducible and nothing depends on call order.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from agents import apf_batch, drive, gap, safety
from agents.interface import (
    ESCAPE_STREAM,
    Body,
    Command,
    Knowledge,
    Neighbour,
    fraction,
    non_negative,
    param,
    per_law,
    positive,
    slot_init,
)

WANDER = 1  # sub-stream of ESCAPE_STREAM for the wander noise: default_rng([seed, ESCAPE_STREAM, id, tick, WANDER])
MAX_VIRTUAL = 64  # virtual obstacles an agent remembers (oldest forgotten first)
CREEP = 0.1  # car: fraction of the cruise speed kept while turning toward a force behind it
WALL_FOLLOW_WINDOWS = 10  # a wall follow that makes no progress for this many windows turns round
FOLLOW_TIE = 0.05  # |sin| of the goal's angle off a wall's normal below which a follow picks its side at random
CURVE = 0.05  # rad a wall follow turns per tick where its boundary ended
BODY_AHEAD = 0.7  # m: a wall follow goes round bodies this close ahead of it (escape = "auto")
LOOK_EVERY = 2  # ticks between looks for a passage toward the goal (escape = "auto")
LOOK_AFTER = 1 / 3  # of a stall window without progress, after which an agent looks for a passage
BATCH_MIN = 128  # agents below which control_batch decides them one by one (the arrays cost more)


@dataclass(frozen=True)
class Params:
    """The law's gains: the keys of `[controller]`, each of which an agent's `gains` may override."""

    k_goal: float = param(1.0, check=non_negative)
    goal_switch: float = param(1.0, check=non_negative)
    k_obs: float = param(0.05, check=non_negative)
    obs_influence: float = param(1.0, check=positive)
    k_agent: float = param(0.05, check=non_negative)
    repel_roles: tuple[str, ...] = param(("leader", "follower"))
    k_damp: float = param(1.0, check=non_negative)
    k_leader: float = param(0.0, check=non_negative)
    leader_distance: float = param(0.5, check=non_negative)
    k_formation: float = param(0.0, check=non_negative)
    k_steer: float = param(2.0, check=non_negative)
    escape: str = param("auto", choices=("none", "perturb", "virtual_obstacle", "wall_follow", "auto"))
    k_cohesion: float = param(0.0, check=non_negative)  # pull toward heard neighbours' centroid (aggregate, flock)
    k_align: float = param(0.0, check=non_negative)  # match heard neighbours' mean velocity (flock)
    k_wander: float = param(0.0, check=non_negative)  # std of a random force drawn every tick (Vicsek's noise)
    stall_window: float = param(3.0, check=non_negative)  # s without progress that is a stall (0 = never)
    stall_progress: float = param(0.1, check=positive)  # m closer to the goal that counts as progress
    k_escape: float = param(1.0, check=non_negative)  # force of the escape: nudge, wall-follow push, virtual hill
    escape_radius: float = param(1.0, check=positive)  # reach of a virtual obstacle's hill (m)
    # The safety filter (agents/safety.py): the least change to the command that keeps
    # every sensed point safety_margin beyond the body, braking at safety_brake * max_accel.
    safety: bool = param(True)
    safety_margin: float = param(0.1, check=non_negative)  # m of clearance kept from sensed points and neighbours
    safety_brake: float = param(0.5, check=fraction)  # fraction of max_accel the barrier budgets for braking
    safety_rate: float = param(5.0, check=positive)  # 1/s: how fast the barrier may decay, h' >= -rate h


ControllerGains = Params  # the name the laws below take their gains by


@slot_init
@dataclass(frozen=True, slots=True)
class Memory:
    """The controller's state between ticks: stall detector and escape."""

    goal: tuple[float, float] | None = None  # the goal the detector is tracking
    best: float = math.inf  # best distance to it so far (by at least stall_progress)
    best_tick: int = 0  # tick at which `best` was last improved
    stalls: int = 0  # stalls detected so far (numbers the random draws)
    stalled_at: float = math.inf  # distance to the goal at the last stall; inf = not stalled
    escape_until: int = -1  # perturb: the nudge lasts until this tick
    nudge: tuple[float, float] = (0.0, 0.0)  # perturb: unit direction of the nudge
    following: bool = False  # wall_follow in progress
    side: float = 1.0  # wall_follow: +1 keeps the boundary on the right, -1 on the left
    follow_since: int = 0  # wall_follow: tick the current follow began
    normal: tuple[float, float] = (0.0, 0.0)  # wall_follow: last sensed boundary normal
    lost: int = 0  # wall_follow: ticks it has curved round without sensing its boundary
    virtual: tuple[tuple[float, float], ...] = ()  # virtual obstacles placed at stalls
    strategy: str = ""  # auto: the escape the situation called for at the last stall
    mouth: gap.Mouth | None = None  # passage: the opening the agent goes through
    resume: bool = False  # passage: it was found while following a wall, which resumes if it is a pocket
    rejected: tuple[
        tuple[float, float, int], ...
    ] = ()  # pockets taken for passages: (x, y, tick), forgotten after gap.MEMORY_S


_MEMORY_FIELDS = tuple(f.name for f in fields(Memory))
_MEMORY_INDEX = {name: i for i, name in enumerate(_MEMORY_FIELDS)}
_memory_values = operator.attrgetter(*_MEMORY_FIELDS)


def evolve(mem: Memory, **changes) -> Memory:
    """`dataclasses.replace(mem, **changes)`, built positionally from its values: without
    replace's walk over the fields' specifications it costs about a third less, and the
    stall detector copies its memory on many ticks."""
    values = list(_memory_values(mem))
    for name, value in changes.items():
        values[_MEMORY_INDEX[name]] = value
    return Memory(*values)


@slot_init
@dataclass(frozen=True, slots=True)
class State:
    """What one agent carries from tick to tick: the stall detector and escape, the
    returns near by that the safety filter remembers, and the returns escape = "auto"
    remembers (agents.gap); the last two are kept apart as they change every tick."""

    memory: Memory = field(default_factory=Memory)
    near: dict = field(default_factory=dict)
    seen: dict = field(default_factory=dict)


@slot_init
@dataclass(frozen=True, slots=True)
class Sight:
    """What escape = "auto" goes by this tick: the returns it remembers (agents.gap) and
    this tick's static ones (those no heard neighbour explains), worked out once a tick."""

    seen: dict
    static: tuple[tuple[float, float], ...]


def initial_memory(gains: ControllerGains, body: Body) -> State:
    return State()


def stall_ticks(gains: ControllerGains, body: Body) -> int:
    """A stall window in ticks (at least one)."""
    return max(1, round(gains.stall_window / body.dt))


@dataclass(frozen=True, slots=True)
class Law:
    """What the law derives from its gains and body alone, worked out once per (gains,
    body) (`law_of`) rather than by every agent every tick."""

    window: int  # stall_ticks
    auto: bool  # escape = "auto": the agent looks (`Sight`)
    budget: safety.Budget  # the safety filter's numbers

    @classmethod
    def of(cls, gains: ControllerGains, body: Body) -> Law:
        return cls(stall_ticks(gains, body), gains.escape == "auto", safety.budget_of(gains, body))


law_of = per_law(Law.of)


# --- the force terms, each a pure function of plain numbers ----------------------------


def goal_force(gains: ControllerGains, x: float, y: float, goal: tuple[float, float] | None) -> tuple[float, float]:
    """Linear potential far away (constant pull k_goal), quadratic within goal_switch."""
    if goal is None:
        return 0.0, 0.0
    dx, dy = goal[0] - x, goal[1] - y
    r = math.hypot(dx, dy)
    if r < 1e-12:
        return 0.0, 0.0
    scale = gains.k_goal / max(r, gains.goal_switch)
    return scale * dx, scale * dy


def obstacle_force(gains: ControllerGains, x: float, y: float, points) -> tuple[float, float]:
    """Sum of k_obs (p - o)/|p - o|^3 over sensed points within obs_influence."""
    fx = fy = 0.0
    influence, k_obs, hypot = gains.obs_influence, gains.k_obs, math.hypot
    for ox, oy in points:
        dx, dy = x - ox, y - oy
        r = hypot(dx, dy)
        if 1e-12 < r <= influence:
            s = k_obs / (r * r * r)
            fx += s * dx
            fy += s * dy
    return fx, fy


def agent_force(gains: ControllerGains, x: float, y: float, neighbours) -> tuple[float, float]:
    """Sum of 2 k_agent (p - p_j)/r^4 over neighbours whose role is in repel_roles."""
    fx = fy = 0.0
    if gains.k_agent == 0.0:
        return fx, fy
    repel, k2 = gains.repel_roles, 2.0 * gains.k_agent  # 2 k / r^4 is (2 k) / r^4: the same float
    for nb in neighbours:
        if nb.role not in repel:
            continue
        dx, dy = x - nb.x, y - nb.y
        r2 = dx * dx + dy * dy
        if r2 > 1e-24:
            s = k2 / (r2 * r2)
            fx += s * dx
            fy += s * dy
    return fx, fy


def damping_force(gains: ControllerGains, vx: float, vy: float) -> tuple[float, float]:
    """Viscous damping -k_damp v."""
    return -gains.k_damp * vx, -gains.k_damp * vy


def leader_force(gains: ControllerGains, x: float, y: float, leader: Neighbour | None) -> tuple[float, float]:
    """The follower spring k_leader (R - R_d) toward the leader, R its distance.

    Pulls when farther than R_d = leader_distance, pushes when closer; nothing when the
    leader was not heard (following uses the leader's broadcasts, never truth).
    """
    if leader is None or gains.k_leader == 0.0:
        return 0.0, 0.0
    dx, dy = leader.x - x, leader.y - y
    r = math.hypot(dx, dy)
    if r < 1e-12:
        return 0.0, 0.0
    s = gains.k_leader * (r - gains.leader_distance) / r
    return s * dx, s * dy


def formation_force(
    gains: ControllerGains, x: float, y: float, slot_point: tuple[float, float] | None
) -> tuple[float, float]:
    """The slot spring k_formation (s - p) (quadratic potential around the slot)."""
    if slot_point is None:
        return 0.0, 0.0
    return gains.k_formation * (slot_point[0] - x), gains.k_formation * (slot_point[1] - y)


def cohesion_force(gains: ControllerGains, x: float, y: float, neighbours) -> tuple[float, float]:
    """k_cohesion (centroid of heard neighbours - p): Reynolds' cohesion."""
    if gains.k_cohesion == 0.0 or not neighbours:
        return 0.0, 0.0
    n = len(neighbours)
    cx = sum(nb.x for nb in neighbours) / n
    cy = sum(nb.y for nb in neighbours) / n
    return gains.k_cohesion * (cx - x), gains.k_cohesion * (cy - y)


def alignment_force(gains: ControllerGains, vx: float, vy: float, neighbours) -> tuple[float, float]:
    """k_align (mean neighbour velocity - v): Reynolds' alignment (velocity matching)."""
    if gains.k_align == 0.0 or not neighbours:
        return 0.0, 0.0
    n = len(neighbours)
    mx = sum(nb.vx for nb in neighbours) / n
    my = sum(nb.vy for nb in neighbours) / n
    return gains.k_align * (mx - vx), gains.k_align * (my - vy)


def wander_force(gains: ControllerGains, body: Body, k: Knowledge) -> tuple[float, float]:
    """Random wander, a fresh Gaussian force (std k_wander per axis) every tick: the noise of
    Vicsek's flocking model. Seeded by (seed, agent, tick), so runs are reproducible."""
    if gains.k_wander == 0.0:
        return 0.0, 0.0
    wx, wy = np.random.default_rng([body.seed, ESCAPE_STREAM, k.id, k.tick, WANDER]).normal(0.0, gains.k_wander, 2)
    return float(wx), float(wy)


def boundary_normal(x: float, y: float, points, influence: float) -> tuple[float, float] | None:
    """Unit vector away from the sensed boundary (1/r^2-weighted), None if none is sensed."""
    nx = ny = 0.0
    for ox, oy in points:
        dx, dy = x - ox, y - oy
        r = math.hypot(dx, dy)
        if 1e-12 < r <= influence:
            w = 1.0 / (r * r * r)
            nx += w * dx
            ny += w * dy
    norm = math.hypot(nx, ny)
    return (nx / norm, ny / norm) if norm > 1e-12 else None


def virtual_force(
    gains: ControllerGains, x: float, y: float, virtual, away: tuple[float, float]
) -> tuple[float, float]:
    """Virtual obstacles: a cone hill k_escape (1 - r / escape_radius) pointing away from each.

    A bounded force (unlike 1/r^2), so an agent standing on the point it stalled at is
    pushed off it (along `away` when exactly on it) rather than flung.
    """
    fx = fy = 0.0
    radius = gains.escape_radius
    for ox, oy in virtual:
        dx, dy = x - ox, y - oy
        r = math.hypot(dx, dy)
        if r >= radius:
            continue
        s = gains.k_escape * (1.0 - r / radius)
        if r > 1e-9:
            fx += s * dx / r
            fy += s * dy / r
        else:
            fx += s * away[0]
            fy += s * away[1]
    return fx, fy


# --- who is who among the neighbours --------------------------------------------------


def heard_leader(k: Knowledge) -> Neighbour | None:
    """The leader's latest broadcast, if it reached this agent."""
    leader = k.leader
    if leader is None or leader == k.id:
        return None
    for nb in k.neighbours:
        if nb.id == leader:
            return nb
    return None


def steer_goal(k: Knowledge) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
    """(point the goal potential pulls to, live formation slot or None)."""
    if k.slot is not None:
        leader = heard_leader(k)
        if leader is not None:
            slot = (leader.x + k.slot[0], leader.y + k.slot[1])
            return slot, slot
    return k.goal, None


# --- stall detection and escapes ------------------------------------------------------


def _unit(x: float, y: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    return (x / n, y / n) if n > 1e-12 else (0.0, 0.0)


def watch_progress(
    gains: ControllerGains, body: Body, k: Knowledge, goal, mem: Memory, sight: Sight | None, window: int
) -> tuple[Memory, str | None]:
    """The stall detector: no progress toward the goal over stall_window (`window` ticks,
    `stall_ticks`) while far from it.

    Progress is an improvement of the best distance so far by at least stall_progress.
    A stall is reported (and an escape started) once per window without progress; the
    agent has escaped when it gets stall_progress closer than where it stalled.
    """
    if goal is None or gains.stall_window <= 0.0:
        return (
            evolve(mem, goal=None, best=math.inf, stalled_at=math.inf, following=False, virtual=())
            if mem.goal is not None
            else mem
        ), None
    d = math.hypot(goal[0] - k.x, goal[1] - k.y)
    # The same goal (the very tuple, as the agent's knowledge passes it on tick after tick) is no new goal.
    if mem.goal is not goal and (
        mem.goal is None or math.hypot(goal[0] - mem.goal[0], goal[1] - mem.goal[1]) > gains.stall_progress
    ):
        # A new goal: start watching afresh, and forget the old goal's virtual obstacles.
        return evolve(
            mem,
            goal=goal,
            best=d,
            best_tick=k.tick,
            stalled_at=math.inf,
            following=False,
            escape_until=-1,
            virtual=(),
            strategy="",
            mouth=None,
            rejected=(),
        ), None
    if mem.goal is not goal and mem.goal != goal:
        mem = evolve(mem, goal=goal)
    note = None
    if d <= mem.best - gains.stall_progress:
        mem = evolve(mem, best=d, best_tick=k.tick)
    if (
        mem.stalled_at != math.inf
        and d <= mem.stalled_at - gains.stall_progress
        and leaves(gains, body, k, goal, mem, sight)
    ):
        mem = evolve(mem, stalled_at=math.inf, following=False, escape_until=-1)
        if mem.strategy == "queue":
            mem = evolve(mem, strategy="")
        note = "escaped"
    if mem.mouth is not None and gap.through(mem.mouth, k.x, k.y)[0] >= gains.escape_radius:
        mem = evolve(mem, strategy="", mouth=None)  # through the passage: the field takes over
    if sight is not None and mem.mouth is None and k.tick % LOOK_EVERY == 0:
        # A wall follow looks all along; anything else once it is slow (LOOK_AFTER of a window).
        if mem.following or k.tick - mem.best_tick >= LOOK_AFTER * window:
            mem = look(gains, body, k, goal, mem, sight) or mem
    if d > k.goal_radius and k.tick - mem.best_tick >= window:
        if mem.following and k.tick - mem.follow_since < WALL_FOLLOW_WINDOWS * window:
            return mem, note  # a wall follow may lead away from the goal for a while
        mem = start_escape(
            gains, body, k, goal, evolve(mem, best=d, best_tick=k.tick, stalls=mem.stalls + 1, stalled_at=d), sight
        )
        note = "stalled"
    return mem, note


def leaves(gains: ControllerGains, body: Body, k: Knowledge, goal, mem: Memory, sight: Sight | None) -> bool:
    """Whether progress ends the escape. With escape = "auto" a wall follow ends as
    Tangent Bug's does, only where the way to the goal is free (looked at every
    LOOK_EVERY ticks): nearer the goal inside a cup is not out of it."""
    if sight is None or not mem.following:
        return True
    return k.tick % LOOK_EVERY == 0 and gap.goal_free(gains, body, k, sight.seen, goal)


def start_escape(gains: ControllerGains, body: Body, k: Knowledge, goal, mem: Memory, sight: Sight | None) -> Memory:
    """Set up the configured escape for the stall just detected."""
    strategy = gains.escape
    if sight is not None:
        through = look(gains, body, k, goal, mem, sight)
        if through is not None:
            return through
        strategy = situation(gains, body, k, goal, sight)
        mem = evolve(mem, strategy=strategy, following=mem.following and strategy == "wall_follow", mouth=None)
    return begin(strategy, gains, body, k, goal, mem, sight)


def look(gains: ControllerGains, body: Body, k: Knowledge, goal, mem: Memory, sight: Sight) -> Memory | None:
    """escape = "auto": the memory that goes through a passage toward the goal, if one is
    in sight. A wall follow takes it only nearer the goal than where the follow began
    (Tangent Bug's leave condition), and comes back to the wall if it is a pocket."""
    d = math.hypot(goal[0] - k.x, goal[1] - k.y)
    rejected = tuple(r for r in mem.rejected if k.tick - r[2] <= gap.MEMORY_S / body.dt)
    nearer = min(d, mem.stalled_at) if mem.following else d
    mouth = gap.find_passage(gains, body, k, sight.seen, goal, nearer, rejected)
    if mouth is None:
        return None
    return evolve(mem, strategy="passage", following=False, mouth=mouth, resume=mem.following, rejected=rejected)


def begin(
    strategy: str, gains: ControllerGains, body: Body, k: Knowledge, goal, mem: Memory, sight: Sight | None
) -> Memory:
    """Set up one escape strategy at the agent's present state."""
    rng = np.random.default_rng([body.seed, ESCAPE_STREAM, k.id, mem.stalls])
    window = stall_ticks(gains, body)
    if strategy == "perturb":
        # A random direction, but never toward the goal: that is where the agent is stuck.
        angle = math.atan2(goal[1] - k.y, goal[0] - k.x) + float(rng.uniform(0.5 * math.pi, 1.5 * math.pi))
        return evolve(mem, nudge=(math.cos(angle), math.sin(angle)), escape_until=k.tick + window)
    if strategy == "virtual_obstacle":
        return evolve(mem, virtual=(*mem.virtual, (k.x, k.y))[-MAX_VIRTUAL:])
    if strategy == "wall_follow":
        normal = boundary_normal(k.x, k.y, boundary_points(k, mem, sight), gains.obs_influence)
        if normal is None:
            normal = _unit(k.x - goal[0], k.y - goal[1])
        gx, gy = _unit(goal[0] - k.x, goal[1] - k.y)
        # Follow the way round that turns toward the goal; a random side when it is
        # straight ahead, and the other side when a follow of this stall turned round.
        toward = normal[0] * gy - normal[1] * gx  # > 0: the goal is left of the normal
        if mem.following:
            side = -mem.side
        elif abs(toward) > FOLLOW_TIE:
            side = -1.0 if toward > 0 else 1.0  # goal to the left of the normal: boundary on the left
        else:
            side = 1.0 if rng.random() < 0.5 else -1.0
        return evolve(mem, following=True, side=side, follow_since=k.tick, normal=normal)
    return mem


def boundary_points(k: Knowledge, mem: Memory, sight: Sight | None):
    """The points a wall follow follows: with escape = "auto" this tick's returns that no
    heard neighbour explains (bodies in a crowd are not a wall) and the bodies in the way
    within BODY_AHEAD along the way it goes (followed round, not pushed); else all of them."""
    if sight is None:
        return k.obstacle_points
    static = sight.static
    tx, ty = mem.side * mem.normal[1], -mem.side * mem.normal[0]
    ahead = [
        (px, py)
        for px, py in k.obstacle_points
        if (px - k.x) * tx + (py - k.y) * ty > 0.0 and math.hypot(px - k.x, py - k.y) <= BODY_AHEAD
    ]
    return [*static, *(p for p in ahead if p not in static)]


def situation(gains: ControllerGains, body: Body, k: Knowledge, goal, sight: Sight) -> str:
    """What a stall with no passage in sight calls for (escape = "auto"): behind neighbours
    that go first, waiting its turn; at the front, an obstacle in the way is followed
    round; a stall among agents alone is nudged."""
    if gap.give_way(gains, body, k, goal, math.atan2(goal[1] - k.y, goal[0] - k.x)) < 1.0:
        return "queue"
    if any(math.hypot(x - k.x, y - k.y) <= gains.obs_influence for x, y in gap.visible(sight.seen, k)):
        return "wall_follow"
    return "perturb"


def escape_force(
    gains: ControllerGains, body: Body | None, k: Knowledge, goal, mem: Memory, sight: Sight | None
) -> tuple[tuple[float, float], str, Memory]:
    """(extra force, what it suspends, memory) for the escape in progress: "goal" (the
    goal pull), "field" (every term but damping: the force is the command), or ""."""
    strategy = mem.strategy if gains.escape == "auto" else gains.escape
    mouth = mem.mouth
    if strategy == "passage" and mouth is not None and goal is not None and body is not None and sight is not None:
        if k.tick % LOOK_EVERY == 0 and not gap.still_open(gains, body, k, sight.seen, mouth):
            # A pocket, not a passage: follow its boundary as a bug would (on along the
            # wall it was found from, if any), and do not take it for a passage again.
            rejected = (*mem.rejected, (mouth.x, mouth.y, k.tick))[-MAX_VIRTUAL:]
            mem = evolve(mem, mouth=None, strategy="wall_follow", rejected=rejected)
            mem = evolve(mem, following=True) if mem.resume else begin("wall_follow", gains, body, k, goal, mem, sight)
            return escape_force(gains, body, k, goal, mem, sight)
        vx, vy = gap.passage_velocity(gains, body, k, mouth, goal)
        return (gains.k_damp * vx, gains.k_damp * vy), "field", mem
    if strategy == "queue" and goal is not None and body is not None:
        # Waiting its turn: the goal pulls only as far as the neighbours that go first allow.
        keep = gap.give_way(gains, body, k, goal, math.atan2(goal[1] - k.y, goal[0] - k.x))
        gx, gy = goal_force(gains, k.x, k.y, goal)
        return (keep * gx, keep * gy), "goal", mem
    if strategy == "perturb" and k.tick < mem.escape_until:
        return (gains.k_escape * mem.nudge[0], gains.k_escape * mem.nudge[1]), "", mem
    if strategy == "virtual_obstacle" and mem.virtual:
        away = _unit(k.x - goal[0], k.y - goal[1]) if goal is not None else (1.0, 0.0)
        return virtual_force(gains, k.x, k.y, mem.virtual, away), "", mem
    if strategy == "wall_follow" and mem.following:
        normal = boundary_normal(k.x, k.y, boundary_points(k, mem, sight), gains.obs_influence)
        lost = 0
        if normal is None:
            # The boundary ended (a corner or the tip of an arm): curve round toward
            # where it was, as a bug algorithm does, by keeping the last normal turning;
            # a whole turn without finding it again ends the follow (it is gone).
            lost = mem.lost + 1
            if lost * CURVE >= 2.0 * math.pi:
                return (0.0, 0.0), "", evolve(mem, following=False, lost=0)
            normal = mem.normal
            c, s = math.cos(-CURVE * mem.side), math.sin(-CURVE * mem.side)
            normal = (c * normal[0] - s * normal[1], s * normal[0] + c * normal[1])
            hug = (-normal[0] * 0.5, -normal[1] * 0.5)
        else:
            hug = (0.0, 0.0)
        tangent = (mem.side * normal[1], -mem.side * normal[0])  # boundary on the right for side +1
        f = gains.k_escape
        return (f * (tangent[0] + hug[0]), f * (tangent[1] + hug[1])), "goal", evolve(mem, normal=normal, lost=lost)
    return (0.0, 0.0), "", mem


# --- the law --------------------------------------------------------------------------


def total_force(gains: ControllerGains, k: Knowledge, body: Body | None = None) -> tuple[float, float]:
    """The potential-field force without escapes (what a fresh agent feels)."""
    goal, slot = steer_goal(k)
    escape, suspend, _ = escape_force(gains, body, k, goal, Memory(), None)
    return field_force(gains, body, k, goal, slot, escape, suspend)


def field_force(
    gains: ControllerGains,
    body: Body | None,
    k: Knowledge,
    goal: tuple[float, float] | None,
    slot: tuple[float, float] | None,
    escape: tuple[float, float],
    suspend: str,
) -> tuple[float, float]:
    """Sum of every term with the escape's force and what it suspends (`escape_force`). A
    term whose gain is zero (or that has nothing to act on) is 0.0 without being called,
    and is still added, so the sum is the same floats (`control_batch` adds them so too)."""
    ex, ey = escape
    if suspend == "field":
        dx, dy = damping_force(gains, k.vx, k.vy)
        return ex + dx, ey + dy
    gx, gy = pull(gains, k, goal, suspend)
    x, y, neighbours = k.x, k.y, k.neighbours
    ox, oy = obstacle_force(gains, x, y, k.obstacle_points) if k.obstacle_points else (0.0, 0.0)
    ax, ay = agent_force(gains, x, y, neighbours) if neighbours else (0.0, 0.0)
    dx, dy = damping_force(gains, k.vx, k.vy)
    (lx, ly), (sx, sy), (cx, cy), (vx, vy) = company_forces(gains, k, slot)
    wx, wy = wander_force(gains, body, k) if body is not None and gains.k_wander != 0.0 else (0.0, 0.0)
    fx = gx + ox + ax + dx + lx + sx + cx + vx + ex + wx
    fy = gy + oy + ay + dy + ly + sy + cy + vy + ey + wy
    return fx, fy


def pull(gains: ControllerGains, k: Knowledge, goal: tuple[float, float] | None, suspend: str) -> tuple[float, float]:
    """The goal's pull, unless the escape suspends it; with no migration goal a flock
    cruises: the goal gain becomes the urge to move along the heading, so alignment has
    something to align."""
    if goal is not None and not suspend:
        return goal_force(gains, k.x, k.y, goal)
    if k.mission == "flock" and goal is None:
        return gains.k_goal * math.cos(k.theta), gains.k_goal * math.sin(k.theta)
    return 0.0, 0.0


NO_COMPANY = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))


def company_forces(
    gains: ControllerGains, k: Knowledge, slot: tuple[float, float] | None
) -> tuple[tuple[float, float], ...]:
    """The terms of the others, in the order they are added: the leader spring, the
    formation slot, cohesion and alignment (NO_COMPANY when none acts)."""
    leads = k.role != "leader" and gains.k_leader != 0.0
    flocks = bool(k.neighbours) and (gains.k_cohesion != 0.0 or gains.k_align != 0.0)
    if not leads and slot is None and not flocks:
        return NO_COMPANY
    x, y, neighbours = k.x, k.y, k.neighbours
    leader = leader_force(gains, x, y, heard_leader(k)) if leads else (0.0, 0.0)
    formation = formation_force(gains, x, y, slot) if slot is not None else (0.0, 0.0)
    if flocks:
        return (
            leader,
            formation,
            cohesion_force(gains, x, y, neighbours),
            alignment_force(gains, k.vx, k.vy, neighbours),
        )
    return leader, formation, (0.0, 0.0), (0.0, 0.0)


def steer(gains: ControllerGains, body: Body, k: Knowledge, fx: float, fy: float) -> tuple[float, float]:
    """The seed's steering law phi = k_steer wrap(alpha - theta), alpha = atan2(F_y, F_x).

    Speed follows the force's strength (the speed the damping would settle at), scaled
    by cos(alpha - theta): it drops when the force is weak or points sideways, down to a
    creep (CREEP of it) when the force points backwards, so the car can still turn.
    """
    alpha = math.atan2(fy, fx)
    error = math.atan2(math.sin(alpha - k.theta), math.cos(alpha - k.theta))
    phi = max(-body.max_steer, min(body.max_steer, gains.k_steer * error))
    strength = math.hypot(fx + gains.k_damp * k.vx, fy + gains.k_damp * k.vy)
    cruise = strength / gains.k_damp if gains.k_damp > 0 else body.max_speed
    # A car that stopped could not turn (theta' = V/L sin phi): when the force points
    # sideways or backwards it creeps at CREEP of its cruise speed while it turns.
    speed = min(body.max_speed, cruise) * max(CREEP, math.cos(error))
    return speed, phi


def settle(
    gains: ControllerGains, body: Body, k: Knowledge, memory: State | None, law: Law
) -> tuple[State, str | None, tuple[float, float] | None, tuple[float, float] | None, tuple[float, float], str]:
    """One agent's tick up to the field's terms, the steps that keep its memory: what it
    remembers and sees, the stall detector, the escape in progress (`law`: the gains'
    and body's numbers, `law_of`). (state, note, goal and slot points, escape force,
    what the escape suspends)."""
    state = memory if isinstance(memory, State) else State()
    mem, near, seen = state.memory, state.near, state.seen
    sight = None
    if law.auto:
        static = gap.static_returns(body, k)
        seen = gap.remember(seen, k, static, body.dt)
        sight = Sight(seen, static)
    if law.budget.on:
        near = safety.recall(near, body, k, sight.static if sight is not None else None)
    goal, slot = steer_goal(k)
    # A slot that moves with the leader is tracked, not reached: no stall to detect.
    mem, note = watch_progress(gains, body, k, goal if slot is None else None, mem, sight, law.window)
    escape, suspend, mem = escape_force(gains, body, k, goal, mem, sight)
    if mem is not state.memory or near is not state.near or seen is not state.seen:
        state = State(mem, near, seen)
    return state, note, goal, slot, escape, suspend


def command(
    gains: ControllerGains, body: Body, budget: safety.Budget, k: Knowledge, near: safety.Near, fx: float, fy: float
):
    """The body's command for the force: the car steers toward it, the differential drive
    drives along it, the double integrator takes it as acceleration (at most max_accel);
    the safety filter has the last word (`budget`: its numbers, `safety.budget_of`)."""
    if body.model == "unicycle":
        speed, phi = steer(gains, body, k, fx, fy)
        return safety.filter_car(budget, body, k, near, speed, phi, CREEP * body.max_speed)
    if body.model == "differential_drive":  # speed k_v |F| with the damping undone: a kinematic body
        ux, uy, k_v = fx + gains.k_damp * k.vx, fy + gains.k_damp * k.vy, 1.0 / max(gains.k_damp, 1e-9)
        return drive.command(body, k.theta, ux, uy, k_v, gains.k_steer)
    norm = math.hypot(fx, fy)
    if norm > body.max_accel:
        fx, fy = fx * body.max_accel / norm, fy * body.max_accel / norm
        norm = math.hypot(fx, fy)
    return safety.keep(budget, k, near, (fx, fy), norm)


def control(gains: ControllerGains, body: Body, k: Knowledge, memory: State | None) -> tuple[Command, State]:
    law = law_of(gains, body)
    state, note, goal, slot, escape, suspend = settle(gains, body, k, memory, law)
    fx, fy = field_force(gains, body, k, goal, slot, escape, suspend)
    return Command(command(gains, body, law.budget, k, state.near, fx, fy), note), state


def control_batch(
    gains: ControllerGains, body: Body, knowledges: Sequence[Knowledge], memories: Sequence[State | None]
) -> list[tuple[Command, State]]:
    """`control` of many agents that share gains and body: [control(gains, body, k, m) for
    k, m in zip(knowledges, memories)] to the bit. The steps that keep a memory run agent
    by agent (`settle`); the force's terms over sensed points and neighbours, the clip
    and the safety filter's common question run for all at once in arrays
    (agents.apf_batch); only the agents whose command a barrier breaks go through the
    filter's quadratic program."""
    if len(knowledges) < BATCH_MIN:
        return [control(gains, body, k, m) for k, m in zip(knowledges, memories)]
    law = law_of(gains, body)
    budget = law.budget
    settled = [settle(gains, body, k, m, law) for k, m in zip(knowledges, memories)]
    states = [s[0] for s in settled]
    accel = body.model not in ("unicycle", "differential_drive")
    guarded = accel and budget.on
    swarm = apf_batch.Swarm(
        knowledges,
        [safety.sensed(k, st.near) if st.near else k.obstacle_points for k, st in zip(knowledges, states)]
        if guarded
        else [k.obstacle_points for k in knowledges],
    )
    fx, fy = field_forces(gains, body, knowledges, settled, swarm)
    if not accel:
        u = [
            command(gains, body, budget, k, st.near, x, y)
            for k, st, x, y in zip(knowledges, states, fx.tolist(), fy.tolist())
        ]
    else:
        norm = apf_batch.hypot(fx, fy)
        with np.errstate(invalid="ignore"):
            over = norm > body.max_accel
            ux = np.where(over, fx * body.max_accel / norm, fx)
            uy = np.where(over, fy * body.max_accel / norm, fy)
        u = list(zip(ux.tolist(), uy.tolist()))
        if guarded:
            limit = norm.copy()  # |u|: the force's where it was not clipped
            limit[over] = apf_batch.hypot(ux[over], uy[over])
            for i in np.flatnonzero(apf_batch.breaks(budget, swarm, ux, uy, limit)).tolist():
                u[i] = safety.solve(budget, knowledges[i], states[i].near, u[i])
    return [(Command(ui, s[1]), s[0]) for ui, s in zip(u, settled)]


def field_forces(
    gains: ControllerGains, body: Body, knowledges: Sequence[Knowledge], settled: list, swarm: apf_batch.Swarm
) -> tuple[np.ndarray, np.ndarray]:
    """`field_force` of every agent, from what `settle` gave each: the terms added in its order."""
    _, _, goals, slots, escapes, suspends = zip(*settled)
    n = len(knowledges)
    pulled = [goal is not None and not s for goal, s in zip(goals, suspends)]
    gx, gy = apf_batch.pairs(
        [(0.0, 0.0) if p else pull(gains, k, goal, s) for k, goal, s, p in zip(knowledges, goals, suspends, pulled)]
    )
    if any(pulled):
        rows = np.flatnonzero(pulled)
        to = apf_batch.pairs([goal for goal, p in zip(goals, pulled) if p])
        gx[rows], gy[rows] = apf_batch.goal_force(gains, swarm.x[rows], swarm.y[rows], *to)
    ox, oy = apf_batch.obstacle_force(gains, swarm)
    ax, ay = apf_batch.agent_force(gains, swarm)
    dx, dy = -gains.k_damp * swarm.vx, -gains.k_damp * swarm.vy
    if gains.k_leader == 0.0 and gains.k_cohesion == 0.0 and gains.k_align == 0.0 and slots.count(None) == n:
        c = np.zeros((n, 4, 2))  # what company_forces gives each: NO_COMPANY
    else:
        c = np.array([company_forces(gains, k, slot) for k, slot in zip(knowledges, slots)])
    ex, ey = apf_batch.pairs(escapes)
    wx, wy = apf_batch.pairs(
        [wander_force(gains, body, k) for k in knowledges] if gains.k_wander != 0.0 else [(0.0, 0.0)] * n
    )
    fx = gx + ox + ax + dx + c[:, 0, 0] + c[:, 1, 0] + c[:, 2, 0] + c[:, 3, 0] + ex + wx
    fy = gy + oy + ay + dy + c[:, 0, 1] + c[:, 1, 1] + c[:, 2, 1] + c[:, 3, 1] + ey + wy
    field = np.array([s == "field" for s in suspends], dtype=bool)
    return np.where(field, ex + dx, fx), np.where(field, ey + dy, fy)
