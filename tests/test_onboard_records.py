"""Brains of one process share the neighbour record a broadcast becomes (core/onboard.Records)."""

from __future__ import annotations

from conftest import ROOT

from swarmrt.config.world import load_world
from swarmrt.core.messages import Nbr, Sense
from swarmrt.core.onboard import Onboard, Records


def sense_of(agent: int, tick: int, heard: list[Nbr]) -> Sense:
    inf = float("inf")
    return Sense(tick, tick * 0.05, agent, 1.0 + agent, 2.0, 0.0, 0.0, 0.0, [0.3, inf], [0.0, 1.0], [0, 1, 2], heard)


def test_a_shared_record_is_made_once_and_knowledge_is_unchanged():
    cfg = load_world(ROOT / "worlds/corridor.toml", agents=3)
    assert cfg.comms.transport == "medium"
    heard = [Nbr(0, 1, 4, 1.0, 2.0, 0.1, 0.0, 0.0, "worker")]
    records = Records()
    shared = [Onboard(cfg, i, records) for i in (1, 2)]
    alone = [Onboard(cfg, i) for i in (1, 2)]
    known = [b.know(sense_of(b.id, 5, heard)) for b in shared]
    assert known == [b.know(sense_of(b.id, 5, heard)) for b in alone]
    assert known[0].neighbours[0] is known[1].neighbours[0]  # one record for both receivers
    assert records.tick == 5 and list(records.by_key) == [(0, 1)]
    # A later tick's broadcasts let the earlier records go; the neighbour is still known until its timeout.
    later = shared[0].know(sense_of(1, 6, [Nbr(2, 1, 5, 3.0, 2.0, 0.0, 0.0, 0.0, "worker")]))
    assert list(records.by_key) == [(2, 1)] and [nb.id for nb in later.neighbours] == [0, 2]
    gone = shared[0].know(sense_of(1, 6 + shared[0].timeout_ticks, []))
    assert gone.neighbours == () and shared[0].received_at == {}


def test_a_neighbour_is_forgotten_a_timeout_after_its_last_broadcast_arrived():
    cfg = load_world(ROOT / "worlds/corridor.toml", agents=4)
    brain = Onboard(cfg, 1)
    timeout = brain.timeout_ticks
    heard = {5: [Nbr(0, 1, 4, 1.0, 2.0, 0.0, 0.0, 0.0, "worker")], 8: [Nbr(2, 1, 7, 3.0, 2.0, 0.0, 0.0, 0.0, "worker")]}
    ids = {
        tick: [nb.id for nb in brain.know(sense_of(1, tick, heard.get(tick, []))).neighbours] for tick in range(5, 20)
    }
    assert ids[5 + timeout - 1] == [0, 2] and ids[5 + timeout] == [2]
    assert ids[8 + timeout - 1] == [2] and ids[8 + timeout] == []
    # Heard again, a neighbour is kept a timeout from its newest arrival.
    assert [nb.id for nb in brain.know(sense_of(1, 30, heard[5])).neighbours] == [0]
    assert [nb.id for nb in brain.know(sense_of(1, 30 + timeout - 1, [])).neighbours] == [0]
    assert brain.know(sense_of(1, 30 + timeout, [])).neighbours == ()
