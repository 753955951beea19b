"""Unit tests of the potential-field law (agents/apf.py) with hand-built knowledge.

Each test switches every term off but the one under test and compares with the force
worked out by hand from docs/apf.md:
  goal       k_goal (g - p) / |g - p|            (quadratic, k_goal (g - p) / goal_switch, within goal_switch)
  obstacles  k_obs (p - o) / |p - o|^3           per sensed point within obs_influence
  agents     2 k_agent (p_i - p_j) / |p_i - p_j|^4  for neighbours whose role is in repel_roles
  damping    -k_damp v
  car        phi = k_steer wrap(alpha - theta), alpha = atan2(F_y, F_x), |phi| <= max_steer
"""

import dataclasses
import math

import pytest

from agents import apf, safety
from agents.apf import ControllerGains
from agents.interface import MAX_LAWS, Body, Command, Knowledge, Neighbour

# Every term off; a test turns on what it checks. escape "none" keeps the law deterministic.
QUIET = ControllerGains(
    k_goal=0.0,
    goal_switch=0.0,
    k_obs=0.0,
    obs_influence=1.0,
    k_agent=0.0,
    k_damp=0.0,
    k_leader=0.0,
    k_formation=0.0,
    escape="none",
)


def gains(**changes) -> ControllerGains:
    return dataclasses.replace(QUIET, **changes)


def body(model="double_integrator", max_accel=1e6, max_speed=1.0, max_steer=0.8) -> Body:
    return Body(
        radius=0.15, model=model, max_speed=max_speed, max_accel=max_accel, wheelbase=0.1, max_steer=max_steer, dt=0.05
    )


def knowledge(
    x=0.0, y=0.0, vx=0.0, vy=0.0, theta=0.0, goal=None, points=(), neighbours=(), role="follower"
) -> Knowledge:
    return Knowledge(
        id=0,
        role=role,
        tick=0,
        t=0.0,
        x=x,
        y=y,
        theta=theta,
        vx=vx,
        vy=vy,
        obstacle_points=tuple(points),
        goal=goal,
        leader=None,
        neighbours=tuple(neighbours),
    )


def neighbour(id, x, y, role="follower") -> Neighbour:
    return Neighbour(id=id, tick=0, x=x, y=y, vx=0.0, vy=0.0, heading=0.0, role=role)


def command(g: ControllerGains, k: Knowledge, b: Body | None = None) -> tuple[float, float]:
    b = b or body()
    cmd, _ = apf.control(g, b, k, apf.initial_memory(g, b))
    assert isinstance(cmd, Command)
    return cmd.u


def approx(v, abs=1e-12):
    return pytest.approx(v, abs=abs)


# --- goal --------------------------------------------------------------------------------


def test_goal_force_far_away_is_k_goal_toward_the_goal():
    u = command(gains(k_goal=2.0, goal_switch=1.0), knowledge(x=1.0, y=1.0, goal=(4.0, 5.0)))
    # g - p = (3, 4), |.| = 5 > goal_switch: 2 * (0.6, 0.8)
    assert u == approx((1.2, 1.6))


def test_goal_force_far_away_does_not_grow_with_distance():
    near = command(gains(k_goal=1.5, goal_switch=1.0), knowledge(goal=(0.0, 3.0)))
    far = command(gains(k_goal=1.5, goal_switch=1.0), knowledge(goal=(0.0, 300.0)))
    assert near == approx((0.0, 1.5))
    assert far == approx((0.0, 1.5))


def test_goal_force_is_quadratic_inside_goal_switch():
    g = gains(k_goal=2.0, goal_switch=2.0)
    # r = 1 < 2: the force is k_goal (g - p) / goal_switch, proportional to the distance.
    assert command(g, knowledge(goal=(0.6, 0.8))) == approx((0.6, 0.8))
    assert command(g, knowledge(goal=(0.3, 0.4))) == approx((0.3, 0.4))
    # continuous at r = goal_switch: magnitude k_goal there
    at_switch = command(g, knowledge(goal=(0.0, -2.0)))
    assert at_switch == approx((0.0, -2.0))


def test_goal_switch_zero_is_purely_linear_right_up_to_the_goal():
    g = gains(k_goal=1.0, goal_switch=0.0)
    assert command(g, knowledge(goal=(0.06, -0.08))) == approx((0.6, -0.8))
    assert command(g, knowledge(goal=(1e-6, 0.0))) == approx((1.0, 0.0))


def test_no_goal_or_at_the_goal_gives_no_goal_force():
    g = gains(k_goal=1.0, goal_switch=1.0)
    assert command(g, knowledge(goal=None)) == approx((0.0, 0.0))
    assert command(g, knowledge(x=3.0, y=4.0, goal=(3.0, 4.0))) == approx((0.0, 0.0))
    assert command(gains(k_goal=1.0, goal_switch=0.0), knowledge(x=3.0, y=4.0, goal=(3.0, 4.0))) == approx((0.0, 0.0))


