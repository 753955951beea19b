"""The `foxglove` process role: one run on the bus, served live to Foxglove.

`FoxgloveBridge` (the role `swarmrt launch --viz foxglove` spawns, and `swarmrt foxglove`)
is a `swarmrt.nodes.live.LiveView` that serves the scene of `swarmrt.tools.foxglove_scene`
(the same one `swarmrt export --format foxglove` writes) through the foxglove-sdk's
WebSocket server (the Foxglove WebSocket protocol, subprotocol `foxglove.sdk.v1`):
Foxglove's "Open connection" -> "Foxglove WebSocket" -> ws://127.0.0.1:8765 shows the run.

The server listens on 127.0.0.1 unless a host is given; it has no authentication, so
anyone who can reach the port can watch the run. Its channels are advertised before the
world info arrives; a client sees what comes after it subscribed (every scene update
holds the whole scene, so it sees the swarm at the next frame). Log time and the server's
clock are sim time.
"""

from __future__ import annotations

import signal
import sys

import foxglove
from foxglove.websocket import Capability, WebSocketServer

from swarmrt.config.launch import DEFAULT_ENDPOINT
from swarmrt.core.errors import UserError
from swarmrt.core.messages import Event, Goal, Stats, Truth, WorldInfo
from swarmrt.nodes.live import LiveView, endpoint_of
from swarmrt.tools.foxglove_scene import FoxgloveChannels, FoxgloveScene, sim_ns
from swarmrt.transport.bus import is_loopback_endpoint
from swarmrt.transport.process import ProcessSpec

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's own default for a WebSocket connection
OPEN_WARNING = (
    "warning: the Foxglove bridge has no authentication: anyone who can reach {where} can watch this run; "
    "bind it to 127.0.0.1 (the default) and tunnel (ssh -L) to watch from elsewhere"
)


def ws_url(host: str, port: int) -> str:
    return f"ws://{host}:{port}"


class FoxgloveBridge(LiveView):
    """One run served to Foxglove as it goes."""

    role = "foxglove"

    def __init__(
        self,
        run: str | None,
        connect: list[str],
        *,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        links: bool = True,
        say=None,
        **view,
    ):
        super().__init__(run, connect, **view)
        self.host = host
        self.port = port
        self.links = links
        self.say = say or (lambda text: print(text, file=sys.stderr, flush=True))
        self.context = foxglove.Context()
        self.channels = FoxgloveChannels(self.context)
        self.server: WebSocketServer | None = None
        self.scene: FoxgloveScene | None = None

    def serve(self) -> int:
        """Listen, then show the run until it ends."""
        try:
            self.server = foxglove.start_server(
                name=f"swarmrt {self.run_id or ''}".strip(),
                host=self.host,
                port=self.port,
                capabilities=[Capability.Time],
                context=self.context,
            )
        except Exception as exc:  # the SDK's own error: a port taken, an address not ours
            raise UserError(f"--host {self.host} --port {self.port}: cannot listen there ({exc})") from None
        self.port = self.server.port
        if not is_loopback_endpoint(f"tcp/{self.host}:{self.port}"):
            self.say(OPEN_WARNING.format(where=f"{self.host}:{self.port}"))
        self.say(f"Foxglove: open {ws_url(self.host, self.port)} (Open connection -> Foxglove WebSocket)")
        return self.run()

    # --- what is shown ------------------------------------------------------------------

    def open(self, info: WorldInfo) -> None:
        self.scene = FoxgloveScene(info, links=self.links)

    def show_goal(self, goal: Goal) -> None:
        if self.scene is not None:
            self.channels.write(self.scene.goal_outs(goal))

    def show_event(self, event: Event) -> None:
        if self.scene is not None:
            self.channels.write(self.scene.event_outs(event))

    def show_stats(self, stats: Stats) -> None:
        if self.scene is not None:
            self.channels.write(self.scene.stats_outs(stats))

    def show_truth(self, truth: Truth, arrived: float) -> bool:
        if self.scene is None:
            return False
        outs = self.scene.truth_outs(truth, wall=arrived)
        self.channels.write(outs)
        if outs and self.server is not None:
            self.server.broadcast_time(sim_ns(truth.t))
        return bool(outs)

    def flush(self) -> None:
        if self.scene is not None:
            self.channels.write(self.scene.flush_outs())

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
            self.channels.close()

    def counters(self) -> dict:
        return {"port": self.port}


# --- the process role ---------------------------------------------------------------------


def run(spec: ProcessSpec) -> int:
    """The `foxglove` role spawned by `swarmrt launch --viz foxglove` (spec.options: host, port, fps, links)."""
    opts = spec.options or {}
    bridge = FoxgloveBridge(
        spec.run,
        spec.connect,
        host=str(opts.get("host", DEFAULT_HOST)),
        port=int(opts.get("port", DEFAULT_PORT)),
        links=bool(opts.get("links", True)),
        secret=spec.secret,
        fps=float(opts.get("fps", 30.0)),
        zenoh_config=spec.zenoh_config,
        declare_alive=True,
    )
    signal.signal(signal.SIGTERM, lambda *_: setattr(bridge, "stopping", True))
    try:
        return bridge.serve()
    except UserError as exc:  # a port taken since the supervisor chose it: one line in its log
        print(f"foxglove: {exc}", file=sys.stderr, flush=True)
        return 2


# --- `swarmrt foxglove` -------------------------------------------------------------------


def main(
    *,
    run_id: str | None,
    connect: list[str] | None,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    links: bool = True,
    fps: float = 30.0,
    wait: float = 60.0,
) -> int:
    """The `swarmrt foxglove` command: a live run served to Foxglove until it ends or Ctrl-C."""

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even when started in the background
    bridge = FoxgloveBridge(
        run_id,
        connect or [endpoint_of(run_id) or DEFAULT_ENDPOINT],
        host=host,
        port=port,
        links=links,
        fps=fps,
        wait=wait,
    )
    if not run_id:
        bridge.run_id = bridge.discover()
        bridge.say(f"serving run {bridge.run_id}")
    try:
        code = bridge.serve()
    except KeyboardInterrupt:
        bridge.close()
        code = 130
    bridge.say(
        f"foxglove: {bridge.frames} frames, last tick {bridge.last_tick}, {bridge.skipped} truths skipped to keep up"
    )
    return code
