"""The small-swarm paths change no result: every (ray, candidate), (point, obstacle) and body
pair tested at once, the early answer of a contact search with nothing near and the
integration of a swarm whose bodies all move give the floats the general paths give.

Each is forced off (broad_phase(0): the dense thresholds and grid.SMALL at 0) and on, and
compared bit for bit; the ray casts and surface distances also with the scalar reference.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import scalar_reference as ref
from hypothesis import assume, given
from hypothesis import strategies as st
from test_broad_phase import EXAMPLES, broad_phase, coordinate, reaches, worlds

from swarmrt.config.world import load_world
from swarmrt.core import geometry
from swarmrt.core.messages import Cmd, encode
from swarmrt.core.physics import BodyLimits, BodyState, Neighbours, integrate, resolve_contacts
from swarmrt.core.sensing import ring_bearings
from swarmrt.core.world_model import WorldModel


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


@EXAMPLES
@given(worlds(), reaches, coordinate(0.0, 0.5), st.integers(1, 8), st.booleans())
def test_dense_ray_casts_equal_the_sparse_ones_and_the_reference(world, max_range, body_radius, rays, own):
    obstacles, pos, headings = world
    angles = headings[:, None] + ring_bearings(rays)
    self_index = np.arange(len(pos)) if own else None
    dense_bodies = obstacles.cast_rays(pos, angles, max_range, pos, body_radius, self_index)
    dense_alone = obstacles.cast_rays(pos, angles, max_range)
    with broad_phase(0):
        sparse_bodies = obstacles.cast_rays(pos, angles, max_range, pos, body_radius, self_index)
        sparse_alone = obstacles.cast_rays(pos, angles, max_range)
    assert same_bits(dense_bodies, sparse_bodies)
    assert same_bits(dense_alone, sparse_alone)
    ux, uy = np.cos(angles), np.sin(angles)
    expected = [
        [ref.cast_ray(obstacles, *pos[n], ux[n, r], uy[n, r], max_range) for r in range(rays)] for n in range(len(pos))
    ]
    np.testing.assert_array_equal(dense_alone, np.array(expected).reshape(len(pos), rays))


@EXAMPLES
@given(worlds(), reaches, coordinate(0.0, 0.5), st.integers(0, 2**32 - 1))
def test_dense_ray_casts_take_the_given_body_pairs_as_the_sparse_ones_do(world, max_range, body_radius, seed):
    """Any pairs, even too few: the dense cast tests exactly the bodies the sparse one does."""
    obstacles, pos, headings = world
    angles = headings[:, None] + ring_bearings(4)
    i, j = Neighbours.of(pos, 2 * max_range + 2 * body_radius + 1.0).within(max_range + 2 * body_radius + 1.0)
    keep = np.random.default_rng(seed).random(len(i)) < 0.7
    pairs = i[keep], j[keep]
    dense = obstacles.cast_rays(pos, angles, max_range, pos, body_radius, np.arange(len(pos)), pairs)
    with broad_phase(0):
        sparse = obstacles.cast_rays(pos, angles, max_range, pos, body_radius, np.arange(len(pos)), pairs)
    assert same_bits(dense, sparse)


def test_a_dense_ray_cast_with_nothing_in_reach_misses_on_every_ray():
    obstacles = geometry.Obstacles.build((0.0, 0.0, 20.0, 20.0), [(15.0, 15.0, 1.0)])
    pos = np.array([[5.0, 5.0], [9.0, 5.0]])
    hits = obstacles.cast_rays(pos, np.zeros((2, 3)), 1.0, pos, 0.1, np.arange(2))
    assert hits.shape == (2, 3) and np.isinf(hits).all()


@EXAMPLES
@given(worlds(), st.one_of(reaches, st.just(math.inf)))
def test_dense_surface_distances_equal_the_sparse_ones_and_the_reference(world, max_range):
    obstacles, pos, _ = world
    distance, closest = obstacles.surface_distance(pos, max_range)
    with broad_phase(0):
        sparse_distance, sparse_closest = obstacles.surface_distance(pos, max_range)
    assert same_bits(distance, sparse_distance)
    assert same_bits(closest, sparse_closest)
    expected = [ref.surface_distance(obstacles, *p, max_range) for p in pos.tolist()]
    np.testing.assert_array_equal(distance, [d for d, _ in expected])
    np.testing.assert_array_equal(closest.reshape(-1, 2), ref.as_array([at for _, at in expected]))


@EXAMPLES
@given(worlds(), coordinate(0.0, 0.3))
def test_contact_search_with_nothing_near_answers_as_the_full_search(world, max_range):
    obstacles, pos, _ = world
    distance, closest = obstacles.surface_distance(pos, max_range)
    for n, p in enumerate(pos.tolist()):
        d, at = ref.surface_distance(obstacles, *p, max_range)
        assert same_bits(distance[n : n + 1], np.array([d]))
        assert same_bits(closest[n], np.array(at, dtype=float))


@EXAMPLES
@given(worlds(), coordinate(0.0, 0.3), st.integers(0, 2**32 - 1))
def test_no_point_of_a_free_cell_has_a_surface_within_reach(world, max_range, seed):
    """The contact search's table of free cells: every point of a free cell, its corners
    included, has nothing within max_range, so answering for it without the search is exact."""
    obstacles, _, _ = world
    edges_x, edges_y, free = obstacles._free_cells(max_range)
    assume(free.any())  # a world with no free cell tests nothing
    i, j = free.nonzero()
    rng = np.random.default_rng(seed)
    for k in rng.permutation(len(i))[:20]:
        x0, x1, y0, y1 = edges_x[i[k] - 1], edges_x[i[k]], edges_y[j[k] - 1], edges_y[j[k]]
        points = [(x0, y0), (x1, y1), (x0, y1), (x1, y0), (rng.uniform(x0, x1), rng.uniform(y0, y1))]
        for x, y in points:
            assert ref.surface_distance(obstacles, x, y, max_range)[0] == math.inf


def test_a_swarm_in_free_cells_is_answered_without_the_search(monkeypatch):
    obstacles = geometry.Obstacles.build((0.0, 0.0, 20.0, 20.0), [(15.0, 15.0, 1.0)])
    pos = np.array([[5.0, 5.0], [9.0, 5.0]])
    assert obstacles._free_points(pos, 0.2).all()
    by = np.array([[15.0, 13.9], [19.9, 5.0], [25.0, 5.0]])  # by the circle, by a wall, out of the bounds
    assert not obstacles._free_points(by, 0.2).any()

    def searched(*args):
        raise AssertionError("the broad phase was asked")

    monkeypatch.setattr(geometry.Obstacles, "_grid", searched)
    distance, closest = obstacles.surface_distance(pos, 0.2)
    assert np.isinf(distance).all() and np.isnan(closest).all()


MODELS = ("double_integrator", "differential_drive", "car")


@EXAMPLES
@given(st.sampled_from(MODELS), st.integers(1, 12), st.integers(0, 2**32 - 1))
def test_integrating_some_bodies_moves_each_as_integrating_all_does(model, n, seed):
    rng = np.random.default_rng(seed)
    state = BodyState(rng.uniform(0, 5, (n, 2)), rng.normal(0, 1, (n, 2)), rng.uniform(-3, 3, n), rng.normal(0, 1, n))
    control = rng.normal(0, 2, (n, 2))
    limits = BodyLimits(model, 0.1, 1.0, 3.0, 0.3, 0.6, 0.05)
    every = integrate(state, control, limits, np.ones(n, dtype=bool))
    some = rng.random(n) < 0.5
    part = integrate(state, control, limits, some)
    for name in ("pos", "vel", "theta", "speed"):
        moved, kept, old = getattr(every, name), getattr(part, name), getattr(state, name)
        assert same_bits(kept[some], moved[some])
        assert same_bits(kept[~some], old[~some])


WORLDS = Path(__file__).resolve().parent.parent / "worlds"


def world_hash(world_file: str, agents: int, ticks: int) -> str:
    model = WorldModel(load_world(WORLDS / world_file, agents=agents))
    h = hashlib.sha256()
    rng = np.random.default_rng(1)
    for _ in range(ticks):
        for sense in model.senses():
            h.update(encode(sense))
        for i in range(agents):
            model.command(Cmd(model.tick, i, rng.normal(0, 2, 2).tolist()))
        h.update(encode(model.truth()))
        model.step()
    return h.hexdigest()


def test_a_small_swarm_senses_and_moves_as_through_the_general_paths():
    for world_file, agents in (("corridor.toml", 8), ("robots/kilobot.toml", 6)):
        fast = world_hash(world_file, agents, 40)
        with broad_phase(0):
            assert world_hash(world_file, agents, 40) == fast


@EXAMPLES
@given(worlds(), coordinate(0.0, 0.3))
def test_surface_search_skips_exactly_the_points_in_free_cells(world, max_range):
    """Only the points outside free cells are searched, and their answers are the reference's."""
    obstacles, pos, _ = world
    free = obstacles._free_points(pos, max_range)
    searched = []
    search = obstacles._surface_search

    def recorded(points, reach):
        searched.append(points.copy())
        return search(points, reach)

    object.__setattr__(obstacles, "_surface_search", recorded)
    distance, closest = obstacles.surface_distance(pos, max_range)
    if len(pos) and free.all():
        assert searched == []
    else:
        assert len(searched) == 1 and same_bits(searched[0], pos[~free])
    for n, p in enumerate(pos.tolist()):
        d, at = ref.surface_distance(obstacles, *p, max_range)
        assert same_bits(distance[n : n + 1], np.array([d]))
        assert same_bits(closest[n], np.array(at, dtype=float))


