"""The radio's channel model: statistics, timing, bandwidth, capacity, determinism.

Pure tests first (no processes); the ones marked `integration` launch real runs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import CORRIDOR, ROOT, wait_until

from swarmrt.core.channel import (
    GE_BLOCK,
    Radio,
    bandwidth_admits,
    broadcast_period,
    delay_window,
    distance_loss,
    frame_size,
    gilbert_elliott_rates,
    link_uniform,
    validated_comms,
)
from swarmrt.core.messages import Nbr, Stats, decode, encode
from swarmrt.core.schema import CommsSection
from swarmrt.transport.bus import Bus

DT = 0.05


def comms(**kw) -> CommsSection:
    return dataclasses.replace(CommsSection(), **kw)


def nbr(
    sender: int, seq: int, tick: int | None = None, x: float = 0.0, y: float = 0.0, payload: dict | None = None
) -> Nbr:
    return Nbr(sender, seq, seq if tick is None else tick, x, y, 0.0, 0.0, 0.0, "follower", payload or {})


def judged(radio: Radio, senders=range(1, 21), seqs=range(1, 1001)):
    """(sender, seq, cause, due) for every message of a grid of senders × sequence numbers."""
    return [(s, q, *radio.judge(nbr(s, q))) for s in senders for q in seqs]


# --- loss ------------------------------------------------------------------------------


@pytest.mark.parametrize("loss", [0.1, 0.3, 0.5, 0.9])
def test_bernoulli_delivered_ratio_converges(loss):
    radio = Radio(comms(loss=loss), receiver=0, seed=7, dt=DT)
    results = judged(radio)  # 20,000 in-range messages
    delivered = sum(1 for *_, cause, _ in results if cause is None)
    assert len(results) >= 10_000
    assert abs(delivered / len(results) - (1 - loss)) <= 0.02


def test_no_loss_delivers_everything():
    radio = Radio(comms(), receiver=0, seed=7, dt=DT)
    assert all(cause is None for *_, cause, _ in judged(radio, seqs=range(1, 200)))


def loss_runs(flags: list[bool]) -> list[int]:
    runs, current = [], 0
    for lost in flags:
        if lost:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    if current:
        runs.append(current)
    return runs


@pytest.mark.parametrize("loss,burst", [(0.3, 4.0), (0.5, 8.0), (0.2, 2.0)])
def test_gilbert_elliott_burst_length_and_rate(loss, burst):
    radio = Radio(comms(loss=loss, loss_model="gilbert_elliott", burst=burst), receiver=3, seed=11, dt=DT)
    flags = []
    for sender in range(1, 11):  # 10 links × 5,000 messages
        flags_link = [radio.judge(nbr(sender, q))[0] == "loss" for q in range(1, 5001)]
        flags.append(flags_link)
    lost = [f for link in flags for f in link]
    runs = [r for link in flags for r in loss_runs(link)]
    assert abs(sum(lost) / len(lost) - loss) <= 0.03
    assert abs(sum(runs) / len(runs) - burst) <= 0.2 * burst
    # Bernoulli at the same loss has bursts of 1 / (1 - loss): much shorter.
    assert sum(runs) / len(runs) > 1.5 / (1 - loss)


def test_gilbert_elliott_impossible_burst_keeps_the_loss_rate():
    fall, recover = gilbert_elliott_rates(0.9, 2.0)  # bursts of 2 cannot give 90 % loss
    assert fall == 1.0 and recover == pytest.approx(0.1 / 0.9)
    radio = Radio(comms(loss=0.9, loss_model="gilbert_elliott", burst=2.0), receiver=1, seed=5, dt=DT)
    lost = [radio.judge(nbr(2, q))[0] == "loss" for q in range(1, 20001)]
    assert abs(sum(lost) / len(lost) - 0.9) <= 0.02
    runs = loss_runs(lost)
    assert abs(sum(runs) / len(runs) - 9.0) <= 0.2 * 9.0


def test_gilbert_elliott_state_is_independent_of_evaluation_order():
    cfg = comms(loss=0.4, loss_model="gilbert_elliott", burst=5.0)
    seqs = list(range(1, 3 * GE_BLOCK + 50))
    forward = Radio(cfg, 0, 9, DT)
    in_order = {q: forward.lost(4, q) for q in seqs}
    shuffled = seqs[:]
    random.Random(1).shuffle(shuffled)
    other = Radio(cfg, 0, 9, DT)
    assert {q: other.lost(4, q) for q in shuffled} == in_order
    sparse = Radio(cfg, 0, 9, DT)  # a receiver that hears only every 7th message
    assert all(sparse.lost(4, q) == in_order[q] for q in seqs[::7])


def test_distance_loss_grows_toward_the_edge():
    assert distance_loss(0.8, 0.0, 2.0) == 0.0
    assert distance_loss(0.8, 1.0, 2.0) == pytest.approx(0.2)
    assert distance_loss(0.8, 2.0, 2.0) == pytest.approx(0.8)
    radio = Radio(comms(loss=0.8, loss_model="distance", range=2.0), receiver=0, seed=3, dt=DT)
    for d, p in ((0.2, 0.008), (1.0, 0.2), (2.0, 0.8)):
        lost = [radio.lost(s, q, d) for s in range(1, 11) for q in range(1, 2001)]
        assert abs(sum(lost) / len(lost) - p) <= 0.02


def test_hash_decisions_depend_on_every_input():
    base = link_uniform(1, 2, 3, 4, 1)
    assert base == link_uniform(1, 2, 3, 4, 1)
    others = [
        link_uniform(9, 2, 3, 4, 1),
        link_uniform(1, 9, 3, 4, 1),
        link_uniform(1, 2, 9, 4, 1),
        link_uniform(1, 2, 3, 9, 1),
        link_uniform(1, 2, 3, 4, 9),
    ]
    assert all(o != base for o in others)
    # The directed links i->j and j->i decide independently.
    a = [Radio(comms(loss=0.5), 1, 1, DT).lost(2, q) for q in range(1, 500)]
    b = [Radio(comms(loss=0.5), 2, 1, DT).lost(1, q) for q in range(1, 500)]
    assert a != b


# --- latency and jitter -----------------------------------------------------------------


@pytest.mark.parametrize("latency,jitter", [(0.1, 0.05), (0.2, 0.3), (0.5, 0.0), (0.05, 0.1), (1.0, 0.25)])
def test_every_delay_lies_in_latency_plus_jitter(latency, jitter):
    radio = Radio(comms(latency=latency, jitter=jitter), receiver=0, seed=2, dt=DT)
    delays = [
        (due - tick) * DT
        for s in range(1, 11)
        for q in range(1, 1001)
        for cause, due, tick in [(*radio.judge(nbr(s, q, tick=q)), q)]
    ]
    assert len(delays) == 10_000
    assert min(delays) >= latency - 1e-9
    assert max(delays) <= latency + jitter + 1e-9
    lo, hi = delay_window(latency, jitter, DT)
    assert {round(d / DT) for d in delays} == set(range(lo, hi + 1))  # every whole tick of the window occurs
    if hi > lo:  # and about equally often
        counts = [sum(1 for d in delays if round(d / DT) == k) for k in range(lo, hi + 1)]
        assert max(counts) / min(counts) < 1.25


def test_latency_below_a_tick_still_takes_one_tick():
    assert delay_window(0.0, 0.0, DT) == (1, 1)
    assert delay_window(0.02, 0.0, DT) == (1, 1)
    assert delay_window(0.12, 0.02, DT) == (3, 3)  # no whole tick in [0.12, 0.14]: the nearest to 0.13


def test_held_messages_are_delivered_at_their_tick_sorted_by_sender():
    """Through the receiver's tick loop: a message of tick k with delay n arrives at k + n."""
    radio = Radio(comms(latency=0.1, jitter=0.1), receiver=0, seed=4, dt=DT, agents=6, period=1)
    senders = [5, 1, 3, 2, 4]
    expected: dict[int, list[tuple[int, int]]] = {}
    got: dict[int, list[tuple[int, int]]] = {}
    for tick in range(1, 200):
        heard = [nbr(s, tick - 1, tick=tick - 1) for s in senders] if tick >= 2 else []
        for m in heard:
            _, due = radio.judge(m)
            expected.setdefault(due, []).append((m.id, m.seq))
        out = radio.step(tick, 0.0, 0.0, senders, heard)
        got[tick] = [(m.id, m.seq) for m in out]
        assert got[tick] == sorted(got[tick])
    for tick in range(1, 200):
        assert got[tick] == sorted(expected.get(tick, []))
    order = [q for tick in range(1, 200) for s, q in got[tick] if s == 5]  # sender 5's messages as used
    assert order != sorted(order)  # jitter over two broadcast periods: later messages overtake earlier ones


