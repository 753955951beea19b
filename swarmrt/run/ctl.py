"""Orders to a running run (`swarmrt ctl`): build one, send it, wait for its confirmation.

An order is authenticated by the run's secret, which the supervisor writes with the
router endpoint to `<out>/<run_id>/control.json` (mode 0600) for the run's lifetime; the
supervisor confirms a `set`, `kill` or `revive` with an event naming the order's request
id, or refuses it with a `ctl_refused` event (docs/architecture.md "Messages").
"""

from __future__ import annotations

import json
import queue
import secrets
import time
from dataclasses import dataclass
from pathlib import Path

from swarmrt.config.launch import check_run_id
from swarmrt.config.world import parse_value
from swarmrt.core.channel import live_key, validated_comms
from swarmrt.core.errors import UserError
from swarmrt.core.messages import Ctl, Event, encode
from swarmrt.core.schema import CommsSection

COMMANDS = ("set", "pause", "resume", "stop", "kill", "revive")
CONFIRMED = ("set", "kill", "revive")  # the others are sent and not waited for
CONFIRMATIONS = ("comms_set", "ctl_kill", "ctl_revive")


class CtlError(UserError):
    """An order that cannot be made, sent or carried out; the message says why."""


@dataclass(frozen=True)
class Order:
    command: str
    key: str | None = None  # set: the comms.* key
    value: float | str | None = None  # set: the new value, as the channel takes it
    agent: int | None = None  # kill, revive
    request: str = ""  # matches the run's confirmation to this order

    @property
    def args(self) -> dict:
        """The order's arguments on the wire."""
        if self.command == "set":
            return {"key": self.key, "value": self.value, "request": self.request}
        if self.agent is not None:
            return {"id": self.agent, "request": self.request}
        return {}

    @property
    def what(self) -> str:
        return f"set {self.key}" if self.command == "set" else f"{self.command} {self.agent}"


@dataclass(frozen=True)
class Confirmation:
    """The run's event that carried out an order."""

    kind: str  # comms_set | ctl_kill | ctl_revive
    tick: int
    t: float
    pid: int | None = None  # kill, revive: the agent's process
    applied_by: str = "the radios"  # set: which radios apply it (docs/architecture.md, "Radio")


def make_order(command: str, key: str | None = None, value: str | None = None) -> Order:
    """An order from `swarmrt ctl`'s words, checked before anything is sent."""
    if command not in COMMANDS:
        raise CtlError(f"ctl {command!r}: must be one of {', '.join(COMMANDS)}")
    if command in ("kill", "revive"):
        if key is None or not key.strip().isdigit() or value is not None:
            raise CtlError(f"ctl RUN_ID {command} ID: one agent id (an integer >= 0) is needed")
        return Order(command, agent=int(key), request=secrets.token_hex(4))
    if command == "set":
        if key is None or value is None:
            raise CtlError("ctl RUN_ID set KEY VALUE: a key (e.g. comms.loss) and a value are needed")
        try:
            name = live_key(key)
            checked = validated_comms(CommsSection(), name, parse_value(value))
        except ValueError as exc:
            raise CtlError(str(exc)) from None
        return Order(command, key=key, value=getattr(checked, name), request=secrets.token_hex(4))
    if key is not None or value is not None:
        raise CtlError(f"ctl RUN_ID {command}: takes no key or value")
    return Order(command)


def send_order(run_id: str, order: Order, out: Path = Path("runs"), timeout: float = 3.0) -> Confirmation | None:
    """Send `order` to the run; wait for its confirmation (set, kill, revive) up to
    `timeout` s, or (the others) until it has left. CtlError if it cannot be done."""
    from swarmrt.transport.bus import Bus

    check_run_id(run_id, "RUN_ID")
    control = out / run_id / "control.json"
    try:
        info = json.loads(control.read_text())
    except (OSError, ValueError):
        raise CtlError(f"{control}: not found — is run {run_id} running, and launched with --out {out}?") from None
    try:
        bus = Bus.client(run_id, [info["endpoint"]], info.get("zenoh_config"))
    except Exception as exc:  # zenoh raises its own ZError when the router is gone
        raise CtlError(f"cannot reach run {run_id} at {info['endpoint']}: {exc}") from None
    try:
        events: queue.SimpleQueue = queue.SimpleQueue()
        bus.subscribe(bus.keys.event, lambda k, p: events.put(p))
        bus.put(bus.keys.ctl, encode(Ctl(order.command, order.args, info["secret"])))
        if order.command not in CONFIRMED:
            bus.fetch(bus.keys.goal, timeout=0.2)  # a round trip: the order has left
            return None
        return _confirmation(bus, events, run_id, order, timeout)
    finally:
        bus.close()


def _confirmation(bus, events: queue.SimpleQueue, run_id: str, order: Order, timeout: float) -> Confirmation:
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise CtlError(f"{run_id}: no confirmation of {order.what} within {timeout} s (the run may have ended)")
        try:
            payload = events.get(timeout=left)
        except queue.Empty:
            continue
        event = bus.decode(Event, payload)
        if event is None or event.data.get("request") != order.request:
            continue
        if event.kind == "ctl_refused":
            raise CtlError(f"{run_id}: {order.what} refused: {event.data.get('reason')}")
        if event.kind in CONFIRMATIONS:
            return Confirmation(
                event.kind, event.tick, event.t, event.data.get("pid"), event.data.get("applied_by", "the radios")
            )
