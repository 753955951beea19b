"""Typed bus messages, their one msgpack codec, and their JSON Schemas.

Every payload is a msgpack map carrying `v` (the schema version) and the message's
fields. `decode` checks version, size and every field's type, and raises `Rejected` for
anything else, so a process can drop and count a bad payload instead of crashing on it.
A field may hold another message (the radio medium's broadcasts ride in `Cmd` and
`Sense`): it travels as an array of that message's fields in order, without `v`, checked
the same way (an array because a sense carries one per neighbour: no key names to pack,
send and unpack each time).

msgspec packs and checks in C, from the types' hints: an agent and the world handle a
sense and a command per agent per tick, and the pure-Python checks were most of that.
"""

from __future__ import annotations

import dataclasses
import hmac
import math
import operator
import re
import typing
from dataclasses import dataclass, field

import msgspec

SCHEMA_VERSION = 1
MAX_PAYLOAD = 64 * 1024
# Truth and WorldInfo hold one entry per body and come only from the world, for the
# recorder, viewers and logs: their cap grows with swarms (about 50 bytes per body
# holds a million) while everything an agent, the leader or a supervisor sends, and
# every sense, keeps the bus cap.
SWARM_PAYLOAD = 64 * 1024 * 1024


class Rejected(Exception):
    """A payload that is not a valid message of the expected type."""


@dataclass(slots=True)
class Tick:
    """The world's clock: published once per tick."""

    tick: int
    t: float


# A msgspec Struct, not a dataclass like the others: a sense carries one per neighbour,
# as the array of its fields, and a Struct packs to and is checked from that array in C.
class Nbr(msgspec.Struct, array_like=True):
    """An agent's radio broadcast: what its neighbours may learn about it."""

    id: int
    seq: int
    tick: int
    x: float
    y: float
    vx: float
    vy: float
    heading: float
    role: str
    payload: dict = {}


@dataclass(slots=True)
class Sense:
    """What the world tells one agent about itself at a tick: odometry, IR, radio range."""

    tick: int
    t: float
    id: int
    x: float
    y: float
    theta: float
    vx: float
    vy: float
    ranges: list[float]  # from the body surface, inf = no return
    bearings: list[float]  # relative to the heading
    in_range: list[int]  # ids physically in radio range at tick - 1
    nbr: list[Nbr] = field(default_factory=list)  # medium: the broadcasts delivered at this tick, by (id, seq)


@dataclass(slots=True)
class Cmd:
    """An agent's command for a tick: (ax, ay) for double_integrator, (speed, steer) for unicycle,
    (v, omega) for differential_drive."""

    tick: int
    id: int
    u: list[float]
    nbr: Nbr | None = None  # medium: the agent's broadcast of this tick, for the world to carry


@dataclass(slots=True)
class Goal:
    """The mission as the leader broadcasts it; `missions.goal_of` resolves one agent's goal."""

    goal_id: int
    kind: str
    target: list[float] | None
    waypoints: list[list[float]]
    goal_radius: float
    formation: str
    spacing: float
    slots: list[list[float]]  # slot offsets in the formation frame, indexed by assignment
    assignment: dict  # agent id (str) -> slot index
    leader: int


@dataclass(slots=True)
class Truth:
    """Ground truth of every body at one tick (for recorder, viz and analysis only)."""

    tick: int
    t: float
    ids: list[int]
    x: list[float]
    y: list[float]
    theta: list[float]
    vx: list[float]
    vy: list[float]
    contact_agent: list[list[int]]  # [i, j] pairs of bodies touching at this tick
    contact_obstacle: list[int]  # ids touching an obstacle or wall at this tick


@dataclass(slots=True)
class WorldInfo:
    """The static world: what recorder and viz need to draw and analyse a run."""

    name: str
    bounds: list[float]
    dt: float
    ticks: int
    agents: int
    agent_radius: float
    model: str
    circles: list[list[float]]  # cx, cy, r
    polygons: list[list[list[float]]]
    sensor_model: str
    sensor_range: float
    comms_range: float
    goal_radius: float
    roles: list[str]
    goals: dict  # agent id (str) -> [x, y] of per-agent goal overrides


