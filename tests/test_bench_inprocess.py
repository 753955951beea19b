"""`swarmrt bench --backend inprocess`: the in-process backend alone, no process per agent."""

from __future__ import annotations

import json
import subprocess

import pytest
from conftest import ROOT, SWARMRT

from swarmrt.config.world import load_world
from swarmrt.run.bench import bench_inprocess_size


def test_inprocess_bench_reports_speed_memory_and_where_the_time_goes():
    cfg = load_world(ROOT / "worlds/corridor.toml", agents=10)
    row = bench_inprocess_size(cfg, 30, 12, density=0.5)
    assert row["agents"] == 30 and row["ticks"] == 12 and row["density"] == 0.5
    assert row["agent_ticks_per_s"] == pytest.approx(30 * row["ticks_per_s"], rel=0.01)
    assert row["peak_rss_mb"] > 10
    shares = [row["world_share"], row["radio_share"], row["agents_share"]]
    assert all(0 < s < 1 for s in shares) and sum(shares) == pytest.approx(1.0, abs=0.01)


def test_cli_runs_the_inprocess_bench_and_refuses_an_unknown_backend():
    done = subprocess.run(
        [*SWARMRT, "bench", "--backend", "inprocess", "--agents", "8,20", "--ticks", "5", "--workers", "2", "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    rows = [json.loads(line) for line in done.stdout.strip().splitlines()]
    assert [r["agents"] for r in rows] == [8, 20] and all(r["ticks"] == 5 and r["workers"] == 2 for r in rows)
    bad = subprocess.run(
        [*SWARMRT, "bench", "--backend", "zenoh"], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert bad.returncode == 2 and "error: --backend 'zenoh'" in bad.stderr


def test_density_grows_the_arena_for_more_agents_than_the_worlds_spawn_holds_and_without_it_is_an_error():
    """corridor's spawn grid holds 264 agents: at a density the arena grows for 300."""

    def bench(*extra):
        return subprocess.run(
            [*SWARMRT, "bench", "--backend", "inprocess", "--agents", "300", "--ticks", "2", "--json", *extra],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
        )

    grown = bench("--density", "0.5")
    assert grown.returncode == 0, grown.stderr[-3000:]
    assert json.loads(grown.stdout)["agents"] == 300
    crowded = bench()
    assert crowded.returncode == 2 and "holds 264 agents" in crowded.stderr and "Traceback" not in crowded.stderr
