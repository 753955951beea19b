"""The local planner for passages: a VFH+ polar histogram (Borenstein and Koren, 1991;
Ulrich and Borenstein, 1998) over a short memory of what the IR ring has seen, and
turn-taking at the gap (docs/apf.md, "Passages").

A ring of 8 or 16 rays samples a wall only every 45 or 22.5 degrees, so the agent keeps
its static returns of the last MEMORY_S seconds on a CELL grid (VFH's certainty grid);
a ray that now passes a remembered point freely erases it (a body that moved on). Each
remembered point at distance d blocks the directions within asin(R / d) of its bearing,
R the body's radius plus the safety margin (VFH+'s enlargement); the histogram is the
union of those intervals, computed exactly, and the valleys are what is left of the
circle. A *passage* is a narrow valley, bounded by points on both sides, that leads
toward the goal, that a ray of this tick sees through, and that no point closes just
beyond: a gap between two obstacles, where the repulsion of both edges would hold the
potential field in front of it. The agent steers along the axis of its throat, one at
a time: an agent gives way to the neighbours ahead of it that are nearer the goal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from agents.interface import Body, Knowledge
from agents.safety import CELL, erased
from swarmrt.core.onboard import unexplained_points

if TYPE_CHECKING:  # the law's parameters: apf imports this module, so for the type only
    from agents.apf import Params as ControllerGains

MEMORY_S = 8.0  # s a point is remembered without being seen again
MEMORY_REACH = 3.0  # m: points farther than this are forgotten
FORGET_EVERY = 20  # ticks between sweeps of the memory for old and far points
PLAN_EXTRA = 0.05  # m of room a waiting agent keeps beyond the safety margin
PURSUIT = 0.3  # m ahead on the passage's axis that the agent steers for
YIELD_TIE = 0.02  # m: neighbours this close to equally far from the goal give way by id
WINDOW = 1.5  # m: the histogram's active window (VFH's), from the agent's centre
WIDE = math.radians(80.0)  # a valley at least this wide is open ground, not a passage (VFH+'s wide valley)
TWO_PI = 2.0 * math.pi

Cell = tuple[int, int]
Point = tuple[float, float]


def wrap(a: float) -> float:
    """An angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


# --- the memory of sensed points ----------------------------------------------------------


def static_returns(body: Body, k: Knowledge) -> tuple[Point, ...]:
    """This tick's returns that no heard neighbour's body explains: walls and obstacles,
    and bodies whose broadcasts were lost, which the rays erase once they move on."""
    return unexplained_points(k.obstacle_points, k.neighbours, k.tick, body.dt, body.radius)


def remember(seen: dict[Cell, int], k: Knowledge, static: tuple[Point, ...], dt: float) -> dict[Cell, int]:
    """The memory after this tick: cell -> tick last seen, with this tick's static returns
    added, and every FORGET_EVERY ticks what is old or far forgotten (a new dict; the old
    one is left as it was, so the controller stays a pure function; the same one when
    nothing changed)."""
    if k.tick % FORGET_EVERY == 0:
        oldest, far = k.tick - MEMORY_S / dt, (MEMORY_REACH / CELL) ** 2
        cx, cy = k.x / CELL, k.y / CELL
        out = {c: t for c, t in seen.items() if t >= oldest and (c[0] - cx) ** 2 + (c[1] - cy) ** 2 <= far}
    elif not static:
        return seen
    else:
        out = dict(seen)
    for x, y in static:
        out[(round(x / CELL), round(y / CELL))] = k.tick
    return out


def visible(seen: dict[Cell, int], k: Knowledge, window: float = WINDOW) -> list[Point]:
    """Remembered points within `window` that no ray of this tick passes freely."""
    out = []
    w2 = (window / CELL) ** 2
    x0, y0, rays = k.x, k.y, k.rays
    cx, cy = x0 / CELL, y0 / CELL
    for ix, iy in seen:
        if (ix - cx) ** 2 + (iy - cy) ** 2 > w2:
            continue
        x, y = ix * CELL, iy * CELL
        dx, dy = x - x0, y - y0
        if not erased(rays, dx, dy, dx * dx + dy * dy):
            out.append((x, y))
    return out


