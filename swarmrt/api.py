"""swarmrt as a library: load a world, launch runs, read their logs, from Python.

    import swarmrt
    world = swarmrt.load_world("worlds/corridor.toml", agents=10)
    run = swarmrt.launch(world.with_overrides({"comms.loss": 0.3}), backend="inprocess", duration=20)
    run.summary["success_rate"], run.log.truth()["x"]

Everything here is what the CLI does, without printing: a world is validated with the
errors `swarmrt check` gives (a `UserError` naming the file, line and key), a launch is
`swarmrt launch` (`swarmrt.run.launching`), a log is read through `open_log`, the one
door of the log tools. This module sits above the layers, beside the CLI (docs/api.md).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from swarmrt.config.world import toml_text
from swarmrt.core.messages import Event, Truth
from swarmrt.core.schema import WorldConfig
from swarmrt.core.summary import RunSummary
from swarmrt.run.launching import LaunchRequest, resolve_launch, resolve_world, start
from swarmrt.run.supervisor import EXIT_INTERRUPTED
from swarmrt.tools import mcap_log
from swarmrt.tools.log_tools import TRUTH_COLUMNS, analyze_log

Overrides = Mapping[str, Any] | Sequence[str]  # {"comms.loss": 0.3} or ["comms.loss=0.3"]

TRUTH_DTYPE = np.dtype([(name, np.int64 if name in ("tick", "id") else np.float64) for name in TRUTH_COLUMNS])


@dataclass(frozen=True)
class World:
    """A validated world: the file it came from, the overrides on it, and its `WorldConfig`.

    `source` is a world file or a launch file; `sets` are `--set` items, applied in order."""

    source: Path
    cfg: WorldConfig
    sets: tuple[str, ...] = ()
    agents: int | None = None

    @property
    def name(self) -> str:
        return self.cfg.world.name

    def with_overrides(self, overrides: Overrides) -> World:
        """This world with more keys set (`{"controller.k_goal": 2.0}`), validated again."""
        return load_world(self.source, agents=self.agents, set=[*self.sets, *set_items(overrides)])


@dataclass(frozen=True)
class Run:
    """A finished run: its summary (summary.json), its directory and its exit code."""

    summary: RunSummary
    dir: Path
    exit_code: int

    @property
    def log(self) -> Log | None:
        """The run's log (None when it was not recorded)."""
        path = self.summary.get("log")
        return Log(Path(path)) if path and Path(path).is_file() else None


class Log:
    """A recorded run, read through `swarmrt.tools.mcap_log.open_log` (a finished or
    salvaged log; anything else is a `NotALogError` here, at once). Each call reads the
    file afresh and closes it."""

    def __init__(self, path: str | Path):
        p = Path(path)
        self.path = p / "run.mcap" if p.is_dir() else p
        mcap_log.open_log(self.path).close()

    def __repr__(self) -> str:
        return f"Log({str(self.path)!r})"

    def truth(self, frame: bool = False):
        """Ground truth, one row per agent per tick (tick, t, id, x, y, theta, vx, vy): a numpy
        structured array, or with `frame` a pandas DataFrame (pandas must be installed)."""
        parts = []
        for tr in self.messages("truth"):
            assert isinstance(tr, Truth)
            rows = np.empty(len(tr.ids), dtype=TRUTH_DTYPE)
            rows["tick"], rows["t"], rows["id"] = tr.tick, tr.t, tr.ids
            for name in ("x", "y", "theta", "vx", "vy"):
                rows[name] = getattr(tr, name)
            parts.append(rows)
        table = np.concatenate(parts) if parts else np.empty(0, dtype=TRUTH_DTYPE)
        if not frame:
            return table
        try:
            import pandas
        except ImportError:
            raise ImportError(
                "truth(frame=True) needs pandas (pip install pandas); truth() gives a numpy array"
            ) from None
        return pandas.DataFrame(table)

    def events(self) -> list[Event]:
        """Every event of the run (started, goal_reached, stalled, waypoint, finished, ...)."""
        return cast(list[Event], list(self.messages("event")))

    def messages(self, topic: str) -> Iterator[object]:
        """The typed messages of a channel or pattern (`goal`, `stats/**`, `sense/3`), in
        file order; payloads that do not decode are skipped."""
        reader = mcap_log.open_log(self.path)
        try:
            for _, obj in reader.decoded(topic):
                yield obj
        finally:
            reader.close()

    def summary(self) -> RunSummary:
        """The run summary computed from the log alone, as `swarmrt analyze` gives it."""
        return analyze_log(self.path)


def set_items(overrides: Overrides | None) -> tuple[str, ...]:
    """`--set` items from a mapping of keys to values (TOML text made for them) or items."""
    if overrides is None:
        return ()
    if isinstance(overrides, Mapping):
        return tuple(f"{key}={toml_text(value)}" for key, value in overrides.items())
    if isinstance(overrides, str):
        return (overrides,)
    return tuple(overrides)


def load_world(path: str | Path, agents: int | None = None, set: Overrides | None = None) -> World:
    """A world (or launch) file read, overridden and validated: a `UserError` names what is wrong."""
    sets = set_items(set)
    resolved = resolve_world(LaunchRequest(source=Path(path), agents=agents, sets=sets))
    return World(Path(path), resolved.cfg, sets, agents)


def open_log(path: str | Path) -> Log:
    """A run's log: an `.mcap` file or a run directory holding `run.mcap`."""
    return Log(path)


def launch(
    world: World | str | Path,
    *,
    agents: int | None = None,
    backend: str = "distributed",
    duration: float | None = None,
    seed: int | None = None,
    set: Overrides | None = None,
    out: str | Path = "runs",
    record: bool = True,
    viz: str = "none",
    run_id: str | None = None,
    until_reached: bool = False,
    workers: int = 1,
) -> Run:
    """Run a world to its end, silently, as `swarmrt launch` would: `distributed` (one OS
    process per agent over Zenoh) or `inprocess` (identical lockstep ground truth; its
    agents' decisions split among `workers` processes).

    Ctrl-C stops the run cleanly (its summary is written) and is raised again here, so a
    study loop stops with it. Call it from the main thread (it handles SIGINT)."""
    source, sets, world_agents = (
        (world.source, world.sets, world.agents) if isinstance(world, World) else (Path(world), (), None)
    )
    request = LaunchRequest(
        source=source,
        agents=agents if agents is not None else world_agents,
        duration=duration,
        seed=seed,
        sets=(*sets, *set_items(set)),
        run_id=run_id,
        out=Path(out),
        until_reached=until_reached,
        record=record,
        viz=viz,
        backend=backend,
        workers=workers,
        command_line=tuple(sys.argv),
    )
    done = start(resolve_launch(request), backend)
    if done.code == EXIT_INTERRUPTED:
        raise KeyboardInterrupt
    return Run(done.summary, done.run_dir, done.code)
