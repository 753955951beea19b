"""The in-process backend with its agents' decisions split among worker processes gives
the ground truth, events and counters of one process, bit for bit."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import signal
import subprocess

import pytest
from conftest import CORRIDOR, ROOT, SWARMRT

from swarmrt.config.world import load_world
from swarmrt.core.messages import encode
from swarmrt.run.inprocess import InprocessRun

pytestmark = pytest.mark.integration


def world(count: int, ticks: int, **sections):
    cfg = load_world(CORRIDOR, agents=count)
    cfg = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, duration=ticks * cfg.world.dt))
    for name, changes in sections.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name), **changes)})
    return cfg


def outcome(cfg, workers: int):
    """Every tick's truth, every event and every agent's and the medium's counters."""
    truths, events = [], []
    run = InprocessRun(cfg, workers)
    run.run(lambda t: truths.append(encode(t)), lambda e: events.append(encode(e)))
    medium = run.medium.counters() if run.medium is not None else {}
    assert not multiprocessing.active_children()  # the workers handed in their counters and left
    return truths, events, run.agent_counters(), medium


LOSSY = {"loss": 0.3, "latency": 0.1, "jitter": 0.1}


@pytest.mark.parametrize(
    "sections",
    [
        {"comms": {**LOSSY, "bandwidth": 2000.0, "capacity": 4}},
        {"comms": {**LOSSY, "transport": "direct"}},
        {"agents": {"model": "unicycle"}, "comms": LOSSY},
    ],
    ids=["medium-lossy-bandwidth-capacity", "direct-lossy", "car"],
)
def test_workers_give_the_single_process_run(sections):
    cfg = world(24, 160, **sections)
    one = outcome(cfg, 1)
    assert len(one[0]) == 161 and any(c["nbr_sent"] for _, c in one[2])
    for workers in (2, 3):
        assert outcome(cfg, workers) == one, f"{workers} workers"


def test_a_goal_change_reaches_every_worker():
    """Waypoints: the leader advances on the agents' reports, and every brain, in whichever
    process, takes the new goal from the same tick."""
    cfg = load_world(ROOT / "worlds" / "waypoints.toml", agents=12)
    cfg = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, duration=60.0))
    one = outcome(cfg, 1)
    assert sum(b"goal_reached" in e for e in one[1]) >= 2  # reports that move the leader on
    assert outcome(cfg, 2) == one


def test_a_worker_that_dies_ends_the_run_with_its_name():
    run = InprocessRun(world(12, 50), 2)
    worker = run.pool.procs[0]
    os.kill(worker.pid, signal.SIGKILL)
    with pytest.raises(RuntimeError, match=r"the agents' worker brains-1 ended \(exit code -9\)"):
        run.run()
    assert not multiprocessing.active_children()


def test_workers_from_the_command_line(tmp_path):
    def launch(*extra):
        done = subprocess.run(
            [*SWARMRT, "launch", str(CORRIDOR), "--agents", "12", "--duration", "5", "--json", "--viz", "none"]
            + ["--backend", "inprocess", "--out", str(tmp_path), "--no-record", *extra],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
        )
        return done

    one, two = launch("--workers", "1"), launch("--workers", "2")
    assert one.returncode == two.returncode == 0, two.stderr[-2000:]
    a, b = json.loads(one.stdout), json.loads(two.stdout)
    for key in ("ticks", "reached", "collisions", "min_separation", "min_clearance", "messages", "per_agent"):
        assert a[key] == b[key], key
    wrong = subprocess.run(
        [*SWARMRT, "launch", str(CORRIDOR), "--workers", "2", "--viz", "none"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert wrong.returncode == 2
    assert "--workers 2: only the in-process backend splits its agents among processes" in wrong.stderr
