"""`swarmrt experiment`, the plan: a grid of world parameters × seeds, its runs and their ids.

An experiment comes from a launch file with an `[experiment]` table or from a world file
and the command line. Every combination × seed is one run with a stable id: its parameter
values and a hash of everything that determines it, so a run whose summary is complete
(`finished_summary`) is never run again and an interrupted or extended sweep resumes where
it stopped. swarmrt.run.sweep runs the plan, swarmrt.run.sweep_tables and sweep_plots
tabulate and draw it.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from swarmrt.config.launch import launch_file
from swarmrt.config.world import load_world, parse_section, parse_value, read_toml, toml_text
from swarmrt.core.errors import UserError
from swarmrt.core.schema import opt, positive, positive_int
from swarmrt.run.launching import BACKENDS


class ExperimentError(UserError):
    """A bad experiment file or grid; the message names what to fix."""


def default_jobs() -> int:
    """Runs at a time unless told: one per core."""
    return os.cpu_count() or 1


def seeds_problem(value) -> str | None:
    """What is wrong with a `seeds` value (a count >= 1 or a non-empty list of integers), if anything."""
    if isinstance(value, int) and not isinstance(value, bool):
        return None if value >= 1 else "must be >= 1 (a count) or a list of seeds"
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool) for s in value):
        return None
    return "expected a count or a list of integers"


def grid_problem(grid: dict) -> str | None:
    if all(isinstance(v, list) and v for v in grid.values()):
        return None
    return "expected a table of key path = [values, ...]"


@dataclass(frozen=True)
class ExperimentSection:
    """The `[experiment]` table of a launch file, checked like a world section (errors name file:line)."""

    world: str | None = None  # stands in for launch.world
    grid: dict = opt({}, check=grid_problem)
    seeds: object = opt(1, check=seeds_problem)
    agents: int | None = opt(None, check=positive_int)
    duration: float | None = opt(None, check=positive)
    set: tuple[str, ...] = ()
    jobs: int | None = opt(None, check=positive_int)  # default: default_jobs()
    backend: str = opt("inprocess", choices=BACKENDS)  # lockstep truth is the same, runs several times faster
    run_timeout: float = opt(1800.0, check=positive)
    out: str | None = None
    name: str | None = None


@dataclass
class Experiment:
    world: Path
    grid: dict[str, list]  # world key path -> values, in sweep order
    seeds: list[int]
    out: Path
    agents: int | None = None
    duration: float | None = None
    sets: list[str] = field(default_factory=list)
    jobs: int = field(default_factory=default_jobs)
    backend: str = "inprocess"
    run_timeout: float = 1800.0
    record: bool = True
    until_reached: bool = False
    viz: str = "none"  # headless: no Rerun recording per run unless asked for
    name: str = "experiment"


@dataclass(frozen=True)
class RunPlan:
    params: tuple[tuple[str, object], ...]
    seed: int
    run_id: str

    @property
    def param_sets(self) -> list[str]:
        return [f"{k}={toml_text(v)}" for k, v in self.params]


# --- building an experiment ---------------------------------------------------------------


def parse_values(text: str) -> list:
    """`0,0.3,inf` or `bernoulli,distance` -> typed values (each read as `--set` reads one)."""
    items = [t.strip() for t in text.split(",")]
    if not all(items):
        raise ExperimentError(f"{text!r}: empty value in a comma list")
    return [parse_value(item) for item in items]


def seeds_of(value) -> list[int]:
    problem = seeds_problem(value)
    if problem:
        raise ExperimentError(f"seeds = {value!r}: {problem}")
    return list(range(1, value + 1)) if isinstance(value, int) else list(value)


def parse_seeds(text: str) -> list[int]:
    """`--seeds 3` (seeds 1..3) or `--seeds 1,2,7`."""
    return seeds_of(int(text) if text.strip().isdigit() else parse_values(text))


def is_experiment_file(path: Path) -> bool:
    try:
        return "experiment" in tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False


def load_experiment(path: Path) -> Experiment:
    """An experiment from a launch file: its `[launch]` table is the base run (world, agents,
    duration, set, record, viz, until_reached — validated as `swarmrt launch` does), its
    `[experiment]` table the sweep (grid, seeds, jobs, out, ...; it may also give world,
    agents, duration and set, which win), checked key by key with the file and line of a bad
    one. Paths are relative to the file."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise ExperimentError(f"{path}: cannot read: {exc.strerror}") from None
    raw = read_toml(text, str(path))
    if not isinstance(raw.get("experiment"), dict):
        raise ExperimentError(f"{path}: no [experiment] table")
    sweep = parse_section(ExperimentSection, raw, "experiment", str(path), text)
    base = launch_file(path, text, raw, world=sweep.world).launch if "launch" in raw else None
    world = sweep.world or (base.world if base else None)
    if not world:
        raise ExperimentError(f"{path}: launch.world (or experiment.world): missing — the world file to sweep")
    name = sweep.name or path.stem
    return Experiment(
        world=(path.parent / world).resolve(),
        grid={str(k): list(v) for k, v in sweep.grid.items()},
        seeds=seeds_of(sweep.seeds),
        out=Path(sweep.out or f"runs/experiments/{name}"),
        agents=sweep.agents if sweep.agents is not None else (base.agents if base else None),
        duration=sweep.duration if sweep.duration is not None else (base.duration if base else None),
        sets=[*(base.set if base else ()), *sweep.set],
        jobs=sweep.jobs if sweep.jobs is not None else default_jobs(),
        backend=sweep.backend,
        run_timeout=sweep.run_timeout,
        record=base.record if base else True,
        until_reached=base.until_reached if base else False,
        viz=base.viz if base and base.viz != "auto" else "none",
        name=name,
    )


