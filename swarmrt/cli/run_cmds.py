"""Commands that check, start, join, record or measure runs: check, launch, experiment,
agents, router, record, bench."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from swarmrt.cli.common import AgentsOpt, Commands, ConnectOpt, DurationOpt, SeedOpt, SetOpt, WorldArg
from swarmrt.config.launch import DEFAULT_ENDPOINT, check_run_id
from swarmrt.config.world import load_world
from swarmrt.core.errors import UserError

commands = Commands()


@commands.command()
def check(world: WorldArg, set_: SetOpt = None, agents: AgentsOpt = None) -> None:
    """Validate a world (or launch) file without running it: its keys, its program, its mission."""
    from swarmrt.api import load_world as load

    cfg = load(world, agents=agents, set=set_ or []).cfg
    typer.echo(
        f"{world}: ok — {cfg.world.name}, {cfg.agents.count} agents, {len(cfg.obstacles)} obstacles, {cfg.ticks} ticks of {cfg.world.dt} s"
    )


@commands.command()
def launch(
    world: WorldArg,
    agents: AgentsOpt = None,
    duration: DurationOpt = None,
    seed: SeedOpt = None,
    clock: Annotated[
        Optional[str], typer.Option(help="lockstep (reproducible, default) or realtime (wall pace).")
    ] = None,
    speed: Annotated[
        Optional[float], typer.Option(help="Lockstep pacing: 0 = as fast as possible, 1 = wall pace.")
    ] = None,
    set_: SetOpt = None,
    run_id: Annotated[Optional[str], typer.Option("--run-id", help="Run id (default: time + random).")] = None,
    out: Annotated[Path, typer.Option(help="Folder for run outputs.")] = Path("runs"),
    listen: Annotated[
        Optional[str], typer.Option(help="Router endpoint, e.g. tcp/127.0.0.1:7447 (default: a free loopback port).")
    ] = None,
    until_reached: Annotated[
        Optional[bool],
        typer.Option("--until-reached/--no-until-reached", help="Stop as soon as every agent reached its goal."),
    ] = None,
    json_output: Annotated[
        bool, typer.Option("--json", help="Print the run summary as one JSON line, last on stdout.")
    ] = False,
    record: Annotated[
        Optional[bool],
        typer.Option("--record/--no-record", help="Record every message to <out>/<run_id>/run.mcap (default: on)."),
    ] = None,
    viz: Annotated[
        Optional[str],
        typer.Option(
            "--viz",
            help="Rerun view: spawn (desktop viewer), rrd (<out>/<run_id>/run.rrd only), web (web viewer on 127.0.0.1); foxglove (a Foxglove WebSocket bridge on 127.0.0.1:8765, or a free port); none. Default: spawn with a display, else rrd; the Rerun views write run.rrd.",
        ),
    ] = None,
    backend: Annotated[
        str,
        typer.Option(
            help="distributed (one OS process per agent over Zenoh) or inprocess (one process, no bus, identical lockstep ground truth)."
        ),
    ] = "distributed",
    workers: Annotated[
        int,
        typer.Option(
            help="--backend inprocess: processes the agents' decisions are split among (the same ground truth for any number; each worker's agents cost ~8 us more per tick to ship, so on 2 cores it gained 1.06x at 10,000 agents and lost at 1,000)."
        ),
    ] = 1,
    restart: Annotated[
        Optional[str],
        typer.Option(
            help="never (default), on-failure or always: restart an agent (from where its body stands) or the leader that dies, with backoff."
        ),
    ] = None,
    max_restarts: Annotated[
        Optional[int], typer.Option("--max-restarts", help="Restarts per process before it stays down (default 5).")
    ] = None,
    chaos: Annotated[
        Optional[str],
        typer.Option(help="Fault injection: kill=RATE[,seed=S] SIGKILLs random agents RATE times per wall second."),
    ] = None,
    only: Annotated[
        Optional[str],
        typer.Option(
            help="Run only these roles here, e.g. world,leader,recorder (agents then come from `swarmrt agents` on other hosts). Roles: world, leader, recorder, viz, agents."
        ),
    ] = None,
    zenoh_config: Annotated[
        Optional[Path],
        typer.Option(
            "--zenoh-config",
            help="A Zenoh configuration file (JSON5) for every session of the run, e.g. TLS and access control (docs/security.md).",
        ),
    ] = None,
    secret_file: Annotated[
        Optional[Path],
        typer.Option(
            "--secret-file",
            help="The run's ctl secret: read from this file (created, mode 0600, if missing); give the same file to `swarmrt agents`.",
        ),
    ] = None,
) -> None:
    """Run a world (or a launch/*.toml file): router, world, leader and one process per agent."""
    from swarmrt.run.launching import LaunchRequest, run_launch

    request = LaunchRequest(
        source=world,
        agents=agents,
        duration=duration,
        seed=seed,
        sets=tuple(set_ or ()),
        clock=clock,
        speed=speed,
        run_id=run_id,
        out=out,
        listen=listen,
        until_reached=until_reached,
        json_output=json_output,
        record=record,
        viz=viz,
        backend=backend,
        restart=restart,
        max_restarts=max_restarts,
        chaos=chaos,
        only=only,
        zenoh_config=zenoh_config,
        secret_file=secret_file,
        workers=workers,
        command_line=tuple(sys.argv),
    )
    raise typer.Exit(run_launch(request))


@commands.command()
def experiment(
    source: Annotated[
        Path,
        typer.Argument(
            help="A world file, or a launch file with an \\[experiment] table (launch/loss_latency.toml).",
            show_default=False,
        ),
    ],
    loss: Annotated[Optional[str], typer.Option(help="Sweep comms.loss over these values, e.g. 0,0.3,0.6,0.9.")] = None,
    latency: Annotated[
        Optional[str], typer.Option(help="Sweep comms.latency (s) over these values, e.g. 0,0.2,1.0.")
    ] = None,
    param: Annotated[
        Optional[list[str]], typer.Option("--param", help="Sweep any world key: KEY=V1,V2,... (repeatable).")
    ] = None,
    seeds: Annotated[Optional[str], typer.Option(help="A number of seeds (1..N) or a list, e.g. 1,2,7.")] = None,
    agents: AgentsOpt = None,
    duration: DurationOpt = None,
    set_: SetOpt = None,
    jobs: Annotated[
        Optional[int],
        typer.Option(
            help="Runs at a time, each in its own process (default: the number of cores).", show_default=False
        ),
    ] = None,
    out: Annotated[Optional[Path], typer.Option(help="Folder for runs, results.csv, summary.csv and plots.")] = None,
    backend: Annotated[
        Optional[str],
        typer.Option(
            help="inprocess (default: one process per run, no bus, identical lockstep results) or distributed (one process per agent over Zenoh).",
            show_default=False,
        ),
    ] = None,
    run_timeout: Annotated[
        Optional[float], typer.Option(help="Wall seconds before a run is stopped and counted as failed.")
    ] = None,
) -> None:
    """Sweep comms (or any world key) × seeds headless in lockstep; write results.csv, summary.csv and plots.

    Finished runs under --out are skipped, so an interrupted sweep resumes. --jobs N gives the same results as --jobs 1.
    """
    from rich.console import Console

    from swarmrt.run.experiment import build_experiment
    from swarmrt.run.supervisor import EXIT_INTERRUPTED
    from swarmrt.run.sweep import run_experiment

    sweeps = {key: values for key, values in (("comms.loss", loss), ("comms.latency", latency)) if values is not None}
    for item in param or []:
        key, eq, values = item.partition("=")
        if not eq:
            raise UserError(f"--param {item!r}: expected KEY=V1,V2,...")
        sweeps[key.strip()] = values
    exp = build_experiment(
        source,
        sweeps,
        seeds,
        set_ or [],
        agents=agents,
        duration=duration,
        jobs=jobs,
        out=out,
        backend=backend,
        run_timeout=run_timeout,
    )
    console = Console(stderr=True)
    code = run_experiment(exp, console)
    console.print(
        f"{exp.out}/results.csv, summary.csv and plots written"
        + (f"; {code} runs failed" if 0 < code < EXIT_INTERRUPTED else "")
    )
    raise typer.Exit(code if code == EXIT_INTERRUPTED else (1 if code else 0))


@commands.command()
def agents(
    world: WorldArg,
    connect: Annotated[
        list[str],
        typer.Option("--connect", help="The run's router endpoint (its `launch --listen`), e.g. tcp/10.0.0.1:7447."),
    ],
    run_id: Annotated[str, typer.Option("--run-id", help="The run to join (its `launch --run-id`).")],
    ids: Annotated[str, typer.Option("--ids", help="The agents to run here: ids and ranges, e.g. 0-24 or 0-4,10.")],
    agents_: AgentsOpt = None,
    duration: DurationOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    clock: Annotated[Optional[str], typer.Option(help="The run's clock: lockstep (default) or realtime.")] = None,
    secret_file: Annotated[
        Optional[Path],
        typer.Option(
            "--secret-file",
            help="The run's ctl secret (the file `launch --secret-file` used); without it the run cannot stop these agents, they leave 5 s after the world.",
        ),
    ] = None,
    zenoh_config: Annotated[
        Optional[Path],
        typer.Option(
            "--zenoh-config", help="A Zenoh configuration file (JSON5) for the agents' sessions (TLS, access control)."
        ),
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for the agents' logs: <out>/<run_id>/agents-<host>-<pid>/.")] = Path(
        "runs"
    ),
) -> None:
    """Run some agents of a run whose supervisor is on another host (`launch --only`).

    Give it the world (or launch file) and the options the run was launched with: the
    agents then spawn where `launch` would have spawned them, and a lockstep run's ground
    truth is the same as on one host."""
    from swarmrt.run.launching import LaunchRequest, run_remote_agents

    request = LaunchRequest(
        source=world,
        agents=agents_,
        duration=duration,
        seed=seed,
        sets=tuple(set_ or ()),
        clock=clock,
        run_id=run_id,
        out=out,
        zenoh_config=zenoh_config,
        secret_file=secret_file,
    )
    raise typer.Exit(run_remote_agents(request, connect, ids))


@commands.command()
def router(
    listen: Annotated[list[str], typer.Option("--listen", help="Endpoint(s) to listen on.")] = [DEFAULT_ENDPOINT],
) -> None:
    """A standalone Zenoh router for tools and hosts to meet at (Ctrl-C stops it)."""
    import signal
    import threading

    from rich.console import Console

    from swarmrt.transport.bus import Bus, is_loopback_endpoint

    console = Console(stderr=True)
    for ep in listen:
        if not is_loopback_endpoint(ep):
            console.print(f"[yellow]warning: {ep} is reachable beyond this host")
    try:
        bus = Bus.router("router", listen)
    except Exception as exc:
        raise UserError(f"cannot listen on {', '.join(listen)}: {exc}") from None
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    console.print(f"router listening on {', '.join(listen)}")
    while not done.wait(0.5):
        pass
    bus.close()


@commands.command()
def record(
    out: Annotated[Path, typer.Argument(help="The .mcap file to write.", show_default=False)],
    run_id: Annotated[str, typer.Option("--run-id", help="The run to record.")],
    connect: ConnectOpt = [DEFAULT_ENDPOINT],
    world: Annotated[Optional[Path], typer.Option(help="The run's world file, attached to the log.")] = None,
    duration: Annotated[Optional[float], typer.Option(help="Stop after this many wall seconds.")] = None,
    until_finished: Annotated[
        bool, typer.Option("--until-finished", help="Stop 2 s after the world's 'finished' event.")
    ] = False,
) -> None:
    """Record a run started elsewhere (Ctrl-C finishes the file)."""
    from rich.console import Console

    from swarmrt.nodes.recorder import record as run_record

    check_run_id(run_id)
    if world is not None and not world.is_file():
        raise UserError(f"--world {world}: no such file")
    console = Console(stderr=True)
    try:
        counters = run_record(
            out, run_id, connect, world=world, duration=duration, until_finished=until_finished, console=console
        )
    except Exception as exc:
        raise UserError(f"recording {run_id} from {', '.join(connect)}: {exc}") from None
    console.print(f"recorded {counters['messages']} messages in {counters['channels']} channels to {out}")


@commands.command()
def bench(
    world: Annotated[Path, typer.Argument(help="The world to run (default: worlds/corridor.toml).")] = Path(
        "worlds/corridor.toml"
    ),
    agents: Annotated[str, typer.Option("--agents", help="Comma-separated swarm sizes.")] = "25,50,100,200",
    ticks: Annotated[int, typer.Option(help="Ticks per size.")] = 200,
    density: Annotated[
        Optional[float], typer.Option(help="Grow the arena with N so agents start at this many per m² (random spawn).")
    ] = None,
    backend: Annotated[
        str,
        typer.Option(
            help="distributed (the pipeline, its bare limit, in-process beside) or inprocess (alone, no process per agent)."
        ),
    ] = "distributed",
    workers: Annotated[
        int, typer.Option(help="--backend inprocess: processes the agents' decisions are split among.")
    ] = 1,
    json_output: Annotated[bool, typer.Option("--json", help="Print one JSON line per size.")] = False,
) -> None:
    """Measure the full distributed pipeline in lockstep as fast as possible, and the in-process backend."""
    import tempfile

    from rich.console import Console
    from rich.table import Table

    from swarmrt.run.bench import bench_inprocess_size, bench_size
    from swarmrt.run.launching import workers_problem

    try:
        sizes = [int(n) for n in agents.split(",")]
    except ValueError:
        raise UserError(f"--agents {agents!r}: expected comma-separated integers such as 25,50,100") from None
    if not sizes or min(sizes) < 1 or ticks < 1 or (density is not None and density <= 0):
        raise UserError(f"--agents {agents!r} / --ticks {ticks} / --density {density}: must be positive")
    if backend not in ("distributed", "inprocess"):
        raise UserError(f"--backend {backend!r}: expected distributed or inprocess")
    if problem := workers_problem(workers, backend):
        raise UserError(problem)
    # The largest size must fit the world's spawn; with --density the arena grows to hold each.
    cfg = load_world(world, agents=None if density is not None else max(sizes))
    console = Console(stderr=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="swarmrt-bench-") as tmp:
        for n in sizes:
            with console.status(f"bench: {n} agents, {ticks} ticks"):
                try:
                    if backend == "inprocess":
                        row = bench_inprocess_size(cfg, n, ticks, density, workers)
                    else:
                        row = bench_size(cfg, n, ticks, density, Path(tmp))
                except RuntimeError as exc:
                    typer.echo(f"error: {exc}", err=True)
                    raise typer.Exit(1) from None
            rows.append(row)
            if json_output:
                typer.echo(json.dumps(row))
    if not json_output:
        table = Table(
            title=f"swarmrt bench ({backend}) — {cfg.world.name}, {ticks} ticks, lockstep as fast as possible"
        )
        for key in rows[0]:
            table.add_column(key, justify="right")
        for row in rows:
            table.add_row(*("" if v is None else str(v) for v in row.values()))
        Console().print(table)
