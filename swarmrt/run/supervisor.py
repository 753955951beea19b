"""`swarmrt launch`: host the router, spawn the run's processes, watch them, restart
the ones that fail, inject faults, summarise.

The supervisor opens its Zenoh session only after the forkserver is running, and the
forkserver never opens one, so every forked child starts clean (a process forked after
its parent opened a session hangs; docs/architecture.md, "Processes"). The forkserver
and every child die with the supervisor, even a SIGKILLed one (swarmrt.transport.process).

Failure handling: a child that exits, or whose liveliness token vanishes while its
process lingers (hung: it is then killed), is a failure. Agents and the leader are
restarted under `--restart` with an exponential backoff, an agent from wherever its
body stands (swarmrt.run.restart); the world's death ends the run (exit 3); the
recorder's does not. Rejected messages are counted once each (swarmrt.run.rejects).
"""

from __future__ import annotations

import functools
import multiprocessing
import multiprocessing.connection
import os
import queue
import signal
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

from rich.console import Console

from swarmrt.core.analysis import RunAnalysis
from swarmrt.core.messages import (
    Ctl,
    Event,
    Goal,
    Rejected,
    Stats,
    Truth,
    WorldInfo,
    decode,
    encode,
)
from swarmrt.core.spawn import initial_poses
from swarmrt.core.summary import RunSummary, compose_summary
from swarmrt.run.chaos import KillSchedule
from swarmrt.run.options import ROLES, LaunchOptions
from swarmrt.run.orders import Orders
from swarmrt.run.progress import RunProgress
from swarmrt.run.rejects import RejectTally, receivers_rejected
from swarmrt.run.report import report_summary
from swarmrt.run.restart import RESTARTABLE, Restarts, Verdict, describe_exit
from swarmrt.run.rundir import Control, ProcessRow, RunDir, new_run_id, new_secret
from swarmrt.run.viewers import viewer
from swarmrt.transport.bus import Bus, free_endpoint, is_loopback_endpoint
from swarmrt.transport.process import (
    ProcessSpec,
    child_main,
    end_processes,
    start_forkserver,
    stop_forkserver,
)

STARTUP_TIMEOUT = 60.0  # s for every process to come alive
REMOTE_STARTUP_TIMEOUT = 300.0  # s for agents started elsewhere (`swarmrt agents`) to come alive
STOP_GRACE = 3.0  # s for children to leave after `stop` before they are killed
CHECK_PERIOD = 0.05  # s between looks for children that exited or hung
HUNG_GRACE = 0.5  # s a process may linger after its liveliness token vanished before it is killed as hung
EXIT_INTERRUPTED = 130
EXIT_WORLD_LOST = 3


