"""RunAnalysis's running minima (clearance, obstacle distance, separation) skip the agents that
cannot lower them; these tests hold them bit for bit to the all-agents-every-tick computation."""

from __future__ import annotations

import functools
import math

import numpy as np
from conftest import ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.config.world import load_world
from swarmrt.core.analysis import RunAnalysis, SeparationMinimum, largest_closed, largest_linked, square_distances_all
from swarmrt.core.messages import Truth, WorldInfo
from swarmrt.core.world_model import WorldModel

WORLDS = ("clutter.toml", "corridor.toml", "slalom.toml")


@functools.cache
def world_info(world: str, n: int) -> WorldInfo:
    return WorldModel(load_world(ROOT / "worlds" / world, agents=n)).info()


def walk(info: WorldInfo, seed: int, ticks: int, scale: float, jump: float) -> list[np.ndarray]:
    """Positions (n, 2) per tick: a random walk over the bounds and a little beyond, with
    jumps (respawns) and agents on one spot."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = info.bounds
    n = info.agents
    pos = np.column_stack([rng.uniform(x0 - 1, x1 + 1, n), rng.uniform(y0 - 1, y1 + 1, n)])
    out = []
    for _ in range(ticks):
        pos = pos + rng.normal(0.0, scale, (n, 2)) * rng.uniform(0, 1, (n, 1))
        moved = rng.random(n) < jump
        pos[moved] = np.column_stack([rng.uniform(x0, x1, moved.sum()), rng.uniform(y0, y1, moved.sum())])
        if n > 1 and rng.random() < 0.1:
            pos[1] = pos[0]
        out.append(pos.copy())
    return out


def fed(info: WorldInfo, walk_pos: list[np.ndarray], batch: int | None = None) -> RunAnalysis:
    """`batch`: how much pending work evaluates the minima, and how many ticks of truths are
    measured at once (None: the defaults)."""
    analysis = RunAnalysis(info)
    if batch is not None:
        analysis.obstacle_minimum.BATCH = analysis.separation_minimum.BATCH = analysis.batch_ticks = batch
    for k, pos in enumerate(walk_pos):
        analysis.add_truth(truth_at(k, info.dt, pos))
    return analysis


def truth_at(k: int, dt: float, pos: np.ndarray) -> Truth:
    n = len(pos)
    x, y = pos.T.tolist()
    return Truth(k, k * dt, list(range(n)), x, y, [0.0] * n, [0.0] * n, [0.0] * n, [], [])


def straightforward(info: WorldInfo, walk_pos: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, float]:
    """Every agent's distance and every pair's, every tick."""
    obstacles = RunAnalysis(info).obstacles
    distance_min = np.full(info.agents, np.inf)
    clearance_min = np.full(info.agents, np.inf)
    separation = math.inf
    for pos in walk_pos:
        distance, _ = obstacles.surface_distance(pos)
        distance_min = np.minimum(distance_min, distance)
        clearance_min = np.minimum(clearance_min, distance - info.agent_radius)
        if len(pos) > 1:
            separation = min(separation, pair_minimum(pos))
    return distance_min, clearance_min, separation


def pair_minimum(pos: np.ndarray) -> float:
    """The least distance between two agents at one tick, from every pair."""
    diff = pos[:, None, :] - pos[None, :, :]
    d2 = np.einsum("ijk,ijk->ij", diff, diff)
    np.fill_diagonal(d2, np.inf)
    return float(np.sqrt(d2.min()))


def assert_same(info: WorldInfo, walk_pos: list[np.ndarray], batch: int | None = None) -> None:
    analysis = fed(info, walk_pos, batch)
    distance_min, clearance_min, separation = straightforward(info, walk_pos)
    assert np.array_equal(analysis.min_obstacle_distance, distance_min)
    assert np.array_equal(analysis.min_clearance, clearance_min)
    assert analysis.min_separation == separation


@settings(max_examples=60, deadline=None)
@given(
    world=st.sampled_from(WORLDS),
    n=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    ticks=st.integers(1, 60),
    scale=st.sampled_from([0.0, 0.01, 0.05, 0.3, 2.0]),
    jump=st.sampled_from([0.0, 0.02]),
    batch=st.sampled_from([None, 1, 7, 40]),
)
def test_running_minima_equal_every_agent_every_tick(world, n, seed, ticks, scale, jump, batch):
    info = world_info(world, n)
    assert_same(info, walk(info, seed, ticks, scale, jump), batch)


def test_a_crowded_walk_equals_every_agent_every_tick():
    """Many agents, many ticks, small steps: most are skipped, none wrongly."""
    info = world_info("corridor.toml", 50)
    assert_same(info, walk(info, 7, 400, 0.02, 0.001))


def test_minima_read_while_running_equal_every_agent_every_tick():
    """Reading a minimum evaluates what is pending; later ticks go on from there."""
    info = world_info("slalom.toml", 6)
    walk_pos = walk(info, 3, 90, 0.05, 0.02)
    analysis = RunAnalysis(info)
    for k, pos in enumerate(walk_pos):
        analysis.add_truth(truth_at(k, info.dt, pos))
        if k % 7 == 0:
            distance_min, _, separation = straightforward(info, walk_pos[: k + 1])
            assert np.array_equal(analysis.min_obstacle_distance, distance_min)
            assert analysis.min_separation == separation


def test_a_tick_with_a_nan_or_inf_position_spoils_that_ticks_pair_minimum_only():
    """A corrupt log's truth: as when every tick is evaluated on its own, a nan distance makes
    that tick's pair minimum nan, which lowers nothing; the other ticks count."""
    info = world_info("corridor.toml", 5)
    walk_pos = walk(info, 11, 120, 0.05, 0.0)
    for k, agent, value in ((40, 2, np.nan), (77, 1, np.inf)):
        walk_pos[k] = walk_pos[k].copy()
        walk_pos[k][agent] = value
    with np.errstate(invalid="ignore"):  # inf - inf
        expected = math.inf
        for pos in walk_pos:
            expected = min(expected, pair_minimum(pos))
        for batch in (1, 7, 512):
            separation = SeparationMinimum(5)
            separation.BATCH = batch
            previous = None
            for pos in walk_pos:
                separation.add(pos[None], None if previous is None else np.hypot(*(pos - previous).T)[None])
                previous = pos
            assert separation.minimum == expected


