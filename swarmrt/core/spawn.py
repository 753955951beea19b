"""Where the agents start: the spawn rule of `[agents]` and the per-agent overrides."""

from __future__ import annotations

import math

import numpy as np

from swarmrt.core.schema import SPAWN_STREAM, WorldConfig


class PlacementError(ValueError):
    """The agents cannot be placed as the world file asks; `key` is the key to blame."""

    def __init__(self, key: str, value, reason: str):
        super().__init__(f"{key} = {value}: {reason}")
        self.key, self.value, self.reason = key, value, reason


SPAWN_BLOCK = 256  # random spawn: candidates drawn, and cleared of the obstacles, at once


def random_positions(cfg: WorldConfig) -> np.ndarray:
    """Rejection sampling in the spawn region: a candidate is kept if it clears every
    obstacle by the body's radius and lies `spacing` or more from every agent kept before
    it, for at most 200 N candidates.

    The candidates are drawn in blocks (the same values in the same order as one at a time)
    and cleared of the obstacles a block at once; the spacing is tested against the agents
    kept in the 5 x 5 cells of side `spacing` around the candidate only, as every other one
    is farther than that, so N agents cost O(N) rather than O(N^2) (10,000 took 13 s)."""
    a = cfg.agents
    n, spacing = a.count, a.spacing
    xmin, ymin, xmax, ymax = a.spawn_region
    rng = np.random.default_rng([cfg.world.seed, SPAWN_STREAM])
    obstacles = cfg.build_obstacles()
    positions = np.empty((n, 2))
    kept_in: dict[tuple[int, int], list[int]] = {}  # cell -> the agents kept in it
    placed, left = 0, 200 * n
    while placed < n and left > 0:
        block = rng.uniform((xmin, ymin), (xmax, ymax), size=(min(SPAWN_BLOCK, left), 2))
        left -= len(block)
        for p in block[obstacles.surface_distance(block)[0] > a.radius]:
            cx, cy = int((p[0] - xmin) // spacing), int((p[1] - ymin) // spacing)
            near = [i for dx in range(-2, 3) for dy in range(-2, 3) for i in kept_in.get((cx + dx, cy + dy), ())]
            if near and np.min(np.hypot(*(positions[near] - p).T)) < spacing:
                continue
            positions[placed] = p
            kept_in.setdefault((cx, cy), []).append(placed)
            placed += 1
            if placed == n:
                break
    if placed < n:
        raise PlacementError("agents.spawn_region", list(a.spawn_region), f"could not place {n} agents {spacing} apart")
    return positions


def initial_poses(cfg: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Start positions (N,2) and headings (N,) from the spawn rule and per-agent overrides."""
    a = cfg.agents
    n = a.count
    xmin, ymin, xmax, ymax = a.spawn_region
    if a.spawn == "grid":
        cols = int(math.floor((xmax - xmin) / a.spacing)) + 1
        rows = int(math.floor((ymax - ymin) / a.spacing)) + 1
        if cols * rows < n:
            raise PlacementError(
                "agents.spawn_region",
                list(a.spawn_region),
                f"holds {cols * rows} agents at spacing {a.spacing}, not {n}",
            )
        idx = np.arange(n)
        # Fill columns nearest the region's low-x edge first, centred vertically.
        used_rows = min(rows, n)
        y0 = ymin + (ymax - ymin - (used_rows - 1) * a.spacing) / 2
        positions = np.column_stack([xmin + (idx // used_rows) * a.spacing, y0 + (idx % used_rows) * a.spacing])
    elif a.spawn == "random":
        positions = random_positions(cfg)
    else:
        positions = np.zeros((n, 2))
    headings = np.zeros(n)
    if a.heading_spread > 0:
        headings = np.random.default_rng([cfg.world.seed, SPAWN_STREAM, 1]).uniform(
            -a.heading_spread / 2, a.heading_spread / 2, n
        )
    have_start = np.zeros(n, dtype=bool)
    for ov in a.override:
        if ov.start is not None:
            positions[ov.id] = ov.start
            have_start[ov.id] = True
        if ov.heading is not None:
            headings[ov.id] = ov.heading
    if a.spawn == "list" and not have_start.all():
        raise PlacementError(
            "agents.spawn", "'list'", f"agents {np.flatnonzero(~have_start).tolist()[:10]} have no override with start"
        )
    obstacles = cfg.build_obstacles()
    distance, _ = obstacles.surface_distance(positions)
    blocked = np.flatnonzero(distance < a.radius)
    if blocked.size:
        i = int(blocked[0])
        starts = [(k, ov.start) for k, ov in enumerate(a.override) if ov.id == i and ov.start]
        if starts:  # the last override with a start is the one that placed the agent
            k, start = starts[-1]
            where, value = f"agents.override.{k}.start", list(start)
        else:
            where, value = "agents.spawn_region", list(a.spawn_region)
        raise PlacementError(
            where,
            value,
            f"agent {i} starts at {positions[i].round(3).tolist()}, inside or touching an obstacle or wall (clearance {distance[i]:.3f} m < radius {a.radius})",
        )
    return positions, headings
