"""The `viz` process role: one run on the bus, drawn live in Rerun.

`LiveViz` (the role `swarmrt launch --viz ...` spawns, and `swarmrt viz --run-id`) is a
`swarmrt.nodes.live.LiveView`: it logs the newest truth at most `fps` times a second of
wall time, skipping to the newest when truths come faster, and always draws the last.
What the frames look like is `swarmrt.tools.rerun_scene`; where they go,
`swarmrt.tools.rerun_outputs`; `swarmrt viz --from LOG` is `swarmrt.tools.rerun_log`.
"""

from __future__ import annotations

import signal
from pathlib import Path

from swarmrt.config.launch import DEFAULT_ENDPOINT
from swarmrt.core.messages import Event, Goal, Sense, Stats, Truth, WorldInfo
from swarmrt.nodes.live import LiveView, endpoint_of
from swarmrt.tools import rerun_log
from swarmrt.tools.mcap_log import LogReader
from swarmrt.tools.rerun_outputs import Outputs, Viewers, has_display, new_recording
from swarmrt.tools.rerun_scene import LiveSink, Scene
from swarmrt.transport.bus import Bus
from swarmrt.transport.process import ProcessSpec


class LiveViz(LiveView):
    """One run drawn in Rerun as it goes; with `ir`, each agent's IR rays too."""

    role = "viz"

    def __init__(
        self,
        run: str | None,
        connect: list[str],
        outputs: Outputs,
        *,
        ir: bool = False,
        links: bool = True,
        **view,
    ):
        super().__init__(run, connect, **view)
        self.outputs = outputs
        self.ir = ir
        self.links = links
        self.sense_slot: dict[int, bytes] = {}
        self.scene: Scene | None = None
        self.sink: LiveSink
        self.viewers: Viewers | None = None

    def on_sense(self, key: str, payload: bytes) -> None:
        try:
            ident = int(key.rsplit("/", 1)[1])
        except ValueError:
            return
        self.sense_slot[ident] = payload

    def run(self) -> int:
        if not self.run_id:
            self.run_id = self.discover()
            self.outputs.say(f"viewing run {self.run_id}")
        code = super().run()
        self.outputs.say(
            f"viz: {self.frames} frames, last tick {self.last_tick}, {self.skipped} truths skipped to keep up, "
            f"max lag {self.max_lag * 1000:.0f} ms" + (f"; {self.outputs.rrd}" if self.outputs.rrd else "")
        )
        return code

    # --- what is shown, and where -------------------------------------------------------

    def subscribe_more(self, bus: Bus) -> None:
        if self.ir:
            bus.subscribe(bus.keys.sense_all, self.on_sense)

    def open(self, info: WorldInfo) -> None:
        scene = self.scene = Scene(info, links=self.links)
        run_id = self.run_id or info.name  # always set by now: `run` discovers it first
        rec = new_recording(run_id, f"{info.name} {run_id}")
        self.viewers = Viewers(rec, self.outputs, scene.blueprint(ir_visible=self.ir))
        self.sink = LiveSink(rec)
        self.sink.write(scene.frame_rows() + scene.static_rows())

    def show_goal(self, goal: Goal) -> None:
        if self.scene is not None:
            self.sink.write(self.scene.goal_rows(goal))

    def show_event(self, event: Event) -> None:
        if self.scene is not None:
            self.sink.write(self.scene.event_rows(event))

    def show_stats(self, stats: Stats) -> None:
        if self.scene is not None:
            self.sink.write(self.scene.stats_rows(stats))

    def show_truth(self, truth: Truth, arrived: float) -> bool:
        if self.scene is None:
            return False
        rows = self.scene.truth_rows(truth, wall=arrived)
        if self.ir and self.sense_slot:
            decode = self.bus.decode
            senses = [s for s in (decode(Sense, p) for p in list(self.sense_slot.values())) if s is not None]
            rows += self.scene.ray_rows(senses, truth.tick, truth.t)
        self.sink.write(rows)
        return bool(rows)

    def flush(self) -> None:
        if self.scene is not None:
            self.sink.write(self.scene.flush_rows())

    def close(self) -> None:
        if self.viewers is not None:
            self.viewers.close()
            self.viewers = None


# --- the process role ---------------------------------------------------------------------


def run(spec: ProcessSpec) -> int:
    """The `viz` role spawned by `swarmrt launch --viz ...` (spec.options: output, rrd, ir, fps)."""
    opts = spec.options or {}
    output = opts.get("output", "rrd")
    outputs = Outputs(
        rrd=Path(opts["rrd"]) if opts.get("rrd") else None,
        spawn=output == "spawn",
        web=output == "web",
        web_port=int(opts.get("web_port", 0)),
        grpc_port=int(opts.get("grpc_port", 0)),
    )
    viz = LiveViz(
        spec.run,
        spec.connect,
        outputs,
        secret=spec.secret,
        ir=bool(opts.get("ir", False)),
        links=bool(opts.get("links", True)),
        fps=float(opts.get("fps", 30.0)),
        zenoh_config=spec.zenoh_config,
        declare_alive=True,
    )
    signal.signal(signal.SIGTERM, lambda *_: setattr(viz, "stopping", True))
    return viz.run()


# --- `swarmrt viz` ------------------------------------------------------------------------


def main(
    *,
    log: LogReader | None,
    run_id: str | None,
    connect: list[str] | None,
    spawn: bool,
    rrd: Path | None,
    web: bool,
    web_port: int = 0,
    grpc_port: int = 0,
    ir: bool | None = None,
    links: bool = True,
    fps: float = 30.0,
    wait: float = 60.0,
    png: Path | None = None,
    at_tick: int | None = None,
) -> int:
    """The `swarmrt viz` command: a log (`log`, opened by the caller) or a live run to the chosen outputs
    (the caller checked the options: `png` comes with a `log`)."""
    say = Outputs().say

    def on_term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even when started in the background
    outputs = Outputs(rrd=rrd, spawn=spawn, web=web, web_port=web_port, grpc_port=grpc_port)
    if log is not None:
        return rerun_log.show(log, outputs, ir=ir, links=links, png=png, at_tick=at_tick)
    if not connect:
        connect = [endpoint_of(run_id) or DEFAULT_ENDPOINT]
    viz = LiveViz(run_id, connect, outputs, ir=bool(ir), links=links, fps=fps, wait=wait)
    if not run_id:
        viz.run_id = viz.discover()
        say(f"viewing run {viz.run_id}")
    if not outputs.any():
        if has_display():
            outputs.spawn = True
        else:
            outputs.rrd = Path(f"{viz.run_id}.rrd")
    try:
        code = viz.run()
    except KeyboardInterrupt:
        code = 130
    if outputs.rrd:
        say(f"wrote {outputs.rrd} — open it with: rerun {outputs.rrd}")
    return code
