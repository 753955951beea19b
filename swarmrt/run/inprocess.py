"""The in-process backend: world, radio and every controller in one process, no bus.

It drives the very models the processes drive, in the lockstep order of the clock
(docs/architecture.md, "Tick"), so its ground truth is identical to a distributed lockstep
run. With the radio medium (`comms.transport = "medium"`) it carries broadcasts as the
world process does.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import time
import typing
from pathlib import Path

from agents.interface import Command, Knowledge
from swarmrt.core.analysis import RunAnalysis
from swarmrt.core.medium import Medium
from swarmrt.core.messages import Event, Nbr, Sense, Stats, Truth, encode
from swarmrt.core.missions import Mission
from swarmrt.core.onboard import Onboard, Records, decide_by_law, same_laws
from swarmrt.core.schema import WorldConfig
from swarmrt.core.summary import RunSummary, compose_summary
from swarmrt.core.world_model import WorldModel
from swarmrt.run.agent_pool import AgentPool, hear_in_range
from swarmrt.run.rundir import RunDir
from swarmrt.tools.log_writer import LogWriter


@dataclasses.dataclass
class Spent:
    """Where a run's time went, in seconds: the world model (senses, commands, step), the
    radio medium, and the agents (broadcast, knowledge, controller, command message)."""

    world: float = 0.0
    radio: float = 0.0
    agents: float = 0.0


class InprocessRun:
    """A whole lockstep run. `run()` drives it to the end; `sense()` and `command()` are
    one tick's two halves, for a caller that decides some agents' commands itself (the
    RL environment, swarmrt.env). `on_truth` and `on_event` see everything as it goes."""

    def __init__(self, cfg: WorldConfig, workers: int = 1):
        self.cfg = cfg
        self.world = WorldModel(cfg)
        self.mission = Mission(cfg)  # what the leader process runs
        self.goal = self.mission.goal
        self.medium = Medium(cfg) if cfg.comms.transport == "medium" else None
        # With workers the brains live in an AgentPool and only `run()` drives the ticks
        # (`sense()` and `command()` hand out every agent's knowledge, which stays there).
        self.pool = AgentPool(cfg, self.goal, workers) if workers > 1 else None
        self.counted: dict[int, dict] = {}  # the pool's agents' final counters, once it is done
        records = Records()  # every broadcast made into one neighbour record for all its receivers
        self.brains = [] if self.pool is not None else [Onboard(cfg, i, records) for i in range(cfg.agents.count)]
        for brain in self.brains:
            brain.set_goal(self.goal)
        self.laws = same_laws(self.brains)  # the brains whose commands one control_batch decides
        self.on_truth: typing.Callable[[Truth], None] = lambda t: None
        self.on_event: typing.Callable[[Event], None] = lambda e: None
        self.senses: list[Sense] = []
        self.sensing: list[Onboard] = []  # the brain of each sense
        self.knowledge: list[Knowledge] = []
        self.sent: list[Nbr] = []  # this tick's broadcasts
        self.previous: list[Nbr] = []  # the last tick's
        self.spent = Spent()

    @property
    def finished(self) -> bool:
        return self.world.tick >= self.cfg.ticks

    def run(
        self,
        on_truth: typing.Callable[[Truth], None] = lambda t: None,
        on_event: typing.Callable[[Event], None] = lambda e: None,
        stop: typing.Callable[[], bool] = lambda: False,
    ) -> None:
        self.on_truth, self.on_event = on_truth, on_event
        # Everything there is now (the world, the brains, the caller's) lives through the
        # run: frozen, the collector's full passes, which the records every tick keeps
        # alive bring on, need not walk it (a fifth of the run's CPU at 1,000 agents).
        gc.collect()
        gc.freeze()
        try:
            while not self.finished and not stop():
                if self.pool is None:
                    self.sense()
                    self.command()
                else:
                    self.pooled_tick(self.pool)
        except BaseException:
            if self.pool is not None:
                self.pool.close()
            raise
        finally:
            gc.unfreeze()
        if self.pool is not None:  # its workers hand in their counters and leave
            self.counted = self.pool.counters()
        on_truth(self.world.truth())

    def pooled_tick(self, pool: AgentPool) -> None:
        """One tick with the brains in a pool: the same steps as `sense()` and `command()`,
        the decisions made by the pool's processes together."""
        senses = self.open_tick()
        t0 = time.perf_counter()
        decisions = pool.decide(senses, None if self.medium is not None else self.previous)
        for sense, (cmd, note) in zip(senses, decisions):
            self.report(sense, note)
            self.world.command(cmd)
        self.sent = [cmd.nbr for cmd, _ in decisions if cmd.nbr is not None]
        self.spent.agents += time.perf_counter() - t0
        self.carry_and_step(self.spent)

    def open_tick(self) -> list[Sense]:
        """Truth out, every sense in; with the medium, the broadcasts due ride in them (the
        world judged those of k-1)."""
        world, spent = self.world, self.spent
        self.on_truth(world.truth())
        t0 = time.perf_counter()
        senses = world.senses()
        t1 = time.perf_counter()
        if self.medium is not None:
            self.medium.open_tick(world.tick, world.in_range)
            self.medium.deliver(senses)
        spent.world += t1 - t0
        spent.radio += time.perf_counter() - t1
        return senses

    def report(self, sense: Sense, note: str | None) -> None:
        """An agent's event, and what the leader makes of it (a new goal, for every brain)."""
        if not note:
            return
        event = Event(sense.tick, sense.t, note, f"agent/{sense.id}", "info", {"id": sense.id})
        self.on_event(event)
        goal = self.mission.report(event)
        if goal is not None:
            self.goal = goal
            if self.pool is not None:
                self.pool.announce(goal)
            for b in self.brains:
                b.set_goal(goal)
            self.on_event(self.mission.announcement(sense.tick, sense.t))

    def carry_and_step(self, spent: Spent) -> None:
        """The tick's end: the broadcasts into the medium, the world's step."""
        world = self.world
        t0 = time.perf_counter()
        if self.medium is not None:
            for msg in self.sent:
                self.medium.carry(msg, msg.id, world.tick)
        t1 = time.perf_counter()
        for event in world.step():
            self.on_event(event)
        spent.radio += t1 - t0
        spent.world += time.perf_counter() - t1
        self.previous = self.sent

    def agent_counters(self) -> list[tuple[int, dict]]:
        """Every agent's final counters (what it sent; its radio's with the direct transport)."""
        if self.pool is not None:
            return list(self.counted.items())
        return [(b.id, b.counters()) for b in self.brains]

    def sense(self) -> list[Knowledge]:
        """The first half of a tick: truth out, senses in, the broadcasts heard and sent;
        what every agent knows now (in id order)."""
        if self.pool is not None:
            raise RuntimeError("sense() and command() hand out every agent's knowledge: they need workers = 1")
        brains, spent = self.brains, self.spent
        senses = self.open_tick()
        t0 = time.perf_counter()
        if self.medium is None:
            hear_in_range(brains, senses, self.previous)
        t1 = time.perf_counter()
        # The brain of each sense: every brain, in id order, while every agent lives.
        self.sensing = sensing = brains if len(senses) == len(brains) else [brains[s.id] for s in senses]
        self.sent = [msg for msg in map(Onboard.broadcast, sensing, senses) if msg is not None]
        self.senses = senses
        self.knowledge = list(map(Onboard.know, sensing, senses))
        spent.radio += t1 - t0
        spent.agents += time.perf_counter() - t1
        return self.knowledge

    def command(self, given: typing.Mapping[int, Command] | None = None) -> None:
        """The second half: every agent's command (its program's, unless `given` has one
        for it; the agents of one law decided together), the leader's reading of their
        reports in id order, the world's step."""
        world, spent = self.world, self.spent
        t0 = time.perf_counter()
        commands = decide_by_law(self.laws, self.knowledge, given)
        for brain, sense, knowledge in zip(self.sensing, self.senses, self.knowledge):
            cmd, note = brain.act(knowledge, commands[sense.id])
            self.report(sense, note)
            world.command(cmd)
        spent.agents += time.perf_counter() - t0
        self.carry_and_step(spent)


