"""A recorded run into Rerun: `swarmrt viz --from LOG` draws every tick of an MCAP log.

`ColumnSink` buffers rows per entity and sends whole columns with `send_columns`: one
call per few thousand ticks instead of one per row.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from swarmrt.core.messages import Event, Goal, Sense, Stats, Truth, WorldInfo
from swarmrt.tools.mcap_log import LogReader
from swarmrt.tools.rerun_outputs import Outputs, Viewers, has_display, new_recording, screenshot
from swarmrt.tools.rerun_scene import SIM_TIME, TICK, ArchetypeClass, LiveSink, Row, Scene

ColumnKey = tuple[str, ArchetypeClass, tuple[str, ...]]  # entity, archetype, field names


def _is_single(value) -> bool:
    return isinstance(value, (str, bytes, int, float, bool, np.generic)) or (
        isinstance(value, np.ndarray) and value.ndim == 0
    )


def _batch_length(value) -> int:
    """How many instances one row's field holds."""
    return 1 if _is_single(value) else len(value)


@dataclass
class Columns:
    """The buffered rows of one entity and archetype: their times and each field's values."""

    fields: dict[str, list[Any]]
    ticks: list[int] = field(default_factory=list)
    t: list[float] = field(default_factory=list)


class ColumnSink:
    """Temporal rows buffered per entity and sent as columns (`send_columns`)."""

    def __init__(self, rec: rr.RecordingStream, batch_rows: int = 4096):
        self.rec = rec
        self.batch_rows = batch_rows
        self.live = LiveSink(rec)
        self.buffers: dict[ColumnKey, Columns] = {}
        self.rows_sent = 0
        self.calls = 0

    def write(self, rows: Iterable[Row]) -> None:
        for row in rows:
            if row.tick is None:
                self.live.write([row])
                continue
            key = (row.entity, row.archetype, tuple(sorted(row.fields)))
            buf = self.buffers.get(key)
            if buf is None:
                buf = self.buffers[key] = Columns({name: [] for name in key[2]})
            buf.ticks.append(row.tick)
            buf.t.append(row.sim_time())
            for name, value in row.fields.items():
                buf.fields[name].append(value)
            if len(buf.ticks) >= self.batch_rows:
                self._send(key, buf)

    def _send(self, key: ColumnKey, buf: Columns) -> None:
        entity, archetype, names = key
        if not buf.ticks:
            return
        columns: list[rr.ComponentColumn] = []
        for name in names:
            values = buf.fields[name]
            lengths = [_batch_length(v) for v in values]
            data: np.ndarray | list[Any]
            if all(isinstance(v, np.ndarray) and v.ndim for v in values):
                data = np.concatenate(values)
            else:
                data = []
                for v in values:
                    if _is_single(v):
                        data.append(v)
                    else:
                        data.extend(list(v))
            columns.extend(archetype.columns(**{name: data}).partition(lengths))
        self.rec.send_columns(
            entity,
            indexes=[
                rr.TimeColumn(TICK, sequence=np.asarray(buf.ticks, dtype=np.int64)),
                rr.TimeColumn(SIM_TIME, duration=np.asarray(buf.t, dtype=np.float64)),
            ],
            columns=columns,
        )
        self.rows_sent += len(buf.ticks)
        self.calls += 1
        buf.ticks.clear()
        buf.t.clear()
        for lst in buf.fields.values():
            lst.clear()

    def flush(self) -> None:
        for key, buf in self.buffers.items():
            self._send(key, buf)


OFFLINE_TOPICS = ["world/info", "truth", "goal", "event", "stats/**"]


@dataclass
class ConvertResult:
    ticks: int = 0
    last_tick: int = -1
    events: int = 0
    ray_ticks: int = 0
    rejected: int = 0
    rows: int = 0
    send_calls: int = 0
    seconds: float = 0.0
    salvaged: bool = False
    url: str | None = None