# --- obstacles ---------------------------------------------------------------------------


def test_obstacle_force_is_inverse_square_away_from_the_point():
    g = gains(k_obs=0.5, obs_influence=1.0)
    # p - o = (-0.5, 0), r^3 = 0.125: 0.5 * (-0.5, 0) / 0.125 = (-2, 0)
    assert command(g, knowledge(points=[(0.5, 0.0)])) == approx((-2.0, 0.0))
    # p - o = (0.3, 0.4) (o below-left of p), r = 0.5: 0.5 * (0.3, 0.4) / 0.125 = (1.2, 1.6)
    assert command(g, knowledge(x=1.3, y=1.4, points=[(1.0, 1.0)])) == approx((1.2, 1.6))


def test_obstacle_forces_of_several_points_add_up():
    g = gains(k_obs=0.5, obs_influence=1.0)
    u = command(g, knowledge(points=[(0.5, 0.0), (0.0, -0.5), (0.25, 0.0)]))
    # (-2, 0) + (0, 2) + 0.5 * (-0.25, 0) / 0.25^3 = (-2 - 8, 2)
    assert u == approx((-10.0, 2.0))


def test_obstacle_points_beyond_obs_influence_are_ignored():
    g = gains(k_obs=0.5, obs_influence=1.0)
    assert command(g, knowledge(points=[(1.001, 0.0), (0.0, -3.0)])) == approx((0.0, 0.0))
    inside = command(g, knowledge(points=[(0.999, 0.0)]))
    assert inside == approx((-0.5 / 0.999**2, 0.0))
    wider = command(gains(k_obs=0.5, obs_influence=4.0), knowledge(points=[(0.0, -3.0)]))
    assert wider == approx((0.0, 0.5 / 9.0))


# --- other agents ------------------------------------------------------------------------


def test_agent_repulsion_is_2_k_over_r_cubed_away_from_the_neighbour():
    g = gains(k_agent=0.1)
    # p_i - p_j = (-0.5, 0), r^4 = 0.0625: 2 * 0.1 * (-0.5, 0) / 0.0625 = (-1.6, 0)
    assert command(g, knowledge(neighbours=[neighbour(1, 0.5, 0.0)])) == approx((-1.6, 0.0))
    # p_i - p_j = (-0.3, -0.4), r = 0.5: 0.2 * (-0.3, -0.4) / 0.0625 = (-0.96, -1.28)
    assert command(g, knowledge(neighbours=[neighbour(1, 0.3, 0.4)])) == approx((-0.96, -1.28))
    # r = 1: 0.2 * (-1, 0) / 1
    assert command(g, knowledge(neighbours=[neighbour(1, 1.0, 0.0)])) == approx((-0.2, 0.0))


def test_agent_repulsions_add_up_and_cancel_symmetrically():
    g = gains(k_agent=0.1)
    both_sides = [neighbour(1, 0.5, 0.0), neighbour(2, -0.5, 0.0)]
    assert command(g, knowledge(neighbours=both_sides)) == approx((0.0, 0.0))
    three = [neighbour(1, 0.5, 0.0), neighbour(2, -0.5, 0.0), neighbour(3, 0.0, 1.0)]
    assert command(g, knowledge(neighbours=three)) == approx((0.0, -0.2))


def test_agent_repulsion_respects_repel_roles():
    leader_only = gains(k_agent=0.1, repel_roles=("leader",))
    nbrs = [neighbour(1, 0.5, 0.0, role="follower"), neighbour(2, 0.0, 0.5, role="leader")]
    assert command(leader_only, knowledge(neighbours=nbrs)) == approx((0.0, -1.6))
    nobody = gains(k_agent=0.1, repel_roles=())
    assert command(nobody, knowledge(neighbours=nbrs)) == approx((0.0, 0.0))
    everyone = gains(k_agent=0.1, repel_roles=("leader", "follower"))
    assert command(everyone, knowledge(neighbours=nbrs)) == approx((-1.6, -1.6))


# --- damping, sum, clip --------------------------------------------------------------------


def test_damping_opposes_velocity():
    assert command(gains(k_damp=2.0), knowledge(vx=0.5, vy=-1.0)) == approx((-1.0, 2.0))
    assert command(gains(k_damp=0.0), knowledge(vx=0.5, vy=-1.0)) == approx((0.0, 0.0))


def test_all_terms_add_up():
    g = gains(k_goal=1.0, goal_switch=1.0, k_obs=0.5, obs_influence=1.0, k_agent=0.1, k_damp=2.0)
    k = knowledge(
        vx=0.5,
        vy=-1.0,
        goal=(0.0, 10.0),
        points=[(0.5, 0.0)],
        neighbours=[neighbour(1, 0.0, -1.0)],
    )
    # goal (0, 1) + obstacle (-2, 0) + agent 0.2 * (0, 1) / 1 + damping (-1, 2)
    assert command(g, k) == approx((-3.0, 3.2))


