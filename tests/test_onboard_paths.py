"""The decision's short cuts give what the plain definitions give: records built through
their slots (agents.interface.slot_init), the IR readings, the unexplained returns, the
neighbours kept while unchanged (swarmrt.core.onboard)."""

from __future__ import annotations

import dataclasses
import functools
import math
import pickle

import pytest
from conftest import ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.apf import Memory, State
from agents.interface import Knowledge, Neighbour
from swarmrt.config.world import load_world
from swarmrt.core.messages import Nbr, Sense
from swarmrt.core.onboard import BODY_MATCH, Onboard, unexplained_points

INF = math.inf


def test_a_record_built_through_its_slots_is_a_frozen_dataclass_as_before():
    nb = Neighbour(1, 2, 0.5, 0.25, 0.0, 1.0, 0.1, "worker")
    assert nb == Neighbour(id=1, tick=2, x=0.5, y=0.25, vx=0.0, vy=1.0, heading=0.1, role="worker")
    assert hash(nb) == hash(Neighbour(1, 2, 0.5, 0.25, 0.0, 1.0, 0.1, "worker"))
    assert pickle.loads(pickle.dumps(nb)) == nb and dataclasses.replace(nb, x=2.0).x == 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        nb.x = 3.0  # type: ignore[misc]
    with pytest.raises(TypeError, match="missing 1 required positional argument: 'role'"):
        Neighbour(1, 2, 0.5, 0.25, 0.0, 1.0, 0.1)  # type: ignore[call-arg]
    k = Knowledge(0, "worker", 3, 0.15, 0.0, 0.0, 0.0, 0.0, 0.0, (), None, None, ())
    assert (k.mission, k.goal_radius, k.slot, k.ranges, k.rays) == ("goal", 0.0, None, (), ())  # the defaults
    state = State()  # the factories run once per instance
    assert state.memory == Memory() and state.near == {} and state.near is not State().near


def brain(sensor: str = "ir_ring") -> Onboard:
    cfg = load_world(ROOT / "worlds/corridor.toml", agents=3)
    cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, model=sensor))
    return Onboard(cfg, 1)


@functools.cache
def reader(sensor: str) -> Onboard:
    """A brain for `readings` alone (which changes nothing on it), loaded once per sensor."""
    return brain(sensor)


def reference_readings(b: Onboard, s: Sense):
    """Onboard.readings as first written: one loop over the rays."""
    radius = b.body.radius
    free = radius + b.ir_range if b.ir_range is not None else INF
    points, rays = [], []
    for r, bearing in zip(s.ranges, s.bearings):
        a = s.theta + bearing
        if r != INF:
            d = r + radius
            points.append((s.x + d * math.cos(a), s.y + d * math.sin(a)))
            if b.ir_range is not None:
                rays.append((a, d, True))
        elif b.ir_range is not None:
            rays.append((a, free, False))
    return tuple(points), tuple(rays)


ranges = st.lists(st.one_of(st.just(INF), st.floats(0.0, 1.0)), min_size=0, max_size=16)


@settings(max_examples=200, deadline=None)
@given(ranges, st.floats(-math.pi, math.pi), st.sampled_from(["ir_ring", "range_bearing"]))
def test_readings_are_the_floats_of_one_loop_over_the_rays(rs, theta, sensor):
    b = reader(sensor)
    bearings = [2.0 * math.pi * i / max(len(rs), 1) for i in range(len(rs))]
    s = Sense(5, 0.25, 1, 2.0, 3.0, theta, 0.0, 0.0, rs, bearings, [])
    assert b.readings(s) == reference_readings(b, s)


def reference_unexplained(points, neighbours, tick, dt, radius):
    """Every point checked against every neighbour's centre, all worked out first."""
    reach2 = (radius + max(BODY_MATCH * radius, 0.02)) ** 2
    ages = [(tick - nb.tick) * dt for nb in neighbours]
    centres = [(nb.x + nb.vx * age, nb.y + nb.vy * age) for nb, age in zip(neighbours, ages)]
    return tuple(p for p in points if all((p[0] - cx) ** 2 + (p[1] - cy) ** 2 > reach2 for cx, cy in centres))


coordinate = st.floats(-1.0, 1.0)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(coordinate, coordinate), max_size=6),
    st.lists(st.tuples(coordinate, coordinate, st.floats(-1.0, 1.0), st.integers(0, 3)), max_size=8),
)
def test_unexplained_points_are_those_no_centre_explains(points, bodies):
    neighbours = [Neighbour(i, 10 - age, x, y, v, -v, 0.0, "worker") for i, (x, y, v, age) in enumerate(bodies)]
    assert unexplained_points(points, neighbours, 10, 0.05, 0.15) == reference_unexplained(
        points, neighbours, 10, 0.05, 0.15
    )


def test_the_neighbours_kept_while_unchanged_are_those_heard_in_id_order():
    b = brain()
    timeout = b.timeout_ticks

    def know(tick, heard):
        s = Sense(tick, tick * 0.05, 1, 2.0, 2.0, 0.0, 0.0, 0.0, [INF], [0.0], [0, 2, 3], heard)
        return [(nb.id, nb.tick) for nb in b.know(s).neighbours]

    first = [Nbr(0, 1, 4, 3.0, 2.0, 0.0, 0.0, 0.0, "worker"), Nbr(3, 1, 4, 1.0, 2.0, 0.0, 0.0, 0.0, "worker")]
    assert know(5, first) == [(0, 4), (3, 4)]
    assert know(6, [Nbr(2, 1, 5, 1.0, 1.0, 0.0, 0.0, 0.0, "worker")]) == [(0, 4), (2, 5), (3, 4)]
    assert know(7, []) == [(0, 4), (2, 5), (3, 4)]  # nothing new: the same
    assert know(8, [Nbr(0, 2, 7, 3.0, 2.0, 0.0, 0.0, 0.0, "worker")]) == [(0, 7), (2, 5), (3, 4)]  # a newer record
    assert know(5 + timeout, []) == [(0, 7), (2, 5)]  # 3 forgotten
    assert know(8 + timeout, []) == []