# --- the polar histogram ------------------------------------------------------------------


Span = tuple[float, float, Point]  # (start angle, end angle, the point that blocks it)


def blocked(x: float, y: float, points, clearance: float) -> list[Span]:
    """The directions each point blocks: its bearing +- asin(clearance / d)."""
    out = []
    hypot, asin, atan2 = math.hypot, math.asin, math.atan2
    for ox, oy in points:
        d = hypot(ox - x, oy - y)
        if d < 1e-9:
            continue
        half = asin(min(1.0, clearance / d))
        bearing = atan2(oy - y, ox - x)
        out.append((bearing - half, bearing + half, (ox, oy)))
    return out


@dataclass(frozen=True, slots=True)
class Valley:
    """A free interval of directions, from `start` counter-clockwise through `width`,
    and the points that bound it (None: nothing sensed, the whole circle is free)."""

    start: float
    width: float
    right: Point | None  # the point bounding it clockwise (at `start`)
    left: Point | None  # the point bounding it counter-clockwise (at start + width)

    def contains(self, angle: float) -> bool:
        return (angle - self.start) % TWO_PI <= self.width

    @property
    def centre(self) -> float:
        return wrap(self.start + self.width / 2)


def valleys(intervals: list[Span]) -> list[Valley]:
    """The free directions left between the blocked intervals, counter-clockwise."""
    if not intervals:
        return [Valley(-math.pi, TWO_PI, None, None)]
    half_plane = math.pi - 1e-12
    for lo, hi, _ in intervals:
        if hi - lo >= half_plane:
            return []  # a point inside the clearance blocks a half-plane or more: no way on
    spans = sorted([(lo % TWO_PI, lo % TWO_PI + (hi - lo), p) for lo, hi, p in intervals])
    merged: list[list] = []  # [lo, hi, point at lo, point at hi], lo in [0, 2 pi)
    for lo, hi, p in spans:
        if merged and lo <= merged[-1][1]:
            if hi > merged[-1][1]:
                merged[-1][1], merged[-1][3] = hi, p
        else:
            merged.append([lo, hi, p, p])
    # Across 2 pi: the last interval may run on into the first ones.
    while len(merged) > 1 and merged[-1][1] >= merged[0][0] + TWO_PI:
        lo, hi, p_lo, p_hi = merged.pop()
        first = merged[0]
        first[0], first[2] = lo - TWO_PI, p_lo
        if hi - TWO_PI > first[1]:
            first[1], first[3] = hi - TWO_PI, p_hi
        while len(merged) > 1 and merged[1][0] <= first[1]:
            nxt = merged.pop(1)
            if nxt[1] > first[1]:
                first[1], first[3] = nxt[1], nxt[3]
    if merged[0][1] - merged[0][0] >= TWO_PI or (len(merged) == 1 and merged[0][1] >= merged[0][0] + TWO_PI):
        return []  # the whole circle is blocked
    out = []
    for i, (_, hi, _, p_hi) in enumerate(merged):
        nxt = merged[(i + 1) % len(merged)]
        lo_next = nxt[0] + (TWO_PI if i + 1 == len(merged) else 0.0)
        if lo_next - hi > 1e-9:
            out.append(Valley(wrap(hi), lo_next - hi, p_hi, nxt[2]))
    return out


@dataclass(frozen=True, slots=True)
class Mouth:
    """A passage: the middle of its opening, the unit axis through it, and its width."""

    x: float
    y: float
    ax: float
    ay: float
    width: float


