"""What a `swarmrt launch` is asked to do: the options the supervisor runs with."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from swarmrt.config.chaos import Chaos
from swarmrt.core.schema import WorldConfig
from swarmrt.run.restart import DEFAULT_MAX_RESTARTS

ROLES = ("world", "leader", "recorder", "viz", "agents")


@dataclass
class LaunchOptions:
    cfg: WorldConfig
    clock: str = "lockstep"
    speed: float = 0.0
    run_id: str | None = None
    out: Path = Path("runs")
    listen: str | None = None
    until_reached: bool = False
    json_output: bool = False
    command_line: list[str] = field(default_factory=list)
    record: bool = True  # spawn the recorder: runs/<run_id>/run.mcap
    viz: str = "none"  # spawn | rrd | web | foxglove | none: the viewer process (swarmrt.run.viewers)
    viz_options: dict = field(default_factory=dict)  # ir, links, fps, web_port, grpc_port, port (the viewer's run())
    restart: str = "never"  # never | on-failure | always: what happens to an agent or the leader that dies
    max_restarts: int = DEFAULT_MAX_RESTARTS  # per process, then it stays down
    chaos: Chaos | None = None
    only: frozenset[str] | None = None  # the roles this host runs (ROLES); None: all of them
    zenoh_config: str | None = None  # a Zenoh configuration file for every session of the run
    secret: str | None = None  # the run's ctl secret (default: a fresh random one)
    workers: int = 1  # in-process backend: processes the agents' decisions are split among (run/agent_pool.py)
