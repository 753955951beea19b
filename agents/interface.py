"""What a controller program is, gets and gives: plain data, no transport.

A program is any module (or object) that meets `Controller`: a `Params` dataclass of its
parameters (the keys of `[controller]` and of an agent's `gains`, checked like every key
of the world file: declare rules with `param`), and the pure functions
    `initial_memory(params, body) -> memory` and
    `control(params, body, knowledge, memory) -> (Command, memory)`,
so a law can be unit-tested with hand-made knowledge (`swarmrt.testing.check_controller`).
It may also give `control_batch(params, body, knowledges, memories) -> [(Command, memory)]`,
`control` of many agents at once with the very same results (the in-process backend
calls it for the agents that share a law; without it, `control` is called for each).
`controller.program` names it: a module in `agents/` (`apf`), an importable module
(`my_pkg.my_law`), a file relative to the world file (`laws/my_law.py`), or a name in
the `swarmrt.controllers` entry-point group (docs/controllers.md).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar, runtime_checkable

from swarmrt.core.fields import (
    box,
    finite,
    fraction,
    non_negative,
    non_negative_int,
    positive,
    positive_finite,
    probability,
)
from swarmrt.core.fields import opt as param
from swarmrt.core.schema import ESCAPE_STREAM

T = TypeVar("T")


MAX_LAWS = 64  # (params, body) pairs a `per_law` keeps: a run has a few, a test session more


def per_law(make: Callable[[Any, Body], T]) -> Callable[[Any, Body], T]:
    """`make(params, body)` worked out once per (params, body) and kept: the numbers a law
    derives from its gains and body alone, which every agent would otherwise work out
    again every tick. Kept by identity, as hashing the params costs more than most of
    what it saves, and the last pair asked for first (the agents of a run share a few
    pairs, asked for in runs of one); each entry holds its params and body, so that
    their ids are not reused while it is kept; past MAX_LAWS entries it starts afresh."""
    kept: dict[tuple[int, int], tuple[Any, Body, T]] = {}
    last: tuple[Any, Any, Any] = (object(), object(), None)  # matches no pair

    def of(params: Any, body: Body) -> T:
        nonlocal last
        seen = last  # read once: another thread may replace it
        if params is seen[0] and body is seen[1]:
            return seen[2]
        entry = kept.get((id(params), id(body)))
        if entry is None:
            if len(kept) >= MAX_LAWS:
                kept.clear()
            entry = kept[(id(params), id(body))] = (params, body, make(params, body))
        last = entry
        return entry[2]

    return of


def slot_init(cls: type[T]) -> type[T]:
    """A frozen slotted dataclass whose `__init__` stores each field straight into its slot.

    A frozen dataclass's generated `__init__` sets each field with
    `object.__setattr__(self, name, value)`, a look-up by name apiece; storing through the
    slot's descriptor costs about half, and the knowledge, each neighbour record and the
    controller's memory are built for every agent every tick. The fields, their defaults
    (a factory's too), keywords, equality, hash and immutability are the dataclass's."""
    assert dataclasses.is_dataclass(cls) and not hasattr(cls, "__post_init__")
    env: dict[str, Any] = {"_MISSING": dataclasses.MISSING}
    args, body = [], []
    for i, f in enumerate(dataclasses.fields(cls)):
        assert f.init and not f.kw_only
        env[f"_set{i}"] = cls.__dict__[f.name].__set__
        if f.default is not dataclasses.MISSING:
            env[f"_default{i}"] = f.default
            args.append(f"{f.name}=_default{i}")
        elif f.default_factory is not dataclasses.MISSING:
            env[f"_factory{i}"] = f.default_factory
            args.append(f"{f.name}=_MISSING")
            body.append(f"    if {f.name} is _MISSING: {f.name} = _factory{i}()")
        else:
            args.append(f.name)
        body.append(f"    _set{i}(self, {f.name})")
    exec(f"def __init__(self, {', '.join(args)}):\n" + "\n".join(body or ["    pass"]), env)  # noqa: S102
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    cls.__init__ = init  # type: ignore[method-assign]
    return cls


__all__ = [
    "ESCAPE_STREAM",
    "Body",
    "Command",
    "Controller",
    "Knowledge",
    "Neighbour",
    "box",
    "centres_at",
    "finite",
    "fraction",
    "non_negative",
    "non_negative_int",
    "param",
    "per_law",
    "positive",
    "positive_finite",
    "probability",
    "slot_init",
]


@dataclass(frozen=True, slots=True)
class Body:
    """The agent's own hardware, fixed for a run."""

    radius: float
    model: str  # "double_integrator" | "unicycle" | "differential_drive"
    max_speed: float
    max_accel: float
    wheelbase: float
    max_steer: float
    dt: float
    seed: int = 0  # the run's seed: escapes draw from default_rng([seed, ESCAPE_STREAM, id, n])
    sensor_range: float = math.inf  # reach of the IR sensors from the body surface (sensors.range)
    sensor_count: int = 0  # readings of the sensor (sensors.count: the IR ring's rays)
    axle: float = 0.05  # differential_drive: distance between the wheels (agents.axle)


@slot_init
@dataclass(frozen=True, slots=True)
class Neighbour:
    """A neighbour's broadcast state as it reached this agent through the radio."""

    id: int
    tick: int
    x: float
    y: float
    vx: float
    vy: float
    heading: float
    role: str

    def at(self, tick: int, dt: float) -> tuple[float, float]:
        """Where the broadcast puts the neighbour at `tick`: moved on by its velocity."""
        return centres_at((self,), tick, dt)[0]


def centres_at(neighbours, tick: int, dt: float) -> list[tuple[float, float]]:
    """Where each broadcast of `neighbours` puts its sender at `tick`, moved on by its
    velocity (`Neighbour.at` of each, without a call apiece: a law asks it of every
    neighbour every tick)."""
    out = []
    for nb in neighbours:
        age = (tick - nb.tick) * dt
        out.append((nb.x + nb.vx * age, nb.y + nb.vy * age))
    return out


@slot_init
@dataclass(frozen=True, slots=True)
class Knowledge:
    """Everything one agent knows at one tick: odometry, sensed points, goal, neighbours.

    `obstacle_points` are the sensed returns that no heard neighbour explains (walls,
    obstacles, and bodies whose broadcasts did not arrive); `goal` is the point the goal
    potential pulls toward (None: no goal, e.g. a follower in "follow_leader"); in a
    formation a follower's `goal` is where its slot will be once the leader is at the
    mission's target, and `slot` lets the law place the slot around the leader it hears.
    """

    id: int
    role: str
    tick: int
    t: float
    x: float
    y: float
    theta: float
    vx: float
    vy: float
    obstacle_points: tuple[tuple[float, float], ...]  # world-frame points of IR returns
    goal: tuple[float, float] | None
    leader: int | None
    neighbours: tuple[Neighbour, ...]  # sorted by id
    mission: str = "goal"  # the mission kind's name (docs/missions.md: "goal", "waypoints", "formation", ...)
    goal_radius: float = 0.0  # within this distance of `goal` the agent has arrived
    slot: tuple[float, float] | None = None  # formation: this agent's offset from the leader (world axes)
    ranges: tuple[float, ...] = ()  # the raw IR readings from the body surface (inf: no return)
    bearings: tuple[float, ...] = ()  # their directions, relative to the heading
    # The IR ring's rays as (world-frame angle, reach from the centre, returned): a ray that
    # returned nothing saw free space out to its reach. Empty for other sensors.
    rays: tuple[tuple[float, float, bool], ...] = ()


@slot_init
@dataclass(frozen=True, slots=True)
class Command:
    """(ax, ay) for a double integrator, (speed, steer) for the car; `note` becomes an event."""

    u: tuple[float, float]
    note: str | None = None


@runtime_checkable
class Controller(Protocol):
    """A controller program. `Params` is a dataclass; every field needs a default unless
    the world file must give it. Memory is whatever the program keeps between ticks."""

    Params: type

    def initial_memory(self, params: Any, body: Body) -> Any: ...

    def control(self, params: Any, body: Body, knowledge: Knowledge, memory: Any) -> tuple[Command, Any]: ...
