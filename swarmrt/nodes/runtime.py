"""The node runtime: what every process role shares (docs/architecture.md, "Processes").

A node is one process on the bus. The transport's callbacks post what arrives into one
inbox; the role's handlers take it from there by kind, on the node's own thread:

    with Node.join(spec, "leader") as node:
        node.listen(node.keys.goal, "goal")
        node.on("goal", on_goal)
        node.serve()          # or: for kind, payload in node: ...

The run's `ctl` orders are authenticated here, once for every role (an order without the
run's secret is dropped; the supervisor, which sees every ctl message, counts it), and
`stop` ends the loop unless the role says otherwise. A node that guards the world leaves
by itself when the world has gone and not come back: without a world there is nothing
to command (the fail-safe of docs/architecture.md, "Processes").
"""

from __future__ import annotations

import queue
import time
import typing

from swarmrt.core.channel import live_key
from swarmrt.core.messages import Ctl, Event, Stats, authentic_ctl, encode
from swarmrt.transport.bus import Bus
from swarmrt.transport.process import ProcessSpec

WORLD_SILENCE = 5.0  # s: fail-safe, leave this long after the world vanished (and did not come back)
WORLD_WAIT = 120.0  # s: fail-safe, leave if no world ever appeared in this time (`swarmrt agents` before the run)
IDLE = 0.5  # s the loop waits for a message before it runs its idle checks

Handler = typing.Callable[[typing.Any], None]


class Node:
    """One process's bus session, inbox and handlers; a context manager that closes the bus."""

    def __init__(self, bus: Bus, role: str, ident: int = 0, secret: str | None = None):
        self.bus = bus
        self.keys = bus.keys
        self.role = role
        self.ident = ident
        self.secret = secret
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.running = True
        self.handlers: dict[str, Handler] = {"ctl": self._on_ctl}
        self.orders: dict[str, typing.Callable[[Ctl], None]] = {"stop": lambda ctl: self.stop()}
        self.wake: typing.Callable[[], None] | None = None  # called after every post (a role's own wait)
        self.order_payload = b""  # the raw bytes of the order being handled (the recorder's barrier)
        self._idle: list[typing.Callable[[], None]] = []
        self._world_seen = False
        self._world_gone_at: float | None = None
        self._started_at = time.monotonic()

    @classmethod
    def join(cls, spec: ProcessSpec, role: str) -> Node:
        """The node of a spawned process: a client of the run's router."""
        return cls(Bus.client(spec.run, spec.connect, spec.zenoh_config), role, spec.ident, spec.secret)

    # --- wiring -------------------------------------------------------------------

    def on(self, kind: str, handler: Handler) -> None:
        """Handle inbox items of `kind` with `handler(payload)`."""
        self.handlers[kind] = handler

    def order(self, command: str, handler: typing.Callable[[Ctl], None]) -> None:
        """Handle the authenticated `ctl` order `command` (replaces the default for `stop`)."""
        self.orders[command] = handler

    def post(self, kind: str, payload: typing.Any) -> None:
        """Any thread: queue an item for the node's loop."""
        self.inbox.put((kind, payload))
        if self.wake is not None:
            self.wake()

    def listen(self, key: str, kind: str) -> None:
        """Post every sample on `key` as (`kind`, payload)."""
        self.bus.subscribe_payloads(key, lambda payload: self.post(kind, payload))

    def listen_ctl(self) -> None:
        self.listen(self.keys.ctl, "ctl")

    def every_idle(self, check: typing.Callable[[], None]) -> None:
        """Run `check()` whenever the loop waited `IDLE` seconds for nothing."""
        self._idle.append(check)

    def guard_world(self, on_gone: typing.Callable[[], None] | None = None) -> None:
        """Leave once the world has been gone `WORLD_SILENCE` s, or never came in `WORLD_WAIT` s."""
        self.bus.watch_alive(lambda role, i, alive: self.post("world", alive), self.keys.alive("world", 0))
        self.on("world", self._on_world)

        def check() -> None:
            now = time.monotonic()
            if self._world_gone_at is not None and now - self._world_gone_at > WORLD_SILENCE:
                print(f"world gone for {WORLD_SILENCE:.0f} s: exiting", flush=True)
                if on_gone is not None:
                    on_gone()
                self.stop()
            elif not self._world_seen and now - self._started_at > WORLD_WAIT:
                print(f"no world appeared in {WORLD_WAIT:.0f} s: exiting", flush=True)
                self.stop()

        self.every_idle(check)

    # --- running ------------------------------------------------------------------

    def __iter__(self) -> typing.Iterator[tuple[str, typing.Any]]:
        """Inbox items until the node stops; idle checks run in the gaps."""
        while self.running:
            try:
                yield self.inbox.get(timeout=IDLE)
            except queue.Empty:
                for check in self._idle:
                    check()

    def dispatch(self, kind: str, payload: typing.Any) -> None:
        self.handlers[kind](payload)

    def serve(self) -> None:
        for kind, payload in self:
            self.dispatch(kind, payload)

    def stop(self) -> None:
        self.running = False

    def set_comms(self, args: dict, radio: typing.Any, lock: typing.ContextManager, next_tick: int) -> None:
        """A `ctl set comms.KEY VALUE` order for `radio` (an agent's `Radio` or the world's
        `Medium`: whichever judges broadcasts here), under `lock`, from `next_tick` on.

        A refused order is only logged: the supervisor refuses and reports it once for all."""
        key, value = args.get("key"), args.get("value")
        try:
            with lock:
                radio.set(live_key(key), value)
        except ValueError as exc:
            print(f"ctl set refused: {exc}", flush=True)
            return
        print(f"ctl set {key} = {value!r} from tick {next_tick}", flush=True)

    # --- sending ------------------------------------------------------------------

    def emit(self, event: Event) -> None:
        self.bus.put(self.keys.event, encode(event))

    def publish_stats(self, tick: int, final: bool, counters: dict) -> None:
        self.bus.put(
            self.keys.stats(self.role, self.ident), encode(Stats(self.role, self.ident, tick, final, counters))
        )

    # --- lifetime -----------------------------------------------------------------

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc) -> None:
        self.bus.close()

    # --- built-in handlers --------------------------------------------------------

    def _on_ctl(self, payload: bytes) -> None:
        ctl = authentic_ctl(payload, self.secret)
        if ctl is None:
            return
        handler = self.orders.get(ctl.command)
        if handler is not None:
            self.order_payload = payload
            handler(ctl)

    def _on_world(self, alive: bool) -> None:
        self._world_seen = self._world_seen or alive
        self._world_gone_at = None if alive else time.monotonic()
