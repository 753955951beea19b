"""The in-process backend on several cores: the agents' brains split among processes.

A brain (`Onboard`) depends on nothing but its own sense, the broadcasts it hears and the
goal, so the decisions of a tick can be made in any order and in any process and still be
the same commands (docs/architecture.md, "Tick"). The world, the radio medium and the
mission stay in the run's process. Each worker process holds the brains of a slice of
the agents; every tick it gets their senses (and, with the direct transport, the last
tick's broadcasts) as the bus's own payloads and answers each with the agent's command,
its broadcast riding in it as in an agent process, and the event it reports. The run's
process decides a slice of its own meanwhile.
"""

from __future__ import annotations

import gc
import multiprocessing
import pickle
import signal
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

from swarmrt.core.messages import Cmd, Goal, Nbr, Sense, decode, encode
from swarmrt.core.onboard import Onboard, Records, decide_by_law, same_laws
from swarmrt.core.schema import WorldConfig
from swarmrt.transport.process import end_processes

Decision = tuple[Cmd, str | None]  # an agent's command (its broadcast in `nbr`) and its event note
WORKER_GRACE = 5.0  # s for a worker to hand in its counters and leave


def hear_in_range(brains, senses: list[Sense], previous: list[Nbr]) -> None:
    """The direct transport in one process: every agent hears the last tick's broadcasts
    of the senders it had in range (`brains[id]`: its brain)."""
    by_sender = {m.id: m for m in previous}
    for sense in senses:
        brain = brains[sense.id]
        for sender in sense.in_range:
            if sender in by_sender:
                brain.hear(by_sender[sender])


class Brains:
    """The brains of some agents, and one tick of theirs: what an agent process does with a
    sense, for each of them."""

    def __init__(self, cfg: WorldConfig, ids: list[int], goal: Goal):
        records = Records()  # one broadcast, one neighbour record for every receiver here
        self.brains = {i: Onboard(cfg, i, records) for i in ids}
        for brain in self.brains.values():
            brain.set_goal(goal)
        self.laws = same_laws(self.brains.values())  # the brains whose commands one control_batch decides

    def decide(self, goals: list[Goal], senses: list[Sense], previous: list[Nbr] | None) -> list[Decision]:
        """Every agent's decision for its sense, after the goals announced since the last
        tick; `previous`: with the direct transport, the last tick's broadcasts, each
        heard by the agents that had its sender in range."""
        brains = self.brains
        for goal in goals:
            for brain in brains.values():
                brain.set_goal(goal)
        if previous is not None:
            hear_in_range(brains, senses, previous)
        nbrs = [brains[s.id].broadcast(s) for s in senses]
        knowledges = [brains[s.id].know(s) for s in senses]
        commands = decide_by_law(self.laws, knowledges)
        out = []
        for knowledge, nbr in zip(knowledges, nbrs):
            cmd, note = brains[knowledge.id].act(knowledge, commands[knowledge.id])
            cmd.nbr = nbr
            out.append((cmd, note))
        return out

    def counters(self) -> dict[int, dict]:
        return {i: brain.counters() for i, brain in self.brains.items()}


def serve(conn: Connection, cfg: WorldConfig, ids: list[int], goal: bytes) -> None:
    """A worker: decide for its agents tick by tick; on an empty request, hand in their
    counters and leave (as when the run's process is gone: the pipe ends). Ctrl-C, which
    reaches the whole process group, is the run's process's to handle."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    brains = Brains(cfg, ids, decode(Goal, goal))
    gc.collect()
    gc.freeze()  # as the run's process does (InprocessRun.run): nothing here dies before the worker
    try:
        while request := conn.recv_bytes():
            goals, senses, previous = pickle.loads(request)
            decisions = brains.decide(
                [decode(Goal, g) for g in goals],
                [decode(Sense, s) for s in senses],
                None if previous is None else [decode(Nbr, m) for m in previous],
            )
            conn.send_bytes(pickle.dumps([(encode(cmd), note) for cmd, note in decisions]))
        conn.send_bytes(pickle.dumps(brains.counters()))
    except EOFError:
        pass


class AgentPool:
    """The brains of every agent, split into `workers` slices: the first decided here, the
    others each in a worker process of its own. Agent i belongs to slice i mod workers, so
    that the slices stay even however the agents are spread."""

    def __init__(self, cfg: WorldConfig, goal: Goal, workers: int):
        n = cfg.agents.count
        self.workers = workers
        self.here = Brains(cfg, list(range(0, n, workers)), goal)
        ctx = multiprocessing.get_context("spawn")  # nothing of this process's threads or state
        self.conns: list[Connection] = []
        self.procs: list[BaseProcess] = []
        payload = encode(goal)
        try:
            for w in range(1, workers):
                ours, theirs = ctx.Pipe()
                proc = ctx.Process(
                    target=serve, args=(theirs, cfg, list(range(w, n, workers)), payload), name=f"brains-{w}"
                )
                proc.start()
                theirs.close()
                self.conns.append(ours)
                self.procs.append(proc)
        except BaseException:
            self.close()
            raise
        self.goals: list[Goal] = []  # announced since the last tick

    def announce(self, goal: Goal) -> None:
        """A new goal, for every brain before its next decision."""
        self.goals.append(goal)

    def decide(self, senses: list[Sense], previous: list[Nbr] | None) -> list[Decision]:
        """Every agent's decision, in the order of `senses`."""
        goals, self.goals = self.goals, []
        parts: list[list[Sense]] = [[] for _ in range(self.workers)]
        for sense in senses:
            parts[sense.id % self.workers].append(sense)
        wire_goals = [encode(g) for g in goals]
        wire_previous = None if previous is None else [encode(m) for m in previous]
        for conn, proc, part in zip(self.conns, self.procs, parts[1:]):
            self.send(conn, proc, pickle.dumps((wire_goals, [encode(s) for s in part], wire_previous)))
        decided = {s.id: d for s, d in zip(parts[0], self.here.decide(goals, parts[0], previous))}
        for conn, proc, part in zip(self.conns, self.procs, parts[1:]):
            answers = pickle.loads(self.receive(conn, proc))
            decided.update((s.id, (decode(Cmd, cmd), note)) for s, (cmd, note) in zip(part, answers))
        return [decided[s.id] for s in senses]

    def counters(self) -> dict[int, dict]:
        """Every agent's counters, by id; the workers hand theirs in and leave."""
        out = self.here.counters()
        for conn, proc in zip(self.conns, self.procs):
            self.send(conn, proc, b"")
            out.update(pickle.loads(self.receive(conn, proc)))
        self.close()
        return dict(sorted(out.items()))

    @staticmethod
    def send(conn: Connection, proc: BaseProcess, data: bytes) -> None:
        try:
            conn.send_bytes(data)
        except OSError:  # the pipe broke: the worker is gone
            raise AgentPool.ended(proc) from None

    @staticmethod
    def receive(conn: Connection, proc: BaseProcess) -> bytes:
        try:
            return conn.recv_bytes()
        except (EOFError, OSError):
            raise AgentPool.ended(proc) from None

    @staticmethod
    def ended(proc: BaseProcess) -> RuntimeError:
        proc.join(WORKER_GRACE)
        return RuntimeError(f"the agents' worker {proc.name} ended (exit code {proc.exitcode})")

    def close(self) -> None:
        for conn in self.conns:
            conn.close()  # a worker still waiting for a tick sees the pipe end and leaves
        end_processes(self.procs, WORKER_GRACE)
        self.conns, self.procs = [], []
