"""Unit tests of the safety filter (agents/safety.py) and the passage planner
(agents/gap.py): the quadratic program against brute force, the barrier against hand
values and a simulated approach, the car's speed interval, the remembered returns, the
polar histogram, passages and turn-taking. Pure functions only: no processes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import apf, gap, safety
from agents.apf import Params as ControllerGains
from agents.interface import Body, Knowledge, Neighbour

G = ControllerGains(escape="none", safety_margin=0.1, safety_brake=0.5, safety_rate=5.0)
BODY = Body(radius=0.15, model="double_integrator", max_speed=1.0, max_accel=2.0, wheelbase=0.1, max_steer=0.8, dt=0.05)
CAR = dataclasses.replace(BODY, model="unicycle")


def know(x=0.0, y=0.0, *, vx=0.0, vy=0.0, theta=0.0, points=(), neighbours=(), rays=(), tick=0) -> Knowledge:
    return Knowledge(
        id=3,
        role="follower",
        tick=tick,
        t=tick * BODY.dt,
        x=x,
        y=y,
        theta=theta,
        vx=vx,
        vy=vy,
        obstacle_points=tuple(points),
        goal=(10.0, 0.0),
        leader=None,
        neighbours=tuple(neighbours),
        rays=tuple(rays),
    )


def nb(i, x, y, vx=0.0, vy=0.0, tick=0) -> Neighbour:
    return Neighbour(i, tick, x, y, vx, vy, 0.0, "follower")


def filtered(k: Knowledge, u, near=None, g=G, body=BODY):
    return safety.filter_accel(g, body, k, near or {}, u)


# --- the quadratic program ------------------------------------------------------------------


def test_no_constraint_binding_leaves_the_command_as_it_was():
    u = (0.3, -0.2)
    assert safety.closest_feasible(u, [(1.0, 0.0, -1.0)], 2.0) == u
    assert filtered(know(points=[(5.0, 0.0)]), u) is u  # far point: the very same tuple


def test_one_half_plane_projects_onto_its_line():
    # n = (1, 0), b = 0.5: the closest point of x >= 0.5 to (-1, 0.3) is (0.5, 0.3)
    assert safety.closest_feasible((-1.0, 0.3), [(1.0, 0.0, 0.5)], 2.0) == pytest.approx((0.5, 0.3))


def test_two_half_planes_meet_at_their_corner():
    s = math.sqrt(0.5)
    cs = [(1.0, 0.0, 0.2), (s, s, 0.8)]  # x >= 0.2 and (x + y)/sqrt2 >= 0.8
    # from (-1, 0.5) either projection alone breaks the other constraint: the corner
    x = safety.closest_feasible((-1.0, 0.5), cs, 5.0)
    assert x == pytest.approx((0.2, 0.8 / s - 0.2))


def test_the_disc_bounds_the_command():
    # x >= 1.5 inside |x| <= 2, from (1, 1.9): the boundary point (1.5, sqrt(4 - 2.25))
    x = safety.closest_feasible((1.0, 1.9), [(1.0, 0.0, 1.5)], 2.0)
    assert x == pytest.approx((1.5, math.sqrt(4.0 - 2.25)))


def test_infeasible_constraints_are_violated_as_little_as_possible():
    # x >= 1 and x <= -1 cannot both hold: the least worst violation is 1, at x = 0
    x = safety.closest_feasible((0.7, 0.4), [(1.0, 0.0, 1.0), (-1.0, 0.0, 1.0)], 2.0)
    assert x[0] == pytest.approx(0.0, abs=1e-9)
    # beyond the disc: x >= 3 with |x| <= 2 gives the disc's farthest point along +x
    assert safety.closest_feasible((0.0, 1.0), [(1.0, 0.0, 3.0)], 2.0) == pytest.approx((2.0, 0.0))


half_planes = st.lists(
    st.tuples(st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5)).map(lambda t: (math.cos(t[0]), math.sin(t[0]), t[1])),
    min_size=1,
    max_size=6,
)
points_2d = st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5))


@settings(max_examples=150, deadline=None)
@given(half_planes, points_2d)
def test_the_program_is_exact_against_brute_force(cs, u):
    """Feasible: no sampled feasible point is nearer u. Infeasible: none violates less."""
    radius = 2.0
    x = safety.closest_feasible(u, cs, radius)
    assert math.hypot(*x) <= radius + 1e-9
    rng = np.random.default_rng(0)
    r = radius * np.sqrt(rng.random(20000))
    a = rng.uniform(-math.pi, math.pi, 20000)
    sample = np.column_stack([r * np.cos(a), r * np.sin(a)])
    n = np.array([c[:2] for c in cs])
    b = np.array([c[2] for c in cs])
    violation = (b[None, :] - sample @ n.T).max(axis=1)
    worst = max(c[2] - (c[0] * x[0] + c[1] * x[1]) for c in cs)
    if worst <= 1e-9:  # a feasible optimum: nothing feasible is closer
        feasible = sample[violation <= 0.0]
        if len(feasible):
            assert np.hypot(*(feasible - u).T).min() >= math.hypot(x[0] - u[0], x[1] - u[1]) - 1e-9
    else:  # no feasible point: the worst violation is the least there is
        assert violation.min() >= worst - 1e-6
        assert not (violation <= 0.0).any()


def test_the_program_is_deterministic():
    cs = [(0.6, 0.8, 0.3), (-1.0, 0.0, 0.1), (0.0, -1.0, 0.4)]
    assert safety.closest_feasible((1.0, 1.0), cs, 2.0) == safety.closest_feasible((1.0, 1.0), cs, 2.0)


# --- the barrier --------------------------------------------------------------------------


def test_barrier_by_hand():
    # A point 0.5 m ahead (+x), closing at 1 m/s; margin D = 0.25, A = 0.5 * 2 = 1:
    # s = sqrt(2 * 1 * 0.25), d' = -1, h = s - 1; n = (-1, 0); no sideways speed.
    nx, ny, b = safety.barrier(-0.5, 0.0, 1.0, 0.0, 0.25, 1.0, 5.0, 1.0)
    s = math.sqrt(0.5)
    assert (nx, ny) == pytest.approx((-1.0, 0.0))
    assert b == pytest.approx(-5.0 * (s - 1.0) + 1.0 / s)


def test_filter_brakes_toward_a_wall_and_keeps_the_sideways_part():
    # Heading at 1 m/s for a point 0.8 m ahead, nominal: thrust ahead-left.
    k = know(vx=1.0, points=[(0.8, 0.0)])
    u = (1.2, 0.9)
    ux, uy = filtered(k, u)
    _, _, b = safety.barrier(-0.8, 0.0, 1.0, 0.0, 0.25, 1.0, 5.0, 1.0)
    assert b > 0.0 and -ux == pytest.approx(b)  # braking, exactly on the barrier's boundary
    assert uy == pytest.approx(0.9)  # the least change: the part along the wall stays
    # Too close to brake within max_accel: the least violation, full braking along n.
    assert filtered(know(vx=1.0, points=[(0.45, 0.0)]), u) == pytest.approx((-BODY.max_accel, 0.0))


def test_a_simulated_approach_never_crosses_the_margin():
    """A point mass pushed at full thrust straight at a wall stops short of the margin."""
    x, v = 0.0, 1.0
    wall = 2.0
    closest = math.inf
    for tick in range(200):
        k = know(x=x, vx=v, points=[(wall, 0.0)], tick=tick)
        ux, _ = filtered(k, (BODY.max_accel, 0.0))
        ux = max(-BODY.max_accel, min(BODY.max_accel, ux))
        v = max(-1.0, min(1.0, v + ux * BODY.dt))
        x += v * BODY.dt
        closest = min(closest, wall - x)
    assert closest >= BODY.radius + G.safety_margin - 0.01
    assert closest <= BODY.radius + G.safety_margin + 0.05  # and it does get there


def test_heard_neighbours_and_unheard_bodies_both_hold_the_agent_off():
    # Closing head-on at 1 m/s each, 0.7 m apart: the pair barrier brakes.
    head_on = know(vx=1.0, neighbours=[nb(1, 0.7, 0.0, vx=-1.0)])
    assert filtered(head_on, (1.0, 0.0))[0] < 0.0
    # The same body unheard (its broadcast lost) but seen by the ring: the IR point brakes.
    seen = know(vx=1.0, points=[(0.55, 0.0)])
    assert filtered(seen, (1.0, 0.0))[0] < 0.0


@settings(max_examples=200, deadline=None)
@given(
    st.floats(0.05, 1.0),  # margin (a body radius at least)
    st.floats(0.1, 10.0),  # braking a
    st.floats(0.5, 20.0),  # rate
    st.floats(0.0, 6.0),  # limit
    st.floats(-math.pi, math.pi),  # bearing of the offset
    st.floats(-math.pi, math.pi),  # direction of the relative velocity
    st.floats(0.0, 3.0),  # relative speed
)
def test_no_barrier_beyond_its_reach_can_bind(margin, a, rate, limit, bearing, heading, speed):
    """The filter skips an offset beyond its reach without its barrier: there the barrier
    must not bind (b < -limit), closing (by the L1 bound on |w|) or not."""
    slack = limit / rate
    receding2, c0, c1, c2 = safety.reaches(margin, a, rate, slack)
    wx, wy = speed * math.cos(heading), speed * math.sin(heading)
    closing = math.cos(bearing) * wx + math.sin(bearing) * wy < 0.0
    w = abs(wx) + abs(wy)
    far = c0 + w * (c1 + w * c2) if closing else math.sqrt(receding2)
    if closing:  # the polynomial is not below its closed form (receding: the barrier below decides)
        assert far >= margin + ((w + slack) ** 2 + a * w / rate) / a
    d = far * (1.0 + 1e-9)
    _, _, b = safety.barrier(d * math.cos(bearing), d * math.sin(bearing), wx, wy, margin, a, rate, 1.0)
    assert b <= -limit + 1e-9


def test_the_budget_is_worked_out_once_per_gains_and_body():
    budget = safety.budget_of(G, BODY)
    assert safety.budget_of(G, BODY) is budget
    wider = dataclasses.replace(G, safety_margin=0.2)
    assert safety.budget_of(wider, BODY).reach == BODY.radius + 0.2
    assert safety.budget_of(G, BODY) is budget  # the first pair is still kept
    assert budget.pair == BODY.radius + G.safety_margin + BODY.radius
    assert budget.pair_brake == 2.0 * G.safety_brake * BODY.max_accel


def test_seed_point_masses_have_no_filter():
    unlimited = dataclasses.replace(BODY, max_accel=math.inf)
    assert not safety.active(G, unlimited)
    assert not safety.active(dataclasses.replace(G, safety=False), BODY)
    u = (5.0, 0.0)
    assert safety.filter_accel(G, unlimited, know(vx=1.0, points=[(0.2, 0.0)]), {}, u) is u


# --- the car ------------------------------------------------------------------------------


def test_car_speed_is_held_within_braking_of_the_point_ahead():
    k = know(theta=0.0, points=[(0.75, 0.0)])
    lo, hi = safety.speed_limits(safety.budget_of(G, CAR), CAR, k, {}, 0.0)
    assert hi == pytest.approx(math.sqrt(2.0 * 1.0 * (0.75 - 0.25)))
    assert lo == -CAR.max_speed  # nothing behind
    speed, steer = safety.filter_car(safety.budget_of(G, CAR), CAR, k, {}, 1.0, 0.3, 0.1)
    assert speed == pytest.approx(hi) and steer == 0.3


def test_blocked_car_backs_up_turning_the_other_way():
    k = know(theta=0.0, points=[(0.24, 0.0)])  # a wall inside the margin, straight ahead
    speed, steer = safety.filter_car(safety.budget_of(G, CAR), CAR, k, {}, 0.5, 0.6, 0.1)
    assert speed == pytest.approx(-0.1) and steer == -0.6


# --- what the filter remembers --------------------------------------------------------------


def test_a_corner_seen_before_is_still_kept_clear_of():
    body = BODY
    seen = know(points=[(0.5, 0.3)], tick=0)
    near = safety.recall({}, body, seen)
    later = know(x=0.1, vx=1.0, tick=5)  # the ring no longer sees it
    near = safety.recall(near, body, later)
    assert [(x, y) for x, y, _ in near.values()] == [(0.5, 0.3)]
    assert safety.sensed(later, near) == [(0.5, 0.3)]
    # forgotten after NEAR_S, or when a ray of this tick passes it freely
    assert not safety.recall(near, body, know(x=0.1, tick=5 + round(safety.NEAR_S / body.dt) + 1))
    ray = (math.atan2(0.3, 0.4), 1.15, False)
    assert not safety.recall(near, body, know(x=0.1, rays=[ray], tick=6))


def test_a_return_on_a_heard_neighbour_is_not_remembered():
    k = know(points=[(0.35, 0.0)], neighbours=[nb(1, 0.5, 0.0)])
    assert safety.recall({}, BODY, k) == {}


def test_a_memory_with_nothing_new_or_forgotten_is_kept_as_it_was():
    near = safety.recall({}, BODY, know(points=[(0.5, 0.3)], tick=0))
    assert safety.recall(near, BODY, know(x=0.05, tick=1)) is near  # the same dict: no new state


def test_a_neighbour_is_placed_where_its_broadcast_puts_it():
    """The filter's neighbour loop places a neighbour inline: as `Neighbour.at` does."""
    heard = nb(1, 0.9, 0.1, vx=-1.0, vy=0.2, tick=3)  # heard 4 ticks ago, moving on since
    k = know(vx=1.0, neighbours=[heard], tick=7)
    ox, oy = heard.at(k.tick, BODY.dt)
    reach = BODY.radius + G.safety_margin
    brake = 2.0 * G.safety_brake * BODY.max_accel
    expected = safety.barrier(
        k.x - ox, k.y - oy, k.vx - heard.vx, k.vy - heard.vy, reach + BODY.radius, brake, G.safety_rate, 0.5
    )
    assert list(safety.binding(safety.budget_of(G, BODY), k, {}, BODY.max_accel)) == [expected]


