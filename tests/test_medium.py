"""The radio medium (core/medium.py): the world judges and carries every broadcast.

The pure tests drive the in-process backend with either transport and compare what the
two decide; the `integration` ones launch real runs (docs/architecture.md, "Radio").
"""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess

import numpy as np
import pytest
from conftest import CORRIDOR, ROOT, SWARMRT
from test_channel import CHANNELS

from swarmrt.config.world import ConfigError, load_world
from swarmrt.core.channel import DROP_CAUSES
from swarmrt.core.medium import Medium
from swarmrt.core.messages import Nbr, Sense, encode
from swarmrt.core.onboard import Onboard
from swarmrt.core.physics import RadioLinks
from swarmrt.run.inprocess import InprocessRun
from swarmrt.tools.mcap_log import LogReader


def run_inprocess(overrides: list[str], agents: int = 20, duration: float = 4.0) -> tuple[list[bytes], dict]:
    """(every truth payload, radio counters summed over agents and world) of one run."""
    cfg = load_world(CORRIDOR, overrides, agents=agents, duration=duration)
    run = InprocessRun(cfg)
    truths: list[bytes] = []
    run.run(on_truth=lambda t: truths.append(encode(t)))
    rows = [b.counters() for b in run.brains] + ([run.medium.counters()] if run.medium is not None else [])
    totals: dict = {}
    for row in rows:
        for k, v in row.items():
            totals[k] = totals.get(k, 0) + v
    return truths, totals


@pytest.mark.parametrize("channel", list(CHANNELS), ids=list(CHANNELS))
def test_medium_decides_what_the_agents_radios_decide(channel):
    direct_truth, direct = run_inprocess([*CHANNELS[channel], "comms.transport='direct'"])
    medium_truth, medium = run_inprocess([*CHANNELS[channel], "comms.transport='medium'"])
    assert direct_truth == medium_truth
    for key in (
        "nbr_sent",
        "nbr_in_range",
        "nbr_delivered",
        "nbr_delay_ticks",
        "nbr_in_flight",
        *(f"dropped_{c}" for c in DROP_CAUSES),
    ):
        assert medium[key] == direct[key], key
    causes = DROP_CAUSES if "capacity" in " ".join(CHANNELS[channel]) else ("range", "loss", "bandwidth")
    assert all(direct[f"dropped_{c}"] > 0 for c in causes), direct  # every cause configured is exercised
    assert (
        medium["nbr_received"] == medium["nbr_in_range"] and medium["nbr_overheard"] == 0
    )  # the air carries nothing out of range
    assert medium["nbr_carried"] == medium["nbr_sent"] and medium["nbr_refused"] == 0


def test_with_the_medium_an_agent_has_no_radio_of_its_own():
    cfg = load_world(CORRIDOR, agents=4)
    assert cfg.comms.transport == "medium"  # the default
    brain = Onboard(cfg, 1)
    assert brain.radio is None
    sense = Sense(
        1, 0.05, 1, 2.0, 3.0, 0.0, 0.0, 0.0, [], [], [0, 2], nbr=[Nbr(0, 1, 0, 1.5, 3.0, 0.0, 0.0, 0.0, "follower")]
    )
    assert brain.broadcast(sense) is not None
    brain.decide(sense)
    assert [nb.id for nb in brain.neighbours.values()] == [0]  # what the sense carried
    assert brain.counters() == {"nbr_sent": 1}


def medium_of(agents: int = 4, **comms) -> Medium:
    cfg = load_world(CORRIDOR, agents=agents)
    return Medium(dataclasses.replace(cfg, comms=dataclasses.replace(cfg.comms, **comms)))


def broadcast(sender: int, seq: int, tick: int) -> Nbr:
    return Nbr(sender, seq, tick, float(sender), 0.0, 0.0, 0.0, 0.0, "follower")


def sense_of(agent: int, tick: int, in_range: list[int]) -> Sense:
    return Sense(tick, tick * 0.05, agent, float(agent), 0.0, 0.0, 0.0, 0.0, [], [], in_range)


def test_the_air_takes_only_a_senders_own_broadcast_once_and_never_ahead():
    medium = medium_of()
    assert medium.carry(broadcast(1, 1, 5), 1, now=5)
    assert not medium.carry(broadcast(1, 1, 5), 1, now=5)  # a repeat
    assert not medium.carry(broadcast(2, 1, 5), 3, now=5)  # another sender's
    assert not medium.carry(broadcast(2, 2, 6), 2, now=5)  # a tick to come
    assert not medium.carry(broadcast(9, 1, 5), 9, now=5)  # no such agent
    assert (medium.carried, medium.refused) == (1, 4)


