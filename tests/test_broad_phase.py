"""The grid broad phase changes no result: batched queries equal scalar references exactly.

Random worlds (circles, point obstacles, walls and polygons, agents anywhere, coincident
ones included) are queried through the grid (core/grid.py, forced on with SMALL = 0) and
with every pair as a candidate (SMALL huge), and compared element for element with the
references in scalar_reference.py, which look at every obstacle and body one at a time.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import scalar_reference as ref
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmrt.config.world import parse_world
from swarmrt.core import geometry, grid, physics
from swarmrt.core.geometry import Obstacles, nearest_bodies, wall_rectangle, wrap_angle
from swarmrt.core.grid import CellLists, canonical
from swarmrt.core.messages import Cmd, encode
from swarmrt.core.physics import Neighbours, pairs_within, radio_links
from swarmrt.core.sensing import SensorSpec, ring_bearings, sense_all
from swarmrt.core.world_model import WorldModel

EXAMPLES = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
NO_NOISE_RNG = np.random.default_rng(0)


@contextlib.contextmanager
def broad_phase(small: int):
    """Run with grid.SMALL = small: 0 always uses the cells (and so do the small-swarm paths'
    queries, ray casts, surface distances and neighbour searches that otherwise test every
    pair at once), a huge value never does."""
    saved = grid.SMALL, geometry._DENSE_PAIRS, geometry._DENSE_SURFACE, physics.DENSE_PAIRS
    grid.SMALL = small
    if not small:
        geometry._DENSE_PAIRS = geometry._DENSE_SURFACE = physics.DENSE_PAIRS = 0
    try:
        yield
    finally:
        grid.SMALL, geometry._DENSE_PAIRS, geometry._DENSE_SURFACE, physics.DENSE_PAIRS = saved


MODES = (0, 10**12)  # through the grid; every pair a candidate


def coordinate(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def worlds(draw, max_agents: int = 25):
    """(Obstacles, positions (N, 2), headings (N,)) of a small random world."""
    width, height = draw(coordinate(2.0, 12.0)), draw(coordinate(2.0, 12.0))
    x, y = coordinate(-1.0, width + 1.0), coordinate(-1.0, height + 1.0)
    circles = draw(st.lists(st.tuples(x, y, st.one_of(st.just(0.0), coordinate(0.0, 1.5))), max_size=5))
    walls = draw(st.lists(st.tuples(x, y, x, y, coordinate(0.01, 0.5)), max_size=3))
    polygons = [wall_rectangle(w[:2], w[2:4], w[4]) for w in walls if (w[0], w[1]) != (w[2], w[3])]
    polygons += [np.array(p) for p in draw(st.lists(st.lists(st.tuples(x, y), min_size=3, max_size=6), max_size=3))]
    obstacles = Obstacles.build((0.0, 0.0, width, height), circles, polygons)
    agents = draw(
        st.lists(st.tuples(coordinate(-0.5, width + 0.5), coordinate(-0.5, height + 0.5)), max_size=max_agents)
    )
    # Some agents share a position: coincident bodies must not trip the grid either.
    agents += agents[: draw(st.integers(0, 2))]
    headings = draw(st.lists(coordinate(-math.pi, math.pi), min_size=len(agents), max_size=len(agents)))
    return obstacles, ref.as_array(agents), np.array(headings, dtype=float)


reaches = st.one_of(st.just(0.0), coordinate(0.0, 4.0))


@EXAMPLES
@given(worlds(), reaches, coordinate(0.0, 0.5), st.integers(1, 8))
def test_cast_rays_equal_the_reference(world, max_range, body_radius, rays):
    obstacles, pos, headings = world
    angles = headings[:, None] + ring_bearings(rays)
    ux, uy = np.cos(angles), np.sin(angles)
    bodies = pos.tolist()
    expected = [
        [ref.cast_ray(obstacles, *pos[n], ux[n, r], uy[n, r], max_range, bodies, body_radius, n) for r in range(rays)]
        for n in range(len(pos))
    ]
    for small in MODES:
        with broad_phase(small):
            hits = obstacles.cast_rays(pos, angles, max_range, pos, body_radius, np.arange(len(pos)))
        np.testing.assert_array_equal(hits, np.array(expected).reshape(len(pos), rays))


@EXAMPLES
@given(worlds(), st.one_of(reaches, st.just(math.inf)))
def test_surface_distance_equals_the_reference(world, max_range):
    obstacles, pos, _ = world
    expected = [ref.surface_distance(obstacles, *p, max_range) for p in pos.tolist()]
    for small in MODES:
        with broad_phase(small):
            distance, closest = obstacles.surface_distance(pos, max_range)
            contained = obstacles.contains(pos)
        np.testing.assert_array_equal(distance, [d for d, _ in expected])
        np.testing.assert_array_equal(closest, ref.as_array([at for _, at in expected]))
        unbounded = [ref.surface_distance(obstacles, *p)[0] < 0.0 for p in pos.tolist()]
        assert contained.tolist() == unbounded


@EXAMPLES
@given(worlds(), reaches, coordinate(0.0, 0.5))
def test_nearest_points_and_bodies_equal_the_reference(world, max_range, body_radius):
    obstacles, pos, _ = world
    points = [ref.nearest_points(obstacles, *p, max_range) for p in pos.tolist()]
    bodies = [ref.nearest_bodies(*p, pos.tolist(), body_radius, max_range, n) for n, p in enumerate(pos.tolist())]
    for small in MODES:
        with broad_phase(small):
            owner, found = obstacles.nearest_points(pos, max_range)
            body_owner, body_found = nearest_bodies(pos, pos, body_radius, max_range, np.arange(len(pos)))
        assert owner.tolist() == [n for n, pts in enumerate(points) for _ in pts]
        np.testing.assert_array_equal(found, ref.as_array([p for pts in points for p in pts]))
        assert body_owner.tolist() == [n for n, pts in enumerate(bodies) for _ in pts]
        np.testing.assert_array_equal(body_found, ref.as_array([p for pts in bodies for p in pts]))


@EXAMPLES
@given(worlds(), st.sampled_from(["ir_ring", "range_bearing"]), coordinate(0.0, 3.0), coordinate(0.0, 0.4))
def test_sense_all_equals_the_reference(world, model, sensing_range, body_radius):
    obstacles, pos, headings = world
    spec = SensorSpec(model, 6, sensing_range, 0.0, 0.0, body_radius)
    reach = sensing_range + body_radius
    angles = headings[:, None] + ring_bearings(6)
    ux, uy = np.cos(angles), np.sin(angles)
    ranges, offsets = [], []
    for n, p in enumerate(pos.tolist()):
        if model == "ir_ring":
            hits = [
                ref.cast_ray(obstacles, *p, ux[n, r], uy[n, r], reach, pos.tolist(), body_radius, n) for r in range(6)
            ]
            ranges += [max(h - body_radius, 0.0) for h in hits]
        else:
            found = ref.nearest_points(obstacles, *p, reach) + ref.nearest_bodies(
                *p, pos.tolist(), body_radius, reach, n
            )
            for fx, fy in found:
                dx, dy = fx - p[0], fy - p[1]
                ranges.append(max(math.sqrt(dx * dx + dy * dy) - body_radius, 0.0))
                offsets.append((dx, dy, headings[n]))
    for small in MODES:
        with broad_phase(small):
            readings = sense_all(spec, obstacles, pos, headings, NO_NOISE_RNG)
        assert len(readings) == len(pos)
        np.testing.assert_array_equal(readings.ranges, ranges)
        if model == "range_bearing":
            dx, dy, heading = np.array(offsets).reshape(-1, 3).T
            np.testing.assert_array_equal(readings.bearings, wrap_angle(np.arctan2(dy, dx) - heading))


@EXAMPLES
@given(worlds(max_agents=40), st.one_of(reaches, st.just(math.inf)), st.lists(st.booleans(), min_size=45, max_size=45))
def test_contact_pairs_and_radio_links_equal_the_reference(world, distance, alive_flags):
    _, pos, _ = world
    alive = np.array(alive_flags[: len(pos)], dtype=bool)
    expected_radio = ref.radio_lists(pos.tolist(), distance, alive.tolist())
    for small in MODES:
        with broad_phase(small):
            if math.isfinite(distance):
                i, j = pairs_within(pos, distance)
                assert list(zip(i.tolist(), j.tolist())) == ref.close_pairs(pos.tolist(), distance)
            links = radio_links(pos, distance, alive)
        assert links.lists() == expected_radio


@EXAMPLES
@given(worlds(max_agents=40), reaches, st.lists(st.booleans(), min_size=45, max_size=45))
def test_one_wide_neighbour_search_answers_every_narrower_query(world, distance, alive_flags):
    """The tick's shared search gives the radio, the sensors and the contacts what their own would."""
    obstacles, pos, headings = world
    alive = np.array(alive_flags[: len(pos)], dtype=bool)
    spec = SensorSpec("ir_ring", 8, distance, 0.0, 0.0, 0.1)
    near = Neighbours.of(pos, max(2 * distance, spec.body_reach()))
    for small in MODES:
        with broad_phase(small):
            i, j = near.within(distance, lower=True)
            assert list(zip(i.tolist(), j.tolist())) == list(zip(*(a.tolist() for a in pairs_within(pos, distance))))
            assert radio_links(pos, distance, alive, near).lists() == radio_links(pos, distance, alive).lists()
            for model in ("ir_ring", "range_bearing"):
                spec = SensorSpec(model, 8, distance, 0.0, 0.0, 0.1)
                bodies = near.within(spec.body_reach(), inclusive=True)
                shared = sense_all(spec, obstacles, pos, headings, NO_NOISE_RNG, bodies)
                alone = sense_all(spec, obstacles, pos, headings, NO_NOISE_RNG)
                np.testing.assert_array_equal(shared.ranges, alone.ranges)
                np.testing.assert_array_equal(shared.bearings, alone.bearings)


