"""The robots' exteroceptive sensors, evaluated for the whole swarm in one vectorised pass.

Geometry finds each agent's candidates through grids (core/grid.py), so the pass costs
O(N·k) for k obstacles and bodies in reach.

Ranges are measured from the body surface; bearings are relative to the heading. Random
numbers are drawn only when noise or dropout is enabled, in a fixed order, so a given rng
state always yields the same readings and a noiseless world consumes no randomness.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from swarmrt.core.geometry import Obstacles, nearest_bodies, wrap_angle
from swarmrt.core.grid import grown

SENSOR_MODELS = ("ir_ring", "range_bearing")
CONE_STEP = math.radians(5.0)  # a cone is sampled by rays at most this far apart, edges included


@dataclass(frozen=True)
class SensorSpec:
    """What every agent's sensor measures and how imperfectly."""

    model: str  # "ir_ring" | "range_bearing"
    count: int  # rays for ir_ring
    range: float  # max range, measured from the body surface (m)
    noise: float  # std dev of range noise (m)
    dropout: float  # probability a reading is missing
    body_radius: float
    # ir_ring: each ray's bearing (rad; empty = `count` evenly spaced) and the full width
    # of every sensor's cone (rad; 0 = one ray): a reading is the nearest return in its cone.
    angles: tuple[float, ...] = ()
    cone: float = 0.0
    # Ultrasonic sensors beside the IR ring (bearings, rad; empty = none): a wide cone,
    # the nearest return in it, out to their own range; readings follow the IR ones.
    ultrasonic: tuple[float, ...] = ()
    ultrasonic_range: float = 0.0
    ultrasonic_cone: float = 0.0

    def __post_init__(self):
        if self.model not in SENSOR_MODELS:
            raise ValueError(f"unknown sensor model {self.model!r}, expected one of {SENSOR_MODELS}")
        if self.model == "ir_ring" and self.count < 1:
            raise ValueError("ir_ring needs count >= 1")
        if self.range < 0.0 or self.noise < 0.0 or self.body_radius < 0.0:
            raise ValueError("range, noise and body_radius must be >= 0")
        if not 0.0 <= self.dropout <= 1.0:
            raise ValueError("dropout is a probability in [0, 1]")
        if self.angles and len(self.angles) != self.count:
            raise ValueError(f"{len(self.angles)} ray angles for {self.count} rays")
        if not (0.0 <= self.cone < 2 * math.pi and 0.0 <= self.ultrasonic_cone < 2 * math.pi):
            raise ValueError("a cone's width is in [0, 2 pi)")
        if self.ultrasonic_range < 0.0:
            raise ValueError("ultrasonic_range must be >= 0")

    def body_reach(self) -> float:
        """Centre distance (with the grid's slack) within which another body can show in a
        reading: what the body pairs given to sense_all must cover."""
        reach = max(self.range, self.ultrasonic_range) if self.ultrasonic else self.range
        return float(grown(reach + self.body_radius + self.body_radius, 0.0))

    def bearings(self) -> np.ndarray:
        """The IR rays' bearings from the heading, in (-pi, pi] (read-only, computed once)."""
        return self._once(
            "_bearings",
            lambda: wrap_angle(np.asarray(self.angles, dtype=float)) if self.angles else ring_bearings(self.count),
        )

    def sonar_bearings(self) -> np.ndarray:
        """The ultrasonic sensors' bearings from the heading, in (-pi, pi] (read-only, computed once)."""
        return self._once("_sonar_bearings", lambda: wrap_angle(np.asarray(self.ultrasonic, dtype=float)))

    def ring_layout(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """For n agents, every ir_ring reading's bearing (IR rays, then ultrasonic sensors, agent
        by agent) and where each agent's begin (read-only, kept for the last n asked)."""
        cached = self.__dict__.get("_ring_layout")
        if cached is None or cached[0] != n:
            bearings = np.concatenate([self.bearings(), self.sonar_bearings()]) if self.ultrasonic else self.bearings()
            tiled, starts = np.tile(bearings, n), np.arange(n + 1) * len(bearings)
            tiled.setflags(write=False)
            starts.setflags(write=False)
            cached = (n, tiled, starts)
            object.__setattr__(self, "_ring_layout", cached)
        return cached[1], cached[2]

    def _once(self, name: str, make) -> np.ndarray:
        """A derived array of this (frozen) spec, made on first use and kept read-only."""
        cached = self.__dict__.get(name)
        if cached is None:
            cached = make()
            cached.setflags(write=False)
            object.__setattr__(self, name, cached)
        return cached


@dataclass(frozen=True, eq=False)
class Reading:
    """One agent's exteroceptive reading: ranges from the body surface, bearings from the heading."""

    ranges: np.ndarray  # (K,) float64, inf = no return
    bearings: np.ndarray  # (K,) float64, radians relative to heading, in (-pi, pi]


@dataclass(frozen=True, eq=False)
class Readings:
    """Every agent's reading in flat arrays: agent i's returns are rows starts[i]:starts[i + 1]."""

    ranges: np.ndarray  # (K,)
    bearings: np.ndarray  # (K,)
    starts: np.ndarray  # (N + 1,)
    width: int = 0  # if > 0, every agent has this many returns (starts = arange(N + 1) * width)

    def __len__(self) -> int:
        return len(self.starts) - 1

    def __getitem__(self, i: int) -> Reading:
        if not 0 <= i < len(self):
            raise IndexError(i)
        lo, hi = self.starts[i], self.starts[i + 1]
        return Reading(self.ranges[lo:hi], self.bearings[lo:hi])

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def lists(self) -> tuple[list[list[float]], list[list[float]]]:
        """Every agent's ranges and bearings as lists of floats, converted in one pass (one
        reshape when every agent has as many returns, as an IR ring does)."""
        n, width = len(self), self.width
        if width:
            return self.ranges.reshape(n, width).tolist(), self.bearings.reshape(n, width).tolist()
        bounds = self.starts.tolist()
        spans = list(itertools.pairwise(bounds))
        ranges, bearings = self.ranges.tolist(), self.bearings.tolist()
        return [ranges[lo:hi] for lo, hi in spans], [bearings[lo:hi] for lo, hi in spans]


def ring_bearings(count: int) -> np.ndarray:
    """Evenly spaced ray bearings, first straight ahead (0), then counter-clockwise."""
    return wrap_angle(2.0 * np.pi * np.arange(count) / count)


def sense_all(
    spec: SensorSpec, obstacles: Obstacles, positions, headings, rng: np.random.Generator, pairs=None
) -> Readings:
    """Every agent's Reading, for agents at positions (N, 2) facing headings (N,); pairs
    (agent, other body), grouped by agent, all of them within spec.body_reach() at least,
    spare the search for the bodies in reach (the readings are the same)."""
    positions = np.asarray(positions, dtype=float)
    headings = np.asarray(headings, dtype=float)
    if spec.model == "ir_ring":
        return _sense_ir_ring(spec, obstacles, positions, headings, rng, pairs)
    return _sense_range_bearing(spec, obstacles, positions, headings, rng, pairs)


@functools.lru_cache(maxsize=16)
def cone_offsets(cone: float) -> np.ndarray:
    """The rays that sample a cone of full width `cone`, as offsets from its axis (read-only)."""
    offsets = np.zeros(1) if cone <= 0.0 else np.linspace(-0.5 * cone, 0.5 * cone, 1 + math.ceil(cone / CONE_STEP))
    offsets.setflags(write=False)
    return offsets


def _cast_cones(spec, obstacles, positions, headings, bearings, cone, reach, pairs) -> np.ndarray:
    """(N, S): per agent and sensor, the nearest return within the sensor's cone, from the surface."""
    offsets = cone_offsets(cone)
    rays = bearings if len(offsets) == 1 else (bearings[:, None] + offsets).ravel()
    nearest = obstacles.cast_rays(
        positions,
        headings[:, None] + rays,
        reach + spec.body_radius,
        bodies=positions,
        body_radius=spec.body_radius,
        self_index=np.arange(len(positions)),
        body_pairs=pairs,
    )
    if len(offsets) > 1:
        nearest = nearest.reshape(len(positions), len(bearings), len(offsets)).min(axis=2)
    return np.maximum(nearest - spec.body_radius, 0.0)


def _sense_ir_ring(spec, obstacles, positions, headings, rng, pairs):
    ranges = _cast_cones(spec, obstacles, positions, headings, spec.bearings(), spec.cone, spec.range, pairs)
    if spec.ultrasonic:
        sonar = spec.sonar_bearings()
        echoes = _cast_cones(
            spec, obstacles, positions, headings, sonar, spec.ultrasonic_cone, spec.ultrasonic_range, pairs
        )
        ranges = np.concatenate([ranges, echoes], axis=1)
    ranges = _corrupt(ranges, spec, rng)
    bearings, starts = spec.ring_layout(len(positions))
    return Readings(ranges.ravel(), bearings, starts, ranges.shape[1])


def _sense_range_bearing(spec, obstacles, positions, headings, rng, pairs):
    reach = spec.range + spec.body_radius
    obstacle_owner, obstacle_points = obstacles.nearest_points(positions, reach)
    body_owner, body_points = nearest_bodies(
        positions, positions, spec.body_radius, reach, np.arange(len(positions)), pairs
    )
    # Stable sort keeps, per agent, obstacles (in obstacle order) before bodies (by index).
    owner = np.concatenate([obstacle_owner, body_owner])
    order = np.argsort(owner, kind="stable")
    owner = owner[order]
    offsets = np.concatenate([obstacle_points, body_points])[order] - positions[owner]
    distance = np.sqrt(offsets[:, 0] * offsets[:, 0] + offsets[:, 1] * offsets[:, 1])
    ranges = np.maximum(distance - spec.body_radius, 0.0)
    ranges = _corrupt(ranges, spec, rng)
    bearings = wrap_angle(np.arctan2(offsets[:, 1], offsets[:, 0]) - headings[owner])
    return Readings(ranges, bearings, np.searchsorted(owner, np.arange(len(positions) + 1)))


def _corrupt(ranges: np.ndarray, spec: SensorSpec, rng: np.random.Generator) -> np.ndarray:
    """Add range noise (clipped at 0), then drop readings to inf; one draw per enabled effect."""
    if spec.noise > 0.0:
        ranges = np.maximum(ranges + rng.normal(0.0, spec.noise, ranges.shape), 0.0)
    if spec.dropout > 0.0:
        ranges = np.where(rng.random(ranges.shape) < spec.dropout, np.inf, ranges)
    return ranges


def reading_points(reading: Reading, position, heading: float, body_radius: float) -> np.ndarray:
    """World-frame points (K, 2) of a reading's finite returns: sense_all's measurement inverted."""
    finite = np.isfinite(reading.ranges)
    reach = body_radius + reading.ranges[finite]
    angle = heading + reading.bearings[finite]
    return np.column_stack([position[0] + reach * np.cos(angle), position[1] + reach * np.sin(angle)])
