"""What every swarmrt child process shares: its spec, its log file, its signals, its parents.

Children are forked by the multiprocessing forkserver, so a child's parent process is the
forkserver, not the supervisor. No child may outlive the run, so two links are tied:

- the forkserver dies with the process that started it (the supervisor, or `swarmrt
  agents`): `guard_forkserver` below runs inside the forkserver while it preloads this
  module and asks the kernel for SIGKILL when its parent goes (PR_SET_PDEATHSIG);
- every child dies with the forkserver (the same signal, set in `child_main`), and a
  watch thread checks once a second that its parent and the supervisor are still there,
  as a fallback for the kernel's signal (which is tied to the forking thread).

So a SIGKILLed supervisor takes the forkserver and every child with it at once.
"""

from __future__ import annotations

import ctypes
import gc
import importlib
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterable
from dataclasses import dataclass, field
from multiprocessing.process import BaseProcess
from types import FrameType

from swarmrt.core.schema import WorldConfig

# Preloaded into the forkserver so that forked children start in milliseconds. This
# module comes first: importing it in the forkserver ties the forkserver to its parent.
# Every child runs the program's main script again (multiprocessing's `prepare`): for the
# `swarmrt` console script that imports the CLI, about 50 ms of CPU per child unless the
# forkserver has it already ("__main__" in the list would not do it on Python 3.11).
PRELOAD = [
    "swarmrt.transport.process",
    "zenoh",
    "numpy",
    "numpy.random",  # numpy imports it on first use: ~12 ms of CPU in each agent at its first stall
    "msgspec",
    "swarmrt.transport.bus",
    "swarmrt.core.messages",
    "swarmrt.core.onboard",
    "swarmrt.nodes.agent",
    "swarmrt.core.world_model",
    "agents.apf",
    "swarmrt.nodes.recorder",
    "swarmrt.cli.app",
]

# A client needs few Zenoh threads: one application and one send worker, the other pools
# handed over to the application pool. Dozens of processes share two cores, and every
# extra thread is another wake-up per message (read before a child opens its session).
LEAN_ZENOH_RUNTIME = "(rx: (handover: app), net: (handover: app), acc: (handover: app), app: (worker_threads: 1), tx: (worker_threads: 1))"

ROLE_MAINS = {
    "world": "swarmrt.nodes.world",
    "agent": "swarmrt.nodes.agent",
    "leader": "swarmrt.nodes.leader",
    "recorder": "swarmrt.nodes.recorder",
    "viz": "swarmrt.nodes.viz",
    "foxglove": "swarmrt.nodes.foxglove",
}

PARENT_ENV = "SWARMRT_SUPERVISOR_PID"  # set by the process that starts the forkserver
PARENT_WATCH_PERIOD = 1.0  # s between the fallback checks that the parents are alive
EXIT_ORPHANED = 70  # a child whose supervisor vanished (EX_SOFTWARE)
PR_SET_PDEATHSIG = 1


@dataclass
class ProcessSpec:
    """Everything a child needs to join a run; passed by pickle from the supervisor."""

    role: str
    ident: int
    run: str
    connect: list[str]
    cfg: WorldConfig
    secret: str
    clock: str = "lockstep"
    speed: float = 0.0
    log_path: str | None = None
    start: tuple[float, float] | None = None  # an agent's own spawn point (or, respawned, where its body is)
    zenoh_config: str | None = None  # a Zenoh configuration file for the child's session (--zenoh-config)
    options: dict = field(default_factory=dict)
    supervisor_pid: int | None = None  # the process that owns this child: it must not outlive it
    forkserver_pid: int | None = None  # the child's parent

    @property
    def name(self) -> str:
        return f"{self.role}-{self.ident}"


def set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Ask Linux to send `sig` to this process when its parent (thread) exits."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):  # not Linux: the watch thread alone does it
        return False


