"""`swarmrt experiment`: grids, tables, confidence intervals, plots, and a tiny real sweep."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from conftest import CORRIDOR, ROOT, SWARMRT, wait_until

from swarmrt.config.world import ConfigError
from swarmrt.core.errors import UserError
from swarmrt.run.experiment import (
    Experiment,
    ExperimentError,
    build_experiment,
    finished_summary,
    load_experiment,
    parse_values,
    plan_runs,
    seeds_of,
    validate,
)
from swarmrt.run.sweep import RUN_PRELOAD, launch_in_child
from swarmrt.run.sweep_tables import mean_ci
from swarmrt.transport.process import PARENT_ENV

PLOTS = (
    "success_vs_loss.png",
    "time_to_goal_vs_latency.png",
    "formation_error_vs_loss.png",
    "delivery_measured_vs_configured.png",
)


WALL_CLOCK = ("wall_time", "rtf", "startup_s")  # how long a run took: the one thing that may differ
# The parallel-sweep tests' grid: 2 durations x 2 seeds of 5 agents over a lossy radio; with two
# at a time, the short run of a pair finishes while the long one (first in the plan) still goes.
SMALL_SWEEP = ["--loss", "0.5", "--param", "world.duration=20,4", "--seeds", "2", "--agents", "5"]


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without_wall_clock(path: Path) -> tuple[list[str], list[dict]]:
    """A table's columns and rows, minus the figures that measure wall-clock time."""
    rows = read_csv(path)
    keep = [c for c in rows[0] if not c.startswith(WALL_CLOCK)] if rows else []
    return keep, [{c: row[c] for c in keep} for row in rows]