@dataclass(slots=True)
class Event:
    """Something worth a line in the log: collisions, goals, losses, late ticks, rejects."""

    tick: int
    t: float
    kind: str
    source: str
    level: str = "info"
    data: dict = field(default_factory=dict)


@dataclass(slots=True)
class Stats:
    """A process's counters, published periodically and once more when it stops."""

    role: str
    id: int
    tick: int
    final: bool
    counters: dict


@dataclass(slots=True)
class Ctl:
    """A supervisor order: start, stop, pause, resume, kill, revive, set."""

    command: str
    args: dict = field(default_factory=dict)
    secret: str = ""


MESSAGE_TYPES = (Tick, Sense, Cmd, Nbr, Goal, Truth, WorldInfo, Event, Stats, Ctl)


def message_fields(cls) -> list[tuple[str, typing.Any]]:
    """(name, default) of a message type's fields in order: `msgspec.NODEFAULT` for a
    required field, else a `msgspec.field` with its default (or default factory)."""
    if issubclass(cls, msgspec.Struct):
        found = [(f.name, f.default, f.default_factory) for f in msgspec.structs.fields(cls)]
        none: typing.Any = msgspec.NODEFAULT
    else:
        found = [(f.name, f.default, f.default_factory) for f in dataclasses.fields(cls)]
        none = dataclasses.MISSING
    return [
        (name, msgspec.field(default_factory=factory))
        if factory is not none
        else (name, msgspec.NODEFAULT if default is none else msgspec.field(default=default))
        for name, default, factory in found
    ]


def _plain(obj):
    """What msgspec does not pack but msgpack did, as its base type (numpy's float64 is a float)."""
    for base in (float, int, str):
        if isinstance(obj, base):
            return base(obj)
    raise TypeError(f"cannot encode a {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_plain)
_PATH = re.compile(r" - at `\$\.(\w+)(.*)`$")
_INDEX = re.compile(r"\[\d+\]")


class _Codec:
    """Encoder and decoder of one message type.

    A payload decodes in one C pass into a Struct of `v` and the type's fields (its
    hints, a nested message as its own array-like Struct), which the type is built from.
    """

    def __init__(self, cls):
        self.cls = cls
        self.name = cls.__name__.lower()
        hints = typing.get_type_hints(cls)
        spec = message_fields(cls)
        self.fields = tuple(name for name, _ in spec)
        self.required = tuple(name for name, default in spec if default is msgspec.NODEFAULT)
        self.nested = tuple((name, *n) for name in self.fields if (n := _nested(hints[name])) is not None)
        self.values = operator.attrgetter(*self.fields)
        self.max_payload = SWARM_PAYLOAD if cls in (Truth, WorldInfo) else MAX_PAYLOAD
        wire = msgspec.defstruct(
            f"{cls.__name__}Payload",
            [
                ("v", int),
                *(
                    (name, hints[name]) if default is msgspec.NODEFAULT else (name, hints[name], default)
                    for name, default in spec
                ),
            ],
            gc=False,  # lives only until the message is built
        )
        self.decoder = msgspec.msgpack.Decoder(wire)

    def as_map(self, msg) -> dict:
        """The fields of `msg` by name, with nested messages as maps of theirs."""
        data = dict(zip(self.fields, self.values(msg)))
        for name, cls, many in self.nested:
            value = data[name]
            if value is not None:
                inner = _CODECS[cls]
                data[name] = [inner.as_map(m) for m in value] if many else inner.as_map(value)
        return data

    def encode(self, msg) -> bytes:
        data: dict[str, typing.Any] = {"v": SCHEMA_VERSION}
        data.update(zip(self.fields, self.values(msg)))
        return _ENCODER.encode(data)  # a nested message (a Struct) packs as the array of its fields

    def decode(self, payload: bytes):
        if len(payload) > self.max_payload:
            raise Rejected(f"{self.name}: payload of {len(payload)} bytes exceeds {self.max_payload}")
        try:
            wire = self.decoder.decode(payload)
        except msgspec.ValidationError as exc:
            raise Rejected(self.reason(payload, str(exc))) from None
        except Exception as exc:  # msgspec.DecodeError, or a RecursionError for absurd nesting
            raise Rejected(f"{self.name}: not msgpack ({type(exc).__name__})") from None
        if wire.v != SCHEMA_VERSION:
            raise Rejected(f"{self.name}: schema version {wire.v!r}, expected {SCHEMA_VERSION}")
        return self.cls(*self.values(wire))

    def reason(self, payload: bytes, error: str) -> str:
        """Why a payload that is msgpack is not this message: not a map, then the version
        (a newer sender's fields may differ), then the first bad field by name."""
        try:
            data = msgspec.msgpack.decode(payload)
        except Exception as exc:
            return f"{self.name}: not msgpack ({type(exc).__name__})"
        if type(data) is not dict:
            return f"{self.name}: not a map"
        if type(data.get("v")) is not int or data["v"] != SCHEMA_VERSION:  # True == 1.0 == 1 in Python
            return f"{self.name}: schema version {data.get('v')!r}, expected {SCHEMA_VERSION}"
        path = _PATH.search(error)
        if path is None:
            missing = error.removeprefix("Object missing required field `").rstrip("`")
            if missing in self.fields:
                return f"{self.name}: field {missing!r} missing"
            return f"{self.name}: {error}"
        name, inner = path.groups()
        if not inner:
            return f"{self.name}: field {name!r} has a bad value"
        # Inside a nested message or a list: the item's index left out, so that reasons stay few.
        return f"{self.name}: field {name!r} has a bad value ({_INDEX.sub('[]', error)})"


def _nested(tp) -> tuple[type, bool] | None:
    """(message type, is a list) for a field that holds messages: `M`, `M | None` or `list[M]`."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, type(int | None)):
        inner = [a for a in args if a is not type(None)]
        return _nested(inner[0]) if len(inner) == 1 else None
    if origin is list:
        item = _nested(args[0])
        return (item[0], True) if item and not item[1] else None
    return (tp, False) if tp in MESSAGE_TYPES else None


_CODECS = {cls: _Codec(cls) for cls in MESSAGE_TYPES}


def encode(msg) -> bytes:
    """Encode any bus message to its msgpack payload."""
    return _CODECS[type(msg)].encode(msg)


def decode(cls, payload: bytes):
    """Decode a payload as message type `cls`; raise Rejected if it is not one."""
    return _CODECS[cls].decode(payload)


def to_dict(msg) -> dict:
    """A message as a plain dict, nested messages too (for JSON, tables and logs)."""
    return _CODECS[type(msg)].as_map(msg)


def json_schema(cls) -> dict:
    """The JSON Schema of a message type's payload (what the MCAP channels declare)."""
    codec = _CODECS[cls]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"swarmrt.{cls.__name__}",
        "description": (cls.__doc__ or "").strip(),
        "type": "object",
        "properties": {"v": {"const": SCHEMA_VERSION}, **_field_schemas(cls)},
        "required": ["v", *codec.required],
    }


