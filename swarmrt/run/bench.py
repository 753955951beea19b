"""`swarmrt bench`: how fast the full distributed pipeline runs, beside its limit and the in-process backend.

Each size N runs one lockstep launch as fast as possible (physics, IR ray casts, radio,
APF, no recorder or viewer) and reads its figures from the run itself: the world's tick
percentiles and every process's CPU time from their final counters, memory from
/proc/PID/smaps_rollup sampled while the run is going. Then the bare loop (run/bare.py:
the same processes and router, one message in and one out per agent per tick, no
model) gives the limit, and `ratio_to_bare` says how close the pipeline comes to it.

With `--backend inprocess` no process is started per agent: each size runs the in-process
backend alone, in a forked child so that its peak memory is its own, and says where the
time goes (world, radio medium, agents).
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import resource
import tempfile
import threading
import time
from pathlib import Path

from rich.console import Console

from swarmrt.core.schema import WorldConfig
from swarmrt.run.bare import bare_loop
from swarmrt.run.inprocess import InprocessRun

# s: reading every agent's smaps_rollup costs ~0.2 ms each, CPU the pipeline under test then lacks
# (the bare loop pays nothing alike): often until the agents are up, then seldom.
MEMORY_FIRST_PERIOD, MEMORY_SAMPLE_PERIOD = 0.2, 2.0


def scale_world(cfg: WorldConfig, scale: float) -> WorldConfig:
    """The same world `scale` times larger in every length except the bodies' own."""
    if scale == 1.0:
        return cfg

    def pt(p):
        return None if p is None else tuple(v * scale for v in p)

    obstacles = tuple(
        dataclasses.replace(
            o,
            center=pt(o.center),
            radius=None if o.radius is None else o.radius * scale,
            a=pt(o.a),
            b=pt(o.b),
            thickness=o.thickness * scale,
            points=None if o.points is None else tuple(pt(p) for p in o.points),
            at=pt(o.at),
        )
        for o in cfg.obstacles
    )
    m = cfg.mission
    mission = dataclasses.replace(
        m, goal=pt(m.goal), waypoints=tuple(pt(w) for w in m.waypoints), goal_radius=m.goal_radius * scale
    )
    world = dataclasses.replace(cfg.world, bounds=pt(cfg.world.bounds))
    agents = dataclasses.replace(cfg.agents, spawn_region=pt(cfg.agents.spawn_region))
    return dataclasses.replace(cfg, world=world, agents=agents, obstacles=obstacles, mission=mission)


def at_density(cfg: WorldConfig, density: float) -> WorldConfig:
    """Scale the world so that its agents start spread at `density` per square metre."""
    x0, y0, x1, y1 = cfg.agents.spawn_region
    area = (x1 - x0) * (y1 - y0)
    scale = math.sqrt(cfg.agents.count / (density * area))
    scaled = scale_world(cfg, scale)
    return dataclasses.replace(scaled, agents=dataclasses.replace(scaled.agents, spawn="random"))


def memory_mb(pid: int) -> tuple[float, float] | None:
    """(PSS, RSS) of a process in MB, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    fields = {}
    for line in text.splitlines()[1:]:
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            fields[parts[0].rstrip(":")] = int(parts[1])
    return fields.get("Pss", 0) / 1024, fields.get("Rss", 0) / 1024


class MemorySampler(threading.Thread):
    """Samples every agent's memory while the run goes; keeps each agent's latest reading."""

    def __init__(self, processes_json: Path):
        super().__init__(daemon=True)
        self.path = processes_json
        self.readings: dict[int, tuple[float, float]] = {}
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(MEMORY_SAMPLE_PERIOD if self.readings else MEMORY_FIRST_PERIOD):
            try:
                rows = json.loads(self.path.read_text())
            except (OSError, json.JSONDecodeError):
                continue
            for row in rows:
                if row["role"] == "agent":
                    reading = memory_mb(row["pid"])
                    if reading is not None:
                        self.readings[row["id"]] = reading


def inprocess_ticks_per_s(cfg: WorldConfig) -> float:
    run = InprocessRun(cfg)
    start = time.perf_counter()
    run.run()
    return cfg.ticks / (time.perf_counter() - start)


def sized(cfg: WorldConfig, agents: int, ticks: int, density: float | None) -> WorldConfig:
    """The bench's world: `agents` bodies for `ticks` ticks, spread at `density` if given."""
    cfg = dataclasses.replace(
        cfg,
        agents=dataclasses.replace(cfg.agents, count=agents),
        world=dataclasses.replace(cfg.world, duration=ticks * cfg.world.dt),
    )
    return at_density(cfg, density) if density else cfg


def _inprocess_child(cfg: WorldConfig, workers: int, conn) -> None:
    run = InprocessRun(cfg, workers)
    start = time.perf_counter()
    run.run()
    wall = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
    conn.send((run.world.tick, wall, peak_mb, dataclasses.asdict(run.spent)))
    conn.close()