class Searched(Exception):
    """The obstacles' surface search was asked."""


def test_a_contact_search_with_no_pair_and_every_body_in_free_cells_searches_no_surface(monkeypatch):
    obstacles = geometry.Obstacles.build((0.0, 0.0, 20.0, 20.0), [(15.0, 15.0, 1.0)])
    state = BodyState(np.array([[5.0, 5.0], [9.0, 5.0]]), np.ones((2, 2)), np.zeros(2), np.zeros(2))
    near = Neighbours.of(state.pos, 1.0)

    def searched(*args):
        raise Searched

    monkeypatch.setattr(geometry.Obstacles, "_surface_search", searched)
    moved, pairs, touching = resolve_contacts(state, obstacles, 0.1, near=near)
    assert pairs == [] and touching == []
    assert same_bits(moved.pos, state.pos) and same_bits(moved.vel, state.vel)
    with pytest.raises(Searched):  # a body by the circle is looked at
        resolve_contacts(
            BodyState(np.array([[15.0, 13.95]]), np.ones((1, 2)), np.zeros(1), np.zeros(1)), obstacles, 0.1
        )


@EXAMPLES
@given(st.integers(0, 12), st.floats(0.0, 3.0), st.integers(0, 2**32 - 1))
def test_neighbours_at_their_own_reach_are_all_of_them(n, reach, seed):
    """within(reach, inclusive) hands back the search's own pairs, the ones the test would keep."""
    pos = np.random.default_rng(seed).uniform(0, 4, (n, 2))
    near = Neighbours.of(pos, reach)
    i, j = near.within(reach, inclusive=True)
    assert i is near.i and j is near.j
    keep = near.d2 <= reach * reach
    assert keep.all()
    none_i, none_j = near.within(0.0)  # no pair is nearer than 0: empty views, not gathered copies
    assert none_i.base is not None and none_j.base is not None and len(none_i) == len(none_j) == 0
    lower_i, lower_j = near.within(reach, inclusive=True, lower=True)
    assert same_bits(lower_i, near.i[near.i < near.j]) and same_bits(lower_j, near.j[near.i < near.j])