# --- the polar histogram and passages -------------------------------------------------------


def test_valleys_are_what_the_blocked_intervals_leave():
    deg = math.radians
    spans = [(deg(-30), deg(0), (1.0, 0.0)), (deg(-5), deg(30), (1.0, 1.0)), (deg(170), deg(190), (-1.0, 0.0))]
    found = gap.valleys(spans)
    assert [(round(math.degrees(v.start)), round(math.degrees(v.width))) for v in found] == [(-170, 140), (30, 140)]
    wrapped = gap.valleys([(deg(350), deg(370), (1.0, 0.0)), (deg(100), deg(120), (0.0, 1.0))])
    assert sorted((round(math.degrees(v.start)), round(math.degrees(v.width))) for v in wrapped) == [
        (10, 90),
        (120, 230),
    ]
    assert gap.valleys([]) and gap.valleys([])[0].width == pytest.approx(2 * math.pi)
    assert gap.valleys([(0.0, math.pi, (1.0, 0.0))]) == []  # a point inside the clearance


def wall_with_gap(gap_low=9.65, gap_high=10.35, x=12.0):
    """Points of a wall along x from y = 8 to 12 with an opening, on a 5 cm grid."""
    ys = np.round(np.arange(8.0, 12.001, 0.05), 2)
    return {(round(x / safety.CELL), round(y / safety.CELL)): 0 for y in ys if not gap_low < y < gap_high}


