"""The safety filter: the least change to a nominal command that keeps every sensed
distance above a margin (docs/apf.md, "Safety").

A barrier certificate in the manner of Wang, Ames and Egerstedt (2017), built only from
what the agent knows: its IR returns (`Knowledge.obstacle_points`) and the neighbours it
heard. For a point o at distance d (unit normal n from o to the agent, closing rate
-d' = -n.v) and a margin D, the agent can still stop before D with a braking
deceleration A = safety_brake * max_accel while

    h = sqrt(2 A (d - D)) + d'  >=  0,

so h is a second-order barrier (it carries the velocity). The double integrator keeps
h' >= -safety_rate h, which is linear in the acceleration u:

    n.u  >=  -safety_rate h - A d' / sqrt(2 A (d - D)) - (|v|^2 - d'^2) / d.

A heard neighbour j gives the same barrier on the relative state with A doubled (both
brake), each agent taking half of it (the reciprocal split); its IR return, if any, still
counts as a point, so a neighbour whose broadcast was lost still protects. The command
is the point of the acceleration disc |u| <= max_accel closest to the nominal one that
satisfies every constraint: a two-dimensional quadratic program solved exactly by the
incremental method of ORCA's linear programs (van den Berg et al., 2011), and when no
command satisfies them all, the one that violates the worst of them least. The car
commands its speed directly, so its barrier is h >= 0 itself: a speed interval.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

from agents.interface import Body, Knowledge, centres_at, per_law
from swarmrt.core.onboard import unexplained_points

if TYPE_CHECKING:  # the law's parameters: apf imports this module, so for the type only
    from agents.apf import Params as ControllerGains

X_MIN = 1e-4  # m: the distance beyond the margin is floored here (its square root divides)
ROUNDING = 1.0 + 1e-9  # a bound's margin over its float rounding (a few parts in 1e16)
EPS = 1e-9  # tolerance of the geometric tests (accelerations in m/s^2)
NEAR = 0.6  # m: static returns this close are remembered for the filter
NEAR_S = 3.0  # s they are remembered without being seen again
CELL = 0.05  # m: the remembered returns' grid, and how close a free ray must pass to erase one

Constraint = tuple[float, float, float]  # (nx, ny, b): n . u >= b, n a unit vector
Point = tuple[float, float]


def active(gains: ControllerGains, body: Body) -> bool:
    """The filter needs a finite braking budget; the seed's unlimited point masses have none."""
    return gains.safety and math.isfinite(body.max_accel)


@dataclass(frozen=True, slots=True)
class Budget:
    """The double integrator's filter numbers that depend on the gains and body alone,
    worked out once per (gains, body) (`budget_of`): every agent asks every tick."""

    on: bool  # `active`
    brake: float  # A = safety_brake * max_accel
    rate: float  # safety_rate
    reach: float  # D from a sensed point: radius + safety_margin
    pair: float  # D from a heard neighbour's centre: reach + radius
    pair_brake: float  # 2 A: both brake
    max_accel: float
    dt: float

    @classmethod
    def of(cls, gains: ControllerGains, body: Body) -> Budget:
        brake, reach = gains.safety_brake * body.max_accel, body.radius + gains.safety_margin
        on = active(gains, body)
        return cls(on, brake, gains.safety_rate, reach, reach + body.radius, 2.0 * brake, body.max_accel, body.dt)


budget_of = per_law(Budget.of)


# --- what the filter remembers: the returns the ring no longer sees -----------------------


Near = dict[tuple[int, int], tuple[float, float, int]]  # cell -> (x, y, tick seen)