def passage(found: list[Valley], x: float, y: float, goal: float) -> Mouth | None:
    """The narrow valley (bounded on both sides) that leads nearest the goal, within 90
    degrees of it, as a mouth: the midpoint of its two bounding points and the axis
    across the line between them, pointing away from the agent."""
    best, best_off = None, math.pi / 2
    for v in found:
        if v.width >= WIDE or v.left is None or v.right is None:
            continue
        off = abs(wrap(v.centre - goal))
        if off < best_off:
            best, best_off = v, off
    if best is None or best.left is None or best.right is None:
        return None
    return opening(best.right, best.left, x, y)


def centred(mouth: Mouth, points, clearance: float, x: float, y: float) -> Mouth | None:
    """The mouth rebuilt on its throat: of the points by the opening (within its width of
    its middle), the closest pair across the axis, one on either side, gives the midpoint
    and the axis across them (pointing away from the agent at x, y); None if the throat
    is narrower than twice `clearance` (the body and its margin do not fit)."""
    left: list[Point] = []
    right: list[Point] = []
    for px, py in points:
        if math.hypot(px - mouth.x, py - mouth.y) > mouth.width:
            continue
        (left if through(mouth, px, py)[1] >= 0.0 else right).append((px, py))
    pairs = [(math.hypot(lx - rx, ly - ry), (rx, ry), (lx, ly)) for lx, ly in left for rx, ry in right]
    if not pairs:
        return mouth
    width, right_edge, left_edge = min(pairs)
    if width < 2.0 * clearance:
        return None
    return opening(right_edge, left_edge, x, y)


def opening(right: Point, left: Point, x: float, y: float) -> Mouth | None:
    """The mouth between two edge points: their midpoint, and the axis across the line
    joining them, pointing away from (x, y)."""
    (rx, ry), (lx, ly) = right, left
    width = math.hypot(lx - rx, ly - ry)
    if width < 1e-9:
        return None
    mx, my = (rx + lx) / 2, (ry + ly) / 2
    ax, ay = (ly - ry) / width, -(lx - rx) / width
    if ax * (mx - x) + ay * (my - y) < 0:
        ax, ay = -ax, -ay
    return Mouth(mx, my, ax, ay, width)


def closed_beyond(mouth: Mouth, points, clearance: float) -> bool:
    """Whether a point lies in the lane through the mouth (within `clearance` of its axis)
    up to twice that beyond it: the valley was a pocket or a corner, not a passage."""
    for px, py in points:
        along, offset = through(mouth, px, py)
        if 0.0 < along <= 2.0 * clearance and abs(offset) < clearance:
            return True
    return False


def seen_through(mouth: Mouth, x: float, y: float, rays, beyond: float) -> bool:
    """Whether a ray of this tick crossed the mouth's opening and ran on without a return,
    or with one at least `beyond` past it: evidence of a way through, not a dead end."""
    ux, uy = mouth.ay, -mouth.ax  # along the opening
    for angle, reach, hit in rays:
        ex, ey = math.cos(angle), math.sin(angle)
        toward = ex * mouth.ax + ey * mouth.ay
        if toward <= 1e-9:
            continue
        t = ((mouth.x - x) * mouth.ax + (mouth.y - y) * mouth.ay) / toward  # where it meets the opening's line
        if t < 0.0 or t > reach or (hit and (reach - t) * toward < beyond):
            continue
        across = (x + t * ex - mouth.x) * ux + (y + t * ey - mouth.y) * uy
        if abs(across) <= mouth.width / 2:
            return True
    return False


# --- steering through, one at a time -------------------------------------------------------


