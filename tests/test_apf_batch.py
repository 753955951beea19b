"""The batched potential field (apf.control_batch) decides exactly what the scalar law
decides, agent by agent: every float of the command, the note and the memory; and the
runtime decides the agents that share a law together (Program.control_batch)."""

from __future__ import annotations

import dataclasses
import math
import types
from unittest import mock

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents import apf, apf_batch, gap
from agents.apf import Memory, State
from agents.interface import Body, Command, Knowledge, Neighbour
from swarmrt.config.world import load_world
from swarmrt.core.messages import encode
from swarmrt.core.programs import Program
from swarmrt.run.bench import sized
from swarmrt.run.inprocess import InprocessRun

TICK = 40
ROLES = ("leader", "follower", "worker")
MODELS = ("double_integrator", "unicycle", "differential_drive")


class Numbers:
    """The scene's floats: drawn from a generator Hypothesis seeds (typical floats, whose
    rounding shows every difference of operation order), now and then an exact 0.0."""

    def __init__(self, draw):
        self.draw = draw
        self.rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))

    def uniform(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def offset(self) -> float:
        return 0.0 if self.draw(st.integers(0, 9)) == 0 else self.uniform(-1.3, 1.3)

    def unit(self) -> tuple[float, float]:
        a = self.uniform(-math.pi, math.pi)
        return math.cos(a), math.sin(a)


def records(draw, num: Numbers) -> list[Neighbour]:
    """Broadcasts as the receivers hold them; one sender may appear twice (an older record)."""
    out = []
    for _ in range(draw(st.integers(0, 12))):
        sender, age = draw(st.integers(0, 11)), draw(st.integers(0, 4))
        x, y, vx, vy, heading = (num.uniform(-1.5, 1.5) for _ in range(5))
        out.append(Neighbour(sender, TICK - age, x, y, vx, vy, heading, draw(st.sampled_from(ROLES))))
    return out


def memory(draw, num: Numbers, goal) -> State | None:
    """A state in one of the stall detector's and escapes' phases, with remembered returns."""
    phase = draw(
        st.sampled_from(("none", "fresh", "watching", "perturb", "virtual", "wall_follow", "queue", "passage"))
    )
    if phase == "none":
        return None
    if phase == "fresh":
        return State()
    mem = Memory(
        goal=goal if draw(st.booleans()) or goal is None else (goal[0] + 0.01, goal[1]),
        best=num.uniform(0.0, 20.0),
        best_tick=draw(st.integers(0, TICK)),
        stalls=draw(st.integers(0, 3)),
        stalled_at=num.uniform(0.0, 20.0) if phase != "watching" else math.inf,
        escape_until=draw(st.integers(TICK - 5, TICK + 60)) if phase == "perturb" else -1,
        nudge=num.unit() if phase == "perturb" else (0.0, 0.0),
        following=phase == "wall_follow",
        side=draw(st.sampled_from((1.0, -1.0))),
        follow_since=draw(st.integers(0, TICK)),
        normal=num.unit() if phase == "wall_follow" else (0.0, 0.0),
        lost=draw(st.integers(0, 130)) if phase == "wall_follow" else 0,
        virtual=tuple((num.uniform(-1.5, 1.5), num.uniform(-1.5, 1.5)) for _ in range(draw(st.integers(0, 4))))
        if phase == "virtual"
        else (),
        strategy={"queue": "queue", "passage": "passage", "wall_follow": "wall_follow"}.get(phase, ""),
        mouth=gap.Mouth(num.uniform(-1.5, 1.5), num.uniform(-1.5, 1.5), *num.unit(), 0.4)
        if phase == "passage"
        else None,
    )
    near = {}
    for _ in range(draw(st.integers(0, 5))):
        x, y = num.uniform(-1.5, 1.5), num.uniform(-1.5, 1.5)
        near[(round(x / 0.05), round(y / 0.05))] = (x, y, draw(st.integers(TICK - 80, TICK)))
    return State(mem, near, {})


@st.composite
def scenes(draw):
    """Gains, a body and a batch of agents in a small area, their neighbour records shared."""
    num = Numbers(draw)
    gains = apf.Params(
        k_obs=draw(st.sampled_from((0.05, 0.2))),
        obs_influence=draw(st.sampled_from((1.0, 0.4, math.inf))),
        k_agent=draw(st.sampled_from((0.0, 0.1))),
        repel_roles=draw(st.sampled_from((("leader", "follower"), ("follower", "worker"), ()))),
        k_leader=draw(st.sampled_from((0.0, 0.5))),
        k_formation=draw(st.sampled_from((0.0, 0.5))),
        escape=draw(st.sampled_from(("none", "perturb", "virtual_obstacle", "wall_follow", "auto"))),
        k_cohesion=draw(st.sampled_from((0.0, 0.3))),
        k_align=draw(st.sampled_from((0.0, 0.3))),
        k_wander=draw(st.sampled_from((0.0, 0.2))),
        stall_window=draw(st.sampled_from((0.0, 0.5, 3.0))),
        safety=draw(st.booleans()),
        safety_margin=draw(st.sampled_from((0.1, 0.3))),
    )
    body = Body(
        radius=0.15,
        model=draw(st.sampled_from(MODELS)),
        max_speed=1.0,
        max_accel=draw(st.sampled_from((3.0, 0.5, math.inf))),
        wheelbase=0.1,
        max_steer=0.8,
        dt=0.05,
        seed=7,
    )
    heard = records(draw, num)
    mission = draw(st.sampled_from(("goal", "flock", "formation")))
    knowledges, memories = [], []
    for i in range(draw(st.integers(1, 9))):
        x, y = num.uniform(-1.5, 1.5), num.uniform(-1.5, 1.5)
        chosen = {nb.id: nb for nb in draw(st.lists(st.sampled_from(heard), max_size=10))} if heard else {}
        neighbours = tuple(chosen[j] for j in sorted(chosen) if j != i)
        points = tuple((x + num.offset(), y + num.offset()) for _ in range(draw(st.integers(0, 16))))
        goal = draw(st.sampled_from((None, (5.0, 0.5), (x, y), (x + 0.5, y))))
        rays = tuple((2.0 * math.pi * r / 8, draw(st.sampled_from((1.15, 0.4))), draw(st.booleans())) for r in range(8))
        knowledges.append(
            Knowledge(
                id=i,
                role=draw(st.sampled_from(ROLES)),
                tick=TICK,
                t=TICK * 0.05,
                x=x,
                y=y,
                theta=num.uniform(-math.pi, math.pi),
                vx=num.uniform(-1.0, 1.0),
                vy=num.uniform(-1.0, 1.0),
                obstacle_points=points,
                goal=goal,
                leader=draw(st.sampled_from((None, 0, 3))),
                neighbours=neighbours,
                mission=mission,
                goal_radius=draw(st.sampled_from((0.0, 0.3))),
                slot=draw(st.sampled_from((None, (0.5, -0.5)))) if mission == "formation" else None,
                rays=rays,
            )
        )
        memories.append(memory(draw, num, goal))
    return gains, body, knowledges, memories


def bits(decided) -> list:
    """Everything a decision says, floats by their bits (so 0.0 and -0.0 differ)."""
    return [([float.hex(v) for v in c.u], type(c.u), c.note, repr(state)) for c, state in decided]


def scalar(gains, body, knowledges, memories) -> list:
    return [apf.control(gains, body, k, m) for k, m in zip(knowledges, memories)]


def batched(gains, body, knowledges, memories) -> list:
    """control_batch through its arrays, whatever the size of the batch."""
    with mock.patch.object(apf, "BATCH_MIN", 1):
        return apf.control_batch(gains, body, knowledges, memories)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scenes())