class Supervisor:
    def __init__(self, opts: LaunchOptions, console: Console):
        self.opts = opts
        self.cfg = opts.cfg
        self.console = console
        self.run_id = opts.run_id or new_run_id()
        self.run_dir = opts.out / self.run_id
        self.files = RunDir(self.run_dir)
        self.log_dir = self.files.logs
        self.secret = opts.secret or new_secret()
        self.only = frozenset(opts.only) if opts.only is not None else frozenset(ROLES)
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.children: dict[tuple[str, int], multiprocessing.process.BaseProcess] = {}
        self.alive: set[tuple[str, int]] = set()
        self.interrupted = False
        self.finished = False
        self.world_lost = False
        self.watching = False  # between `start` and the end of the run: failures are handled
        self.analysis: RunAnalysis | None = None
        self.final_stats: set[tuple[str, int]] = set()
        self.tick = 0
        self.sim_time = 0.0
        self.wall_start = 0.0
        self.wall_end = 0.0
        self.bus: Bus | None = None
        self.forkserver_pid: int | None = None
        self.forkserver_stopped = False
        self.log_path = self.run_dir / "run.mcap" if opts.record and "recorder" in self.only else None
        self.viewer = opts.viz != "none" and "viz" in self.only
        self.rrd_path = self.run_dir / "run.rrd" if self.viewer and opts.viz != "foxglove" else None
        self.agent_cfg = replace(self.cfg, obstacles=(), text="")  # an agent has no map
        self.starts, _ = initial_poses(self.cfg)  # where each agent first stands
        self.positions: tuple[list[float], list[float]] | None = None  # the bodies at the last truth
        # failures and restarts
        self.handled: set[tuple[str, int]] = set()  # children whose exit was handled
        self.restarts = Restarts(opts.restart, opts.max_restarts)
        self.vanished: dict[tuple[str, int], float] = {}  # liveliness gone, process still there, since
        self.warnings: list[str] = []
        self.chaos = KillSchedule(opts.chaos, self.cfg.world.seed) if opts.chaos is not None else None
        self.rejects = RejectTally()
        self.orders = Orders(self)

    # --- process management -----------------------------------------------------------

    def spec(self, role: str, ident: int, **extra) -> ProcessSpec:
        return ProcessSpec(
            role=role,
            ident=ident,
            run=self.run_id,
            connect=[self.endpoint],
            cfg=self.cfg,
            secret=self.secret,
            clock=self.opts.clock,
            speed=self.opts.speed,
            log_path=str(self.log_dir / f"{role}-{ident}.log"),
            zenoh_config=self.opts.zenoh_config,
            supervisor_pid=os.getpid(),
            forkserver_pid=self.forkserver_pid,
            **extra,
        )

    def agent_spec(self, ident: int, start: tuple[float, float]) -> ProcessSpec:
        return replace(self.spec("agent", ident, start=start), cfg=self.agent_cfg)

    def spawn(self, spec: ProcessSpec) -> None:
        proc = self.ctx.Process(target=child_main, args=(spec,), name=spec.name, daemon=False)
        proc.start()
        key = (spec.role, spec.ident)
        self.children[key] = proc
        self.handled.discard(key)
        self.vanished.pop(key, None)
        self.write_processes()

    def write_processes(self) -> None:
        rows = [ProcessRow("supervisor", 0, os.getpid(), True)]
        if self.forkserver_pid:
            rows.append(ProcessRow("forkserver", 0, self.forkserver_pid, not self.forkserver_stopped))
        for key, p in self.children.items():
            rows.append(
                ProcessRow(*key, p.pid, p.is_alive(), p.exitcode, self.restarts.counts[key], key in self.restarts.held)
            )
        self.files.write_processes(rows)

    def write_control(self) -> None:
        """How `swarmrt ctl` reaches and authenticates to this run."""
        zc = str(Path(self.opts.zenoh_config).resolve()) if self.opts.zenoh_config else None
        self.files.write_control(Control(self.run_id, self.endpoint, self.secret, os.getpid(), zc))

    def emit(self, kind: str, level: str = "info", **data) -> None:
        if self.bus is not None:  # there is none to tell before the router opens
            self.bus.put(self.bus.keys.event, encode(Event(self.tick, self.sim_time, kind, "supervisor", level, data)))

    def warn(self, text: str) -> None:
        self.warnings.append(text)
        self.console.print(f"[yellow]warning: {text}", soft_wrap=True)

    def stop_children(self) -> None:
        """Ask every child to stop, then terminate and kill the ones that do not."""
        self.watching = False
        self.restarts.due.clear()
        if self.bus is not None:
            self.bus.put(self.bus.keys.ctl, encode(Ctl("stop", {}, self.secret)))
        others = [p for key, p in self.children.items() if key != ("recorder", 0)]  # the recorder goes last
        end_processes(others, STOP_GRACE)
        self.write_processes()

    # --- failures, restarts, faults ---------------------------------------------------

    def check_children(self) -> None:
        """Handle every child that exited, kill the hung ones, start the restarts that are due.

        The exits are found by one poll of every child's sentinel: asking each child
        `is_alive()` is a poll apiece, which at 200 agents was most of this process's CPU."""
        now = time.monotonic()
        running = {proc.sentinel: key for key, proc in self.children.items() if key not in self.handled}
        exited = set(multiprocessing.connection.wait(list(running), timeout=0))
        for sentinel in [s for s in running if s in exited]:
            key = running[sentinel]
            proc = self.children[key]
            if not proc.is_alive():
                self.handled.add(key)
                self.vanished.pop(key, None)
                self.on_exit(key, proc.exitcode)
        for key in [k for k, since in self.vanished.items() if now - since > HUNG_GRACE and k not in self.handled]:
            # Its liveliness lease expired but the process is there: hung (SIGSTOP, a
            # deadlock). Kill it, so it cannot come back and command a body twice.
            del self.vanished[key]
            proc = self.children[key]
            self.emit("process_hung", "warn", role=key[0], id=key[1], pid=proc.pid)
            proc.kill()
        for key in self.restarts.take_due(now):
            self.respawn(key, automatic=True)

    def on_exit(self, key: tuple[str, int], code: int | None) -> None:
        role, ident = key
        self.write_processes()
        how = describe_exit(code)
        if role == "world":
            # It leaves cleanly only once told to stop (`ctl stop`): that ends the run as
            # its finish does. Any other exit (or a hang, killed above) is a lost world.
            if code == 0:
                self.finished = True
            elif not self.finished:
                self.world_lost = True
            return
        if role == "recorder":
            self.warn(
                f"the recorder died ({how}); the run goes on unrecorded, and {self.log_path} keeps what it had written (swarmrt info shows how much)"
            )
            self.emit("recorder_lost", "warn", exitcode=code)
            return
        if role not in RESTARTABLE:
            self.warn(f"{role} {ident} died ({how}); the run goes on without it")
            return
        self.emit("process_exit", "warn" if code else "info", role=role, id=ident, exitcode=code)
        if self.restarts.after_exit(key, code, time.monotonic()) is Verdict.LIMIT:
            restarts = self.restarts.counts[key]
            self.emit("restart_limit", "warn", role=role, id=ident, restarts=restarts)
            self.warn(
                f"{role} {ident} died ({how}) after {restarts} restarts (--max-restarts {self.opts.max_restarts}): it stays down"
            )

    def respawn(self, key: tuple[str, int], automatic: bool) -> None:
        """Start a process again; an agent from wherever its body stands now."""
        role, ident = key
        if role == "agent":
            start = (
                (self.positions[0][ident], self.positions[1][ident])
                if self.positions
                else tuple(self.starts[ident].tolist())
            )
            self.spawn(self.agent_spec(ident, start))
        else:
            self.spawn(self.spec(role, ident))
        self.emit(
            "process_restart",
            "info",
            role=role,
            id=ident,
            attempt=self.restarts.counts[key],
            pid=self.children[key].pid,
            automatic=automatic,
        )

    def chaos_step(self) -> None:
        """`--chaos kill=RATE`: SIGKILL the random live agents whose kill is due."""
        if self.chaos is None:
            return
        for ident in self.chaos.victims(time.monotonic(), self.agents_up):
            proc = self.children[("agent", ident)]
            self.emit("chaos_kill", "warn", id=ident, pid=proc.pid, kill_ns=time.time_ns())
            proc.kill()

    def agents_up(self) -> list[int]:
        """The agents started here that are up: running, not yet handled, their liveliness token declared."""
        return sorted(
            i
            for (role, i), p in self.children.items()
            if role == "agent" and p.is_alive() and (role, i) not in self.handled and (role, i) in self.alive
        )

    # --- the bus ----------------------------------------------------------------------

    def decode(self, cls, payload: bytes):
        try:
            return decode(cls, payload)
        except Rejected:
            self.rejects.add(cls.__name__.lower())
            return None

    def on_ctl(self, payload: bytes) -> None:
        ctl = self.decode(Ctl, payload)
        if ctl is not None:
            self.orders.take(ctl)

    def on_alive(self, role: str, ident: int, alive: bool) -> None:
        self.inbox.put(("alive", (role, ident, alive)))

    def queue(self, kind: str, key: str, payload: bytes) -> None:
        self.inbox.put((kind, payload))

    def subscribe(self, bus: Bus) -> None:
        keys = bus.keys
        bus.watch_alive(self.on_alive, direct=False)
        for kind, key in (
            ("truth", keys.truth),
            ("goal", keys.goal),
            ("event", keys.event),
            ("stats", keys.stats_all),
            ("info", keys.world_info),
            ("ctl", keys.ctl),
        ):
            bus.subscribe(key, functools.partial(self.queue, kind), direct=False)
        # Every agent near a cell gets its broadcasts; only here are they all seen once.
        bus.subscribe(keys.nbr_all, lambda k, p: self.rejects.tap_nbr(p), direct=False)

    def handle(self, kind: str, payload) -> None:
        if kind == "alive":
            role, ident, alive = payload
            key = (role, ident)
            (self.alive.add if alive else self.alive.discard)(key)
            if alive:
                self.vanished.pop(key, None)
            elif self.watching and key in self.children and key not in self.handled:
                self.vanished.setdefault(key, time.monotonic())
        elif kind == "info" and self.analysis is None:
            info = self.decode(WorldInfo, payload)
            if info is not None:
                self.analysis = RunAnalysis(info)
        elif kind == "info":
            self.decode(WorldInfo, payload)
        elif kind == "ctl":
            self.on_ctl(payload)
        elif self.analysis is None:
            return
        elif kind == "truth":
            truth = self.decode(Truth, payload)
            if truth is not None:
                self.analysis.add_truth(truth)
                self.tick, self.sim_time = truth.tick, truth.t
                if len(truth.x) == len(truth.y) == self.cfg.agents.count:
                    self.positions = (truth.x, truth.y)
        elif kind == "goal":
            goal = self.decode(Goal, payload)
            if goal is not None:
                self.analysis.set_goal(goal)
        elif kind == "event":
            event = self.decode(Event, payload)
            if event is not None:
                self.analysis.add_event(event)
                if event.kind == "finished":
                    self.finished = True
                    self.wall_end = time.monotonic()
                elif event.kind == "rejected":
                    self.rejects.add_agent_report(event)
        elif kind == "stats":
            stats = self.decode(Stats, payload)
            if stats is not None:
                self.analysis.add_stats(stats)
                if stats.final:
                    self.final_stats.add((stats.role, stats.id))

    def pump(self, timeout: float) -> None:
        """Handle every queued message, waiting up to `timeout` for the first."""
        try:
            self.handle(*self.inbox.get(timeout=timeout))
            while True:
                self.handle(*self.inbox.get_nowait())
        except queue.Empty:
            pass

    def wait_for(self, condition, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if self.interrupted:
                raise KeyboardInterrupt
            dead = [name for name, p in self.children.items() if not p.is_alive()]
            if dead:
                raise RuntimeError(
                    f"{dead[0][0]} {dead[0][1]} exited during startup ({describe_exit(self.children[dead[0]].exitcode)}); see {self.log_dir}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}; see {self.log_dir}")
            self.pump(0.05)

    # --- the run --------------------------------------------------------------------

    def run(self, report: bool = True) -> int:
        self.files.create(self.cfg.text)
        previous = signal.signal(signal.SIGINT, self.on_sigint)
        signal.signal(signal.SIGTERM, self.on_sigint)
        code = 0
        error = None
        n = self.cfg.agents.count
        try:
            self.ctx = multiprocessing.get_context("forkserver")
            self.endpoint = self.opts.listen or free_endpoint()
            if not is_loopback_endpoint(self.endpoint):
                self.console.print(
                    f"[yellow]warning: the router listens on {self.endpoint}, reachable beyond this host: anyone who reaches it joins the run's bus (see docs/security.md)",
                    soft_wrap=True,
                )
            # Start the forkserver before our session exists: it must never inherit one.
            self.forkserver_pid = start_forkserver(self.ctx)
            try:
                self.bus = Bus.router(self.run_id, [self.endpoint], self.opts.zenoh_config)
            except Exception as exc:  # zenoh's ZError: a port taken, an address not ours, a bad config
                raise RuntimeError(f"cannot open the router on {self.endpoint}: {exc}") from None
            self.write_control()
            self.write_processes()
            self.subscribe(self.bus)
            self.started_at = time.monotonic()
            if self.log_path is not None:  # before the world, so the log has world/info and every tick
                self.spawn(
                    self.spec(
                        "recorder",
                        0,
                        options={
                            "log": str(self.log_path),
                            "command_line": list(self.opts.command_line),
                            "run_dir": str(self.run_dir),
                        },
                    )
                )
                self.wait_for(lambda: ("recorder", 0) in self.alive, STARTUP_TIMEOUT, "the recorder")
            self.spawn(self.spec("world", 0))
            self.spawn(self.spec("leader", 0))
            if self.viewer:
                self.spawn_viz()
            self.wait_for(
                lambda: {("world", 0), ("leader", 0)} <= self.alive and self.analysis is not None,
                STARTUP_TIMEOUT,
                "world and leader",
            )
            for payload in self.bus.fetch(self.bus.keys.goal):  # its first broadcast may have preceded the world info
                self.handle("goal", payload)
            if "agents" in self.only:
                for i in range(n):
                    self.spawn(self.agent_spec(i, tuple(self.starts[i].tolist())))
                self.wait_for(
                    lambda: sum(1 for r, _ in self.alive if r == "agent") >= n, STARTUP_TIMEOUT, f"{n} agents"
                )
            else:
                self.console.print(
                    f"run {self.run_id}: waiting up to {REMOTE_STARTUP_TIMEOUT:.0f} s for {n} agents; on their host(s) run:\n"
                    f"  swarmrt agents WORLD --connect {self.endpoint} --run-id {self.run_id} --ids 0-{n - 1} (with this run's --agents/--seed/--set/--clock and --secret-file)",
                    soft_wrap=True,
                )
                self.wait_for(
                    lambda: sum(1 for r, _ in self.alive if r == "agent") >= n,
                    REMOTE_STARTUP_TIMEOUT,
                    f"{n} agents from `swarmrt agents`",
                )
            if self.opts.chaos is not None and "agents" not in self.only:
                self.warn("--chaos kills only agents this supervisor started: none here")
            self.startup_s = time.monotonic() - self.started_at
            self.bus.put(self.bus.keys.ctl, encode(Ctl("start", {}, self.secret)))
            self.wall_start = time.monotonic()
            self.watching = True
            self.watch()
        except KeyboardInterrupt:
            self.interrupted = True
        except RuntimeError as exc:
            error = str(exc)
            code = 1
        finally:
            if self.interrupted:
                code = EXIT_INTERRUPTED
            alive_at_stop = set(self.alive)
            self.stop_children()
            if self.world_lost and not self.interrupted:
                code = EXIT_WORLD_LOST
                world = self.children.get(("world", 0))
                how = describe_exit(world.exitcode if world is not None else None)
                error = f"the world process died ({how}) at tick {self.tick} (t = {self.sim_time:.2f} s): the run was ended and every process stopped"
            if self.analysis is not None:
                self.pump_final_stats(alive_at_stop)
            summary = self.summary(error)
            self.stop_recorder(summary)
            if self.bus is not None:
                self.bus.close()
            stop_forkserver()
            self.forkserver_stopped = True
            self.write_processes()
            self.files.remove_control()
            signal.signal(signal.SIGINT, previous)
        if report:
            self.report(summary)
        return code

    def on_sigint(self, signum, frame) -> None:
        self.interrupted = True

    def watch(self) -> None:
        """Show progress until the world finishes, everyone arrived, the world died or the user stops."""
        with RunProgress(self.console, self.cfg.world.name, self.cfg.ticks, self.cfg.agents.count) as progress:
            checked = 0.0
            while not (self.finished or self.interrupted or self.world_lost):
                self.pump(0.1)
                if time.monotonic() - checked >= CHECK_PERIOD:  # messages come many times a tick
                    checked = time.monotonic()
                    self.check_children()
                self.chaos_step()
                reached = self.analysis.reached if self.analysis else 0
                progress.update(self.tick, self.sim_time, time.monotonic() - self.wall_start, reached)
                if self.opts.until_reached and reached == self.cfg.agents.count:
                    break
        if not self.wall_end:
            self.wall_end = time.monotonic()

    def pump_final_stats(self, alive_at_stop: set[tuple[str, int]]) -> None:
        """Children publish their final counters as they stop; wait briefly for all of them
        (those this supervisor started that left cleanly, and agents started elsewhere)."""
        expected = {key for key in self.children if key[0] in ("agent", "world") and self.children[key].exitcode == 0}
        expected |= {key for key in alive_at_stop if key[0] == "agent" and key not in self.children}
        deadline = time.monotonic() + 2.0
        while not expected <= self.final_stats and time.monotonic() < deadline:
            self.pump(0.05)
        self.pump(0.0)

    def stop_recorder(self, summary: RunSummary) -> None:
        """Last of all: the recorder has had every final message; it finishes the log.

        The order carries what only the supervisor knows, so `swarmrt analyze` can
        reproduce the summary from the log alone."""
        proc = self.children.get(("recorder", 0))
        if proc is None:
            return
        if proc.is_alive() and self.bus is not None:
            keep = ("wall_time", "rtf", "startup_s", "interrupted", "error", "rejected_by_type", "warnings")
            given: Mapping[str, object] = summary
            args = {k: given[k] for k in keep if k in given}
            # `swarmrt analyze` adds this to the processes' own `rejected` counters; they
            # count every receiver's drop, the summary every bad message once.
            args["supervisor_rejected"] = summary.get("rejected_messages", 0) - receivers_rejected(self.analysis)
            args["rejected_messages"] = summary.get("rejected_messages", 0)
            self.bus.put(self.bus.keys.ctl, encode(Ctl("record_stop", args, self.secret)))
            asked = 30.0  # it writes out its queue and the summary section
        else:
            asked = 0.0
        end_processes([proc], asked, term_grace=5.0)
        self.write_processes()

    def spawn_viz(self) -> None:
        """The viewer process (swarmrt.run.viewers); it is alive once it has the world info
        and its outputs are open, before any tick."""
        chosen = viewer(self.opts.viz, self.opts.viz_options, self.rrd_path, self.say)
        self.spawn(self.spec(chosen.role, 0, options=chosen.options))
        self.wait_for(lambda: (chosen.role, 0) in self.alive, STARTUP_TIMEOUT, f"the {chosen.role}")

    def say(self, text: str) -> None:
        self.console.print(text, soft_wrap=True)

    # --- the summary ----------------------------------------------------------------

    def summary(self, error: str | None) -> RunSummary:
        wall = max(self.wall_end - self.wall_start, 1e-9) if self.wall_start else 0.0
        summary = compose_summary(
            self.run_id,
            self.cfg,
            self.opts.clock,
            self.analysis.summary() if self.analysis else None,
            wall,
            startup_s=round(getattr(self, "startup_s", 0.0), 3),
            interrupted=self.interrupted,
            log=str(self.log_path) if self.log_path is not None else None,
            rrd=str(self.rrd_path) if self.rrd_path is not None else None,
            run_dir=str(self.run_dir),
            command_line=self.opts.command_line,
        )
        if self.analysis is not None:
            by_type = self.rejects.by_type(self.analysis)
            summary["rejected_messages"] = sum(by_type.values())
            if by_type:
                summary["rejected_by_type"] = by_type
        if self.warnings:
            summary["warnings"] = list(self.warnings)
        if error:
            summary["error"] = error
        self.files.write_summary(summary)
        if self.analysis is not None:
            self.files.write_stats(
                [
                    {"role": role, "id": ident, **counters}
                    for (role, ident), counters in sorted(self.analysis.stats.items())
                ]
            )
        return summary

    def report(self, summary: RunSummary) -> None:
        recorder = self.children.get(("recorder", 0))
        log_finished = recorder is not None and recorder.exitcode == 0
        report_summary(
            summary, self.console, json_output=self.opts.json_output, run_dir=self.run_dir, log_finished=log_finished
        )


def launch(opts: LaunchOptions, report: bool = True) -> int:
    """A whole run; `report` shows progress and prints the summary, else it is silent."""
    return Supervisor(opts, Console(stderr=True, quiet=not report)).run(report)
