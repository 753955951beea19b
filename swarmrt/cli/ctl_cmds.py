"""`swarmrt ctl`: parse an order to a running run, send it (swarmrt.run.ctl), say what happened."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from swarmrt.cli.common import Commands

commands = Commands()


@commands.command()
def ctl(
    run_id: Annotated[str, typer.Argument(help="The run id (its folder under --out).", show_default=False)],
    command: Annotated[str, typer.Argument(help="set | pause | resume | stop | kill | revive", show_default=False)],
    key: Annotated[
        Optional[str],
        typer.Argument(
            help="For set: a comms.* key, e.g. comms.loss; for kill and revive: the agent id.", show_default=False
        ),
    ] = None,
    value: Annotated[
        Optional[str], typer.Argument(help="For set: the new value (TOML; inf allowed).", show_default=False)
    ] = None,
    out: Annotated[Path, typer.Option(help="The folder the run was launched with --out.")] = Path("runs"),
    timeout: Annotated[float, typer.Option(help="Seconds to wait for the run to confirm a set, kill or revive.")] = 3.0,
) -> None:
    """Control a running run: `swarmrt ctl RUN_ID set comms.loss 0.5` changes the channel live;
    `kill ID` SIGKILLs an agent (it stays down, whatever --restart says, until `revive ID`
    starts it again where its body stands); pause, resume and stop act on the whole run."""
    from swarmrt.run.ctl import make_order, send_order

    order = make_order(command, key, value)
    done = send_order(run_id, order, out, timeout)
    if done is None:
        typer.echo(f"{run_id}: {command} sent")
    elif done.kind == "comms_set":
        typer.echo(
            f"{run_id}: {order.key} = {order.value}, applied by {done.applied_by} from the next tick (the run was at tick {done.tick}, t = {done.t:.2f} s)"
        )
    else:
        what = (
            "killed (SIGKILL); it stays down until `revive`"
            if command == "kill"
            else "started again where its body stands"
        )
        typer.echo(f"{run_id}: agent {order.agent} {what} (pid {done.pid}, tick {done.tick}, t = {done.t:.2f} s)")
