"""The bare loop: what the transport alone allows, the limit `swarmrt bench` measures against.

The same router setup as a run (a router session in this process, every other process
its client, forked from the forkserver with the children's lean Zenoh runtime), one
world client and N agent processes, but no model: each tick the world puts one
`PAYLOAD`-byte message on every `sense/{i}` and waits until every agent answered with
one on `cmd/{i}`. An agent answers from the transport's callback, so the loop pays for
Zenoh and the processes' wake-ups, and for nothing else.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import struct
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from swarmrt.transport.bus import Bus, free_endpoint
from swarmrt.transport.process import (
    LEAN_ZENOH_RUNTIME,
    end_processes,
    set_parent_death_signal,
    start_forkserver,
    stop_forkserver,
)

PAYLOAD = 200  # bytes each way: about a sense (and more than a cmd)
STOP = -1  # the tick that tells an agent to leave
DEADLINE = 2.0  # s a tick waits for answers, as the world's lockstep deadline
STARTUP = 120.0  # s for every agent to be up
_TICK = struct.Struct("<q")


def message(tick: int) -> bytes:
    return _TICK.pack(tick) + bytes(PAYLOAD - _TICK.size)


@dataclass
class BareResult:
    ticks_per_s: float
    cpu_ms_per_agent_tick: float  # CPU time of an agent's ticks (every thread of the process)
    world_cpu_ms_per_tick: float


def bare_agent(bus: Bus, ident: int, out: Path) -> None:
    """Answer every sense with a cmd of the same tick, from the callback; leave on STOP,
    writing the CPU time its ticks took to `out`."""
    done = threading.Event()
    reply = bus.publisher(bus.keys.cmd(ident))
    first: list[float] = []

    def on_sense(key: str, payload: bytes) -> None:
        if _TICK.unpack_from(payload)[0] == STOP:
            done.set()
            return
        if not first:
            first.append(time.process_time())
        reply.put(payload)

    bus.subscribe(bus.keys.sense(ident), on_sense)
    bus.declare_alive("agent", ident)
    done.wait()
    out.write_text(json.dumps({"tick_cpu_s": time.process_time() - first[0] if first else 0.0}))


def bare_world(bus: Bus, agents: int, ticks: int, out: Path) -> None:
    """Wait for every agent, run `ticks` lockstep ticks, write what it measured to `out`."""
    lock = threading.Condition()
    alive: set[int] = set()
    state = {"tick": -1, "answered": 0}

    def on_alive(role: str, ident: int, up: bool) -> None:
        with lock:
            (alive.add if up else alive.discard)(ident)
            lock.notify()

    def on_cmd(key: str, payload: bytes) -> None:
        with lock:
            if _TICK.unpack_from(payload)[0] == state["tick"]:
                state["answered"] += 1
                if state["answered"] >= agents:
                    lock.notify()

    bus.subscribe(bus.keys.cmd_all, on_cmd)
    bus.watch_alive(on_alive, f"{bus.keys.prefix}/alive/agent/*")
    senses = [bus.publisher(bus.keys.sense(i)) for i in range(agents)]
    with lock:
        if not lock.wait_for(lambda: len(alive) >= agents, timeout=STARTUP):
            raise RuntimeError(f"bare loop: {len(alive)} of {agents} agents came up in {STARTUP:.0f} s")
    late = 0
    start, cpu = time.monotonic(), time.process_time()
    for tick in range(ticks):
        with lock:
            state["tick"], state["answered"] = tick, 0
        payload = message(tick)
        for pub in senses:
            pub.put(payload)
        with lock:
            if not lock.wait_for(lambda: state["answered"] >= agents, timeout=DEADLINE):
                late += 1
    wall, cpu = time.monotonic() - start, time.process_time() - cpu
    for pub in senses:
        pub.put(message(STOP))
    out.write_text(json.dumps({"ticks_per_s": ticks / wall, "late_ticks": late, "tick_cpu_s": cpu}))


def bare_main(role: str, ident: int, run: str, endpoint: str, agents: int, ticks: int, out: str) -> None:
    """A child of the bare loop, set up as `child_main` sets up a run's children; it
    writes what it measured to `out/{role}-{ident}.json`."""
    set_parent_death_signal(signal.SIGKILL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.setdefault("ZENOH_RUNTIME", LEAN_ZENOH_RUNTIME)
    code = 0
    bus = Bus.client(run, [endpoint])
    try:
        result = Path(out) / f"{role}-{ident}.json"
        if role == "world":
            bare_world(bus, agents, ticks, result)
        else:
            bare_agent(bus, ident, result)
    except Exception as exc:
        print(f"bare {role} {ident}: {exc}", flush=True)
        code = 1
    finally:
        bus.close()
    os._exit(code)


def bare_loop(agents: int, ticks: int) -> BareResult:
    """The bare loop with `agents` agents, `ticks` lockstep ticks (RuntimeError if it failed)."""
    ctx = multiprocessing.get_context("forkserver")
    start_forkserver(ctx)  # before this process opens its router: the forkserver must never inherit a session
    endpoint = free_endpoint()
    run = f"bare-{agents}-{os.getpid()}"
    router = Bus.router(run, [endpoint])
    children = []
    try:
        with tempfile.TemporaryDirectory(prefix="swarmrt-bare-") as tmp:
            for role, ident in [("world", 0), *(("agent", i) for i in range(agents))]:
                proc = ctx.Process(target=bare_main, args=(role, ident, run, endpoint, agents, ticks, tmp), daemon=True)
                proc.start()
                children.append(proc)
            children[0].join(STARTUP + ticks * DEADLINE)
            for proc in children[1:]:
                proc.join(DEADLINE)
            world = Path(tmp) / "world-0.json"
            if not world.exists():
                raise RuntimeError(f"bare loop with {agents} agents failed (world exit {children[0].exitcode})")
            result = json.loads(world.read_text())
            agent_cpu = [json.loads(p.read_text())["tick_cpu_s"] for p in Path(tmp).glob("agent-*.json")]
        if result["late_ticks"]:
            raise RuntimeError(
                f"bare loop with {agents} agents: {result['late_ticks']} ticks missed the {DEADLINE:.0f} s deadline"
            )
        return BareResult(
            ticks_per_s=result["ticks_per_s"],
            cpu_ms_per_agent_tick=1000 * sum(agent_cpu) / max(len(agent_cpu), 1) / ticks,
            world_cpu_ms_per_tick=1000 * result["tick_cpu_s"] / ticks,
        )
    finally:
        end_processes(children, 2.0)
        router.close()
        stop_forkserver()