def bench_inprocess_size(cfg: WorldConfig, agents: int, ticks: int, density: float | None, workers: int = 1) -> dict:
    """One size on the in-process backend alone, in a child process of its own (with
    `workers`, its agents' decisions split among that many processes: the peak memory is
    the run's process's)."""
    cfg = sized(cfg, agents, ticks, density)
    ctx = multiprocessing.get_context("fork")
    ours, theirs = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_inprocess_child, args=(cfg, workers, theirs))  # not a daemon: it may start workers
    child.start()
    theirs.close()
    try:
        done_ticks, wall, peak_mb, spent = ours.recv()
    except EOFError:
        child.join()
        raise RuntimeError(f"in-process bench with {agents} agents failed (exit {child.exitcode})") from None
    child.join()
    total = sum(spent.values()) or 1.0
    return {
        "agents": agents,
        "ticks": done_ticks,
        "ticks_per_s": round(done_ticks / wall, 2),
        "agent_ticks_per_s": round(done_ticks * agents / wall),
        "ms_per_tick": round(1000 * wall / done_ticks, 2),
        "peak_rss_mb": round(peak_mb, 1),
        **{f"{part}_share": round(seconds / total, 3) for part, seconds in spent.items()},
        "density": density,
        "workers": workers,
    }


def bench_size(cfg: WorldConfig, agents: int, ticks: int, density: float | None, out: Path) -> dict:
    """One size: a distributed lockstep run, then the in-process backend on the same world."""
    from swarmrt.run.supervisor import LaunchOptions, Supervisor

    cfg = sized(cfg, agents, ticks, density)
    run_id = f"bench-{agents}-{int(time.time())}"
    opts = LaunchOptions(
        cfg=cfg, clock="lockstep", speed=0.0, run_id=run_id, out=out, json_output=True, record=False, viz="none"
    )
    supervisor = Supervisor(opts, Console(stderr=True, quiet=True))
    sampler = MemorySampler(supervisor.run_dir / "processes.json")
    sampler.start()
    code = supervisor.run(report=False)
    sampler.done.set()
    sampler.join()
    summary = json.loads((supervisor.run_dir / "summary.json").read_text())
    if code != 0:
        raise RuntimeError(
            f"bench run with {agents} agents failed (exit {code}): {summary.get('error', 'see ' + str(supervisor.run_dir))}"
        )
    stats = json.loads((supervisor.run_dir / "stats.json").read_text())
    world = next(s for s in stats if s["role"] == "world")
    agent_rows = [s for s in stats if s["role"] == "agent"]
    done_ticks = summary["ticks"]
    ticks_per_s = done_ticks / summary["wall_time"]
    memory = list(sampler.readings.values())
    bare = bare_loop(agents, ticks)
    in_ticks_per_s = inprocess_ticks_per_s(cfg)
    return {
        "agents": agents,
        "ticks": done_ticks,
        "ticks_per_s": round(ticks_per_s, 1),
        "bare_ticks_per_s": round(bare.ticks_per_s, 1),
        "ratio_to_bare": round(ticks_per_s / bare.ticks_per_s, 2),
        "agent_ticks_per_s": round(ticks_per_s * agents),
        "tick_p50_ms": world.get("tick_p50_ms"),
        "tick_p99_ms": world.get("tick_p99_ms"),
        "startup_s": summary["startup_s"],
        "pss_mb_per_agent": round(sum(m[0] for m in memory) / len(memory), 1) if memory else None,
        "rss_mb_per_agent": round(sum(m[1] for m in memory) / len(memory), 1) if memory else None,
        "cpu_ms_per_agent_tick": round(
            1000 * sum(a.get("tick_cpu_s", 0.0) for a in agent_rows) / (agents * done_ticks), 3
        ),
        "world_cpu_ms_per_tick": round(1000 * world.get("tick_cpu_s", 0.0) / done_ticks, 3),
        "bare_cpu_ms_per_agent_tick": round(bare.cpu_ms_per_agent_tick, 3),
        "bare_world_cpu_ms_per_tick": round(bare.world_cpu_ms_per_tick, 3),
        "msgs_in_per_agent_tick": round(sum(a.get("msgs_in", 0) for a in agent_rows) / (agents * done_ticks), 2),
        "late_ticks": summary["late_ticks"],
        "inprocess_ticks_per_s": round(in_ticks_per_s, 1),
        "inprocess_ratio": round(in_ticks_per_s / ticks_per_s, 2),
        "density": density,
    }


def bench(cfg: WorldConfig, sizes: list[int], ticks: int, density: float | None, out: Path | None = None) -> list[dict]:
    with tempfile.TemporaryDirectory(prefix="swarmrt-bench-") as tmp:
        return [bench_size(cfg, n, ticks, density, out or Path(tmp)) for n in sizes]