def rays_toward(x, y, tx, ty, reach=1.15, hit=False):
    return [(math.atan2(ty - y, tx - x), reach, hit)]


def test_a_gap_in_a_wall_is_a_passage_with_its_axis_through_it():
    seen = wall_with_gap()
    k = know(x=11.2, y=10.05, rays=rays_toward(11.2, 10.05, 12.0, 10.0))
    mouth = gap.find_passage(G, BODY, k, seen, (20.0, 10.0), math.hypot(8.8, 0.05), ())
    assert mouth is not None
    assert (mouth.x, mouth.y) == pytest.approx((12.0, 10.0), abs=0.03)
    assert (mouth.ax, mouth.ay) == pytest.approx((1.0, 0.0), abs=0.05)
    assert mouth.width == pytest.approx(0.7)  # between the wall's last points either side


def test_no_passage_where_the_body_does_not_fit_or_nothing_is_seen_through():
    k = know(x=11.2, y=10.0, rays=rays_toward(11.2, 10.0, 12.0, 10.0))
    narrow = wall_with_gap(9.8, 10.2)  # 0.45 m between grid points: under 2 (r + margin)
    assert gap.find_passage(G, BODY, k, narrow, (20.0, 10.0), 9.0, ()) is None
    blind = know(x=11.2, y=10.0, rays=rays_toward(11.2, 10.0, 12.0, 10.0, reach=0.5, hit=True))
    assert gap.find_passage(G, BODY, blind, wall_with_gap(), (20.0, 10.0), 9.0, ()) is None


