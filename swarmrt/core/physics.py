"""Rigid-body dynamics of the swarm: integration, contacts, and keeping bodies apart.

Pure functions over arrays of all agents, so the world process and the in-process
backend integrate identically.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from swarmrt.core.geometry import Obstacles
from swarmrt.core.grid import CellLists, canonical

CONTACT_SLOP = 1e-9  # overlaps smaller than this are rounding, not contact
DENSE_PAIRS = 1 << 14  # up to this many body pairs, a neighbour search tests them all at once


@dataclass(frozen=True)
class BodyLimits:
    model: str
    radius: float
    max_speed: float
    max_accel: float
    wheelbase: float
    max_steer: float
    dt: float
    axle: float = 0.05  # differential_drive: distance between the wheels (m)


@dataclass
class BodyState:
    """Positions (N,2), velocities (N,2), headings (N,), car speeds (N,)."""

    pos: np.ndarray
    vel: np.ndarray
    theta: np.ndarray
    speed: np.ndarray


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of v down to at most `limit` in length, keeping their direction (v itself
    when no row is longer)."""
    return _clipped(v, limit, np.hypot(v[:, 0], v[:, 1]))


def _clipped(v: np.ndarray, limit: float, norm: np.ndarray) -> np.ndarray:
    """clip_norm of rows v whose lengths are `norm`; v itself when none is over."""
    over = norm > limit
    if not over.any():  # every scale would be 1.0, and v * 1.0 is v
        return v
    return v * np.where(over, limit / np.maximum(norm, 1e-300), 1.0)[:, None]


def integrate(state: BodyState, control: np.ndarray, limits: BodyLimits, moving: np.ndarray) -> BodyState:
    """Advance every moving body one dt under its command (zero-order hold)."""
    dt = limits.dt
    m: slice | np.ndarray = slice(None) if moving.all() else moving  # a view, not copies, when all move
    if limits.model == "double_integrator":
        return _double_integrator(state, control[m], limits, m)
    pos, vel, theta, speed = state.pos.copy(), state.vel.copy(), state.theta.copy(), state.speed.copy()
    if limits.model == "differential_drive":
        _drive(pos, vel, theta, control, limits, m)
    else:
        # The seed's car: x' = V cos(th) cos(phi), y' = V sin(th) cos(phi), th' = V/L sin(phi).
        wanted = np.clip(control[m, 0], -limits.max_speed, limits.max_speed)
        step = limits.max_accel * dt
        v = speed[m] + np.clip(wanted - speed[m], -step, step)
        phi = np.clip(control[m, 1], -limits.max_steer, limits.max_steer)
        th = state.theta[m]  # the old headings: theta[m] is written below, and may be a view
        pos[m, 0] += v * np.cos(th) * np.cos(phi) * dt
        pos[m, 1] += v * np.sin(th) * np.cos(phi) * dt
        turned = th + v / limits.wheelbase * np.sin(phi) * dt
        theta[m] = np.arctan2(np.sin(turned), np.cos(turned))
        speed[m] = v
        vel[m, 0] = v * np.cos(th) * np.cos(phi)
        vel[m, 1] = v * np.sin(th) * np.cos(phi)
    return BodyState(pos, vel, theta, speed)


def _double_integrator(state: BodyState, control, limits: BodyLimits, m: slice | np.ndarray) -> BodyState:
    """integrate for point masses: the moving bodies (m) under their commands `control`; when
    all move, their new positions and velocities are the arrays computed, not copies."""
    dt = limits.dt
    accel = clip_norm(control, limits.max_accel)
    old_vel = state.vel[m]
    free_vel = old_vel + accel * dt
    speed = np.hypot(free_vel[:, 0], free_vel[:, 1])
    new_vel = _clipped(free_vel, limits.max_speed, speed)
    if new_vel is not free_vel:
        # Where max_speed binds, the acceleration actually applied is the one that reaches
        # new_vel; integrating the commanded one would move the body faster than max_speed.
        limited = (new_vel != free_vel).any(axis=1)
        accel = np.where(limited[:, None], (new_vel - old_vel) / dt, accel)
        speed = np.hypot(new_vel[:, 0], new_vel[:, 1])
    moved = state.pos[m] + old_vel * dt + 0.5 * accel * dt * dt
    fast = speed > 1e-9
    if isinstance(m, np.ndarray):  # some move: the others keep their state
        pos, vel = state.pos.copy(), state.vel.copy()
        pos[m], vel[m] = moved, new_vel
        idx = np.flatnonzero(m)[fast]
    elif fast.all():  # every body heads along its velocity
        return BodyState(moved, new_vel, np.arctan2(new_vel[:, 1], new_vel[:, 0]), state.speed.copy())
    else:
        pos, vel, idx = moved, new_vel, np.flatnonzero(fast)
    theta = state.theta.copy()
    theta[idx] = np.arctan2(vel[idx, 1], vel[idx, 0])
    return BodyState(pos, vel, theta, state.speed.copy())


