"""Commands on logs and views of runs: replay, analyze, export, info, viz, plot."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from swarmrt.cli.common import Commands, ConnectOpt, LogArg, note
from swarmrt.config.launch import DEFAULT_ENDPOINT, check_run_id
from swarmrt.core.errors import UserError

commands = Commands()

StrictOpt = Annotated[
    bool,
    typer.Option(
        "--strict",
        help="Exit 1, writing nothing, if the log was salvaged or has damaged parts (every chunk is checked first).",
    ),
]


@contextlib.contextmanager
def strict_verdict():
    """A salvaged or damaged log under --strict: one `error:` line, exit 1 (a file that is
    not a log at all is a UserError, exit 2, like every mistake)."""
    from swarmrt.tools.mcap_log import DamagedLogError

    try:
        yield
    except DamagedLogError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None


@commands.command()
def replay(
    log: LogArg,
    run_id: Annotated[
        Optional[str], typer.Option("--run-id", help="Run id to publish under (default: <original>-replay).")
    ] = None,
    speed: Annotated[
        float, typer.Option(help="Time scale: 1 = as recorded, 2 = twice as fast, 0 = as fast as possible.")
    ] = 1.0,
    topics: Annotated[
        Optional[list[str]],
        typer.Option("--topics", help="Only these channels (names or patterns like 'sense/*', 'nbr/**'); repeatable."),
    ] = None,
    connect: ConnectOpt = [DEFAULT_ENDPOINT],
    loop: Annotated[bool, typer.Option("--loop", help="Start over at the end, until Ctrl-C.")] = False,
    json_output: Annotated[bool, typer.Option("--json", help="Print what was sent as JSON.")] = False,
    strict: StrictOpt = False,
) -> None:
    """Republish a log onto Zenoh with its original timing (hosting the router when none answers on this host)."""
    import json
    import signal
    import threading

    from rich.console import Console

    from swarmrt.tools.replay import replay as run_replay

    check_run_id(run_id)
    if speed < 0:
        raise UserError(f"--speed {speed}: must be >= 0")
    console = Console(stderr=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    pattern = [p for t in topics for p in t.split(",") if p.strip()] if topics else None

    def ready(r) -> None:
        hosted = (
            f" through its own router on {', '.join(r.hosted_router)} (none answered there): connect viewers with --connect {r.hosted_router[0]}"
            if r.hosted_router
            else ""
        )
        console.print(f"replaying {log} as run {r.run_id}{hosted}", soft_wrap=True)

    with strict_verdict():
        result = run_replay(
            log, connect, run_id=run_id, speed=speed, topics=pattern, loop=loop, stop=stop, ready=ready, strict=strict
        )
    note(result.note)
    if json_output:
        sys.stdout.write(json.dumps(result.to_dict()) + "\n")
    else:
        console.print(
            f"sent {result.sent} messages ({result.bytes} bytes) in {result.wall_time} s, {result.passes} pass(es); lag p99 {result.lag_p99_ms} ms"
        )


@commands.command()
def analyze(
    log: LogArg,
    json_output: Annotated[bool, typer.Option("--json", help="Print the run summary as one JSON line.")] = False,
    strict: StrictOpt = False,
) -> None:
    """The run summary from a log alone (the same figures `launch` prints)."""
    import json

    from rich.console import Console

    from swarmrt.tools.log_tools import analyze_log
    from swarmrt.tools.summary_table import print_summary

    with strict_verdict():
        summary = analyze_log(log, strict=strict)
    if json_output:
        sys.stdout.write(json.dumps(summary, separators=(",", ":")) + "\n")
    else:
        print_summary(summary, Console())
    note(summary.get("log_note"))
    if "error" in summary and summary.get("ticks") is None:
        raise typer.Exit(1)


@commands.command()
def export(
    log: LogArg,
    topic: Annotated[
        Optional[str],
        typer.Option("--topic", help="csv, parquet: a channel or pattern: truth, sense/*, stats/**, event ..."),
    ] = None,
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help="csv or parquet (one topic as a table), or foxglove (the whole run as an MCAP file Foxglove shows: scene, events, series).",
        ),
    ] = "csv",
    out: Annotated[
        Optional[Path],
        typer.Option("-o", "--out", help="The file to write (default: export.csv, or view.mcap for foxglove)."),
    ] = None,
    strict: StrictOpt = False,
) -> None:
    """One topic of a log as a table (truth: tick,t,id,x,y,theta,vx,vy), or the whole run for Foxglove."""
    if fmt == "foxglove":
        if topic is not None:
            raise UserError("--topic: a foxglove export holds the whole run; leave --topic out")
        from swarmrt.tools.foxglove_export import export_foxglove

        with strict_verdict():
            done = export_foxglove(log, out or Path("view.mcap"), strict=strict)
        note(done.note)
        series = {t.removeprefix("/series/"): n for t, n in done.counts.items() if t.startswith("/series/")}
        typer.echo(
            f"{done.out}: {done.ticks} ticks (foxglove.SceneUpdate on /world), {done.events} events (foxglove.Log on /events), "
            f"series {', '.join(f'{k} {v}' for k, v in series.items())}"
            + (f", {done.rejected} messages that do not decode skipped" if done.rejected else "")
            + "; open it in Foxglove (layout: docs/foxglove-layout.json)",
            err=True,
        )
        return
    from swarmrt.tools.log_tools import export_log

    if fmt not in ("csv", "parquet"):
        raise UserError(f"--format {fmt!r}: must be csv, parquet or foxglove")
    if topic is None:
        raise UserError(f"--topic is required for --format {fmt}: a channel or pattern such as truth")
    out = out or Path("export.csv")
    with strict_verdict():
        result = export_log(log, topic, fmt, out, strict=strict)
    note(result["note"])
    typer.echo(f"{out}: {result['rows']} rows, columns {','.join(result['columns'])}", err=True)


@commands.command()
def info(
    log: LogArg,
    json_output: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
    channels: Annotated[bool, typer.Option("--channels", help="List every channel, not only families.")] = False,
    strict: StrictOpt = False,
) -> None:
    """Channels, message counts, duration, metadata of a log (like `mcap info`)."""
    import json

    from rich.console import Console
    from rich.table import Table

    from swarmrt.tools.log_tools import log_info

    with strict_verdict():
        data = log_info(log, strict=strict)
    note(data["note"])
    if json_output:
        sys.stdout.write(json.dumps(data) + "\n")
        return
    console = Console()
    console.print(
        f"[bold]{data['file']}[/]  {data['bytes']} bytes, {'finished' if data['finished'] else 'SALVAGED'}, library {data['library']!r}"
    )
    console.print(
        f"messages {data['messages']}  duration {data['duration_s']:.3f} s  chunks {data['chunks']} ({', '.join(data['compression'])})"
    )
    table = Table(title="channels")
    for col in ("topic", "channels", "messages", "schema"):
        table.add_column(col, justify="right" if col in ("channels", "messages") else "left")
    if channels:
        for row in data["channels"]:
            table.add_row(row["topic"], "1", str(row["messages"]), row["schema"])
    else:
        for group, g in data["groups"].items():
            table.add_row(group, str(g["channels"]), str(g["messages"]), g["schema"])
    console.print(table)
    for name, meta in data["metadata"].items():
        console.print(f"[bold]metadata {name}[/]: " + ", ".join(f"{k}={v}" for k, v in meta.items()))
    for name, size in data["attachments"].items():
        console.print(f"[bold]attachment[/] {name}: {size} bytes")
    if data["errors"]:
        console.print(f"[red]bad bytes[/]: {data['errors']}")


@commands.command()
def viz(
    from_: Annotated[
        Optional[Path], typer.Option("--from", help="Draw a recorded log (.mcap), every tick, instead of a live run.")
    ] = None,
    run_id: Annotated[
        Optional[str], typer.Option("--run-id", help="Live: the run to watch (default: the first one heard ticking).")
    ] = None,
    connect: Annotated[
        Optional[list[str]],
        typer.Option(
            "--connect",
            help="Live: router endpoint of the run (default: the one in runs/<run-id>/control.json, else tcp/127.0.0.1:7447).",
        ),
    ] = None,
    spawn: Annotated[
        bool, typer.Option("--spawn", help="Open the desktop Rerun viewer (its gRPC server bound to 127.0.0.1).")
    ] = False,
    rrd: Annotated[Optional[Path], typer.Option("--rrd", help="Write a Rerun recording (.rrd).")] = None,
    web: Annotated[
        bool,
        typer.Option("--web", help="Serve the Rerun web viewer on 127.0.0.1 (no authentication: see the warning)."),
    ] = False,
    web_port: Annotated[int, typer.Option(help="Web viewer HTTP port (0: a free one).")] = 0,
    grpc_port: Annotated[int, typer.Option(help="Web viewer gRPC port (0: a free one).")] = 0,
    ir: Annotated[
        Optional[bool], typer.Option("--ir/--no-ir", help="IR rays (default: on from a log, off live).")
    ] = None,
    links: Annotated[bool, typer.Option("--links/--no-links", help="Radio links between agents in range.")] = True,
    fps: Annotated[
        float, typer.Option(help="Live: at most this many frames per wall second (0: every truth it keeps up with).")
    ] = 30.0,
    wait: Annotated[float, typer.Option(help="Live: seconds to wait for the run to appear.")] = 60.0,
    screenshot: Annotated[
        Optional[Path],
        typer.Option(
            "--screenshot",
            help="With --from: render the .rrd in a headless viewer to this PNG (needs a Vulkan driver, e.g. mesa-vulkan-drivers).",
        ),
    ] = None,
    at_tick: Annotated[
        Optional[int], typer.Option("--at-tick", help="With --screenshot: the tick to show (default: the last).")
    ] = None,
    strict: StrictOpt = False,
) -> None:
    """Look at a run in Rerun: live (--run-id/--connect) or from a log (--from LOG).

    Without an output option: the desktop viewer when a display is present, else an .rrd file (next to the log, or <run_id>.rrd)."""
    from swarmrt.nodes import viz as viz_module

    if screenshot is not None and from_ is None:
        raise UserError("--screenshot needs --from LOG")
    if fps < 0:
        raise UserError(f"--fps {fps}: must be >= 0")
    reader = None
    if from_ is not None:  # opened after the checks, so a UserError leaves no reader open
        from swarmrt.tools.mcap_log import open_log

        with strict_verdict():  # before any output exists
            reader = open_log(from_, strict=strict)
        note(reader.note())
    try:
        code = viz_module.main(
            log=reader,
            run_id=run_id,
            connect=connect,
            spawn=spawn,
            rrd=rrd,
            web=web,
            web_port=web_port,
            grpc_port=grpc_port,
            ir=ir,
            links=links,
            fps=fps,
            wait=wait,
            png=screenshot,
            at_tick=at_tick,
        )
    except RuntimeError as exc:
        typer.echo(f"error: {exc}", err=True)
        code = 1
    finally:
        if reader is not None:
            reader.close()
    raise typer.Exit(code)


@commands.command()
def plot(
    log: Annotated[
        Path,
        typer.Argument(
            help="An .mcap log (finished or salvaged), or a run folder holding run.mcap.", show_default=False
        ),
    ],
    out: Annotated[
        Optional[Path],
        typer.Option("-o", "--out", help="The picture to write (.png; default: <log>-<kind>.png beside the log)."),
    ] = None,
    kind: Annotated[
        str,
        typer.Option(
            "--kind", help="paths (trajectories, obstacles, goals), metrics (time series from truth) or all (both)."
        ),
    ] = "paths",
    strict: StrictOpt = False,
) -> None:
    """Draw a recorded run with matplotlib: trajectories and the world, or its metrics over time."""
    from swarmrt.tools.plot import plot_log

    with strict_verdict():
        result = plot_log(log, out, kind, strict)
    note(result.note)
    typer.echo(
        f"{result.out}: {result.kind}, {result.agents} agent{'s' if result.agents != 1 else ''}, {result.ticks} ticks",
        err=True,
    )