def test_a_pocket_is_not_a_passage():
    seen = wall_with_gap()
    seen.update({(round(12.3 / safety.CELL), round(y / safety.CELL)): 0 for y in (9.9, 9.95, 10.0, 10.05, 10.1)})
    k = know(x=11.2, y=10.0, rays=rays_toward(11.2, 10.0, 12.0, 10.0))
    assert gap.find_passage(G, BODY, k, seen, (20.0, 10.0), 9.0, ()) is None


def test_turn_taking_is_a_strict_order():
    """Of two agents side by side at a gap exactly as far from the goal, the lower id goes
    first and the other waits; no two agents ever wait for each other."""
    goal = (20.0, 10.0)
    a = know(x=11.0, y=9.8)
    a = dataclasses.replace(a, id=1, neighbours=(nb(2, 11.0, 10.2),))
    b = dataclasses.replace(know(x=11.0, y=10.2), id=2, neighbours=(nb(1, 11.0, 9.8),))
    heading = 0.0
    assert gap.give_way(G, BODY, a, goal, heading) == 1.0
    assert gap.give_way(G, BODY, b, goal, heading) == 0.0
    rng = np.random.default_rng(3)
    for _ in range(200):
        p, q = rng.uniform(9.0, 11.0, 2), rng.uniform(9.0, 11.0, 2)
        ka = dataclasses.replace(know(*p), id=1, neighbours=(nb(2, *q),))
        kb = dataclasses.replace(know(*q), id=2, neighbours=(nb(1, *p),))
        towards = math.atan2(goal[1] - p[1], goal[0] - p[0]), math.atan2(goal[1] - q[1], goal[0] - q[0])
        assert gap.give_way(G, BODY, ka, goal, towards[0]) == 1.0 or gap.give_way(G, BODY, kb, goal, towards[1]) == 1.0


# --- the whole law -------------------------------------------------------------------------


def test_control_carries_the_filter_memory_and_stays_pure():
    g = dataclasses.replace(G, k_goal=1.0, k_obs=0.2, k_damp=1.0)
    k = know(vx=0.5, points=[(0.5, 0.1)])
    state = apf.initial_memory(g, BODY)
    first = apf.control(g, BODY, k, state)
    assert first == apf.control(g, BODY, k, state)
    assert list(first[1].near.values()) == [(0.5, 0.1, 0)]
