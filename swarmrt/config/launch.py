"""Launch files (`launch/*.toml`): which world a run uses and how its processes start.

Like a ROS 2 launch file, it names a world and the options `swarmrt launch` would take
on its command line; an option given on the command line wins over the file. Its
`[experiment]` table, if any, is read by `swarmrt experiment` (swarmrt.run.experiment).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from swarmrt.config.world import ConfigError, parse_section, read_toml
from swarmrt.core.schema import non_negative, opt, positive, positive_int

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # where a local run's router listens, and tools connect
CLOCKS = ("lockstep", "realtime")
RESTART_POLICIES = ("never", "on-failure", "always")
VIZ_MODES = ("spawn", "rrd", "web", "foxglove", "none")
FILE_TABLES = ("launch", "experiment")
RUN_ID_FORBIDDEN = "/*$?#"  # a run id is one chunk of every key of the run (docs/architecture.md "Keys")


@dataclass(frozen=True)
class LaunchSection:
    world: str = opt()  # path of the world file, relative to the launch file
    agents: int | None = opt(None, check=positive_int)
    duration: float | None = opt(None, check=positive)
    seed: int | None = None
    clock: str = opt("lockstep", choices=CLOCKS)
    speed: float | None = opt(None, check=non_negative)
    set: tuple[str, ...] = ()
    until_reached: bool = False
    record: bool = True
    viz: str = opt("auto", choices=("auto", *VIZ_MODES))
    restart: str = opt("never", choices=RESTART_POLICIES)  # what happens to an agent or the leader that dies
    max_restarts: int | None = opt(
        None, check=non_negative
    )  # per process (default: swarmrt.run.supervisor.DEFAULT_MAX_RESTARTS)
    chaos: str | None = None  # "kill=RATE[,seed=S]": SIGKILL random agents (checked where a launch is resolved)


@dataclass(frozen=True)
class LaunchFile:
    path: Path
    world: Path
    launch: LaunchSection


def check_run_id(run_id: str | None, option: str = "--run-id") -> None:
    """A run id must be one key chunk; ConfigError naming the option otherwise."""
    if run_id is not None and (not run_id or any(c in run_id for c in RUN_ID_FORBIDDEN)):
        raise ConfigError(f"{option} {run_id!r}: must be a single key chunk (no {' '.join(RUN_ID_FORBIDDEN)})")


def check_tables(raw: dict, path: Path) -> None:
    unknown = sorted(set(raw) - set(FILE_TABLES))
    if unknown:
        raise ConfigError(f"{path}: {unknown[0]}: unknown table in a launch file (known: {', '.join(FILE_TABLES)})")


def launch_file(path: Path, text: str, raw: dict, world: str | None = None) -> LaunchFile:
    """The `[launch]` table of a parsed launch file; `world` (relative to the file), if
    given, stands in for `launch.world`."""
    check_tables(raw, path)
    table = raw.get("launch", {})
    if world is not None and isinstance(table, dict):
        table = {**table, "world": world}
    section = parse_section(LaunchSection, {"launch": table}, "launch", str(path), text)
    resolved = (path.parent / section.world).resolve()
    if not resolved.is_file():
        raise ConfigError(f"{path}: launch.world = {section.world!r}: no such file ({resolved})")
    return LaunchFile(path, resolved, section)


def load_source(path: Path) -> LaunchFile:
    """What `swarmrt launch PATH` runs: a launch file (a TOML file with a `[launch]` table)
    read once, or else a world file with the default launch options."""
    try:
        text = path.read_text()
        raw = read_toml(text, str(path))
    except (OSError, UnicodeDecodeError, ConfigError):
        raw = None  # not a readable launch file: the world loader says what is wrong with it
    if raw is None or "launch" not in raw:
        return LaunchFile(path, path, LaunchSection(world=str(path)))
    return launch_file(path, text, raw)