# --- bandwidth ---------------------------------------------------------------------------


@pytest.mark.parametrize("bandwidth", [300.0, 1000.0, 1700.0, 2500.0])
def test_token_bucket_keeps_each_sender_under_its_bandwidth(bandwidth):
    period = broadcast_period(20.0, DT)
    interval = period * DT
    msgs = [nbr(1, q, tick=q, x=q * 0.01, y=1.5) for q in range(1, 12001)]  # 10 min of broadcasts
    frame = frame_size(msgs[0])
    assert {frame_size(m) for m in msgs} == {frame}  # constant cost while seq and tick grow
    assert len(encode(msgs[0])) < len(encode(msgs[-1])) <= frame  # though the encoding grows
    radios = [Radio(comms(bandwidth=bandwidth), r, 5, DT, period=period) for r in (2, 3, 4)]
    verdicts = [[radio.judge(m)[0] != "bandwidth" for m in msgs] for radio in radios]
    assert verdicts[0] == verdicts[1] == verdicts[2]  # every receiver agrees on the sender's bucket
    ok = verdicts[0]
    sent = [len(encode(m)) if a else 0 for m, a in zip(msgs, ok)]
    # From the start, bytes sent never exceed bandwidth × time ...
    total = 0
    for q, b in enumerate(sent, 1):
        total += b
        assert total <= bandwidth * q * interval + 1e-6
    assert total / (len(msgs) * interval) >= 0.9 * min(bandwidth, frame / interval)
    # ... and over every 1 s window by at most the bucket's depth of one frame.
    per_s = round(1.0 / interval)
    for start in range(0, len(msgs) - per_s, 13):
        assert sum(sent[start : start + per_s]) <= bandwidth * 1.0 + frame


