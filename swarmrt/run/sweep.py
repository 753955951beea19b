"""`swarmrt experiment`, the running: every missing run of the plan, `jobs` at a time.

Each run is one `run_launch` in lockstep in a process of its own (forked by a forkserver
that has the run's modules loaded already, in its own session), so a crash, a hang or a
leak in one run cannot touch the others, and each run is exactly what `swarmrt launch`
would give. Its output goes to `OUT/logs/<run_id>.log`, its summary to
`OUT/runs/<run_id>/summary.json`. Ctrl-C (or SIGTERM) stops the running launches cleanly
and together: each writes its summary as an interrupted run, which is run again next
time. The tables are rewritten after every run, in the plan's order whatever order the
runs finish in (so any `jobs` gives the same tables); the plots at the end.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import shutil
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from multiprocessing.process import BaseProcess

from swarmrt.core.errors import UserError
from swarmrt.run.experiment import Experiment, RunPlan, finished_summary, plan_runs, run_dir, validate
from swarmrt.run.launching import LaunchRequest, run_launch
from swarmrt.run.supervisor import EXIT_INTERRUPTED
from swarmrt.run.sweep_plots import load_pyplot, make_plots
from swarmrt.run.sweep_tables import write_tables
from swarmrt.transport.process import freeze_inherited, start_forkserver, stop_forkserver

STOP_WAIT = 10.0  # s for an interrupted run to write its summary and leave
# What a run imports, loaded once into the runs' forkserver rather than by every run: a
# fresh interpreter spent ~0.3 s of CPU per run on them, a sixth of an 8-agent run. The
# CLI comes along as the `swarmrt` console script is every child's main module.
RUN_PRELOAD = [
    "swarmrt.transport.process",  # first: the forkserver dies with this process (see its PRELOAD)
    "numpy",
    "numpy.random",  # numpy imports it on first use (a run's first stall): ~12 ms
    "zenoh",
    "swarmrt.cli.app",
    "swarmrt.run.launching",
    "swarmrt.run.sweep",  # the run's own entry point, launch_in_child: 18 ms a run (its tables, plots, futures)
    "swarmrt.run.inprocess",
    "swarmrt.tools.summary_table",  # every run prints its summary
    "swarmrt.tools.log_writer",
    "mcap.writer",  # imported by the LogWriter when a run opens its log, ~20 ms a run
    "agents.apf",
]


def launch_request(exp: Experiment, plan: RunPlan) -> LaunchRequest:
    """The one launch a run of the plan is."""
    return LaunchRequest(
        source=exp.world,
        agents=exp.agents,
        duration=exp.duration,
        seed=plan.seed,
        sets=(*exp.sets, *plan.param_sets),
        clock="lockstep",
        run_id=plan.run_id,
        out=exp.out / "runs",
        until_reached=exp.until_reached,
        json_output=True,
        record=exp.record,
        viz=exp.viz,
        backend=exp.backend,
        command_line=tuple(sys.argv),
    )


def launch_in_child(request: LaunchRequest, log_path: str) -> None:
    """A run's own process: a session of its own (a stop reaches every process of the run),
    stdout and stderr to its log, the launch's exit code as its own."""
    freeze_inherited()
    os.setsid()
    fd = os.open(log_path, os.O_WRONLY | os.O_APPEND)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    try:
        code = run_launch(request)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    sys.exit(code)