def experiment_file(tmp_path: Path, experiment_lines: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(f'[launch]\nworld = "{CORRIDOR}"\n\n[experiment]\nseeds = 2\n{experiment_lines}\n')
    return path


def sweep_cmd(out: Path, jobs: int) -> list[str]:
    return [*SWARMRT, "experiment", str(CORRIDOR), *SMALL_SWEEP, "--jobs", str(jobs), "--out", str(out)]


def small_sweep(out: Path) -> Experiment:
    """The experiment SMALL_SWEEP is."""
    grid = {"comms.loss": "0.5", "world.duration": "20,4"}
    return build_experiment(CORRIDOR, grid, seeds="2", agents=5, out=out)


def tagged_pids(tag: str) -> list[int]:
    """Every live process whose environment carries `tag` (a sweep, its runs, their children)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if tag.encode() in (entry / "environ").read_bytes().split(b"\0"):
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def command_line(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return b""


@pytest.fixture(scope="module")
def sequential_sweep(tmp_path_factory) -> Path:
    """SMALL_SWEEP with --jobs 1: what every parallel or resumed sweep must reproduce."""
    out = tmp_path_factory.mktemp("sequential") / "sweep"
    proc = subprocess.run(sweep_cmd(out, 1), capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_values_seeds_and_confidence_intervals():
    assert parse_values("0,0.3, inf") == [0, 0.3, float("inf")]
    assert parse_values("bernoulli,distance") == ["bernoulli", "distance"]
    with pytest.raises(ExperimentError):
        parse_values("0,,1")
    assert seeds_of(3) == [1, 2, 3] and seeds_of([4, 9]) == [4, 9]
    with pytest.raises(ExperimentError):
        seeds_of(0)
    assert mean_ci([2.0]) == (2.0, None)
    mean, ci = mean_ci([1.0, 2.0, 3.0])
    assert mean == 2.0 and ci == pytest.approx(4.303 * 1.0 / 3**0.5, rel=1e-4)  # t(0.975, 2) s / sqrt(n)


def test_plans_are_every_combination_with_stable_ids(tmp_path):
    exp = Experiment(
        world=CORRIDOR, grid={"comms.loss": [0.0, 0.5, 0.9], "comms.latency": [0.0, 0.5]}, seeds=[1, 2], out=tmp_path
    )
    plans = plan_runs(exp)
    assert len(plans) == 12 and len({p.run_id for p in plans}) == 12
    assert [p.run_id for p in plan_runs(exp)] == [p.run_id for p in plans]  # resumable: same ids again
    assert plans[0].param_sets == ["comms.loss=0.0", "comms.latency=0.0"]
    longer = Experiment(world=CORRIDOR, grid=exp.grid, seeds=[1, 2], out=tmp_path, duration=99.0)
    assert {p.run_id for p in plan_runs(longer)}.isdisjoint(p.run_id for p in plans)  # other settings, other runs
    bad = Experiment(world=CORRIDOR, grid={"comms.loss": [0.0, 1.5]}, seeds=[1], out=tmp_path)
    with pytest.raises(ConfigError, match="comms.loss"):
        validate(bad)


def test_the_loss_latency_launch_file_is_a_valid_sweep():
    exp = load_experiment(ROOT / "launch" / "loss_latency.toml")
    validate(exp)
    assert exp.world == CORRIDOR
    assert exp.grid["comms.loss"] == [0.0, 0.3, 0.6, 0.9] and len(exp.grid["comms.latency"]) == 3
    assert len(plan_runs(exp)) == 36
    assert "mission.kind=follow_leader" in exp.sets and exp.agents == 8
    assert exp.viz == "none" and exp.record is True and exp.until_reached is False
    assert exp.backend == "inprocess"  # the default: the same lockstep results as distributed, faster


PRELOAD_CHECK = """
import contextlib, importlib, io, sys
from pathlib import Path
from swarmrt.run.sweep import RUN_PRELOAD, launch_request
for name in RUN_PRELOAD:
    importlib.import_module(name)
from swarmrt.run.experiment import load_experiment, plan_runs
from swarmrt.run.launching import run_launch
exp = load_experiment(Path(sys.argv[1]))
exp.out = Path(sys.argv[2])
exp.duration = 1.0
request = launch_request(exp, plan_runs(exp)[-1])
loaded = set(sys.modules)
with contextlib.redirect_stdout(io.StringIO()):
    run_launch(request)
print(" ".join(sorted(set(sys.modules) - loaded)))
"""


def test_a_runs_modules_are_all_in_the_forkserver(tmp_path):
    """A sweep's run imports nothing its forkserver has not loaded already: each import
    would be paid again by every run (sweep.py's own was 18 ms of an 8-agent run's CPU)."""
    assert launch_in_child.__module__ in RUN_PRELOAD  # a run's process starts by unpickling it
    proc = subprocess.run(
        [sys.executable, "-c", PRELOAD_CHECK, str(ROOT / "launch" / "loss_latency.toml"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split() == []


def test_the_command_line_adds_to_an_experiment_file(tmp_path):
    exp = build_experiment(
        ROOT / "launch" / "loss_latency.toml",
        {"comms.loss": "0,0.5", "comms.jitter": "0.1"},
        seeds="2,7",
        sets=["comms.rate=10"],
        agents=4,
        out=tmp_path,
        jobs=None,
    )
    assert exp.grid == {"comms.loss": [0, 0.5], "comms.latency": [0.0, 0.2, 0.4], "comms.jitter": [0.1]}
    assert (
        exp.seeds == [2, 7]
        and exp.sets[-1] == "comms.rate=10"
        and exp.agents == 4
        and exp.out == tmp_path
        and exp.jobs == (os.cpu_count() or 1)  # the file names none: one run per core
    )
    world = build_experiment(CORRIDOR, {}, seeds="3")
    assert world.grid == {} and world.seeds == [1, 2, 3] and world.viz == "none" and world.name == "corridor"
    assert world.jobs == os.cpu_count()  # runs at a time: one per core unless told
    with pytest.raises(ExperimentError, match="seeds"):
        build_experiment(CORRIDOR, {}, seeds="0")


def test_experiment_keys_are_checked_with_file_and_line(tmp_path):
    exp = load_experiment(experiment_file(tmp_path, "jobs = 3"))
    assert exp.jobs == 3 and exp.seeds == [1, 2]
    assert load_experiment(experiment_file(tmp_path, "")).jobs == os.cpu_count()
    for line, message in (
        ("jobs = 0", "experiment.jobs = 0: must be >= 1"),
        ('jobs = "2"', "experiment.jobs = '2': expected an integer"),
        ("jobs = 1.5", "experiment.jobs = 1.5: expected an integer"),
        ('backend = "threads"', "experiment.backend = 'threads': must be one of"),
        ("run_timeout = -1", "experiment.run_timeout = -1.0: must be > 0"),
        ("job = 2", "experiment.job = 2: unknown key"),
    ):
        path = experiment_file(tmp_path, line)
        with pytest.raises(UserError) as err:
            load_experiment(path)
        assert str(err.value).startswith(f"{path}:6: {message}"), str(err.value)  # line 6: the key's own line
    path = experiment_file(tmp_path, "").with_name("bad_seeds.toml")
    path.write_text(f'[launch]\nworld = "{CORRIDOR}"\n[experiment]\nseeds = 0\n')
    with pytest.raises(UserError, match=rf"^{path}:4: experiment.seeds = 0: must be >= 1"):
        load_experiment(path)


def test_a_bad_jobs_value_is_one_error_line(tmp_path):
    path = experiment_file(tmp_path, "jobs = 0")
    proc = subprocess.run([*SWARMRT, "experiment", str(path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2 and proc.stderr.strip() == f"error: {path}:6: experiment.jobs = 0: must be >= 1"
    proc = subprocess.run(
        [*SWARMRT, "experiment", str(CORRIDOR), "--jobs", "0"], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert proc.returncode == 2 and proc.stderr.strip() == "error: jobs = 0: must be >= 1", proc.stderr


@pytest.mark.integration
def test_parallel_runs_give_the_sequential_results(tmp_path, sequential_sweep):
    out = tmp_path / "sweep"
    proc = subprocess.run(sweep_cmd(out, 2), capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    columns, rows = without_wall_clock(out / "results.csv")
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)
    assert (columns, rows) == without_wall_clock(sequential_sweep / "results.csv")  # same rows, same order
    assert [r["run_id"] for r in rows] == [p.run_id for p in plan_runs(small_sweep(out))]  # the plan's order
    assert without_wall_clock(out / "summary.csv") == without_wall_clock(sequential_sweep / "summary.csv")


@pytest.mark.integration
def test_an_interrupted_parallel_sweep_stops_everything_and_resumes(tmp_path, sequential_sweep):
    out = tmp_path / "sweep"
    tag = f"SWARMRT_TEST_SWEEP={uuid.uuid4().hex}"
    env = {**os.environ, tag.split("=")[0]: tag.split("=")[1]}
    log = tmp_path / "sweep.log"  # not a pipe: waiting for a pipe's end would wait for every process holding it
    with open(log, "w") as log_file:
        sweep = subprocess.Popen(sweep_cmd(out, 2), stdout=log_file, stderr=log_file, cwd=ROOT, env=env)
    try:

        def one_done_one_running():
            rows = read_csv(out / "results.csv") if (out / "results.csv").exists() else []
            runs = list((out / "runs").iterdir()) if (out / "runs").exists() else []
            return rows and any(not (d / "summary.json").exists() for d in runs)

        wait_until(one_done_one_running, 120, "a finished run while another is still going")
        sweep.send_signal(signal.SIGTERM)
        assert sweep.wait(timeout=60) == 130, log.read_text()[-3000:]
        runs_left = [pid for pid in tagged_pids(tag) if b"resource_tracker" not in command_line(pid)]
        assert not runs_left, [command_line(pid) for pid in runs_left]  # no run outlives the sweep
        wait_until(lambda: not tagged_pids(tag), 15, "multiprocessing's resource tracker to follow the sweep")
    finally:
        for pid in tagged_pids(tag):
            os.kill(pid, signal.SIGKILL)
        if sweep.poll() is None:
            sweep.kill()
            sweep.wait()

    exp = small_sweep(out)
    plans = plan_runs(exp)
    finished = {p.run_id for p in plans if finished_summary(exp, p) is not None}
    assert 1 <= len(finished) < len(plans)  # stopped part-way
    assert len(read_csv(out / "results.csv")) == len(finished)
    logs = {p.run_id: (out / "logs" / f"{p.run_id}.log").stat().st_mtime_ns for p in plans if p.run_id in finished}

    again = subprocess.run(sweep_cmd(out, 2), capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert again.returncode == 0, again.stderr[-3000:]
    assert all(finished_summary(exp, p) is not None for p in plans)  # the unfinished ones were run again
    assert {r: (out / "logs" / f"{r}.log").stat().st_mtime_ns for r in finished} == logs  # the finished ones were not
    assert without_wall_clock(out / "results.csv") == without_wall_clock(sequential_sweep / "results.csv")


@pytest.mark.integration
def test_a_tiny_real_sweep_writes_tables_and_plots(tmp_path):
    out = tmp_path / "sweep"
    cmd = [
        sys.executable,
        "-m",
        "swarmrt",
        "experiment",
        str(CORRIDOR),
        "--loss",
        "0,0.5",
        "--latency",
        "0",
        "--seeds",
        "1",
        "--agents",
        "5",
        "--duration",
        "3",
        "--backend",
        "distributed",  # the other tests sweep in process (the default)
        "--out",
        str(out),
    ]
    # As from a process that ran a distributed launch before (the API, a notebook): the
    # runs' forkserver is tied to this sweep, not to that old supervisor.
    env = {**os.environ, PARENT_ENV: str(os.getppid())}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]

    rows = read_csv(out / "results.csv")
    assert len(rows) == 2
    for column in (
        "run_id",
        "status",
        "seed",
        "comms.loss",
        "comms.latency",
        "success_rate",
        "delivered_ratio",
        "configured_delivery_ratio",
        "formation_error",
        "mean_time_to_goal",
        "messages.nbr_sent",
        "messages.nbr_delivered",
        "messages.dropped.range",
        "messages.dropped.loss",
        "messages.dropped.bandwidth",
        "messages.dropped.capacity",
        "collisions.agent_agent",
        "ticks",
    ):
        assert column in rows[0], column
    by_loss = {float(r["comms.loss"]): r for r in rows}
    assert set(by_loss) == {0.0, 0.5}
    assert all(r["status"] == "ok" and r["ticks"] == "60" and r["agents.count"] == "5" for r in rows)
    assert float(by_loss[0.0]["delivered_ratio"]) == 1.0 and int(by_loss[0.0]["messages.dropped.loss"]) == 0
    assert 0.35 <= float(by_loss[0.5]["delivered_ratio"]) <= 0.65 and int(by_loss[0.5]["messages.dropped.loss"]) > 0
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in rows)
    assert all(int(r["messages.nbr_sent"]) == 5 * 60 for r in rows)  # 20 Hz broadcasts at dt 0.05

    summary = read_csv(out / "summary.csv")
    assert len(summary) == 2
    for column in (
        "comms.loss",
        "comms.latency",
        "runs",
        "ok",
        "success_rate_mean",
        "success_rate_ci95",
        "delivered_ratio_mean",
    ):
        assert column in summary[0], column
    assert all(
        s["runs"] == "1" and s["ok"] == "1" and s["success_rate_ci95"] == "" for s in summary
    )  # one seed: no interval

    from matplotlib.image import imread

    for name in PLOTS:
        image = imread(out / name)
        assert image.shape[0] >= 300 and image.shape[1] >= 300, name
        assert image.std() > 0.01, name  # something is drawn

    # Resumable: the finished runs are not run again, the tables come out the same.
    before = (out / "results.csv").read_text()
    logs = {p: p.stat().st_mtime_ns for p in (out / "logs").iterdir()}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (out / "results.csv").read_text() == before
    assert {p: p.stat().st_mtime_ns for p in (out / "logs").iterdir()} == logs