@EXAMPLES
@given(worlds(), st.randoms(use_true_random=False))
def test_results_do_not_depend_on_the_agents_order(world, random):
    obstacles, pos, headings = world
    perm = np.array(random.sample(range(len(pos)), len(pos)), dtype=int)  # new k is old perm[k]
    with broad_phase(0):
        spec = SensorSpec("ir_ring", 8, 1.5, 0.0, 0.0, 0.2)
        ranges = sense_all(spec, obstacles, pos, headings, NO_NOISE_RNG).ranges.reshape(-1, 8)
        permuted = sense_all(spec, obstacles, pos[perm], headings[perm], NO_NOISE_RNG).ranges.reshape(-1, 8)
        np.testing.assert_array_equal(permuted, ranges[perm])
        alive = np.ones(len(pos), dtype=bool)
        links, permuted_links = radio_links(pos, 1.5, alive).lists(), radio_links(pos[perm], 1.5, alive).lists()
        assert [sorted(perm[j] for j in ids) for ids in permuted_links] == [links[k] for k in perm]
        pairs = {tuple(sorted(p)) for p in zip(*pairs_within(pos, 0.4))}
        permuted_pairs = {tuple(sorted(perm[k] for k in p)) for p in zip(*pairs_within(pos[perm], 0.4))}
        assert permuted_pairs == pairs


