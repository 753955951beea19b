"""What every command module of the CLI shares: the command group type that reports a
user's mistake, and the options several commands take."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Annotated, Optional

import typer

from swarmrt.core.errors import UserError

EXIT_USER_ERROR = 2

WorldArg = Annotated[Path, typer.Argument(help="A world file (worlds/*.toml).", show_default=False)]
SetOpt = Annotated[
    Optional[list[str]], typer.Option("--set", help="Override a world key: section.key=value (TOML value).")
]
AgentsOpt = Annotated[Optional[int], typer.Option("--agents", help="Number of agents (overrides agents.count).")]
DurationOpt = Annotated[Optional[float], typer.Option("--duration", help="Run length in sim seconds.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Random seed (overrides world.seed).")]
ConnectOpt = Annotated[list[str], typer.Option("--connect", help="Zenoh router endpoint(s) to connect to.")]
LogArg = Annotated[Path, typer.Argument(help="An .mcap log (finished or salvaged).", show_default=False)]


def reporting_user_errors(command):
    """`command` with a UserError printed as one `error: <msg>` line on stderr, exit 2."""

    @functools.wraps(command)
    def run(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except UserError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(EXIT_USER_ERROR) from None

    return run


class Commands(typer.Typer):
    """A group of the CLI's commands; each reports a UserError as one `error:` line (exit 2)."""

    def command(self, *args, **kwargs):
        register = super().command(*args, **kwargs)

        def decorator(fn):
            register(reporting_user_errors(fn))
            return fn

        return decorator


def note(text: str | None) -> None:
    """A log's salvage or damage note, in yellow on stderr, on one line."""
    if text:
        from rich.console import Console

        Console(stderr=True).print(text, style="yellow", soft_wrap=True, markup=False, highlight=False)