def build_experiment(
    source: Path, sweeps: dict[str, str], seeds: str | None = None, sets: Sequence[str] = (), **settings
) -> Experiment:
    """The experiment `swarmrt experiment SOURCE` runs: an experiment file's, or a world's
    with no grid and seed 1; then `sweeps` (key path -> `V1,V2,...`), `seeds`, `sets` and
    `settings` (agents, duration, jobs, out, backend, run_timeout) given on the command line."""
    if is_experiment_file(source):
        exp = load_experiment(source)
    else:
        exp = Experiment(world=source, grid={}, seeds=[1], out=Path("runs/experiments") / source.stem, name=source.stem)
    for key, values in sweeps.items():
        exp.grid[key] = parse_values(values)
    if seeds is not None:
        exp.seeds = parse_seeds(seeds)
    exp.sets = [*exp.sets, *sets]
    for name, value in settings.items():
        if value is not None:
            setattr(exp, name, value)
    return exp


def validate(exp: Experiment) -> None:
    """Fail before running anything if any combination is not a valid world."""
    if exp.backend not in BACKENDS:
        raise ExperimentError(f"backend {exp.backend!r}: must be one of {', '.join(BACKENDS)}")
    if exp.jobs < 1:
        raise ExperimentError(f"jobs = {exp.jobs}: must be >= 1")
    for key in exp.grid:
        if "." not in key:
            raise ExperimentError(f"grid key {key!r}: must be a world key path such as comms.loss")
    for plan in plan_runs(exp):
        load_world(exp.world, [*exp.sets, *plan.param_sets], agents=exp.agents, duration=exp.duration, seed=plan.seed)


def plan_runs(exp: Experiment) -> list[RunPlan]:
    """Every combination × seed (seed outermost, so a partial sweep covers the whole grid)."""
    try:
        world_text = exp.world.read_text()
    except OSError as exc:
        raise ExperimentError(f"{exp.world}: cannot read world file: {exc.strerror}") from None
    keys = list(exp.grid)
    plans = []
    for seed in exp.seeds:
        for values in itertools.product(*(exp.grid[k] for k in keys)):
            params = tuple(zip(keys, values))
            ident = json.dumps(
                {
                    "world": hashlib.sha1(world_text.encode()).hexdigest(),
                    "params": [[k, toml_text(v)] for k, v in params],
                    "seed": seed,
                    "agents": exp.agents,
                    "duration": exp.duration,
                    "sets": exp.sets,
                    "backend": exp.backend,
                    "record": exp.record,
                    "until_reached": exp.until_reached,
                    "viz": exp.viz,
                },
                sort_keys=True,
            )
            slug = "-".join(f"{k.rsplit('.', 1)[-1]}{format_value(v)}" for k, v in params)
            slug = re.sub(r"[^A-Za-z0-9._-]", "_", f"{slug}-s{seed}" if slug else f"s{seed}")
            plans.append(RunPlan(params, seed, f"{slug}-{hashlib.sha1(ident.encode()).hexdigest()[:6]}"))
    return plans


def format_value(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def run_dir(exp: Experiment, plan: RunPlan) -> Path:
    return exp.out / "runs" / plan.run_id


def finished_summary(exp: Experiment, plan: RunPlan) -> dict | None:
    """The run's summary if it completed (not interrupted, no error), else None."""
    try:
        summary = json.loads((run_dir(exp, plan) / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if summary.get("error") or summary.get("interrupted") or "ticks" not in summary:
        return None
    return summary