def test_acceleration_is_clipped_to_max_accel_keeping_its_direction():
    g = gains(k_goal=10.0, goal_switch=1.0)
    u = command(g, knowledge(goal=(3.0, -4.0)), body(max_accel=2.0))
    assert u == approx((1.2, -1.6))
    assert math.hypot(*u) == pytest.approx(2.0)
    small = command(gains(k_goal=1.0, goal_switch=1.0), knowledge(goal=(3.0, -4.0)), body(max_accel=2.0))
    assert small == approx((0.6, -0.8))


def test_the_laws_numbers_are_worked_out_once_per_gains_and_body():
    g, b = gains(stall_window=3.0), body()
    law = apf.law_of(g, b)
    assert apf.law_of(g, b) is law
    assert law.window == 60 and not law.auto and law.budget is safety.budget_of(g, b)
    # Many pairs (past MAX_LAWS: the cache starts afresh) each get their own numbers.
    many = [gains(stall_window=0.05 * i, escape="auto") for i in range(1, MAX_LAWS + 10)]
    assert [apf.law_of(m, b).window for m in many] == list(range(1, MAX_LAWS + 10))
    assert apf.law_of(g, b).window == 60 and apf.law_of(many[0], b).auto


def test_control_is_pure():
    g = gains(k_goal=1.0, goal_switch=1.0, k_obs=0.5, k_agent=0.1, k_damp=1.0)
    k = knowledge(vx=0.1, goal=(5.0, 5.0), points=[(0.4, 0.2)], neighbours=[neighbour(1, -0.4, 0.3)])
    assert command(g, k) == command(g, k)


def test_the_remembered_returns_change_beside_the_memory_and_leave_the_old_state_alone():
    g, b = gains(k_goal=1.0, goal_switch=1.0, k_damp=1.0, escape="auto", safety=False), body()
    k = knowledge(goal=(5.0, 0.0), points=[(0.4, 0.2)])
    _, first = apf.control(g, b, k, apf.initial_memory(g, b))
    assert first.seen == {(8, 4): 0}
    later = dataclasses.replace(k, tick=1, obstacle_points=((0.4, -0.2),))
    _, second = apf.control(g, b, later, first)
    assert second.memory is first.memory  # no progress, no stall: the same Memory
    assert second.seen == {(8, 4): 0, (8, -4): 1} and first.seen == {(8, 4): 0}
    _, quiet = apf.control(g, b, dataclasses.replace(later, tick=3, obstacle_points=()), second)
    assert quiet is second  # nothing sensed, nothing changed: the same state


# --- the car ---------------------------------------------------------------------------


def car(max_steer=0.8, max_speed=1.0):
    return body(model="unicycle", max_steer=max_steer, max_speed=max_speed)


def test_car_steers_by_k_steer_times_heading_error():
    g = gains(k_goal=1.0, goal_switch=0.0, k_steer=2.0)
    # force along 0.2 rad, heading 0: phi = 2 * 0.2
    speed, phi = command(g, knowledge(goal=(10 * math.cos(0.2), 10 * math.sin(0.2))), car())
    assert phi == pytest.approx(0.4)
    speed, phi = command(g, knowledge(theta=0.5, goal=(10 * math.cos(0.2), 10 * math.sin(0.2))), car())
    assert phi == pytest.approx(-0.6)


def test_car_steering_is_clipped_to_max_steer():
    g = gains(k_goal=1.0, goal_switch=0.0, k_steer=2.0)
    _, left = command(g, knowledge(goal=(0.0, 10.0)), car(max_steer=0.5))
    _, right = command(g, knowledge(goal=(0.0, -10.0)), car(max_steer=0.5))
    assert left == pytest.approx(0.5)
    assert right == pytest.approx(-0.5)


def test_car_heading_error_is_wrapped_across_pi():
    g = gains(k_goal=1.0, goal_switch=0.0, k_steer=1.0)
    # heading 3.0 rad, force toward -3.0 rad: the short way is +0.283 rad (left), not -6 rad.
    k = knowledge(theta=3.0, goal=(10 * math.cos(-3.0), 10 * math.sin(-3.0)))
    _, phi = command(g, k, car(max_steer=0.8))
    assert phi == pytest.approx(2 * math.pi - 6.0)


def test_car_drives_toward_a_force_ahead_and_only_creeps_toward_one_behind():
    """A force behind the car: it keeps a tenth of its cruise speed so that it can turn
    (a stopped car cannot), steering at the full lock."""
    g = gains(k_goal=1.0, goal_switch=0.0, k_steer=2.0)
    speed_ahead, phi_ahead = command(g, knowledge(goal=(10.0, 0.0)), car(max_speed=1.0))
    assert phi_ahead == approx(0.0)
    assert 0.0 < speed_ahead <= 1.0
    speed_behind, phi_behind = command(g, knowledge(goal=(-10.0, 0.0)), car(max_speed=1.0))
    assert speed_behind == approx(0.1 * speed_ahead)
    assert abs(phi_behind) == approx(0.8)