def recall(near: Near, body: Body, k: Knowledge, static: tuple[Point, ...] | None = None) -> Near:
    """The static returns of the last NEAR_S seconds within NEAR, this tick's added.

    A ring of 8 rays can slide past the corner of a wall with none of its rays on it;
    the corner was seen before, from further off, and is remembered. A return that a heard
    neighbour's body explains (where its broadcast puts it now) is not remembered, and a
    remembered point a ray of this tick passes freely (within CELL) is erased: it was a
    body that moved. `static`: this tick's unexplained returns, when the caller has them
    already (the same points, in the same order, as sorting them out of the near ones).
    With nothing new and nothing forgotten, the memory is returned as it was (the same dict).
    """
    points = k.obstacle_points if static is None else static
    if not near and not points:
        return near  # nothing near, as before, and nothing sensed: most ticks in the open
    reach2, x0, y0 = NEAR * NEAR, k.x, k.y
    fresh = []
    for x, y in points:  # a loop, not a comprehension: most ticks append nothing, and it costs less
        if (x - x0) * (x - x0) + (y - y0) * (y - y0) <= reach2:
            fresh.append((x, y))
    if not near and not fresh:
        return near  # nothing near, as before: the same (empty) memory
    if static is None and fresh and k.neighbours:
        fresh = list(unexplained_points(fresh, k.neighbours, k.tick, body.dt, body.radius))
    out: Near = {}
    oldest = k.tick - NEAR_S / body.dt
    for x, y in fresh:
        out[(round(x / CELL), round(y / CELL))] = (x, y, k.tick)
    for cell, (x, y, t) in near.items():
        if cell in out:
            continue  # seen again this tick
        dx, dy = x - x0, y - y0
        d2 = dx * dx + dy * dy
        if t >= oldest and d2 <= reach2 and not erased(k.rays, dx, dy, d2):
            out[cell] = (x, y, t)
    return near if not fresh and len(out) == len(near) else out


def erased(rays, dx: float, dy: float, d2: float) -> bool:
    """Whether the ring's ray nearest in bearing to the offset (dx, dy) (d2 = its squared
    length) passes it freely within CELL: the point is no longer there. The ring's rays
    are evenly spaced, so the nearest one is found by its index."""
    if not rays:
        return False
    angle, reach, _ = rays[round((math.atan2(dy, dx) - rays[0][0]) * len(rays) / (2.0 * math.pi)) % len(rays)]
    if reach * reach <= d2 + CELL:
        return False
    ex, ey = math.cos(angle), math.sin(angle)
    return dx * ex + dy * ey > 0.0 and abs(dx * ey - dy * ex) < CELL


# --- the double integrator ---------------------------------------------------------------


def sensed(k: Knowledge, near: Near) -> list[Point]:
    """This tick's returns and the remembered ones the ring does not see now."""
    return [*k.obstacle_points, *((x, y) for x, y, t in near.values() if t != k.tick)]


def barrier(dx, dy, wx, wy, margin: float, a: float, rate: float, share: float, sqrt=math.sqrt, floor=max) -> tuple:
    """The constraint (n, b), n.u >= b, of the barrier on the offset (dx, dy) from a point
    with relative velocity (wx, wy): d = |offset|, n = offset / d, d' = n.w,
    s = sqrt(2 a (d - margin)), h = s + d', b = share (-rate h - a d' / s - (|w|^2 - d'^2) / d).
    Floats, or arrays of many offsets with `sqrt` = np.sqrt and `floor` = np.maximum
    (agents.apf_batch): the same operations in the same order, so the same floats."""
    d = sqrt(dx * dx + dy * dy)
    closing = (dx * wx + dy * wy) / d
    s = sqrt(2.0 * a * floor(d - margin, X_MIN))
    b = share * (-rate * (s + closing) - a * closing / s - (wx * wx + wy * wy - closing * closing) / d)
    return dx / d, dy / d, b


def reaches(margin: float, a: float, rate: float, slack):
    """(receding2, c0, c1, c2): the squared distance beyond which a barrier cannot bind
    (b <= -limit whatever the bearing) when its offset is not closing, and the distance
    for a closing one as the polynomial far = c0 + w (c1 + w c2) of a bound w on its
    relative speed; slack = limit / (rate share), a float or an array of one a row.

    Not closing (d' >= 0), b <= -share rate s, so s >= limit / (rate share) is enough;
    closing, b <= share (-rate (s - w) + a w / s), which is <= -limit once
    s >= w + limit / (rate share) + sqrt(a w / rate). With s^2 = 2 a (d - margin):
    far = margin + ((w + slack)^2 + a w / rate) / a, whose polynomial's coefficients are
    raised by ROUNDING so that it is never below that closed form's floats."""
    receding = margin + slack * slack / (2.0 * a)
    c0 = (margin + slack * slack / a) * ROUNDING
    c1 = (2.0 * slack + a / rate) / a * ROUNDING
    c2 = ROUNDING / a
    return receding * receding, c0, c1, c2