class Sweep:
    """Runs an experiment's missing runs, `jobs` at a time; Ctrl-C stops them cleanly."""

    def __init__(self, exp: Experiment, console=None):
        self.exp = exp
        self.console = console
        self.plans = plan_runs(exp)
        self.failures: dict[str, str] = {}
        self.active: dict[str, BaseProcess] = {}
        self.lock = threading.Lock()
        self.stopping = False
        # A forkserver starts as a fresh interpreter, so the runs it forks inherit nothing
        # of this process's threads (the worker pool, the progress display).
        self.ctx = multiprocessing.get_context("forkserver")

    def run_one(self, plan: RunPlan) -> tuple[RunPlan, str | None]:
        """One run in its own process, from a worker thread; the error, if it failed."""
        exp = self.exp
        if run_dir(exp, plan).exists():
            shutil.rmtree(run_dir(exp, plan))  # an unfinished attempt: start it over
        log_path = exp.out / "logs" / f"{plan.run_id}.log"
        request = launch_request(exp, plan)
        log_path.write_text(f"{request}\n")
        with self.lock:
            if self.stopping:
                return plan, "interrupted"
            proc = self.ctx.Process(target=launch_in_child, args=(request, str(log_path)), name=f"run-{plan.run_id}")
            proc.start()
            self.active[plan.run_id] = proc
        try:
            proc.join(exp.run_timeout)
            error = None
            if proc.exitcode is None:
                stop_processes([proc])
                proc.join()
                error = f"timed out after {exp.run_timeout:.0f} s"
        finally:
            with self.lock:
                self.active.pop(plan.run_id, None)
        if error is None and proc.exitcode != 0:
            error = (
                "interrupted"
                if proc.exitcode == EXIT_INTERRUPTED
                else f"the launch exited {proc.exitcode}; see {log_path}"
            )
        if error is None and finished_summary(exp, plan) is None:
            error = f"no complete summary; see {log_path}"
        return plan, error

    def stop_all(self, pending: set[Future[tuple[RunPlan, str | None]]]) -> None:
        """Start no more runs, stop the running ones all at once and wait for their worker
        threads; a second Ctrl-C (or SIGTERM) meanwhile kills the runs outright instead of
        breaking off the stop."""
        with self.lock:
            self.stopping = True
            procs = list(self.active.values())
        main = threading.current_thread() is threading.main_thread()
        if main:
            previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
            for sig in previous:
                signal.signal(sig, lambda *_: signal_groups(procs, signal.SIGKILL))
        try:
            stop_processes(procs)
            wait(pending)
        finally:
            if main:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)

    def write_outputs(self, plots: bool) -> None:
        rows = write_tables(self.exp, self.plans, self.failures)
        if plots:
            make_plots(self.exp, rows)

    def finish(self, plan: RunPlan, error: str | None) -> None:
        if error == "interrupted":
            raise KeyboardInterrupt  # a run stopped from outside the sweep: stop the sweep too
        if error:
            self.failures[plan.run_id] = error
            if self.console is not None:
                self.console.print(f"[red]run {plan.run_id} failed: {error}")
        else:
            self.failures.pop(plan.run_id, None)
        self.write_outputs(plots=False)

    def run(self) -> int:
        """Run what is missing; returns the number of failed runs (130 if interrupted)."""
        exp = self.exp
        (exp.out / "runs").mkdir(parents=True, exist_ok=True)
        (exp.out / "logs").mkdir(parents=True, exist_ok=True)
        todo = [p for p in self.plans if finished_summary(exp, p) is None]
        done = len(self.plans) - len(todo)
        if todo:
            start_forkserver(self.ctx, RUN_PRELOAD)  # here, before any thread of ours
            # While the forkserver loads the runs' modules, a core is idle: the plots' imports.
            threading.Thread(target=load_pyplot, name="load-pyplot").start()
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.table import Column

        interrupted = False
        previous = signal.getsignal(signal.SIGTERM)
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, raise_interrupt)
        try:
            with Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("failed {task.fields[failed]}"),
                TimeElapsedColumn(),
                TextColumn("eta"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[running]}", table_column=Column(no_wrap=True, overflow="ellipsis")),
                console=self.console,
                transient=False,
                disable=self.console is None or not self.console.is_terminal,
            ) as progress:
                task = progress.add_task(
                    exp.name, total=len(self.plans), completed=done, failed=0, running=f"{done} already done"
                )
                self.write_outputs(plots=False)
                running: list[str] = []  # run ids, in the plan's order

                def show(advance: int = 0) -> None:
                    label = f"running {len(running)}: {' '.join(running)}" if running else ""
                    progress.update(task, advance=advance, failed=len(self.failures), running=label)

                with ThreadPoolExecutor(max_workers=exp.jobs) as pool:
                    pending: set[Future[tuple[RunPlan, str | None]]] = set()
                    queue_ = list(todo)
                    try:
                        while queue_ or pending:
                            while queue_ and len(pending) < exp.jobs:
                                plan = queue_.pop(0)
                                pending.add(pool.submit(self.run_one, plan))
                                running.append(plan.run_id)
                                show()
                            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                            for fut in finished:
                                plan, error = fut.result()
                                running.remove(plan.run_id)
                                self.finish(plan, error)
                                show(advance=1)
                    except KeyboardInterrupt:
                        interrupted = True
                        queue_.clear()
                        self.stop_all(pending)
        finally:
            stop_forkserver()  # it would follow this process out, but not before the caller looks
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, previous)
        self.write_outputs(plots=True)
        return EXIT_INTERRUPTED if interrupted else len(self.failures)


def raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def signal_groups(procs: list[BaseProcess], sig: int) -> None:
    """Send `sig` to the session of each run still going; one not yet in a session of its
    own gets it alone."""
    ended = set(multiprocessing.connection.wait([p.sentinel for p in procs], 0))
    for proc in procs:
        if proc.sentinel in ended:
            continue
        if proc.pid is None:
            raise RuntimeError(f"{proc.name}: signalling a run process that was never started")
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            try:
                os.kill(proc.pid, sig)
            except ProcessLookupError:
                pass  # gone already


def wait_gone(procs: list[BaseProcess], timeout: float) -> list[BaseProcess]:
    """Wait until the runs have ended (without reaping them: their worker threads do); those left."""
    deadline = time.monotonic() + timeout
    left = list(procs)
    while left and time.monotonic() < deadline:
        ready = multiprocessing.connection.wait([p.sentinel for p in left], max(0.0, deadline - time.monotonic()))
        left = [p for p in left if p.sentinel not in ready]
    return left


def stop_processes(procs: list[BaseProcess]) -> None:
    """SIGINT every run's session (each stops and writes its summary), then kill those that hang."""
    signal_groups(procs, signal.SIGINT)
    left = wait_gone(procs, STOP_WAIT)
    if left:
        signal_groups(left, signal.SIGKILL)
        wait_gone(left, 5.0)


def run_experiment(exp: Experiment, console=None) -> int:
    """Check the whole plan, then run what is missing; the failed runs' count (130: interrupted)."""
    validate(exp)
    return Sweep(exp, console).run()