def test_unlimited_bandwidth_admits_all_and_big_messages_cost_more():
    assert all(bandwidth_admits(q, 100, math.inf, 0.05) for q in range(1, 100))
    small = sum(bandwidth_admits(q, 50, 1000.0, 0.05) for q in range(1, 1001))
    big = sum(bandwidth_admits(q, 500, 1000.0, 0.05) for q in range(1, 1001))
    assert small == 1000 and big == 100


# --- capacity ----------------------------------------------------------------------------


def test_receiver_capacity_per_tick_is_a_fair_lottery():
    radio = Radio(comms(capacity=3), receiver=0, seed=8, dt=DT, agents=11, period=1)
    senders = list(range(1, 11))
    kept_count = dict.fromkeys(senders, 0)
    for tick in range(1, 1001):
        heard = [nbr(s, tick - 1, tick=tick - 1) for s in senders] if tick >= 2 else []
        out = radio.step(tick, 0.0, 0.0, senders, heard)
        assert len(out) == (3 if tick >= 2 else 0)
        for m in out:
            kept_count[m.id] += 1
    assert radio.counters.dropped["capacity"] == 999 * 7
    assert all(abs(c / 999 - 0.3) < 0.06 for c in kept_count.values())


# --- determinism: arrival order does not matter --------------------------------------------


def test_deliveries_do_not_depend_on_arrival_order():
    cfg = comms(loss=0.3, loss_model="gilbert_elliott", latency=0.1, jitter=0.15, bandwidth=1200.0, capacity=4)
    senders = list(range(1, 13))

    def run(shuffle_seed: int | None):
        radio = Radio(cfg, receiver=0, seed=21, dt=DT, agents=13, period=1)
        rng = random.Random(shuffle_seed)
        log = []
        for tick in range(1, 300):
            heard = [nbr(s, tick - 1, tick=tick - 1, x=0.1 * s) for s in senders] if tick >= 2 else []
            if shuffle_seed is not None:
                rng.shuffle(heard)
            log.append([(m.id, m.seq) for m in radio.step(tick, 0.0, 0.0, senders, heard)])
        return log, dataclasses.asdict(radio.counters)

    reference = run(None)
    assert reference[1]["delivered"] > 0 and all(
        reference[1]["dropped"][c] > 0 for c in ("loss", "bandwidth", "capacity")
    )
    for seed in (1, 2, 3):
        assert run(seed) == reference