def wheel_limited(control: np.ndarray, max_speed: float, axle: float) -> tuple[np.ndarray, np.ndarray]:
    """Commands (v, omega) as the wheels can drive them: wheel speeds v -+ omega axle/2, and
    where either exceeds max_speed both scale down together, keeping the path's curvature."""
    v, w = control[:, 0], control[:, 1]
    fastest = np.maximum(np.abs(v - 0.5 * axle * w), np.abs(v + 0.5 * axle * w))
    scale = np.where(fastest > max_speed, max_speed / np.maximum(fastest, 1e-300), 1.0)
    return v * scale, w * scale


def _drive(pos, vel, theta, control, limits: BodyLimits, m: slice | np.ndarray) -> None:
    """Differential drive, in place: the exact arc of constant (v, omega) over dt (a straight
    line where omega is ~0). Kinematic: the wheels reach the commanded speed within a tick."""
    v, w = wheel_limited(control[m], limits.max_speed, limits.axle)
    dt = limits.dt
    th = theta[m]
    turned = th + w * dt
    straight = np.abs(w) < 1e-12
    safe_w = np.where(straight, 1.0, w)
    dx = np.where(straight, v * np.cos(th) * dt, v / safe_w * (np.sin(turned) - np.sin(th)))
    dy = np.where(straight, v * np.sin(th) * dt, v / safe_w * (np.cos(th) - np.cos(turned)))
    pos[m, 0] += dx
    pos[m, 1] += dy
    heading = np.arctan2(np.sin(turned), np.cos(turned))
    theta[m] = heading
    vel[m, 0] = v * np.cos(heading)
    vel[m, 1] = v * np.sin(heading)


