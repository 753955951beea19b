"""World file v1 as typed sections: every key, its default and the rule it must keep.

The loader (`swarmrt.config.world`) fills these from TOML and reports a broken rule with
the file and line; the models read them. Pure data: no I/O here.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from swarmrt.core.fields import (
    box,
    finite,
    non_negative,
    non_negative_int,
    opt,
    positive,
    positive_finite,
    positive_int,
    probability,
)
from swarmrt.core.geometry import Obstacles, wall_rectangle

# --- the sections of world file v1 ----------------------------------------------------


@dataclass(frozen=True)
class WorldSection:
    name: str = opt("world")
    bounds: tuple[float, ...] = opt((0.0, 0.0, 20.0, 20.0), check=box, length=4)
    dt: float = opt(0.05, check=positive_finite)
    duration: float = opt(60.0, check=positive_finite)
    seed: int = opt(1)


@dataclass(frozen=True)
class ControllerSection:
    """[controller]: the program that runs on board, what the runtime hands it, its parameters.

    `program` is a reference (swarmrt.core.programs); every other key of the table but
    `ir_bodies` is one of the program's parameters: `params` holds those the file gave,
    checked against the program's `Params` by the loader. An agent's `gains` override
    them and `ir_bodies`."""

    program: str = opt("apf")
    # What a sensed return on a heard neighbour's body is: "obstacle" (every return, as
    # the sensor cannot tell a body from a wall) or "neighbour" (left to the neighbour law).
    ir_bodies: str = opt("obstacle", choices=("obstacle", "neighbour"))
    params: dict = opt({})


CONTROLLER_KEYS = ("program", "ir_bodies")  # the keys of [controller] that are not the program's
AGENT_CONTROLLER_KEYS = ("ir_bodies",)  # ... and those of them an agent's `gains` may set


@dataclass(frozen=True)
class AgentOverride:
    id: int = opt(check=non_negative_int)
    role: str = opt("follower")
    start: tuple[float, ...] | None = opt(None, length=2)
    heading: float | None = opt(None, check=finite)
    goal: tuple[float, ...] | None = opt(None, length=2)
    gains: dict = opt({})


@dataclass(frozen=True)
class AgentsSection:
    count: int = opt(10, check=positive_int)
    profile: str = opt("none")
    model: str = opt("double_integrator", choices=("double_integrator", "unicycle", "differential_drive"))
    radius: float = opt(0.15, check=positive)
    max_speed: float = opt(1.0, check=positive)
    max_accel: float = opt(2.0, check=positive)
    wheelbase: float = opt(0.1, check=positive)
    max_steer: float = opt(0.8, check=positive)
    axle: float = opt(0.05, check=positive)  # differential_drive: distance between the wheels (m)
    spawn: str = opt("grid", choices=("grid", "random", "list"))
    spawn_region: tuple[float, ...] = opt((1.0, 1.0, 5.0, 5.0), check=box, length=4)
    spacing: float = opt(0.6, check=positive)
    heading_spread: float = opt(
        0.0, check=non_negative
    )  # initial headings uniform within +-spread/2 of 0 (2 pi: any), seeded
    override: tuple[AgentOverride, ...] = opt(())


@dataclass(frozen=True)
class SensorsSection:
    model: str = opt("ir_ring", choices=("ir_ring", "range_bearing"))
    count: int = opt(8, check=positive_int)
    range: float = opt(1.0, check=positive)
    noise: float = opt(0.0, check=non_negative)
    dropout: float = opt(0.0, check=probability)
    # ir_ring: each ray's bearing from the heading in degrees, counter-clockwise (empty:
    # `count` evenly spaced, the first ahead), and every ray's cone, full width in degrees
    # (0: one ray). A reading is the nearest return within the cone.
    angles: tuple[float, ...] = opt(())
    cone: float = opt(0.0, check=non_negative)
    # Ultrasonic sensors beside the IR ring: bearings in degrees (empty: none), their reach
    # from the body surface (m) and their cone (full width, degrees).
    ultrasonic_angles: tuple[float, ...] = opt(())
    ultrasonic_range: float = opt(1.0, check=positive)
    ultrasonic_cone: float = opt(30.0, check=non_negative)


@dataclass(frozen=True)
class CommsSection:
    range: float = opt(2.0, check=non_negative)
    rate: float = opt(20.0, check=positive)
    loss: float = opt(0.0, check=probability)
    loss_model: str = opt("bernoulli", choices=("bernoulli", "gilbert_elliott", "distance"))
    burst: float = opt(4.0, check=positive)
    latency: float = opt(0.0, check=non_negative)
    jitter: float = opt(0.0, check=non_negative)
    bandwidth: float = opt(math.inf, check=positive)
    capacity: float = opt(math.inf, check=positive)
    # How broadcasts travel: "medium" in the commands and senses, the world carrying them
    # to the receivers in range; "direct" peer to peer, on the senders' spatial cells.
    transport: str = opt("medium", choices=("medium", "direct"))


@dataclass(frozen=True)
class ObstacleSpec:
    kind: str = opt(choices=("circle", "segment", "polygon", "point"))
    center: tuple[float, ...] | None = opt(None, length=2)
    radius: float | None = opt(None, check=positive)
    a: tuple[float, ...] | None = opt(None, length=2)
    b: tuple[float, ...] | None = opt(None, length=2)
    thickness: float = opt(0.2, check=positive)
    points: tuple[tuple[float, ...], ...] | None = opt(None)
    at: tuple[float, ...] | None = opt(None, length=2)


@dataclass(frozen=True)
class MissionSection:
    kind: str = opt("goal")  # a registered mission kind (swarmrt.core.missions), checked by the loader
    goal: tuple[float, ...] | None = opt(None, length=2)
    waypoints: tuple[tuple[float, ...], ...] = opt(())
    goal_radius: float = opt(1.0, check=positive)
    formation: str = opt("none", choices=("none", "triangle", "line", "wedge", "grid", "circle"))
    formation_spacing: float = opt(1.0, check=positive)
    leader: int = opt(0, check=non_negative_int)
    formation_heading: float = opt(0.0, check=finite)  # the formation's forward direction (rad)
    quorum: float = opt(
        0.0, check=probability
    )  # waypoints: fraction of agents whose arrival advances; 0 = the leader's alone
    epsilon: float = opt(1.0, check=positive)  # behaviour tolerance: aggregate diameter, formation error (m)


@dataclass(frozen=True)
class WorldConfig:
    world: WorldSection
    agents: AgentsSection
    sensors: SensorsSection
    comms: CommsSection
    controller: ControllerSection
    obstacles: tuple[ObstacleSpec, ...]
    mission: MissionSection
    source: str = "<memory>"
    text: str = ""

    @property
    def ticks(self) -> int:
        """Ticks in the run: duration / dt, rounded to the nearest whole tick."""
        return max(1, round(self.world.duration / self.world.dt))

    def controller_for(self, agent_id: int) -> ControllerSection:
        """The controller section with the agent's own `gains` applied."""
        ov = self.override_for(agent_id)
        if not ov or not ov.gains:
            return self.controller
        own = {k: v for k, v in ov.gains.items() if k in AGENT_CONTROLLER_KEYS}
        params = {**self.controller.params, **{k: v for k, v in ov.gains.items() if k not in AGENT_CONTROLLER_KEYS}}
        return dataclasses.replace(self.controller, **own, params=params)

    def override_for(self, agent_id: int) -> AgentOverride | None:
        return next((o for o in self.agents.override if o.id == agent_id), None)

    def role_of(self, agent_id: int) -> str:
        ov = self.override_for(agent_id)
        return ov.role if ov else "follower"

    def build_obstacles(self) -> Obstacles:
        circles, polygons = [], []
        for ob in self.obstacles:
            if ob.kind == "circle":
                circles.append((*_required(ob.center, ob, "center"), ob.radius))
            elif ob.kind == "point":
                circles.append((*_required(ob.at, ob, "at"), 0.0))
            elif ob.kind == "segment":
                polygons.append(wall_rectangle(ob.a, ob.b, ob.thickness))
            else:
                polygons.append(np.asarray(ob.points, dtype=float))
        return Obstacles.build(tuple(self.world.bounds), circles, polygons)


SECTIONS = {
    "world": WorldSection,
    "agents": AgentsSection,
    "sensors": SensorsSection,
    "comms": CommsSection,
    "controller": ControllerSection,
    "mission": MissionSection,
}

REQUIRED_OBSTACLE_KEYS = {
    "circle": ("center", "radius"),
    "segment": ("a", "b"),
    "polygon": ("points",),
    "point": ("at",),
}


def _required(value: tuple[float, ...] | None, ob: ObstacleSpec, key: str) -> tuple[float, ...]:
    """A key REQUIRED_OBSTACLE_KEYS demands; the loader checks it, a config built in code may not."""
    if value is None:
        raise ValueError(f"a {ob.kind} obstacle needs {key!r}")
    return value


# Per-purpose random streams: each consumer seeds its own generator with [seed, stream].
SPAWN_STREAM = 1
SENSING_STREAM = 2
ESCAPE_STREAM = 3