def _field_schemas(cls) -> dict:
    """Each field's schema by name; a nested message is an array of its fields in order."""
    hints = typing.get_type_hints(cls)

    def schema_of(tp) -> dict:
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if origin in (typing.Union, type(int | None)):
            return {"anyOf": [schema_of(a) for a in args]}
        if tp is type(None):
            return {"type": "null"}
        if origin is list:
            return {"type": "array", "items": schema_of(args[0])}
        if tp in _CODECS:
            return {
                "description": f"{(tp.__doc__ or '').strip()} As an array of its fields in order.",
                "type": "array",
                "prefixItems": list(_field_schemas(tp).values()),
                "minItems": len(_CODECS[tp].required),
            }
        return {
            float: {"type": "number"},
            int: {"type": "integer"},
            str: {"type": "string"},
            bool: {"type": "boolean"},
            dict: {"type": "object"},
        }[tp]

    return {name: schema_of(hints[name]) for name in _CODECS[cls].fields}


def authentic_ctl(payload: bytes, secret: str | None) -> Ctl | None:
    """The order in a `ctl` payload if it decodes and carries the run's secret, else None.

    Compared in constant time, so timing does not leak the secret to a stranger guessing it.
    """
    try:
        ctl = decode(Ctl, payload)
    except Rejected:
        return None
    if not secret or not hmac.compare_digest(ctl.secret.encode(), secret.encode()):
        return None
    return ctl


def finite_or_none(value: float) -> float | None:
    """JSON has no inf/nan: used when a figure is written to a summary."""
    return value if math.isfinite(value) else None