def test_a_swarm_all_moving_fast_takes_its_headings_from_the_velocities(monkeypatch):
    rng = np.random.default_rng(3)
    state = BodyState(rng.uniform(0, 5, (6, 2)), rng.normal(0, 1, (6, 2)), rng.uniform(-3, 3, 6), np.zeros(6))
    control = rng.normal(0, 2, (6, 2))
    limits = BodyLimits("double_integrator", 0.1, 1.0, 3.0, 0.3, 0.6, 0.05)
    monkeypatch.setattr(np, "flatnonzero", lambda *a: pytest.fail("the headings were indexed"))
    moved = integrate(state, control, limits, np.ones(6, dtype=bool))
    assert (np.hypot(moved.vel[:, 0], moved.vel[:, 1]) > 1e-9).all()
    assert same_bits(moved.theta, np.arctan2(moved.vel[:, 1], moved.vel[:, 0]))


def test_a_fifty_agent_ring_cast_with_its_body_pairs_takes_the_matrices_and_their_floats(monkeypatch):
    """The dense cast's size is its matrices' (origins x segments and circles, the body pairs
    given), not rays x candidates: 50 agents of a corridor take it, with the sparse path's floats."""
    model = WorldModel(load_world(WORLDS / "corridor.toml", agents=50))
    pos, pairs = model.state.pos, model.neighbours().within(model.body_reach, inclusive=True)
    angles = model.state.theta[:, None] + ring_bearings(8)
    with broad_phase(0):
        sparse = model.obstacles.cast_rays(pos, angles, 1.5, pos, 0.15, np.arange(50), pairs)
    monkeypatch.setattr(geometry.Obstacles, "_cast_sparse", lambda *a: pytest.fail("cast through the grid"))
    dense = model.obstacles.cast_rays(pos, angles, 1.5, pos, 0.15, np.arange(50), pairs)
    assert np.isfinite(dense).any() and same_bits(dense, sparse)