def give_way(gains: ControllerGains, body: Body, k: Knowledge, goal, heading: float) -> float:
    """Turn-taking: the fraction of its speed an agent keeps behind neighbours that go first.

    A heard neighbour ahead or abreast (not behind, along `heading`) goes first if it is
    nearer the goal (by YIELD_TIE; a tie goes to the lower id): a strict order the
    neighbours compute alike from their broadcasts, so two agents never wait for each
    other and the first in the queue never waits. Behind such a neighbour the agent stops
    at `hold` (two bodies, the safety margin and PLAN_EXTRA) and keeps its full speed
    from twice that on.
    """
    hold = 2.0 * body.radius + gains.safety_margin + PLAN_EXTRA
    ex, ey = math.cos(heading), math.sin(heading)
    mine = math.hypot(goal[0] - k.x, goal[1] - k.y)
    keep = 1.0
    for nb in k.neighbours:
        nx, ny = nb.at(k.tick, body.dt)
        dx, dy = nx - k.x, ny - k.y
        d = math.hypot(dx, dy)
        if d >= 2.0 * hold or dx * ex + dy * ey < 0.0:
            continue
        theirs = math.hypot(goal[0] - k.x - dx, goal[1] - k.y - dy)
        if theirs < mine - YIELD_TIE or (abs(theirs - mine) <= YIELD_TIE and nb.id < k.id):
            keep = min(keep, max(0.0, (d - hold) / hold))
    return keep


def find_passage(
    gains: ControllerGains, body: Body, k: Knowledge, seen: dict[Cell, int], goal, nearer: float, rejected
) -> Mouth | None:
    """The passage toward the goal in the remembered returns, if any: its mouth nearer the
    goal than `nearer`, seen through by a ray, not closed just beyond, not a pocket
    found before (within a lane's width of one of `rejected`)."""
    points = visible(seen, k)
    reach = body.radius + gains.safety_margin
    mouth = passage(valleys(blocked(k.x, k.y, points, reach)), k.x, k.y, math.atan2(goal[1] - k.y, goal[0] - k.x))
    if mouth is not None:
        mouth = centred(mouth, points, reach, k.x, k.y)
    if mouth is None or math.hypot(goal[0] - mouth.x, goal[1] - mouth.y) >= nearer:
        return None
    if any(math.hypot(mouth.x - x, mouth.y - y) < 2.0 * reach for x, y, _ in rejected):
        return None
    if closed_beyond(mouth, points, reach) or not seen_through(mouth, k.x, k.y, k.rays, 2.0 * body.radius):
        return None
    return mouth


def goal_free(gains: ControllerGains, body: Body, k: Knowledge, seen: dict[Cell, int], goal) -> bool:
    """Whether the straight way toward the goal is free of remembered points (VFH+'s window)."""
    found = valleys(blocked(k.x, k.y, visible(seen, k), body.radius + gains.safety_margin))
    return any(v.contains(math.atan2(goal[1] - k.y, goal[0] - k.x)) for v in found)


def still_open(gains: ControllerGains, body: Body, k: Knowledge, seen: dict[Cell, int], mouth: Mouth) -> bool:
    """Whether what the agent now sees leaves the mouth it is heading for a passage."""
    return not closed_beyond(mouth, visible(seen, k), body.radius + gains.safety_margin)


def through(mouth: Mouth, x: float, y: float) -> tuple[float, float]:
    """(distance along the axis past the mouth, signed offset from the axis)."""
    dx, dy = x - mouth.x, y - mouth.y
    return dx * mouth.ax + dy * mouth.ay, dx * -mouth.ay + dy * mouth.ax


def passage_velocity(gains: ControllerGains, body: Body, k: Knowledge, mouth: Mouth, goal) -> tuple[float, float]:
    """The velocity that takes the agent through the mouth: pure pursuit of the axis
    PURSUIT ahead of it, at the speed the field would cruise at, less what turn-taking asks."""
    _, offset = through(mouth, k.x, k.y)
    fx = PURSUIT * mouth.ax + offset * mouth.ay  # back toward the axis: -offset along its normal
    fy = PURSUIT * mouth.ay - offset * mouth.ax
    norm = math.hypot(fx, fy)
    cruise = min(body.max_speed, gains.k_goal / gains.k_damp) if gains.k_damp > 0 else body.max_speed
    speed = cruise * give_way(gains, body, k, goal, math.atan2(mouth.ay, mouth.ax))
    return speed * fx / norm, speed * fy / norm