BOXES = st.lists(
    st.tuples(coordinate(-5, 5), coordinate(-5, 5), coordinate(0, 3), coordinate(0, 3)), min_size=1, max_size=20
)
QUERY_POINTS = st.lists(st.tuples(coordinate(-8, 8), coordinate(-8, 8)), max_size=20)


@EXAMPLES
@given(BOXES, QUERY_POINTS, coordinate(0.0, 3.0), coordinate(0.0, 4.0))
def test_cell_lists_find_every_box_within_reach(boxes, points, reach, cell):
    boxes = np.array([(x, y, x + w, y + h) for x, y, w, h in boxes])
    points = ref.as_array(points)
    with broad_phase(0):
        query, item = CellLists(boxes, cell).near(points, reach)
    assert np.all(np.diff(query) >= 0)  # grouped by query
    found = set(zip(query.tolist(), item.tolist()))
    for q, (px, py) in enumerate(points.tolist()):
        for k, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
            if x0 - reach <= px <= x1 + reach and y0 - reach <= py <= y1 + reach:
                assert (q, k) in found
    order = canonical(query, item, len(boxes))
    assert list(zip(query[order].tolist(), item[order].tolist())) == sorted(found)


@EXAMPLES
@given(BOXES, QUERY_POINTS, coordinate(0.0, 3.0), coordinate(0.0, 4.0))
def test_the_cell_table_and_the_sorted_keys_find_the_same_candidates(boxes, points, reach, cell):
    """A grid of few cells per item looks its cells up in a table: the same pairs, in the same order."""
    boxes = np.array([(x, y, x + w, y + h) for x, y, w, h in boxes])
    found = []
    saved = grid.DENSE_PER_ITEM
    try:
        for dense in (0, 1000):  # never a table; one for all but the finest grids
            grid.DENSE_PER_ITEM = dense
            with broad_phase(0):
                for cells in (CellLists(boxes, cell), CellLists.of_points(boxes[:, :2], cell)):
                    found += [np.concatenate(cells.near(ref.as_array(points), reach))]
    finally:
        grid.DENSE_PER_ITEM = saved
    half = len(found) // 2
    assert all(np.array_equal(a, b) for a, b in zip(found[:half], found[half:]))