def binding(budget: Budget, k: Knowledge, near: Near, limit: float) -> Iterator[Constraint]:
    """Every barrier that could bind for an acceleration of at most `limit`, in order: one
    for each sensed point (full share, braking A), one for each heard neighbour (where its
    broadcast puts it now, `Neighbour.at`; relative velocity, braking 2 A, half the share).
    Offsets beyond their binding reach (`reaches`; a neighbour's |w| at most its L1 norm)
    are skipped before any square root: most of them. A generator, so that the common
    question (does the command break one?) ends at the first it breaks."""
    brake, rate = budget.brake, budget.rate
    x, y, vx, vy = k.x, k.y, k.vx, k.vy
    slack = limit / rate
    points: tuple[Point, ...] | list[Point] = k.obstacle_points
    if near:
        tick = k.tick
        points = [*points, *(p[:2] for p in near.values() if p[2] != tick)]
    if points:  # (the reaches only for points to test)
        reach = budget.reach
        receding2, c0, c1, c2 = reaches(reach, brake, rate, slack)
        w = math.hypot(vx, vy)
        far = c0 + w * (c1 + w * c2)
        closing2 = far * far
        for ox, oy in points:
            dx, dy = x - ox, y - oy
            d2 = dx * dx + dy * dy
            if EPS * EPS < d2 < (receding2 if dx * vx + dy * vy >= 0.0 else closing2):
                c = barrier(dx, dy, vx, vy, reach, brake, rate, 1.0)
                if c[2] >= -limit:
                    yield c
    if not k.neighbours:
        return
    pair, pair_brake = budget.pair, budget.pair_brake
    receding2, c0, c1, c2 = reaches(pair, pair_brake, rate, 2.0 * slack)  # half the share
    tick, dt = k.tick, budget.dt
    for nb in k.neighbours:
        nvx, nvy = nb.vx, nb.vy
        age = (tick - nb.tick) * dt  # Neighbour.at inline, the same floats: the hot path
        dx, dy = x - (nb.x + nvx * age), y - (nb.y + nvy * age)
        d2 = dx * dx + dy * dy
        wx, wy = vx - nvx, vy - nvy
        if d2 >= receding2:
            if dx * wx + dy * wy >= 0.0:
                continue  # beyond reach, receding
            w = abs(wx) + abs(wy)
            far = c0 + w * (c1 + w * c2)
            if d2 >= far * far:
                continue  # beyond reach, closing
        if d2 <= EPS * EPS:
            continue
        c = barrier(dx, dy, wx, wy, pair, pair_brake, rate, 0.5)
        if c[2] >= -limit:
            yield c


def filter_accel(
    gains: ControllerGains, body: Body, k: Knowledge, near: Near, u: tuple[float, float]
) -> tuple[float, float]:
    """The acceleration closest to `u` (|u| <= max_accel) that keeps every barrier (`keep`)."""
    return keep(budget_of(gains, body), k, near, u, math.hypot(*u))


def keep(budget: Budget, k: Knowledge, near: Near, u: tuple[float, float], norm: float) -> tuple[float, float]:
    """filter_accel with the budget at hand and norm = |u| (math.hypot's: the clip to
    max_accel has it). First only the barriers that could bind at |u| (n.u >= -|u| >= b
    for the others): if `u` keeps those, it keeps them all and is returned untouched.
    Otherwise the program (`solve`) takes every barrier that could bind in the disc."""
    if not budget.on or not (k.obstacle_points or k.neighbours or near):
        return u  # no filter, or nothing sensed, remembered or heard to keep clear of
    ux, uy = u
    for nx, ny, b in binding(budget, k, near, norm):
        if nx * ux + ny * uy < b:
            return solve(budget, k, near, u)
    return u  # nothing binds: the nominal command, untouched


def solve(budget: Budget, k: Knowledge, near: Near, u: tuple[float, float]) -> tuple[float, float]:
    """filter_accel's answer once a barrier binds `u`: the quadratic program over every
    barrier that could bind anywhere in the disc."""
    return closest_feasible(u, list(binding(budget, k, near, budget.max_accel)), budget.max_accel)


# --- the quadratic program: closest point of a disc cut by half-planes -----------------------