def test_range_counts_are_the_senders_and_overheard_is_not_a_drop():
    radio = Radio(comms(), receiver=0, seed=1, dt=DT, agents=10, period=1)
    radio.sent(nbr(0, 1, tick=0))
    radio.step(0, 0.0, 0.0, [], [])
    radio.sent(nbr(0, 2, tick=1))
    # at tick 1: senders 1 and 2 were in range at tick 0; 7 was not, but the transport carried it
    out = radio.step(1, 0.0, 0.0, [1, 2], [nbr(1, 1, tick=0), nbr(2, 1, tick=0), nbr(7, 1, tick=0)])
    assert [m.id for m in out] == [1, 2]
    c = radio.counters
    assert c.dropped["range"] == 10 - 1 - 2  # this agent's broadcast of tick 0 missed 7 agents
    assert c.received == 3 and c.overheard == 1 and c.judged == 2 and c.delivered == 2


def test_live_change_validation():
    c = validated_comms(CommsSection(), "loss", 0.5)
    assert c.loss == 0.5
    assert validated_comms(c, "bandwidth", "inf").bandwidth == math.inf
    assert validated_comms(c, "loss_model", "gilbert_elliott").loss_model == "gilbert_elliott"
    for key, value in (
        ("loss", 1.5),
        ("loss", "lots"),
        ("latency", -1),
        ("loss_model", "bursty"),
        ("range", 3.0),
        ("rate", 5.0),
        ("capacity", 0),
    ):
        with pytest.raises(ValueError):
            validated_comms(c, key, value)
    radio = Radio(CommsSection(), 0, 1, DT)
    radio.set("loss", 1.0)
    assert radio.judge(nbr(1, 1))[0] == "loss" and radio.counters.changes == 1


# --- spatial keys: what a receiver's cell subscriptions carry ------------------------------


def test_cell_subscriptions_carry_a_constant_load_at_fixed_density():
    """Acceptance 3: broadcasts a receiver's cell subscriptions carry stay flat from 25 to
    100 agents when the arena grows with N (0.5 agents per m², 2 m radio range)."""
    from swarmrt.nodes.agent import cell_size, cells_near

    radio_range, density = 2.0, 0.5
    reach = radio_range + 2 * 1.0 * DT + 1e-6  # as the agent computes it (max_speed 1)
    loads = {}
    for n in (25, 49, 100):
        span = math.sqrt(n / density)
        carried = 0
        for draw in range(8):  # average over placements: small arenas are noisy
            rng = random.Random(1000 * draw + n)
            pos = [(rng.uniform(0, span), rng.uniform(0, span)) for _ in range(n)]
            size = cell_size(radio_range, (0.0, 0.0, span, span))
            cell_of = [(math.floor(x / size), math.floor(y / size)) for x, y in pos]
            for x, y in pos:
                cells = cells_near(x, y, reach, size)
                carried += sum(1 for c in cell_of if c in cells) - 1
        loads[n] = carried / (8 * n)
    mean = sum(loads.values()) / len(loads)
    assert all(abs(v / mean - 1) <= 0.2 for v in loads.values()), loads
    # one key for everybody carries n - 1 broadcasts to every receiver: 4x from 25 to 100
    assert loads[100] < 0.15 * (100 - 1)


# --- whole runs (processes over Zenoh) -----------------------------------------------------

LOSSY = ["comms.loss=0.3", "comms.latency=0.1", "comms.jitter=0.05", "comms.bandwidth=800"]
# Every part of the channel model at once; the loss models exclude each other, so one each.
CHANNELS = {
    "bernoulli": LOSSY,
    "bursts": [
        "comms.loss=0.3",
        "comms.loss_model='gilbert_elliott'",
        "comms.burst=3",
        "comms.latency=0.1",
        "comms.jitter=0.1",
        "comms.bandwidth=1500",
        "comms.capacity=4",
    ],
    "distance-car": [
        "comms.loss=0.6",
        "comms.loss_model='distance'",
        "comms.latency=0.05",
        "comms.jitter=0.1",
        "comms.bandwidth=1500",
        "comms.capacity=5",
        "agents.model='unicycle'",
    ],
}


