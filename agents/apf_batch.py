"""The potential field's arithmetic for many agents at once, in numpy arrays: the obstacle
and agent forces, and the safety filter's common question, "does any barrier break the
command?" (`apf.control_batch`).

Every float is the scalar law's: the same elementwise operations in the same order
(numpy's + - * / and sqrt round as Python's do), a sum over sensed points or neighbours
added slot by slot in the knowledge's order (np.add.accumulate along the padded
arrays' slots, which is that loop; never np.sum, which reorders), and distances that the scalar code takes with
math.hypot taken with math.hypot (np.hypot rounds differently now and then).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import chain
from operator import attrgetter
from typing import TYPE_CHECKING

import numpy as np

from agents.interface import Knowledge, Neighbour
from agents.safety import EPS, Budget, barrier, reaches

if TYPE_CHECKING:  # the law's parameters: apf imports this module, so for the type only
    from agents.apf import Params as ControllerGains

Point = tuple[float, float]

_motion = attrgetter("x", "y", "vx", "vy", "tick")  # of a Knowledge and of a Neighbour alike


def hypot(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """math.hypot of each pair: the scalar law's floats."""
    return np.array(list(map(math.hypot, xs.tolist(), ys.tolist())), dtype=float)


def slots(rows: Sequence[Sequence], width: int | None = None) -> np.ndarray:
    """[N, width] mask of the slots the rows take (width: the longest row's, by default)."""
    counts = np.fromiter(map(len, rows), np.int64, len(rows))
    if width is None:
        width = int(counts.max()) if len(rows) else 0
    return np.arange(width) < counts[:, None]


def motions(items: Sequence) -> np.ndarray:
    """[len, 5]: x, y, vx, vy, tick of each (ticks are whole numbers, exact as floats)."""
    return np.fromiter(chain.from_iterable(map(_motion, items)), float, 5 * len(items)).reshape(len(items), 5)