def convert(
    reader: LogReader,
    outputs: Outputs,
    *,
    ir: bool = True,
    links: bool = True,
    run_id: str | None = None,
    serve_until_interrupted: bool = False,
    on_done: Callable[[ConvertResult], None] | None = None,
) -> ConvertResult:
    """Draw every tick of an opened MCAP log into the outputs, with column sends (the
    caller opened it, through `open_log`, and closes it)."""
    from swarmrt.tools.log_channels import LogMessage, decode_as

    started = time.monotonic()
    result = ConvertResult()
    log_path = reader.path
    result.salvaged = reader.salvaged
    meta = reader.run_metadata()
    run_id = run_id or meta.get("run_id") or log_path.parent.name or log_path.stem
    topics = OFFLINE_TOPICS + (["sense/*"] if ir else [])
    viewers: Viewers | None = None
    try:
        messages = reader.messages(topics)
        early: list[LogMessage] = []  # messages before the world info
        info: WorldInfo | None = None
        for msg in messages:
            if msg.topic != "world/info":
                early.append(msg)
                continue
            info = decode_as(msg, WorldInfo)
            if info is not None:
                break
            result.rejected += 1
        if info is None:
            raise RuntimeError(f"{log_path}: no world/info message in the log; nothing to draw")
        scene = Scene(info, links=links)
        rec = new_recording(run_id, f"{info.name} {run_id}")
        viewers = Viewers(rec, outputs, scene.blueprint(ir_visible=True))
        sink = ColumnSink(rec)
        sink.write(scene.frame_rows() + scene.static_rows())
        senses: list[Sense] = []
        sense_tick = -1

        def flush_senses() -> None:
            nonlocal senses
            if senses:
                sink.write(scene.ray_rows(senses, sense_tick, sense_tick * scene.dt))
                result.ray_ticks += 1
            senses = []

        def handle(msg: LogMessage) -> None:
            nonlocal sense_tick
            obj = decode_as(msg)
            if obj is None:
                result.rejected += 1
                return
            if isinstance(obj, Truth):
                if obj.tick > sense_tick:
                    flush_senses()
                rows = scene.truth_rows(obj, wall=msg.log_time_ns / 1e9)
                if rows:
                    result.ticks += 1
                    result.last_tick = obj.tick
                sink.write(rows)
            elif isinstance(obj, Sense):
                if obj.tick != sense_tick:
                    flush_senses()
                    sense_tick = obj.tick
                senses.append(obj)
            elif isinstance(obj, Event):
                result.events += 1
                sink.write(scene.event_rows(obj))
            elif isinstance(obj, Goal):
                sink.write(scene.goal_rows(obj))
            elif isinstance(obj, Stats):
                sink.write(scene.stats_rows(obj))

        for m in early:
            handle(m)
        for msg in messages:
            if msg.topic != "world/info":
                handle(msg)
        flush_senses()
        sink.write(scene.flush_rows())
        sink.flush()
        result.rows, result.send_calls = sink.rows_sent, sink.calls
        result.url = viewers.url
        result.seconds = time.monotonic() - started
        if on_done is not None:
            on_done(result)
        viewers.close(serve_until_interrupted=serve_until_interrupted)
        viewers = None
    finally:
        if viewers is not None:  # interrupted or failed: still stop what was started
            viewers.close()
    return result


def show(
    reader: LogReader, outputs: Outputs, *, ir: bool | None, links: bool, png: Path | None, at_tick: int | None
) -> int:
    """`swarmrt viz --from LOG`; without an output, the desktop viewer when a display is
    present, else LOG.rrd (a screenshot is always taken of a file)."""
    say, log = outputs.say, reader.path
    shot: tuple[Path, Path] | None = None  # the file a screenshot is taken of, and the PNG
    if png is not None:
        outputs.rrd = outputs.rrd or log.with_suffix(".rrd")
        shot = (outputs.rrd, png)
    elif not outputs.any():
        if has_display():
            outputs.spawn = True
        else:
            outputs.rrd = log.with_suffix(".rrd")

    def done(result: ConvertResult) -> None:
        say(
            f"{log}: {result.ticks} ticks (last {result.last_tick}), {result.events} events, {result.ray_ticks} ticks of IR rays "
            f"in {result.send_calls} column sends, {result.seconds:.2f} s"
            + (" (salvaged log)" if result.salvaged else "")
        )
        if outputs.rrd:
            say(f"wrote {outputs.rrd} — open it with: rerun {outputs.rrd}")

    try:
        convert(
            reader,
            outputs,
            ir=True if ir is None else ir,
            links=links,
            serve_until_interrupted=outputs.web,
            on_done=done,
        )
    except KeyboardInterrupt:
        return 130
    if shot is not None:
        screenshot(*shot, tick=at_tick)
        say(f"wrote {png}")
    return 0