def test_broadcasts_reach_only_the_receivers_in_range_at_their_tick():
    medium = medium_of()
    reach = np.zeros((4, 4), dtype=bool)
    reach[0, 1] = reach[1, 0] = True  # 0 and 1 were in range at tick 4; 2 and 3 were alone
    for sender in range(4):
        medium.carry(broadcast(sender, 1, 4), sender, now=4)
    senses = [sense_of(i, 5, np.flatnonzero(reach[i]).tolist()) for i in range(4)]
    medium.open_tick(5, links_of(reach))
    medium.deliver(senses)
    assert [[m.id for m in s.nbr] for s in senses] == [[1], [0], [], []]
    assert medium.counters()["dropped_range"] == 2 + 2 + 3 + 3  # each sender missed the others out of range


def links_of(within: np.ndarray) -> RadioLinks:
    """The world's radio links from an (N, N) matrix of who is in range of whom."""
    rows, cols = np.nonzero(within)
    return RadioLinks(np.searchsorted(rows, np.arange(len(within) + 1)), cols)


def test_a_late_broadcast_reaches_the_receivers_in_range_at_its_own_tick():
    """Realtime: a command (and its broadcast) of tick 4 that comes in during tick 5."""
    medium = medium_of()
    at_4, at_5 = np.zeros((4, 4), dtype=bool), np.zeros((4, 4), dtype=bool)
    at_4[0, 2] = at_4[2, 0] = True  # 0 heard 2 at tick 4 ...
    at_5[0, 1] = at_5[1, 0] = True  # ... and 1, not 2, at tick 5
    medium.open_tick(5, links_of(at_4))
    medium.deliver([sense_of(i, 5, np.flatnonzero(at_4[i]).tolist()) for i in range(4)])
    assert medium.carry(broadcast(2, 1, 4), 2, now=5)
    medium.open_tick(6, links_of(at_5))
    senses = [sense_of(i, 6, np.flatnonzero(at_5[i]).tolist()) for i in range(4)]
    medium.deliver(senses)
    assert [[m.id for m in s.nbr] for s in senses] == [[2], [], [], []]
    assert medium.counters()["nbr_late"] == 0 and medium.counters()["nbr_overheard"] == 0


def test_a_live_change_reaches_every_receiver_once():
    medium = medium_of()
    medium.set("loss", 1.0)
    assert medium.radios.comms.loss == 1.0 and medium.counters()["comms_changes"] == 1
    with pytest.raises(ValueError, match="fixed for a run"):
        medium.set("transport", "direct")
    assert medium.counters()["comms_changes"] == 1


def test_transport_is_checked_like_every_world_key(tmp_path):
    path = tmp_path / "bad.toml"
    text = CORRIDOR.read_text().replace("rate = 20.0", 'rate = 20.0\ntransport = "air"')
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_world(path)
    line = next(i for i, row in enumerate(text.splitlines(), 1) if row.startswith("transport"))
    assert re.search(
        rf"bad\.toml:{line}: comms\.transport = 'air': must be one of 'medium', 'direct'", str(info.value)
    ), info.value
    assert load_world(CORRIDOR, ["comms.transport=direct"]).comms.transport == "direct"


# --- whole runs (processes over Zenoh) -----------------------------------------------------


@pytest.mark.integration
def test_in_a_medium_run_agents_hear_only_their_sense_and_the_log_has_every_broadcast(launch_run, tmp_path):
    run = launch_run(str(CORRIDOR), "--agents", "10", "--duration", "3", "--json", "--viz", "none", run_id="air")
    assert run.wait(120) == 0, run.stderr[-3000:]
    summary = run.summary_line()
    for agent_id in range(10):  # per tick a sense in and a cmd out; goal, ctl and liveliness are rare
        declared = re.findall(r"^bus: (.+)$", (run.run_dir / "logs" / f"agent-{agent_id}.log").read_text(), re.M)
        assert sorted(d.split()[0] for d in declared) == [
            "get",
            "liveliness-subscribe",
            "subscribe",
            "subscribe",
            "subscribe",
        ], declared
        assert not any("/nbr/" in d for d in declared)
    m = summary["messages"]
    assert m["nbr_sent"] == 10 * 60 and m["nbr_delivered"] > 0 and m["dropped"]["range"] > 0
    with LogReader(summary["log"]) as log:
        topics = {msg.topic.split("/")[0] for msg in log.messages()}
        assert "nbr" not in topics  # nobody put a broadcast on its own
        carried = [c.nbr for _, c in log.decoded(["cmd/*"]) if c.nbr is not None]
        delivered = sum(len(s.nbr) for _, s in log.decoded(["sense/*"]))
    assert len(carried) == m["nbr_sent"]
    assert delivered == m["nbr_delivered"]
    analyzed = subprocess.run(
        [*SWARMRT, "analyze", summary["log"], "--json"], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert analyzed.returncode == 0, analyzed.stderr
    assert json.loads(analyzed.stdout)["messages"] == m  # the world's final counters are in the log