def pid_alive(pid: int) -> bool:
    """True if `pid` runs (a zombie whose parent has not reaped it yet counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True


def _in_forkserver() -> bool:
    frame: FrameType | None = sys._getframe(1)
    suffix = os.path.join("multiprocessing", "forkserver.py")
    while frame is not None:
        if frame.f_code.co_name == "main" and frame.f_code.co_filename.endswith(suffix):
            return True
        frame = frame.f_back
    return False


def guard_forkserver() -> None:
    """In the forkserver, while it preloads this module: die with the supervisor."""
    parent = os.environ.get(PARENT_ENV, "")
    if not parent.isdigit() or not _in_forkserver():
        return
    set_parent_death_signal(signal.SIGKILL)
    if os.getppid() != int(parent):  # the supervisor went before we could ask
        os._exit(EXIT_ORPHANED)


guard_forkserver()


def watch_parents(spec: ProcessSpec, parent: int) -> None:
    """Fallback to the parent-death signal: leave as soon as a parent is gone."""

    def watch() -> None:
        while True:
            time.sleep(PARENT_WATCH_PERIOD)
            if os.getppid() != parent or (spec.supervisor_pid and not pid_alive(spec.supervisor_pid)):
                print(f"{spec.name}: the supervisor is gone: exiting", file=sys.stderr, flush=True)
                os._exit(EXIT_ORPHANED)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def freeze_inherited() -> None:
    """Put everything a forked child inherited (the forkserver's preloaded modules, alive
    as long as the process) in the collector's permanent generation. Otherwise every full
    collection walks them all, ~17 ms with the agent's modules, a late tick in realtime,
    and writes to their pages, which then are copied from the forkserver's. An 8-agent
    experiment run spends 14-26 ms in collections instead of 66-97 ms (measured)."""
    gc.freeze()


def child_main(spec: ProcessSpec) -> None:
    """Entry point of every spawned process: tie it to its parents, log to its file,
    ignore Ctrl-C, run its role.

    Ctrl-C reaches the whole process group; the supervisor alone handles it and stops
    the children in order, so they must not die of it first.
    """
    freeze_inherited()
    set_parent_death_signal(signal.SIGKILL)
    parent = os.getppid()
    if (spec.forkserver_pid and parent != spec.forkserver_pid) or (
        spec.supervisor_pid and not pid_alive(spec.supervisor_pid)
    ):
        os._exit(EXIT_ORPHANED)  # orphaned before the signal was armed
    watch_parents(spec, parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if spec.log_path:
        fd = os.open(spec.log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
        # here, not at the top: importing this module must not pull in zenoh (see PRELOAD)
        from swarmrt.transport import bus

        bus.AUDIT = True
    os.environ.setdefault("ZENOH_RUNTIME", LEAN_ZENOH_RUNTIME)  # a user's own setting wins
    print(f"{spec.name} pid {os.getpid()} run {spec.run}", flush=True)
    try:
        code = importlib.import_module(ROLE_MAINS[spec.role]).run(spec) or 0
    except Exception:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def start_forkserver(ctx, preload: list[str] = PRELOAD) -> int | None:
    """Start the forkserver of `ctx`, with `preload` loaded, tied to this process; return its pid.

    Call it before this process opens a Zenoh session: a process forked after its
    parent opened one hangs in `zenoh.open()` (measured), and the forkserver forks.
    Tied to this process, and not to whichever process set PARENT_ENV in the
    environment this one inherited (a supervisor that ran earlier in the caller's process).
    """
    from multiprocessing import forkserver

    ctx.set_forkserver_preload(preload)
    os.environ[PARENT_ENV] = str(os.getpid())
    forkserver.ensure_running()
    return getattr(forkserver._forkserver, "_forkserver_pid", None)


def stop_forkserver() -> None:
    from multiprocessing import forkserver

    stop = getattr(forkserver._forkserver, "_stop", None)  # stdlib's own cleanup hook
    if stop is not None:
        stop()


def end_processes(procs: Iterable[BaseProcess], grace: float, term_grace: float = 1.0) -> None:
    """Leave none of `procs` behind: up to `grace` s in all for them to exit on their own
    (they were asked, or are about to finish), then SIGTERM and up to `term_grace` s more,
    then SIGKILL."""
    procs = list(procs)
    deadline = time.monotonic() + grace
    for proc in procs:
        proc.join(max(0.0, deadline - time.monotonic()))
    alive = [p for p in procs if p.is_alive()]
    for proc in alive:
        proc.terminate()
    deadline = time.monotonic() + term_grace
    for proc in alive:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