def test_a_truth_with_a_non_finite_state_or_the_wrong_size_is_dropped_and_counted():
    """A rogue world's or a corrupt log's truth: nothing in it is measured (the obstacle
    distances of a nan position were an IndexError deep in the geometry), and the summary
    counts it among the rejected messages; the rest of the run is analysed as without it."""
    info = world_info("corridor.toml", 6)
    walk_pos = walk(info, 5, 90, 0.05, 0.0)
    clean = fed(info, walk_pos)
    analysis = RunAnalysis(info)
    for k, pos in enumerate(walk_pos):
        analysis.add_truth(truth_at(k, info.dt, pos))
        if k in (30, 31, 32):  # a bad truth for the next tick, before the good one
            bad = pos.copy()
            bad[k % 6] = (np.nan, np.inf, -np.inf)[k - 30]
            analysis.add_truth(truth_at(k + 1, info.dt, bad) if k != 32 else truth_at(k + 1, info.dt, pos[:4]))
    assert analysis.unusable_truths == 3
    assert analysis.summary()["rejected_messages"] == clean.summary()["rejected_messages"] + 3
    assert np.array_equal(analysis.min_obstacle_distance, clean.min_obstacle_distance)
    assert analysis.min_separation == clean.min_separation


def groups_by_union_find(near: np.ndarray) -> int:
    """The largest connected group, by merging linked agents' groups one link at a time."""
    group = list(range(len(near)))

    def root(i: int) -> int:
        while group[i] != i:
            i = group[i]
        return i

    for i, j in zip(*np.nonzero(near)):
        group[root(int(i))] = root(int(j))
    sizes = [root(i) for i in range(len(near))]
    return max((sizes.count(r) for r in set(sizes)), default=0)


@settings(max_examples=80, deadline=None)
@given(n=st.integers(0, 45), seed=st.integers(0, 2**32 - 1), reach=st.floats(0.0, 6.0))
def test_the_largest_group_is_the_union_find_one_by_closure_and_by_search(n, seed, reach):
    """Up to CLOSURE_AGENTS agents the links' closure answers, above them a search: both
    find the union-find's largest group."""
    pos = np.random.default_rng(seed).uniform(0.0, 10.0, (n, 2))
    near = square_distances_all(pos) <= reach * reach
    assert largest_linked(near) == groups_by_union_find(near)
    assert largest_closed(near) == groups_by_union_find(near)
