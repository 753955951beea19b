"""What the safety filter adds to the in-process tick, on the same states (docs/apf.md, "Cost").

Run A has the filter on and records every agent's command; run B has it off, its law still
decides every tick, but the world is given A's commands, so B visits A's states. Both are
timed in CPU seconds per tick, in interleaved pairs (absolute speeds drift on a shared
machine; the ratio of a pair does not):

    python benchmarks/safety_filter_cost.py [--world worlds/corridor.toml] [--agents 50] [--pairs 8]
"""

from __future__ import annotations

import argparse
import time

import swarmrt
from agents.interface import Command
from swarmrt.run.inprocess import InprocessRun

Commands = dict[int, Command]


def filtered(cfg, record: list[Commands] | None) -> float:
    """CPU ms per tick of a run with the filter, its commands appended to `record`."""
    run = InprocessRun(cfg)
    start = time.process_time()
    while not run.finished:
        run.sense()
        commands = {brain.id: brain.control(k) for brain, k in zip(run.brains, run.knowledge)}
        if record is not None:
            record.append(commands)
        run.command(commands)
    return (time.process_time() - start) / cfg.ticks * 1e3


def unfiltered_on(cfg, recorded: list[Commands]) -> float:
    """CPU ms per tick of a run whose law decides without the filter, moved by `recorded`."""
    run = InprocessRun(cfg)
    start = time.process_time()
    for commands in recorded:
        run.sense()
        for brain, k in zip(run.brains, run.knowledge):
            brain.control(k)
        run.command(commands)
    return (time.process_time() - start) / cfg.ticks * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="worlds/corridor.toml")
    parser.add_argument("--agents", type=int, default=50)
    parser.add_argument("--pairs", type=int, default=8)
    args = parser.parse_args()
    world = swarmrt.load_world(args.world, agents=args.agents)
    on = world.with_overrides({"controller.safety": True}).cfg
    off = world.with_overrides({"controller.safety": False}).cfg
    recorded: list[Commands] = []
    filtered(on, recorded)
    for _ in range(args.pairs):
        with_filter, without = filtered(on, None), unfiltered_on(off, recorded)
        change = (with_filter / without - 1) * 100
        print(f"with the filter {with_filter:.3f} ms/tick, without on the same states {without:.3f}: {change:+.1f} %")


if __name__ == "__main__":
    main()