def test_the_batch_decides_every_agent_as_the_scalar_law_does(scene):
    assert bits(batched(*scene)) == bits(scalar(*scene))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scenes())
def test_an_agent_is_decided_alike_alone_and_in_a_batch(scene):
    gains, body, knowledges, memories = scene
    together = bits(batched(gains, body, knowledges, memories))
    alone = [bits(batched(gains, body, [k], [m]))[0] for k, m in zip(knowledges, memories)]
    assert alone == together


def test_a_binding_barrier_takes_the_filter_and_a_free_command_is_left_alone():
    """Both branches of the common question, on one batch: a wall just ahead of an agent
    that drives at it, and one far from everything."""
    gains, body = apf.Params(escape="none"), Body(0.15, "double_integrator", 1.0, 3.0, 0.1, 0.8, 0.05)
    k = Knowledge(0, "follower", 1, 0.05, 0.0, 0.0, 0.0, 0.9, 0.0, ((0.3, 0.0),), (5.0, 0.0), None, ())
    free = dataclasses.replace(k, id=1, x=-20.0, obstacle_points=())
    (blocked, _), (open_, _) = batched(gains, body, [k, free], [None, None])
    want = scalar(gains, body, [k, free], [None, None])
    assert blocked.u == want[0][0].u and blocked.u[0] < 0.0  # the filter brakes it
    assert open_.u == want[1][0].u


