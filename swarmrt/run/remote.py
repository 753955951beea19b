"""`swarmrt agents`: run some of a run's agents on this host, for a supervisor elsewhere.

On host A: `swarmrt launch WORLD --listen tcp/10.0.0.1:7447 --only world,leader,recorder
--run-id RUN --secret-file run.secret`; on host B: `swarmrt agents WORLD --connect
tcp/10.0.0.1:7447 --run-id RUN --ids 0-24 --secret-file run.secret` (the same world,
--agents, --seed, --set and --clock). The agents are the very processes `launch` would
fork, with the same spawn points, so a lockstep run gives the same ground truth whether
its agents run on one host or on several.

Like the supervisor, this process forks its children from a forkserver started before
anything opens a Zenoh session (it never opens one), and none of them outlives it.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import socket
from dataclasses import replace
from pathlib import Path

from rich.console import Console

from swarmrt.core.schema import WorldConfig
from swarmrt.core.spawn import initial_poses
from swarmrt.run.rundir import ProcessRow, RunDir
from swarmrt.transport.process import (
    ProcessSpec,
    child_main,
    end_processes,
    start_forkserver,
    stop_forkserver,
)

STOP_GRACE = 3.0  # s between SIGTERM and SIGKILL when this command is interrupted


def parse_ids(text: str, count: int) -> list[int]:
    """`0-24`, `3`, `0-4,10,12-13` → sorted ids, each in [0, count); ValueError otherwise."""
    ids: set[int] = set()
    for part in (p.strip() for p in text.split(",")):
        lo, dash, hi = part.partition("-")
        try:
            first, last = (int(lo), int(hi)) if dash else (int(part), int(part))
        except ValueError:
            raise ValueError(f"--ids {text!r}: expected ids and ranges such as 0-24 or 0-4,10") from None
        if first > last or first < 0:
            raise ValueError(f"--ids {text!r}: {part!r} is not a range of ids >= 0")
        ids.update(range(first, last + 1))
    if not ids:
        raise ValueError(f"--ids {text!r}: no ids")
    if max(ids) >= count:
        raise ValueError(f"--ids {text!r}: agent {max(ids)} does not exist in a run of {count} agents (--agents)")
    return sorted(ids)


def run_agents(
    cfg: WorldConfig,
    run_id: str,
    connect: list[str],
    ids: list[int],
    clock: str,
    secret: str,
    zenoh_config: str | None,
    out: Path,
    console: Console,
) -> int:
    """Fork the agents `ids` of run `run_id`, wait until they have all left; 0 if all left cleanly."""
    ctx = multiprocessing.get_context("forkserver")
    forkserver_pid = start_forkserver(ctx)
    run_dir = out / run_id / f"agents-{socket.gethostname()}-{os.getpid()}"
    log_dir = run_dir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    starts, _ = initial_poses(cfg)
    agent_cfg = replace(cfg, obstacles=(), text="")  # an agent has no map
    interrupted: list[int] = []

    def on_signal(signum, frame) -> None:
        interrupted.append(signum)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    children: dict[int, multiprocessing.process.BaseProcess] = {}

    def write_processes() -> None:
        rows = [ProcessRow("agents", 0, os.getpid(), True), ProcessRow("forkserver", 0, forkserver_pid, True)]
        rows += [ProcessRow("agent", i, p.pid, p.is_alive(), p.exitcode, restarts=0) for i, p in children.items()]
        RunDir(run_dir).write_processes(rows)

    try:
        for i in ids:
            spec = ProcessSpec(
                role="agent",
                ident=i,
                run=run_id,
                connect=list(connect),
                cfg=agent_cfg,
                secret=secret,
                clock=clock,
                log_path=str(log_dir / f"agent-{i}.log"),
                start=tuple(starts[i].tolist()),
                zenoh_config=zenoh_config,
                supervisor_pid=os.getpid(),
                forkserver_pid=forkserver_pid,
            )
            proc = ctx.Process(target=child_main, args=(spec,), name=spec.name, daemon=False)
            proc.start()
            children[i] = proc
        write_processes()
        console.print(
            f"agents {format_ids(ids)} of run {run_id} started, connecting to {', '.join(connect)}; logs in {log_dir}",
            soft_wrap=True,
        )
        reported: set[int] = set()
        while any(p.is_alive() for p in children.values()):
            if interrupted:
                break
            multiprocessing.connection.wait([p.sentinel for p in children.values() if p.is_alive()], timeout=0.5)
            done = {i for i, p in children.items() if not p.is_alive()} - reported
            if done:
                reported |= done
                write_processes()
        if interrupted:
            end_processes(children.values(), 0.0, term_grace=STOP_GRACE)
    finally:
        end_processes(children.values(), 0.0, term_grace=0.0)  # an exception above: leave nothing behind
        write_processes()
        stop_forkserver()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    failed = {i: p.exitcode for i, p in children.items() if p.exitcode != 0}
    if interrupted:
        console.print(f"interrupted: agents {format_ids(ids)} stopped")
        return 130
    if failed:
        console.print(
            f"[red]{len(failed)} of {len(ids)} agents failed: "
            + ", ".join(f"agent {i} exit {c}" for i, c in sorted(failed.items()))
            + f"; see {log_dir}",
            soft_wrap=True,
        )
        return 1
    console.print(f"agents {format_ids(ids)}: all {len(ids)} left cleanly")
    return 0


def format_ids(ids: list[int]) -> str:
    """[0, 1, 2, 5] → '0-2,5'."""
    runs: list[tuple[int, int]] = []  # (first, last) of each run of consecutive ids
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], i)
        else:
            runs.append((i, i))
    return ",".join(f"{first}-{last}" if last != first else str(first) for first, last in runs)