@dataclass(frozen=True, eq=False)
class Neighbours:
    """Every ordered index pair (i != j), ascending, of bodies whose centres are within `reach`,
    with its squared distance: one grid pass that narrower queries of the same positions filter
    (the radio, the sensors' bodies, the contacts), each getting the pairs and floats its own
    pass would. The test is symmetric to the bit: (i, j) is in if and only if (j, i) is."""

    reach: float
    i: np.ndarray  # (K,)
    j: np.ndarray  # (K,)
    d2: np.ndarray  # (K,)

    @staticmethod
    def of(pos: np.ndarray, reach: float) -> Neighbours:
        """Found through a grid, so memory grows with the pairs, not N²; for few bodies every
        pair is tested at once (the grid's candidates are a superset of these, so the pairs and
        floats are the same)."""
        if len(pos) * len(pos) <= DENSE_PAIRS:
            dx = pos[:, 0, None] - pos[:, 0]
            dy = pos[:, 1, None] - pos[:, 1]
            d2 = dx * dx + dy * dy
            within = d2 <= reach * reach
            within.ravel()[:: len(pos) + 1] = False  # the diagonal: a body is no neighbour of itself
            i, j = within.nonzero()  # row by row: ascending (i, j)
            return Neighbours(reach, i, j, d2[i, j])
        i, j = CellLists.of_points(pos, reach).near(pos, reach)
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        d2 = dx * dx + dy * dy
        keep = np.flatnonzero((d2 <= reach * reach) & (i != j))
        keep = keep[canonical(i[keep], j[keep], len(pos))]
        return Neighbours(reach, i[keep], j[keep], d2[keep])

    def within(self, distance: float, inclusive: bool = False, lower: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The pairs (i < j if `lower`) closer than `distance` (or at it, if `inclusive`)."""
        if not distance <= self.reach:
            raise ValueError(f"neighbours within {self.reach} cannot answer for {distance}")
        if inclusive and distance == self.reach:  # every pair passes the test that found it
            i, j = self.i, self.j
        else:
            d2 = self.d2
            keep = (d2 <= distance * distance if inclusive else d2 < distance * distance).nonzero()[0]
            if not len(keep):  # no pair this near (most contact searches): no arrays to gather
                return self.i[:0], self.j[:0]
            i, j = self.i[keep], self.j[keep]
        if lower:
            below = (i < j).nonzero()[0]
            i, j = i[below], j[below]
        return i, j


def pairs_within(pos: np.ndarray, distance: float, inclusive: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i < j), ascending, of bodies whose centres are closer than `distance`
    (or at it, if `inclusive`)."""
    return Neighbours.of(pos, distance).within(distance, inclusive, lower=True)


def resolve_contacts(
    state: BodyState, obstacles: Obstacles, radius: float, iterations: int = 3, near: Neighbours | None = None
) -> tuple[BodyState, list[tuple[int, int]], list[int]]:
    """Push overlapping bodies apart and out of obstacles; return the contacts found.

    Velocity components into a contact are removed, so bodies slide along walls and
    each other instead of passing through. `near` (Neighbours of state.pos, if the caller
    has them) spares the first pass its grid.
    """
    pos, vel, speed = state.pos.copy(), state.vel.copy(), state.speed.copy()
    agent_contacts: set[tuple[int, int]] = set()
    obstacle_contacts: set[int] = set()
    contact = 2 * radius - CONTACT_SLOP
    for k in range(iterations):
        moved = False
        i, j = near.within(contact, lower=True) if k == 0 and near is not None else pairs_within(pos, contact)
        if i.size:
            moved = True
            agent_contacts.update(zip(i.tolist(), j.tolist()))
            delta = pos[i] - pos[j]
            dist = np.hypot(delta[:, 0], delta[:, 1])
            normal = np.where(dist[:, None] > 1e-12, delta / np.maximum(dist, 1e-12)[:, None], np.array([1.0, 0.0]))
            push = 0.5 * (2 * radius - dist)
            np.add.at(pos, i, normal * push[:, None])
            np.add.at(pos, j, -normal * push[:, None])
            closing = np.einsum("ij,ij->i", vel[i] - vel[j], normal)
            approach = np.minimum(closing, 0.0) * 0.5
            np.add.at(vel, i, -normal * approach[:, None])
            np.add.at(vel, j, normal * approach[:, None])
        dist, closest = obstacles.surface_distance(pos, radius)
        hit = (dist < radius - CONTACT_SLOP).nonzero()[0]
        if hit.size:
            moved = True
            obstacle_contacts.update(hit.tolist())
            away = pos[hit] - closest[hit]
            norm = np.hypot(away[:, 0], away[:, 1])
            # A centre inside the obstacle points the other way from its closest surface point.
            sign = np.where(dist[hit] < 0, -1.0, 1.0)
            normal = sign[:, None] * away / np.maximum(norm, 1e-12)[:, None]
            pos[hit] = closest[hit] + normal * radius
            into = np.minimum(np.einsum("ij,ij->i", vel[hit], normal), 0.0)
            vel[hit] -= normal * into[:, None]
        if not moved:
            break
    if state.speed.any():
        touching = sorted(obstacle_contacts | {k for pair in agent_contacts for k in pair})
        speed[touching] = np.hypot(vel[touching, 0], vel[touching, 1]) * np.sign(speed[touching])
    return BodyState(pos, vel, state.theta.copy(), speed), sorted(agent_contacts), sorted(obstacle_contacts)


@dataclass(frozen=True, eq=False)
class RadioLinks:
    """Who is physically within radio range of whom: both alive, i != j, distance <= range.

    Agent i's neighbours are ids[starts[i]:starts[i + 1]], ascending (O(N·k) memory).
    """

    starts: np.ndarray  # (N + 1,)
    ids: np.ndarray  # (K,)

    @staticmethod
    def none(n: int) -> RadioLinks:
        return RadioLinks(np.zeros(n + 1, dtype=np.int64), np.empty(0, dtype=np.int64))

    def of(self, i: int) -> list[int]:
        """Agent i's neighbours as a list of ints."""
        return self.ids[self.starts[i] : self.starts[i + 1]].tolist()

    def lists(self) -> list[list[int]]:
        """Every agent's neighbours as a list of ints."""
        ids = self.ids.tolist()
        bounds = self.starts.tolist()
        return [ids[lo:hi] for lo, hi in itertools.pairwise(bounds)]


def radio_links(pos: np.ndarray, comms_range: float, alive: np.ndarray, near: Neighbours | None = None) -> RadioLinks:
    """The radio medium at this instant: RadioLinks of the live bodies at positions pos
    (`near`: their Neighbours, if the caller has them)."""
    a, b = (near or Neighbours.of(pos, comms_range)).within(comms_range, inclusive=True)
    if not alive.all():
        live = np.flatnonzero(alive[a] & alive[b])
        a, b = a[live], b[live]
    return RadioLinks(np.searchsorted(a, np.arange(len(pos) + 1)), b)


def in_radio_range(pos: np.ndarray, comms_range: float, alive: np.ndarray) -> np.ndarray:
    """(N,N) bool: j is physically within radio range of i (both alive, i != j); for drawing."""
    links = radio_links(pos, comms_range, alive)
    within = np.zeros((len(pos), len(pos)), dtype=bool)
    within[np.repeat(np.arange(len(pos)), np.diff(links.starts)), links.ids] = True
    return within