def random_world(n: int, seed: int) -> str:
    rng = np.random.default_rng(seed)
    obstacles = "".join(
        f'[[obstacles]]\nkind = "circle"\ncenter = [{x:.3f}, {y:.3f}]\nradius = {r:.3f}\n'
        for x, y, r in zip(rng.uniform(4, 9, 6), rng.uniform(0.5, 11.5, 6), rng.uniform(0.1, 0.6, 6))
    )
    return f"""
[world]
bounds = [0.0, 0.0, 12.0, 12.0]
seed = {seed}
[agents]
count = {n}
radius = 0.15
spawn = "grid"
spawn_region = [0.5, 0.5, 2.5, 11.5]
spacing = 0.35
[sensors]
count = 8
range = 1.0
noise = 0.02
dropout = 0.1
[comms]
range = 1.5
[mission]
goal = [11.0, 6.0]
[[obstacles]]
kind = "polygon"
points = [[5.0, 5.0], [6.0, 5.2], [5.4, 6.4]]
{obstacles}"""


def test_world_model_is_identical_with_and_without_the_grid():
    """Truth, senses (noisy, with dropout) and events of a crowded run, tick by tick."""
    cfg = parse_world(random_world(120, 3))
    logs = []
    for small in MODES:
        with broad_phase(small):
            model, log, contacts = WorldModel(cfg), [], 0
            rng = np.random.default_rng(5)
            for _ in range(30):
                log.append(encode(model.truth()))
                log += [encode(s) for s in model.senses()]
                push = np.column_stack([np.full(model.n, 2.0), np.zeros(model.n)]) + rng.normal(0, 2, (model.n, 2))
                for i in range(model.n):
                    model.command(Cmd(model.tick, i, push[i].tolist()))
                log += [encode(e) for e in model.step()]
                contacts += len(model.contact_pairs) + len(model.contact_obstacle)
            logs.append(log)
            assert contacts > 0  # the run exercised the contact code
    assert logs[0] == logs[1]