def launch_inprocess(
    cfg: WorldConfig,
    run_id: str,
    out: Path,
    record: bool,
    until_reached: bool,
    command_line: list[str],
    stop: typing.Callable[[], bool],
    workers: int = 1,
) -> RunSummary:
    """`swarmrt launch --backend inprocess`: one process, no bus; the same run directory,
    summary and (for truth, goal, world/info, events and final counters) the same log.

    Sense, cmd and nbr messages never exist as payloads here, so the log has none.
    """
    run_dir = out / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "world.toml").write_text(cfg.text)
    run = InprocessRun(cfg, workers)
    info = run.world.info()
    analysis = RunAnalysis(info)
    analysis.set_goal(run.goal)
    writer = None
    log_path = run_dir / "run.mcap"
    if record:
        writer = LogWriter(log_path)
        writer.add_metadata(
            "swarmrt",
            {
                "run_id": run_id,
                "backend": "inprocess",
                "seed": str(cfg.world.seed),
                "command_line": json.dumps(command_line),
            },
        )
        writer.add_attachment("world.toml", cfg.text.encode(), "application/toml")

    def log(topic: str, msg) -> None:
        if writer is not None:
            now = time.time_ns()
            writer.add(topic, now, now, encode(msg))

    log("world/info", info)
    log("goal", run.goal)

    def on_truth(truth: Truth) -> None:
        analysis.add_truth(truth)
        log("truth", truth)

    def on_event(event: Event) -> None:
        analysis.add_event(event)
        log("event", event)
        if event.source == "leader":
            analysis.set_goal(run.goal)
            log("goal", run.goal)

    def done() -> bool:
        return stop() or (until_reached and analysis.reached == cfg.agents.count)

    start = time.perf_counter()
    run.run(on_truth, on_event, done)
    wall = time.perf_counter() - start
    final = [Stats("agent", i, run.world.tick, True, counters) for i, counters in run.agent_counters()]
    medium = run.medium.counters() if run.medium is not None else {}
    final.append(Stats("world", 0, run.world.tick, True, {"late_ticks": 0, "rejected": 0, **medium}))
    for stats in final:
        analysis.add_stats(stats)
        log(f"stats/{stats.role}/{stats.id}", stats)
    summary = compose_summary(
        run_id,
        cfg,
        "lockstep",
        analysis.summary(),
        wall,
        backend="inprocess",
        startup_s=0.0,
        interrupted=stop(),
        log=str(log_path) if record else None,
        run_dir=str(run_dir),
        command_line=command_line,
    )
    if writer is not None:
        writer.finish()
    RunDir(run_dir).write_summary(summary)
    return summary
