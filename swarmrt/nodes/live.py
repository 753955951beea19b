"""A live view of one run on the bus: what the Rerun view and the Foxglove bridge share.

`LiveView` finds a run (the first one heard ticking, unless given), waits for its world
info, then shows the newest truth at most `fps` times a second of wall time: transport
callbacks only file payloads (the newest truth in a slot, everything else in the node's
inbox) and the main thread decodes and shows them. When truths arrive faster than the
view can show them it skips to the newest, so it is never more than one frame behind,
and the last truth of the run is always shown. It leaves on the run's `stop`, when the
world has gone, or (without the run's secret) after the run's `finished` event.

A subclass says what showing is: `open` (the world info is there), `show_goal`,
`show_event`, `show_stats`, `show_truth`, `close`.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from pathlib import Path

from swarmrt.core.messages import Event, Goal, Stats, Truth, WorldInfo
from swarmrt.nodes.runtime import Node
from swarmrt.transport.bus import Bus


def endpoint_of(run_id: str | None, runs: Path = Path("runs")) -> str | None:
    """The router endpoint a local run wrote to runs/<run_id>/control.json, if any."""
    if not run_id:
        return None
    try:
        return json.loads((runs / run_id / "control.json").read_text()).get("endpoint")
    except (OSError, ValueError):
        return None


class LiveView:
    """Subscribes to one run and shows it as it goes (see the module's docstring)."""

    role = "view"

    def __init__(
        self,
        run: str | None,
        connect: list[str],
        *,
        secret: str | None = None,
        fps: float = 30.0,
        zenoh_config: str | None = None,
        wait: float = 60.0,
        declare_alive: bool = False,
    ):
        self.run_id = run
        self.connect = connect
        self.secret = secret
        self.period = 1.0 / fps if fps > 0 else 0.0
        self.zenoh_config = zenoh_config
        self.wait = wait
        self.declare_alive = declare_alive
        self.node: Node  # once connected (in `run`): the inbox, ctl orders, stats
        self.bus: Bus  # once connected
        self.wake = threading.Event()
        self.lock = threading.Lock()
        self.truth_slot: tuple[bytes, float] | None = None
        self.truths_seen = 0
        self.stopping = False
        self.world_seen = False
        self.world_gone = False
        self.finished_tick: int | None = None
        self.frames = 0
        self.skipped = 0
        self.max_lag = 0.0
        self.last_tick = -1

    # --- what a subclass shows ----------------------------------------------------------

    def open(self, info: WorldInfo) -> None:
        """The world info is there: build the scene and open the outputs."""

    def subscribe_more(self, bus: Bus) -> None:
        """Subscribe to anything else the view shows (before the world info is awaited)."""

    def show_goal(self, goal: Goal) -> None: ...

    def show_event(self, event: Event) -> None: ...

    def show_stats(self, stats: Stats) -> None: ...

    def show_truth(self, truth: Truth, arrived: float) -> bool:
        """Show one truth (`arrived`: its monotonic arrival time); True if a frame was shown."""
        return False

    def flush(self) -> None:
        """The stream ended: show what is still pending."""

    def close(self) -> None:
        """Close the outputs (also after a failure)."""

    def counters(self) -> dict:
        """The view's own counters, beside the frames, skips and lag, in its stats."""
        return {}

    # --- transport threads --------------------------------------------------------------

    def on_truth(self, key: str, payload: bytes) -> None:
        with self.lock:
            if self.truth_slot is not None:
                self.skipped += 1
            self.truth_slot = (payload, time.monotonic())
            self.truths_seen += 1
        self.wake.set()

    def client(self, run: str) -> Bus:
        try:
            return Bus.client(run, self.connect, self.zenoh_config)
        except Exception as exc:  # zenoh's own error type; only bus.py imports zenoh
            raise RuntimeError(
                f"cannot reach a router at {', '.join(self.connect)}: {str(exc).splitlines()[0]}"
            ) from None

    def discover(self) -> str:
        """The id of a run that is ticking behind this router (the first one heard)."""
        found: queue.SimpleQueue = queue.SimpleQueue()
        bus = self.client("_")
        try:
            bus.subscribe("swarmrt/*/tick", lambda key, payload: found.put(key.split("/")[1]))
            try:
                return found.get(timeout=self.wait)
            except queue.Empty:
                raise RuntimeError(
                    f"no run is ticking behind {', '.join(self.connect)} (waited {self.wait:.0f} s); give --run-id"
                ) from None
        finally:
            bus.close()

    # --- the main loop ------------------------------------------------------------------

    def run(self) -> int:
        """Show the run until it ends; 0, or 0 at once if told to stop before the world info."""
        if not self.run_id:
            self.run_id = self.discover()
        bus = self.bus = self.client(self.run_id)
        keys = bus.keys
        node = self.node = Node(bus, self.role, 0, self.secret)
        node.wake = self.wake.set
        node.order("stop", lambda ctl: setattr(self, "stopping", True))
        node.on("world_alive", self.on_world_alive)
        try:
            for key, kind in (
                (keys.world_info, "info"),
                (keys.goal, "goal"),
                (keys.event, "event"),
                (keys.stats_all, "stats"),
            ):
                node.listen(key, kind)
            bus.subscribe(keys.truth, self.on_truth)
            node.listen_ctl()
            self.subscribe_more(bus)
            bus.watch_alive(lambda role, i, alive: node.post("world_alive", alive), f"{keys.prefix}/alive/world/*")
            info = self.await_info()
            if info is None:
                return 0
            self.open(info)
            self.handle_messages()
            for payload in bus.fetch(keys.goal, timeout=1.0):
                node.dispatch("goal", payload)
            if self.declare_alive:
                bus.declare_alive(self.role, 0)
            try:
                self.loop()
            except KeyboardInterrupt:
                self.draw()
            self.flush()
            self.publish_stats(final=True)
        finally:
            self.close()
            bus.close()
        return 0

    def await_info(self) -> WorldInfo | None:
        """The world's static description: from its first broadcast, or asked for."""
        deadline = time.monotonic() + self.wait
        next_ask = 0.0
        pending: list[tuple[str, bytes]] = []
        while time.monotonic() < deadline and not self.stopping:
            if time.monotonic() >= next_ask:
                for payload in self.bus.fetch(self.bus.keys.world_info, timeout=0.5):
                    info = self.bus.decode(WorldInfo, payload)
                    if info is not None:
                        self.requeue(pending)
                        return info
                next_ask = time.monotonic() + 0.5
            try:
                kind, payload = self.node.inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if kind == "info":
                info = self.bus.decode(WorldInfo, payload)
                if info is not None:
                    self.requeue(pending)
                    return info
            elif kind == "ctl":
                self.node.dispatch(kind, payload)
            else:
                pending.append((kind, payload))
        if not self.stopping:
            raise RuntimeError(f"no world/info for run {self.run_id} within {self.wait:.0f} s")
        return None

    def requeue(self, items) -> None:
        inbox = self.node.inbox
        rest = []
        while True:
            try:
                rest.append(inbox.get_nowait())
            except queue.Empty:
                break
        for item in [*items, *rest]:
            inbox.put(item)

    def handle_messages(self) -> None:
        """Once the view is open: goals, events and stats are shown as they come."""
        decode = self.bus.decode

        def on_goal(payload: bytes) -> None:
            goal = decode(Goal, payload)
            if goal is not None:
                self.show_goal(goal)

        def on_event(payload: bytes) -> None:
            event = decode(Event, payload)
            if event is not None:
                self.show_event(event)
                if event.kind == "finished":
                    self.finished_tick = event.tick

        def on_stats(payload: bytes) -> None:
            stats = decode(Stats, payload)
            if stats is not None:
                self.show_stats(stats)

        self.node.on("goal", on_goal)
        self.node.on("event", on_event)
        self.node.on("stats", on_stats)
        self.node.on("info", lambda payload: None)  # the view is built from the first one

    def on_world_alive(self, alive: bool) -> None:
        if alive:
            self.world_seen = True
        elif self.world_seen:
            self.world_gone = True

    def draw(self) -> bool:
        """Show the newest truth, if a new one came; True if there was one."""
        with self.lock:
            slot, self.truth_slot = self.truth_slot, None
        if slot is None:
            return False
        payload, arrived = slot
        truth = self.bus.decode(Truth, payload)
        if truth is None:
            return False
        if self.show_truth(truth, arrived):
            self.frames += 1
            self.last_tick = truth.tick
        self.max_lag = max(self.max_lag, time.monotonic() - arrived)
        return True

    def loop(self) -> None:
        last_draw = 0.0
        last_stats = time.monotonic()
        while True:
            self.wake.wait(timeout=0.1)
            self.wake.clear()
            self.handle_queued()
            now = time.monotonic()
            if now - last_draw >= self.period and self.draw():
                last_draw = now
            if now - last_stats > 1.0:
                self.publish_stats(final=False)
                last_stats = now
            ended = self.stopping or self.world_gone or (self.finished_tick is not None and self.secret is None)
            if ended:
                self.finish()
                return

    def handle_queued(self) -> None:
        """Handle every message the transport queued since the last look."""
        while True:
            try:
                kind, payload = self.node.inbox.get_nowait()
            except queue.Empty:
                return
            self.node.dispatch(kind, payload)

    def finish(self) -> None:
        """The last truth of the run is shown before the view closes (bounded wait)."""
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            self.draw()
            self.handle_queued()
            if self.finished_tick is None or self.last_tick >= self.finished_tick:
                break
            self.wake.wait(timeout=0.05)
            self.wake.clear()

    def publish_stats(self, final: bool) -> None:
        counters = {
            "frames": self.frames,
            "skipped": self.skipped,
            "max_lag_ms": round(self.max_lag * 1000, 1),
            "rejected": self.bus.rejected,
            "callback_errors": self.bus.callback_errors,
            **self.counters(),
        }
        self.node.publish_stats(max(self.last_tick, 0), final, counters)