def test_a_small_batch_is_decided_one_by_one():
    gains, body = apf.Params(), Body(0.15, "double_integrator", 1.0, 3.0, 0.1, 0.8, 0.05)
    k = Knowledge(0, "follower", 1, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, (), (5.0, 0.0), None, ())
    with mock.patch.object(apf, "control", wraps=apf.control) as control:
        apf.control_batch(gains, body, [k] * (apf.BATCH_MIN - 1), [None] * (apf.BATCH_MIN - 1))
    assert control.call_count == apf.BATCH_MIN - 1


def law_without_batch() -> types.SimpleNamespace:
    def control(params, body, k, memory):
        return Command((k.x, memory)), memory + 1

    return types.SimpleNamespace(Params=apf.Params, initial_memory=lambda params, body: 0, control=control)


def test_a_program_with_only_control_is_called_once_an_agent():
    program = Program("law", law_without_batch(), apf.Params)
    ks = [Knowledge(i, "worker", 0, 0.0, float(i), 0.0, 0.0, 0.0, 0.0, (), None, None, ()) for i in range(3)]
    decided = program.control_batch(apf.Params(), None, ks, [10, 20, 30])
    assert [(c.u, m) for c, m in decided] == [((0.0, 10), 11), ((1.0, 20), 21), ((2.0, 30), 31)]


def test_a_program_with_control_batch_decides_the_batch_in_one_call():
    impl = law_without_batch()
    impl.control_batch = mock.Mock(return_value=["decided"])
    assert Program("law", impl, apf.Params).control_batch(apf.Params(), None, ["k"], ["m"]) == ["decided"]
    impl.control_batch.assert_called_once_with(apf.Params(), None, ["k"], ["m"])


def truths(cfg, batch_min: int) -> list[bytes]:
    """A run's ground truth and events, tick by tick, with batches of at least batch_min agents."""
    run = InprocessRun(cfg)
    seen: list[bytes] = []
    with mock.patch.object(apf, "BATCH_MIN", batch_min):
        run.run(on_truth=lambda t: seen.append(encode(t)), on_event=lambda e: seen.append(encode(e)))
    return seen


@pytest.mark.parametrize(
    ("world", "agents", "ticks", "sets"),
    [
        ("gap.toml", 12, 300, []),
        ("u_trap.toml", 8, 300, ["controller.escape=wall_follow"]),
        ("u_trap.toml", 8, 300, ["controller.escape=virtual_obstacle"]),
        ("formation.toml", 0, 200, []),
        ("flock.toml", 20, 150, []),
        ("corridor.toml", 20, 150, ["agents.model=unicycle"]),
        ("corridor.toml", 20, 150, ["agents.model=differential_drive"]),
    ],
)
def test_a_run_decided_in_batches_is_the_run_decided_one_by_one(world, agents, ticks, sets):
    cfg = load_world(ROOT / "worlds" / world, sets)
    cfg = sized(cfg, agents or cfg.agents.count, ticks, None)
    assert truths(cfg, 1) == truths(cfg, 10**9)


def test_agents_with_gains_of_their_own_are_decided_apart_and_given_commands_are_not_asked_for():
    cfg = load_world(ROOT / "worlds" / "formation.toml")
    run = InprocessRun(cfg)
    assert [[b.id for b in law] for law in run.laws] == [[0], list(range(1, cfg.agents.count))]
    run.sense()
    before = run.brains[2].memory
    with mock.patch.object(apf, "control_batch", wraps=apf.control_batch) as batch:
        run.command(given={2: Command((0.0, 0.0))})
    assert [[k.id for k in call.args[2]] for call in batch.call_args_list] == [[0], [1, 3, 4, 5]]
    assert run.brains[2].memory is before


def test_the_arrays_read_each_shared_record_once_and_keep_the_slots_in_order():
    shared, older = (
        Neighbour(4, 39, 1.0, 2.0, 0.1, 0.0, 0.0, "follower"),
        Neighbour(5, 38, 3.0, 2.0, 0.0, 0.0, 0.0, "leader"),
    )
    ks = [
        Knowledge(0, "follower", 40, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, ((0.5, 0.0), (0.0, 0.7)), None, None, (shared,)),
        Knowledge(1, "follower", 40, 2.0, 2.0, 0.0, 0.0, 0.0, 0.0, (), None, None, (shared, older)),
    ]
    swarm = apf_batch.Swarm(ks, [ks[0].obstacle_points, ((2.1, 0.3),)])
    assert len(swarm.records) == 2
    assert [[swarm.records[i] for i in row[taken]] for row, taken in zip(swarm.index, swarm.heard)] == [
        [shared],
        [shared, older],
    ]
    assert swarm.px.tolist() == [[0.5, 0.0], [2.1, 0.0]] and swarm.sensed.tolist() == [[True, True], [True, False]]
    assert swarm.own.tolist() == [[True, True], [False, False]]