def _on_line(cs: list[Constraint], i: int, radius: float, target, along: bool):
    """Optimum on the boundary line of constraint i, within the disc and constraints before
    i: the point closest to `target`, or with `along` the farthest along direction `target`.
    None if that part of the line is empty."""
    nx, ny, b = cs[i]
    if abs(b) > radius:
        return None
    half = math.sqrt(radius * radius - b * b)
    lo, hi = -half, half  # u = b n + t d, d = (ny, -nx), within the disc
    px, py, dx, dy = b * nx, b * ny, ny, -nx
    for j in range(i):
        mx, my, c = cs[j]
        den = mx * dx + my * dy  # constraint j along the line: t den >= c - m.p
        num = c - (mx * px + my * py)
        if abs(den) <= EPS:
            if num > EPS:
                return None
            continue
        t = num / den
        if den > 0:
            lo = max(lo, t)
        else:
            hi = min(hi, t)
        if lo > hi:
            return None
    if along:
        t = hi if dx * target[0] + dy * target[1] > 0 else lo
    else:
        t = min(hi, max(lo, dx * target[0] + dy * target[1]))
    return px + t * dx, py + t * dy


def _incremental(cs: list[Constraint], radius: float, target, along: bool):
    """(optimum, index of the first constraint that made the program infeasible, or len(cs))."""
    if along:
        best = (target[0] * radius, target[1] * radius)
    else:
        norm = math.hypot(*target)
        best = target if norm <= radius else (target[0] * radius / norm, target[1] * radius / norm)
    for i, (nx, ny, b) in enumerate(cs):
        if nx * best[0] + ny * best[1] < b - EPS:
            point = _on_line(cs, i, radius, target, along)
            if point is None:
                return best, i
            best = point
    return best, len(cs)


def closest_feasible(u: tuple[float, float], cs: list[Constraint], radius: float) -> tuple[float, float]:
    """The point of the disc |x| <= radius nearest to u with n.x >= b for every constraint;
    if there is none, the point that minimises the largest violation b - n.x."""
    best, failed = _incremental(cs, radius, u, along=False)
    if failed == len(cs):
        return best
    worst = 0.0
    for i in range(failed, len(cs)):
        nx, ny, b = cs[i]
        if b - (nx * best[0] + ny * best[1]) <= worst:
            continue
        # Among points violating constraint i no more than each earlier one, move along n_i.
        projected = []
        for j in range(i):
            mx, my, c = cs[j]
            ex, ey = mx - nx, my - ny
            norm = math.hypot(ex, ey)
            if norm <= EPS:
                continue  # parallel, same side: constraint i decides
            projected.append((ex / norm, ey / norm, (c - b) / norm))
        candidate, ok = _incremental(projected, radius, (nx, ny), along=True)
        if ok == len(projected):
            best = candidate
        worst = b - (nx * best[0] + ny * best[1])
    return best


# --- the car -----------------------------------------------------------------------------------


def speed_limits(budget: Budget, body: Body, k: Knowledge, near: Near, steer: float) -> tuple[float, float]:
    """(lowest, highest) speed whose closing rate on every barrier stays within braking.

    The car commands its speed, so its barrier is h >= 0 itself: the closing rate toward a
    point may not exceed sqrt(2 A (d - D)) (half of the pair's for a heard neighbour). The
    world moves the car along its present heading this tick (x' = V cos th cos phi).
    """
    brake, reach = budget.brake, budget.reach
    lo, hi = -body.max_speed, body.max_speed
    ex, ey = math.cos(k.theta) * math.cos(steer), math.sin(k.theta) * math.cos(steer)
    others = [(ox, oy, reach, 1.0) for ox, oy in sensed(k, near)]
    others += [(x, y, budget.pair, 0.5) for x, y in centres_at(k.neighbours, k.tick, body.dt)]
    for ox, oy, margin, share in others:
        dx, dy = k.x - ox, k.y - oy
        d = math.hypot(dx, dy)
        if d < EPS:
            continue
        closing = -(dx * ex + dy * ey) / d  # closing rate per unit speed
        room = share * math.sqrt(2.0 * brake * max(d - margin, 0.0))
        if closing > EPS:
            hi = min(hi, room / closing)
        elif closing < -EPS:
            lo = max(lo, room / closing)
    return lo, hi


def filter_car(
    budget: Budget,
    body: Body,
    k: Knowledge,
    near: Near,
    speed: float,
    steer: float,
    creep: float,
) -> tuple[float, float]:
    """(speed, steer) within the barrier's speed interval; blocked ahead, the car backs up
    at `creep`, steering the other way so that it still turns toward where it wanted to go."""
    if not budget.on:
        return speed, steer
    lo, hi = speed_limits(budget, body, k, near, steer)
    if lo <= speed <= hi:
        return speed, steer
    if lo > hi:
        return 0.0, steer
    if speed > hi and hi < creep and lo < -EPS:
        return max(lo, -creep), -steer
    return min(hi, max(lo, speed)), steer
