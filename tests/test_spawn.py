"""The random spawn against its definition: candidates one at a time, each tested against
every obstacle and every agent placed before it (tests/scalar_reference.py's surface distance)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scalar_reference as ref
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmrt.config.world import load_world
from swarmrt.core.schema import SPAWN_STREAM
from swarmrt.core.spawn import PlacementError, random_positions
from swarmrt.run.bench import sized

CLUTTER = Path(__file__).resolve().parent.parent / "worlds" / "clutter.toml"


def placed_one_at_a_time(cfg) -> np.ndarray | None:
    """Rejection sampling as defined: at most 200 N candidates, None if N do not fit."""
    a = cfg.agents
    rng = np.random.default_rng([cfg.world.seed, SPAWN_STREAM])
    obstacles = cfg.build_obstacles()
    kept: list[tuple[float, float]] = []
    for _ in range(200 * a.count):
        x, y = rng.uniform(a.spawn_region[:2], a.spawn_region[2:])
        if ref.surface_distance(obstacles, float(x), float(y))[0] <= a.radius:
            continue
        if all(math.hypot(x - px, y - py) >= a.spacing for px, py in kept):
            kept.append((float(x), float(y)))
            if len(kept) == a.count:
                return np.array(kept)
    return None


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), count=st.integers(1, 60), density=st.sampled_from([0.3, 1.0, 2.5]))
def test_random_spawn_places_as_one_candidate_at_a_time(seed, count, density):
    cfg = sized(load_world(CLUTTER, [f"world.seed={seed}"]), count, 10, density)
    expected = placed_one_at_a_time(cfg)
    if expected is None:
        with pytest.raises(PlacementError):
            random_positions(cfg)
    else:
        assert random_positions(cfg).tobytes() == expected.tobytes()
