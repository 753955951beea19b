"""One launch as a function: a world or launch file and options in, an exit code out.

`swarmrt launch` parses its command line into a `LaunchRequest`, each run of an experiment
builds one, and `swarmrt agents` resolves its world the same way. An option left None
comes from the launch file, then from its default; a launch file is read once.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import sys
import typing
from dataclasses import dataclass, replace
from pathlib import Path

from rich.console import Console

from swarmrt.config.chaos import Chaos
from swarmrt.config.launch import CLOCKS, RESTART_POLICIES, VIZ_MODES, LaunchFile, check_run_id, load_source
from swarmrt.config.world import load_world
from swarmrt.core.errors import UserError
from swarmrt.core.schema import WorldConfig
from swarmrt.core.summary import RunSummary
from swarmrt.run import supervisor
from swarmrt.run.options import ROLES, LaunchOptions
from swarmrt.run.restart import DEFAULT_MAX_RESTARTS
from swarmrt.run.rundir import new_run_id, secret_from_file
from swarmrt.run.supervisor import EXIT_INTERRUPTED

BACKENDS = ("distributed", "inprocess")  # one OS process per agent over Zenoh, or one process and no bus


class LaunchError(UserError):
    """A launch option the user must fix."""


@dataclass(frozen=True)
class LaunchRequest:
    """A launch as asked for: `source` is a world file or a launch file."""

    source: Path
    agents: int | None = None
    duration: float | None = None
    seed: int | None = None
    sets: tuple[str, ...] = ()  # after the launch file's own `set`
    clock: str | None = None
    speed: float | None = None  # lockstep pacing: 0 as fast as possible (default), 1 wall pace
    run_id: str | None = None  # default: time + random
    out: Path = Path("runs")
    listen: str | None = None
    until_reached: bool | None = None
    json_output: bool = False
    record: bool | None = None
    viz: str | None = None  # None: the desktop viewer with a display, else an .rrd file
    backend: str = "distributed"
    restart: str | None = None
    max_restarts: int | None = None
    chaos: str | None = None  # "kill=RATE[,seed=S]"
    only: str | None = None  # comma-separated roles run on this host
    zenoh_config: Path | None = None
    secret_file: Path | None = None  # created (mode 0600) if missing
    workers: int = 1  # in-process backend: processes that make the agents' decisions
    command_line: tuple[str, ...] = ()


@dataclass(frozen=True)
class ResolvedWorld:
    """The world a request runs and the launch options of its source."""

    spec: LaunchFile
    cfg: WorldConfig
    clock: str


def resolve_world(req: LaunchRequest) -> ResolvedWorld:
    """The request's world with the launch file's and the request's overrides, checked."""
    check_run_id(req.run_id)
    spec = load_source(req.source)
    s = spec.launch
    clock = req.clock or s.clock
    if clock not in CLOCKS:
        raise LaunchError(f"--clock {clock!r}: must be {' or '.join(map(repr, CLOCKS))}")
    if req.zenoh_config is not None and not req.zenoh_config.is_file():
        raise LaunchError(f"--zenoh-config {req.zenoh_config}: no such file")
    cfg = load_world(
        spec.world,
        [*s.set, *req.sets],
        agents=_given(req.agents, s.agents),
        duration=_given(req.duration, s.duration),
        seed=_given(req.seed, s.seed),
    )
    return ResolvedWorld(spec, cfg, clock)


def workers_problem(workers: int, backend: str) -> str | None:
    """What is wrong with `--workers` on `backend`, if anything (launch and bench alike)."""
    if workers < 1:
        return f"--workers {workers}: must be >= 1"
    if workers > 1 and backend != "inprocess":
        return f"--workers {workers}: only the in-process backend splits its agents among processes (the distributed one runs one per agent)"
    return None


def resolve_launch(req: LaunchRequest) -> LaunchOptions:
    """Everything `swarmrt launch` checks before it starts anything, as supervisor options."""
    world = resolve_world(req)
    s = world.spec.launch
    speed = _given(req.speed, s.speed)
    if speed is not None and speed < 0:
        raise LaunchError(f"--speed {speed}: must be >= 0")
    if req.backend not in BACKENDS:
        raise LaunchError(f"--backend {req.backend!r}: must be {' or '.join(map(repr, BACKENDS))}")
    if req.backend == "inprocess" and world.clock != "lockstep":
        raise LaunchError(f"--backend inprocess --clock {world.clock}: the in-process backend runs lockstep only")
    if problem := workers_problem(req.workers, req.backend):
        raise LaunchError(problem)
    restart = req.restart or s.restart
    if restart not in RESTART_POLICIES:
        raise LaunchError(f"--restart {restart!r}: must be one of {', '.join(RESTART_POLICIES)}")
    max_restarts = _given(req.max_restarts, s.max_restarts)
    if max_restarts is not None and max_restarts < 0:
        raise LaunchError(f"--max-restarts {max_restarts}: must be >= 0")
    return LaunchOptions(
        cfg=world.cfg,
        clock=world.clock,
        speed=speed if speed is not None else (1.0 if world.clock == "realtime" else 0.0),
        run_id=req.run_id,
        out=req.out,
        listen=req.listen,
        until_reached=bool(_given(req.until_reached, s.until_reached)),
        json_output=req.json_output,
        command_line=list(req.command_line),
        record=_given(req.record, s.record),
        viz=viz_mode(req.viz or (None if s.viz == "auto" else s.viz)),
        restart=restart,
        max_restarts=DEFAULT_MAX_RESTARTS if max_restarts is None else max_restarts,
        chaos=_chaos(req, world.spec),
        only=_roles(req.only),
        zenoh_config=str(req.zenoh_config) if req.zenoh_config is not None else None,
        secret=_secret(req.secret_file, create=True) if req.secret_file is not None else None,
        workers=req.workers,
    )


