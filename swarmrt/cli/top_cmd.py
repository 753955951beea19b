"""`swarmrt top`: a live table of a running swarm."""

from __future__ import annotations

import sys
from typing import Annotated, Optional

import typer

from swarmrt.cli.common import Commands, ConnectOpt
from swarmrt.config.launch import DEFAULT_ENDPOINT, check_run_id
from swarmrt.core.errors import UserError

commands = Commands()


@commands.command()
def top(
    run_id: Annotated[
        Optional[str], typer.Option("--run-id", help="The run to watch (default: the busiest on the bus).")
    ] = None,
    connect: ConnectOpt = [DEFAULT_ENDPOINT],
    once: Annotated[bool, typer.Option("--once", help="Print one snapshot and exit.")] = False,
    json_output: Annotated[bool, typer.Option("--json", help="With --once: the snapshot as JSON.")] = False,
    interval: Annotated[float, typer.Option(help="Seconds between refreshes (and the --once window).")] = 1.0,
) -> None:
    """A live table of a running swarm: processes, topic rates, tick and rtf, radio drops."""
    import json
    import signal
    import threading

    from rich.console import Console
    from rich.live import Live

    from swarmrt.tools.top import Monitor, discover_runs, render

    check_run_id(run_id)
    if interval <= 0:
        raise UserError(f"--interval {interval}: must be > 0")
    console = Console(stderr=True)
    try:
        if run_id is None:
            runs = discover_runs(connect)
            if not runs:
                raise UserError(f"no run is publishing on {', '.join(connect)}")
            run_id = max(runs, key=lambda r: runs[r])
            if len(runs) > 1:
                console.print(f"runs on the bus: {', '.join(sorted(runs))}; watching {run_id}")
        monitor = Monitor(run_id, connect)
    except UserError:
        raise
    except Exception as exc:
        raise UserError(f"connecting to {', '.join(connect)}: {exc}") from None
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    try:
        monitor.snapshot()
        if once:
            done.wait(interval)
            snap = monitor.snapshot()
            if json_output:
                sys.stdout.write(json.dumps(snap) + "\n")
            else:
                Console().print(render(snap))
            return
        with Live(render(monitor.snapshot()), console=Console(), refresh_per_second=4) as live:
            while not done.wait(interval):
                live.update(render(monitor.snapshot()))
    finally:
        monitor.close()