def pairs(items: Sequence[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """The first and the second floats of pairs, as two arrays."""
    flat = np.fromiter(chain.from_iterable(items), float, 2 * len(items))
    return flat[0::2].copy(), flat[1::2].copy()


class Swarm:
    """What a batch of agents knows, in arrays: odometry [N]; the sensed points [N, P] (the
    IR returns, then the remembered ones the safety filter adds, zeros beyond a row's
    end); the heard neighbours [N, K] as indices into the distinct broadcast records. In
    the in-process backend one record reaches every receiver of a broadcast
    (core.onboard.Records), so each record is read once."""

    def __init__(self, knowledges: Sequence[Knowledge], sensed: Sequence[Sequence[Point]]):
        """`sensed`: each agent's points, its IR returns (`obstacle_points`) first."""
        self.x, self.y, self.vx, self.vy, self.tick = motions(knowledges).T
        self.sensed = slots(sensed)  # [N, P]
        self.own = slots([k.obstacle_points for k in knowledges])  # [N, P'], P' <= P
        self.px, self.py = np.zeros(self.sensed.shape), np.zeros(self.sensed.shape)
        taken = int(self.sensed.sum())
        if taken:
            flat = np.fromiter(chain.from_iterable(chain.from_iterable(sensed)), float, 2 * taken)
            self.px[self.sensed], self.py[self.sensed] = flat[0::2], flat[1::2]
        heard = [k.neighbours for k in knowledges]
        self.heard = slots(heard)  # [N, K]
        self.index = np.zeros(self.heard.shape, np.int64)  # [N, K]: which record
        self.records: list[Neighbour] = []
        if self.heard.any():
            flat_heard = list(chain.from_iterable(heard))
            self.records, self.index[self.heard] = distinct(flat_heard)
        self.rx, self.ry, self.rvx, self.rvy, self.rtick = motions(self.records).T

    def repelled(self, roles: tuple[str, ...]) -> np.ndarray:
        """[N, K]: the heard neighbours whose role is in `roles`."""
        repels = np.array([nb.role in roles for nb in self.records], dtype=bool)
        return self.heard & repels[self.index] if self.records else self.heard


def distinct(items: list) -> tuple[list, np.ndarray]:
    """(the distinct objects among `items`, by identity; the index of each item's among them)."""
    keys = np.fromiter(map(id, items), np.int64, len(items))
    order = keys.argsort()
    ordered = keys[order]
    first = np.empty(len(items), dtype=bool)
    first[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=first[1:])
    which = np.empty(len(items), np.int64)
    which[order] = np.cumsum(first) - 1
    return [items[i] for i in order[first].tolist()], which


def accumulate(on: np.ndarray, tx: np.ndarray, ty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, 0.0 plus the terms (tx, ty) of the slots `on`, added slot by slot in order,
    as the scalar loop adds them: np.add.accumulate is that loop (r[j] = r[j - 1] + t[j]),
    from a column of 0.0, over the terms with 0.0 in the slots not `on`. Adding 0.0 changes
    no float but -0.0, which a sum that starts at 0.0 never is."""
    n, width = on.shape
    terms = np.zeros((n, width + 1, 2))
    terms[:, 1:, 0] = np.where(on, tx, 0.0)
    terms[:, 1:, 1] = np.where(on, ty, 0.0)
    total = np.add.accumulate(terms, axis=1)[:, -1]
    return total[:, 0], total[:, 1]


def goal_force(
    gains: ControllerGains, x: np.ndarray, y: np.ndarray, gx: np.ndarray, gy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """apf.goal_force of agents at (x, y) toward goals (gx, gy)."""
    dx, dy = gx - x, gy - y
    r = hypot(dx, dy)
    scale = gains.k_goal / np.maximum(r, gains.goal_switch)
    close = r < 1e-12
    return np.where(close, 0.0, scale * dx), np.where(close, 0.0, scale * dy)


def obstacle_force(gains: ControllerGains, s: Swarm) -> tuple[np.ndarray, np.ndarray]:
    """apf.obstacle_force of every agent over its IR returns."""
    own = s.own
    if not own.shape[1]:
        return np.zeros(len(s.x)), np.zeros(len(s.x))
    dx, dy = s.x[:, None] - s.px[:, : own.shape[1]], s.y[:, None] - s.py[:, : own.shape[1]]
    r = np.full(dx.shape, np.inf)
    r[own] = hypot(dx[own], dy[own])
    on = own & (r > 1e-12) & (r <= gains.obs_influence)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # in the slots not `on`
        k = gains.k_obs / (r * r * r)
        return accumulate(on, k * dx, k * dy)


def agent_force(gains: ControllerGains, s: Swarm) -> tuple[np.ndarray, np.ndarray]:
    """apf.agent_force of every agent over its heard neighbours."""
    if gains.k_agent == 0.0 or not s.records:
        return np.zeros(len(s.x)), np.zeros(len(s.x))
    dx, dy = s.x[:, None] - s.rx[s.index], s.y[:, None] - s.ry[s.index]
    r2 = dx * dx + dy * dy
    on = s.repelled(gains.repel_roles) & (r2 > 1e-24)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # in the slots not `on`
        k = 2.0 * gains.k_agent / (r2 * r2)
        return accumulate(on, k * dx, k * dy)


def breaks(budget: Budget, s: Swarm, ux: np.ndarray, uy: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """[N]: whether a barrier breaks each agent's command (ux, uy), |u| = limit <= max_accel
    (math.hypot's): that some barrier of `safety.binding(budget, k, near, limit)` does.
    Whether any breaks it does not depend on the order they are tried in, so all are
    tried at once."""
    brake, rate, reach = budget.brake, budget.rate, budget.reach
    slack = limit / rate
    out = np.zeros(len(limit), dtype=bool)
    rows = np.flatnonzero(s.sensed.any(axis=1))
    if len(rows):
        x, y, vx, vy = s.x[rows], s.y[rows], s.vx[rows], s.vy[rows]
        receding2, c0, c1, c2 = reaches(reach, brake, rate, slack[rows])  # their floats, for many
        speed = hypot(vx, vy)
        far = c0 + speed * (c1 + speed * c2)
        closing2 = far * far
        dx, dy = x[:, None] - s.px[rows], y[:, None] - s.py[rows]
        d2 = dx * dx + dy * dy
        bound = np.where(dx * vx[:, None] + dy * vy[:, None] >= 0.0, receding2[:, None], closing2[:, None])
        i, j = np.nonzero(s.sensed[rows] & (EPS * EPS < d2) & (d2 < bound))
        c = barrier(dx[i, j], dy[i, j], vx[i], vy[i], reach, brake, rate, 1.0, np.sqrt, np.maximum)
        out[rows[i[kept_broken(c, ux[rows][i], uy[rows][i], limit[rows][i])]]] = True
    if s.records:
        pair, pair_brake = budget.pair, budget.pair_brake
        receding2, c0, c1, c2 = reaches(pair, pair_brake, rate, 2.0 * slack)  # half the share
        receding2 = receding2[:, None]
        nvx, nvy = s.rvx[s.index], s.rvy[s.index]
        age = (s.tick[:, None] - s.rtick[s.index]) * budget.dt
        dx, dy = s.x[:, None] - (s.rx[s.index] + nvx * age), s.y[:, None] - (s.ry[s.index] + nvy * age)
        d2 = dx * dx + dy * dy
        wx, wy = s.vx[:, None] - nvx, s.vy[:, None] - nvy
        w = np.abs(wx) + np.abs(wy)
        far = c0[:, None] + w * (c1[:, None] + w * c2)
        within = ~(d2 >= receding2) | (~(dx * wx + dy * wy >= 0.0) & ~(d2 >= far * far))
        i, j = np.nonzero(s.heard & within & ~(d2 <= EPS * EPS))
        c = barrier(dx[i, j], dy[i, j], wx[i, j], wy[i, j], pair, pair_brake, rate, 0.5, np.sqrt, np.maximum)
        out[i[kept_broken(c, ux[i], uy[i], limit[i])]] = True
    return out


def kept_broken(c: tuple, ux: np.ndarray, uy: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Of constraints (nx, ny, b), those that could bind within `limit` and that u breaks."""
    nx, ny, b = c
    return (b >= -limit) & (nx * ux + ny * uy < b)