@dataclass(frozen=True)
class Launched:
    """A launch that ran to its end: its exit code, its summary and its run directory."""

    code: int
    summary: RunSummary
    run_dir: Path


def run_launch(req: LaunchRequest) -> int:
    """Run one launch to its end as `swarmrt launch` does (progress, then the summary
    table or JSON line); its exit code."""
    opts = resolve_launch(req)
    if req.backend == "inprocess":
        return _run_inprocess(opts, report=True).code
    return supervisor.launch(opts)


def start(opts: LaunchOptions, backend: str) -> Launched:
    """Run resolved options on a backend silently (the Python API): nothing printed, the
    summary returned."""
    run_id = opts.run_id or new_run_id()
    opts = replace(opts, run_id=run_id)
    if backend == "inprocess":
        return _run_inprocess(opts, report=False)
    code = supervisor.launch(opts, report=False)
    run_dir = opts.out / run_id
    return Launched(code, typing.cast(RunSummary, json.loads((run_dir / "summary.json").read_text())), run_dir)


def run_remote_agents(req: LaunchRequest, connect: list[str], ids: str) -> int:
    """`swarmrt agents`: run some agents of a run supervised on another host."""
    from swarmrt.run.remote import parse_ids, run_agents
    from swarmrt.transport.bus import is_loopback_endpoint

    if req.run_id is None:
        raise LaunchError("--run-id is required: the run whose agents these are")
    world = resolve_world(req)
    try:
        chosen = parse_ids(ids, world.cfg.agents.count)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    secret = _secret(req.secret_file, create=False) if req.secret_file is not None else None
    console = Console(stderr=True)
    for ep in connect:
        if not is_loopback_endpoint(ep):
            console.print(
                f"[yellow]warning: connecting to {ep}, beyond this host: use TLS (--zenoh-config, docs/security.md) on networks you do not trust",
                soft_wrap=True,
            )
    if secret is None:
        console.print(
            "[yellow]warning: no --secret-file: the run cannot stop or steer these agents; they leave 5 s after its world is gone",
            soft_wrap=True,
        )
        secret = secrets.token_hex(16)
    zenoh_config = str(req.zenoh_config) if req.zenoh_config else None
    return run_agents(world.cfg, req.run_id, connect, chosen, world.clock, secret, zenoh_config, req.out, console)


def viz_mode(viz: str | None) -> str:
    """`--viz` checked; its default is the desktop viewer with a display, else an .rrd file."""
    if viz is None:
        return "spawn" if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") else "rrd"
    if viz not in VIZ_MODES:
        raise LaunchError(f"--viz {viz!r}: must be {', '.join(VIZ_MODES)}")
    return viz


def _given(value, default):
    return value if value is not None else default


def _chaos(req: LaunchRequest, spec: LaunchFile) -> Chaos | None:
    text = req.chaos or spec.launch.chaos
    if not text:
        return None
    try:
        return Chaos.parse(text)
    except ValueError as exc:
        if req.chaos:
            raise LaunchError(str(exc)) from None
        raise LaunchError(f"{spec.path}: launch.chaos = {text!r}: {str(exc).split(': ', 1)[-1]}") from None


def _roles(only: str | None) -> frozenset[str] | None:
    """`--only world,leader,recorder`: the roles this host runs (`agent` is `agents`)."""
    if only is None:
        return None
    roles = {"agents" if r.strip() == "agent" else r.strip() for r in only.split(",") if r.strip()}
    unknown = sorted(roles - set(ROLES))
    if unknown:
        raise LaunchError(f"--only {only!r}: unknown role {unknown[0]!r} (roles: {', '.join(ROLES)})")
    if not {"world", "leader"} <= roles:
        raise LaunchError(
            f"--only {only!r}: the world and the leader run under the supervisor; choose which of recorder, viz and agents also run here"
        )
    return frozenset(roles)


def _secret(path: Path, create: bool) -> str:
    try:
        return secret_from_file(path, create=create)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None


def _run_inprocess(opts: LaunchOptions, report: bool) -> Launched:
    """The in-process backend; Ctrl-C stops it after the current tick (exit 130)."""
    from swarmrt.run.inprocess import launch_inprocess
    from swarmrt.tools.summary_table import print_summary

    run_id = opts.run_id or new_run_id()
    interrupted: list[bool] = []
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.append(True))
    try:
        summary = launch_inprocess(
            opts.cfg,
            run_id,
            opts.out,
            opts.record,
            opts.until_reached,
            opts.command_line,
            lambda: bool(interrupted),
            opts.workers,
        )
    finally:
        signal.signal(signal.SIGINT, previous)
    if report and opts.json_output:
        sys.stdout.write(json.dumps(summary, separators=(",", ":")) + "\n")
        sys.stdout.flush()
    elif report:
        print_summary(summary, Console())
    return Launched(EXIT_INTERRUPTED if interrupted else 0, summary, opts.out / run_id)
