"""The supervisor's side of `swarmrt ctl`: an order is obeyed only with the run's secret.

`set comms.KEY VALUE` is checked here as every agent checks it, so a refusal is reported
once; `kill` and `revive` act on agents this supervisor started; `pause` and `resume`
hold fault injection with the run.
"""

from __future__ import annotations

import hmac
import multiprocessing.process
import time
import typing

from swarmrt.core.channel import live_key, validated_comms
from swarmrt.core.messages import Ctl
from swarmrt.core.schema import WorldConfig
from swarmrt.run.chaos import KillSchedule
from swarmrt.run.rejects import RejectTally
from swarmrt.run.restart import Restarts

CTL_REJECT_EVENTS = 10  # the first unauthenticated orders each get a `ctl_rejected` event


class Run(typing.Protocol):
    """What orders act on: the supervisor (swarmrt.run.supervisor)."""

    cfg: WorldConfig
    secret: str
    watching: bool  # between `start` and the end of the run
    children: dict[tuple[str, int], multiprocessing.process.BaseProcess]
    handled: set[tuple[str, int]]  # children whose exit was handled
    restarts: Restarts
    rejects: RejectTally
    chaos: KillSchedule | None

    def emit(self, kind: str, level: str = "info", **data) -> None: ...

    def respawn(self, key: tuple[str, int], automatic: bool) -> None: ...

    def write_processes(self) -> None: ...


class Orders:
    def __init__(self, sup: Run):
        self.sup = sup

    def take(self, ctl: Ctl) -> None:
        """The secret first, then set, kill, revive, pause, resume."""
        sup = self.sup
        if not isinstance(ctl.secret, str) or not hmac.compare_digest(ctl.secret.encode(), sup.secret.encode()):
            sup.rejects.add("ctl")
            if sup.rejects.own["ctl"] <= CTL_REJECT_EVENTS:  # a flood of them is counted, not echoed
                sup.emit(
                    "ctl_rejected",
                    "warn",
                    command=ctl.command[:40],
                    reason="wrong or missing secret",
                    count=sup.rejects.own["ctl"],
                )
            return
        if ctl.command == "set":
            self.set_comms(ctl.args)
        elif ctl.command in ("kill", "revive"):
            self.kill_revive(ctl.command, ctl.args)
        elif ctl.command in ("pause", "resume") and sup.chaos is not None:
            (sup.chaos.pause if ctl.command == "pause" else sup.chaos.resume)()

    def set_comms(self, args: dict) -> None:
        data = {k: args.get(k) for k in ("key", "value", "request")}
        try:
            validated_comms(self.sup.cfg.comms, live_key(data["key"]), data["value"])
        except ValueError as exc:  # every agent refuses it too; it is reported once, here
            self.sup.emit("ctl_refused", "warn", command="set", request=data["request"], reason=str(exc))
            return
        medium = self.sup.cfg.comms.transport == "medium"
        self.sup.emit("comms_set", "info", applied_by="the world's medium" if medium else "every agent's radio", **data)

    def kill_revive(self, command: str, args: dict) -> None:
        sup = self.sup
        ident, request = args.get("id"), args.get("request")

        def refuse(reason: str) -> None:
            sup.emit("ctl_refused", "warn", command=command, id=ident, request=request, reason=reason)

        if not isinstance(ident, int) or not 0 <= ident < sup.cfg.agents.count:
            return refuse(f"agent {ident!r}: no such agent (ids 0-{sup.cfg.agents.count - 1})")
        if not sup.watching:
            return refuse("the run is not going (starting or ending)")
        key = ("agent", ident)
        proc = sup.children.get(key)
        if proc is None:
            return refuse(
                f"agent {ident} was not started by this supervisor (`swarmrt agents` on another host?): {command} it there"
            )
        if command == "kill":
            if not proc.is_alive() or key in sup.handled:
                return refuse(f"agent {ident} is not running")
            sup.restarts.hold(key)
            sup.emit("ctl_kill", "warn", id=ident, pid=proc.pid, request=request, kill_ns=time.time_ns())
            proc.kill()
        else:
            if proc.is_alive() and key not in sup.handled:
                return refuse(f"agent {ident} is running (pid {proc.pid})")
            sup.restarts.release(key)
            sup.respawn(key, automatic=False)
            sup.emit("ctl_revive", id=ident, pid=sup.children[key].pid, request=request)
        sup.write_processes()