def launch(out: Path, run_id: str, *extra: str, agents: int = 20, duration: float = 6.0) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "swarmrt",
        "launch",
        str(CORRIDOR),
        "--agents",
        str(agents),
        "--duration",
        str(duration),
        "--json",
        "--out",
        str(out),
        "--run-id",
        run_id,
        "--viz",
        "none",
        *extra,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def export_truth(log: str, out: Path) -> bytes:
    proc = subprocess.run(
        [sys.executable, "-m", "swarmrt", "export", log, "--topic", "truth", "--format", "csv", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out.read_bytes()


@pytest.mark.integration
@pytest.mark.parametrize("channel", list(CHANNELS), ids=list(CHANNELS))
def test_lossy_lockstep_runs_are_bitwise_identical_over_the_medium_direct_and_inprocess(tmp_path, channel):
    """Acceptance 1: 20 agents; loss (each model), latency, jitter, bandwidth and capacity;
    the radio medium, the direct transport and the in-process backend decide alike."""
    sets = [a for s in CHANNELS[channel] for a in ("--set", s)]
    runs = {
        "medium": launch(tmp_path, "medium", *sets),
        "direct": launch(tmp_path, "direct", *sets, "--set", "comms.transport=direct"),
        "inprocess": launch(tmp_path, "inprocess", *sets, "--backend", "inprocess"),
    }
    m = runs["medium"]["messages"]
    assert all(m["dropped"][cause] > 0 for cause in ("range", "loss", "bandwidth")) and m["nbr_delivered"] > 0
    if channel == "bernoulli":
        assert 0.05 <= m["mean_delay"] <= 0.15 + 1e-9
    else:
        assert m["dropped"]["capacity"] > 0
    assert runs["direct"]["messages"] == m and runs["inprocess"]["messages"] == m
    assert runs["medium"]["late_ticks"] == runs["direct"]["late_ticks"] == 0
    csv = {name: export_truth(summary["log"], tmp_path / f"{name}.csv") for name, summary in runs.items()}
    assert csv["medium"].count(b"\n") == 20 * (runs["medium"]["ticks"] + 1) + 1
    assert csv["medium"] == csv["direct"] == csv["inprocess"]
    for key in ("reached", "collisions", "min_separation", "per_agent"):
        assert runs["medium"][key] == runs["direct"][key] == runs["inprocess"][key], key


@pytest.mark.integration
@pytest.mark.parametrize("transport", ["medium", "direct"])
def test_ctl_set_changes_the_channel_live(tmp_path, transport):
    run_id = "live"
    cmd = [
        sys.executable,
        "-m",
        "swarmrt",
        "launch",
        str(CORRIDOR),
        "--agents",
        "5",
        "--duration",
        "10",
        "--clock",
        "realtime",
        "--json",
        "--out",
        str(tmp_path),
        "--run-id",
        run_id,
        "--no-record",
        "--viz",
        "none",
        "--set",
        f"comms.transport={transport}",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        control = tmp_path / run_id / "control.json"
        wait_until(control.exists, 60, "the run's control.json")
        assert os.stat(control).st_mode & 0o777 == 0o600
        # A clean channel first: live stats (the world's with the medium, the agents' radios'
        # with the direct transport) count a delivered broadcast.
        delivered: list[int] = []
        bus = Bus.client(run_id, [json.loads(control.read_text())["endpoint"]])
        try:
            bus.subscribe(
                bus.keys.stats_all,
                lambda key, payload: delivered.append(decode(Stats, payload).counters.get("nbr_delivered", 0)),
            )
            wait_until(lambda: any(delivered), 30, "live stats to count a delivered broadcast")
        finally:
            bus.close()

        def ctl(*args):
            return subprocess.run(
                [sys.executable, "-m", "swarmrt", "ctl", run_id, *args, "--out", str(tmp_path)],
                capture_output=True,
                text=True,
                timeout=60,
                cwd=ROOT,
            )

        bad = ctl("set", "comms.range", "5")
        assert bad.returncode == 2 and "fixed for a run" in bad.stderr
        done = ctl("set", "comms.loss", "1.0")
        assert done.returncode == 0, done.stderr
        radios = "the world's medium" if transport == "medium" else "every agent's radio"
        assert f"comms.loss = 1.0, applied by {radios} from the next tick" in done.stdout
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    m = summary["messages"]
    assert m["nbr_delivered"] > 0 and m["dropped"]["loss"] > 0  # delivered before the change, lost after
    assert not control.exists()  # the secret leaves with the run
    applier = "world-0" if transport == "medium" else "agent-0"  # with the medium the world's radios judge
    logs = (tmp_path / run_id / "logs" / f"{applier}.log").read_text()
    assert "ctl set comms.loss = 1.0" in logs
