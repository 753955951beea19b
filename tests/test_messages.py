"""Unit tests of swarmrt/messages.py: the msgpack codec, its rejections, and the JSON Schemas."""

import dataclasses
import json
import math
import typing

import msgpack
import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarmrt.core.messages import (
    MAX_PAYLOAD,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    SWARM_PAYLOAD,
    Cmd,
    Ctl,
    Event,
    Goal,
    Nbr,
    Rejected,
    Sense,
    Stats,
    Tick,
    Truth,
    WorldInfo,
    decode,
    encode,
    json_schema,
    message_fields,
    to_dict,
)


def names(cls) -> list[str]:
    return [name for name, _ in message_fields(cls)]


def required(cls) -> list[str]:
    return [name for name, default in message_fields(cls) if default is msgspec.NODEFAULT]


BROADCAST = Nbr(
    id=3,
    seq=100,
    tick=7,
    x=1.0,
    y=2.0,
    vx=-0.5,
    vy=0.5,
    heading=0.75,
    role="leader",
    payload={"note": [1, 2], "k": 1.5},
)
SAMPLES = {
    Tick: Tick(tick=42, t=2.1),
    Sense: Sense(
        tick=7,
        t=0.35,
        id=3,
        x=1.5,
        y=-2.25,
        theta=-3.0,
        vx=0.1,
        vy=0.0,
        ranges=[0.5, math.inf, 0.0, 1.0],
        bearings=[0.0, 1.5707963267948966, math.pi, -1.5707963267948966],
        in_range=[0, 4, 9],
        nbr=[
            Nbr(0, 6, 6, 0.5, 0.5, 0.0, 0.1, 1.0, "follower"),
            Nbr(4, 6, 6, 2.0, -2.0, 0.0, 0.0, -1.0, "leader", {"k": 1}),
        ],
    ),
    Cmd: Cmd(tick=7, id=3, u=[0.25, -1.0], nbr=BROADCAST),
    Nbr: BROADCAST,
    Goal: Goal(
        goal_id=2,
        kind="formation",
        target=[35.0, 8.0],
        waypoints=[[1.0, 2.0], [3.0, 4.0]],
        goal_radius=3.0,
        formation="wedge",
        spacing=1.0,
        slots=[[0.0, 0.0], [-1.0, 1.0], [-1.0, -1.0]],
        assignment={"0": 0, "1": 2},
        leader=0,
    ),
    Truth: Truth(
        tick=9,
        t=0.45,
        ids=[0, 1],
        x=[0.0, 1.0],
        y=[2.0, 3.0],
        theta=[0.1, -0.1],
        vx=[0.0, 0.5],
        vy=[1.0, 0.0],
        contact_agent=[[0, 1]],
        contact_obstacle=[1],
    ),
    WorldInfo: WorldInfo(
        name="corridor",
        bounds=[0.0, 0.0, 40.0, 16.0],
        dt=0.05,
        ticks=1800,
        agents=2,
        agent_radius=0.15,
        model="double_integrator",
        circles=[[19.0, 7.2, 0.5]],
        polygons=[[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]],
        sensor_model="ir_ring",
        sensor_range=1.0,
        comms_range=2.0,
        goal_radius=3.0,
        roles=["leader", "follower"],
        goals={"1": [5.0, 5.0]},
    ),
    Event: Event(tick=3, t=0.15, kind="collision", source="world", level="warning", data={"pair": [0, 1]}),
    Stats: Stats(role="agent", id=4, tick=100, final=True, counters={"sent": 10, "dropped_range": 2}),
    Ctl: Ctl(command="kill", args={"id": 3}, secret="s3cret"),
}


def test_every_message_type_has_a_sample():
    assert set(SAMPLES) == set(MESSAGE_TYPES)


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_round_trip(cls):
    msg = SAMPLES[cls]
    payload = encode(msg)
    assert isinstance(payload, bytes)
    back = decode(cls, payload)
    assert type(back) is cls
    assert back == msg
    plain = to_dict(back)
    assert list(plain) == names(cls)
    assert json.loads(json.dumps(plain)) == plain  # plain data, nested messages as maps too


ROW = [3, 100, 7, 1.0, 2.0, -0.5, 0.5, 0.75, "leader", {"note": [1, 2], "k": 1.5}]  # BROADCAST's fields in order


def test_nested_messages_travel_as_arrays_of_their_fields_without_a_version():
    data = msgpack.unpackb(encode(SAMPLES[Cmd]), raw=False)
    assert data["nbr"] == ROW == [getattr(BROADCAST, name) for name in names(Nbr)]
    assert msgpack.unpackb(encode(SAMPLES[Sense]), raw=False)["nbr"][0] == [
        0,
        6,
        6,
        0.5,
        0.5,
        0.0,
        0.1,
        1.0,
        "follower",
        {},
    ]
    sense = decode(Sense, encode(SAMPLES[Sense]))
    assert [type(m) for m in sense.nbr] == [Nbr, Nbr] and sense.nbr[1].payload == {"k": 1}
    # A row may leave out trailing fields that have defaults, and carry more (a newer sender's).
    assert decode(Cmd, raw(Cmd, nbr=ROW[:-1])).nbr == msgspec.structs.replace(BROADCAST, payload={})
    assert decode(Cmd, raw(Cmd, nbr=[*ROW, "later"])).nbr == BROADCAST
    # Without them (the direct radio, or a log written before the medium) the defaults apply.
    assert decode(Sense, raw(Sense, nbr=None)).nbr == []
    assert decode(Cmd, msgpack.packb({"v": 1, "tick": 1, "id": 0, "u": [0.0, 0.0], "nbr": None})).nbr is None
    assert decode(Cmd, msgpack.packb({"v": 1, "tick": 1, "id": 0, "u": [0.0, 0.0]})).nbr is None


@pytest.mark.parametrize(
    "cls, value",
    [
        (Cmd, ROW[:5]),  # a broadcast without most of its fields
        (Cmd, to_dict(BROADCAST)),  # a map where the row of fields belongs
        (Cmd, [*ROW[:3], "east", *ROW[4:]]),
        (Cmd, [*ROW[:-1], [1]]),
        (Sense, ROW),  # one broadcast where a list of them belongs
        (Sense, [ROW, None]),
        (Sense, [ROW, [3, 1.5, *ROW[2:]]]),
        (Sense, {"0": ROW}),
    ],
    ids=[
        "cmd-missing",
        "cmd-map",
        "cmd-bad-x",
        "cmd-bad-payload",
        "sense-one-row",
        "sense-nil",
        "sense-bad-seq",
        "sense-map",
    ],
)
def test_a_bad_nested_broadcast_rejects_its_message(cls, value):
    """Counted like any other bad field: by the message it rides in, naming the field."""
    with pytest.raises(Rejected, match=f"^{cls.__name__.lower()}: field 'nbr' has a bad value"):
        decode(cls, raw(cls, nbr=value))


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_payload_is_a_msgpack_map_with_the_schema_version(cls):
    data = msgpack.unpackb(encode(SAMPLES[cls]), raw=False)
    assert type(data) is dict
    assert data["v"] == SCHEMA_VERSION == 1
    assert set(data) == {"v", *names(cls)}


def test_optional_and_default_fields():
    goal = dataclasses.replace(SAMPLES[Goal], target=None)
    assert decode(Goal, encode(goal)).target is None
    # Fields with defaults may be left out by the sender.
    event = decode(Event, msgpack.packb({"v": 1, "tick": 1, "t": 0.05, "kind": "late", "source": "world"}))
    assert (event.level, event.data) == ("info", {})
    ctl = decode(Ctl, msgpack.packb({"v": 1, "command": "pause"}))
    assert ctl == Ctl(command="pause")


def test_integers_are_accepted_for_float_fields():
    tick = decode(Tick, msgpack.packb({"v": 1, "tick": 5, "t": 1}))
    assert tick.t == 1


def test_unknown_extra_fields_are_ignored():
    assert decode(Tick, msgpack.packb({"v": 1, "tick": 5, "t": 0.25, "future": [1, 2]})) == Tick(5, 0.25)


# --- rejections ------------------------------------------------------------------------


def raw(cls, **changes):
    """The msgpack map of the sample of cls, with some keys changed (None: removed)."""
    data = msgpack.unpackb(encode(SAMPLES[cls]), raw=False)
    for key, value in changes.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    return msgpack.packb(data, use_bin_type=True)


@pytest.mark.parametrize(
    "payload",
    [b"", b"\xc1", b"\xc1\x00\x01", b"hello world", b"\xff" * 10, "not bytes".encode("utf-16")],
    ids=["empty", "reserved-byte", "reserved-byte-then-more", "text", "ff", "utf16"],
)
def test_not_msgpack_is_rejected(payload):
    with pytest.raises(Rejected):
        decode(Tick, payload)


@pytest.mark.parametrize(
    "value",
    [[1, 2, 3], 5, "tick", None, 1.5, b"\x01\x02", True],
    ids=["array", "int", "str", "nil", "float", "bin", "bool"],
)
def test_not_a_map_is_rejected(value):
    with pytest.raises(Rejected, match="not a map"):
        decode(Tick, msgpack.packb(value, use_bin_type=True))


@pytest.mark.parametrize("version", [0, 2, -1, "1", None, 1.0, True, [1]], ids=repr)
def test_wrong_schema_version_is_rejected(version):
    data = {"tick": 1, "t": 0.0}
    if version is not None:
        data["v"] = version
    with pytest.raises(Rejected, match="schema version"):
        decode(Tick, msgpack.packb(data))


REQUIRED = [(cls, name) for cls in MESSAGE_TYPES for name in required(cls)]


@pytest.mark.parametrize("cls, name", REQUIRED, ids=[f"{c.__name__}.{n}" for c, n in REQUIRED])
def test_missing_required_field_is_rejected(cls, name):
    with pytest.raises(Rejected, match=f"{name!r} missing"):
        decode(cls, raw(cls, **{name: None}))


def test_every_type_has_required_fields():
    assert {cls for cls, _ in REQUIRED} == set(MESSAGE_TYPES)


@pytest.mark.parametrize(
    "cls, name, value",
    [
        (Tick, "tick", "1"),
        (Tick, "tick", 1.5),
        (Tick, "tick", True),  # a bool is not an integer here
        (Tick, "t", "0.0"),
        (Tick, "t", [0.0]),
        (Tick, "t", False),
        (Sense, "ranges", [0.5, "far"]),
        (Sense, "ranges", 0.5),
        (Sense, "in_range", [1, 2.0]),
        (Sense, "in_range", {"0": 1}),
        (Cmd, "u", "fast"),
        (Nbr, "role", 1),
        (Nbr, "payload", [1, 2]),
        (Goal, "target", "here"),
        (Goal, "target", [1.0, "y"]),
        (Goal, "waypoints", [1.0, 2.0]),
        (Goal, "assignment", [0, 1]),
        (Truth, "contact_agent", [0, 1]),
        (WorldInfo, "polygons", [[1.0, 2.0]]),
        (WorldInfo, "name", b"corridor"),
        (Stats, "final", 1),  # an integer is not a bool
        (Stats, "counters", "sent=1"),
        (Ctl, "secret", 5),
        (Event, "level", 0),
    ],
    ids=lambda v: v.__name__ if isinstance(v, type) else repr(v),
)
def test_wrong_field_type_is_rejected(cls, name, value):
    with pytest.raises(Rejected, match=f"{name!r}"):
        decode(cls, raw(cls, **{name: value}))


def test_nil_in_a_required_field_is_rejected():
    with pytest.raises(Rejected):
        decode(Tick, msgpack.packb({"v": 1, "tick": None, "t": 0.0}))


def test_oversized_payload_is_rejected_before_decoding():
    big = dataclasses.replace(SAMPLES[Sense], ranges=[0.5] * 9000, bearings=[0.25] * 9000)
    payload = encode(big)
    assert len(payload) > MAX_PAYLOAD == 64 * 1024
    with pytest.raises(Rejected, match="exceeds"):
        decode(Sense, payload)
    # Padding that is not even msgpack is refused for its size alone.
    with pytest.raises(Rejected, match="exceeds"):
        decode(Tick, b"\x00" * (MAX_PAYLOAD + 1))


def test_payload_just_under_the_limit_is_accepted():
    n = 6000  # 6000 float64 = 54 kB: under 64 KiB with the rest of the message
    msg = dataclasses.replace(SAMPLES[Sense], ranges=[0.5] * n)
    payload = encode(msg)
    assert len(payload) <= MAX_PAYLOAD
    assert decode(Sense, payload) == msg


def test_truth_of_a_large_swarm_decodes_and_its_cap_still_holds():
    n = 20000  # about 1 MB: far over the bus cap, as every truth of 1,400 bodies or more is
    big = dataclasses.replace(
        SAMPLES[Truth], ids=list(range(n)), x=[0.5] * n, y=[0.5] * n, theta=[0.5] * n, vx=[0.5] * n, vy=[0.5] * n
    )
    payload = encode(big)
    assert MAX_PAYLOAD < len(payload) <= SWARM_PAYLOAD
    assert decode(Truth, payload) == big
    with pytest.raises(Rejected, match="exceeds"):
        decode(Truth, b"\x00" * (SWARM_PAYLOAD + 1))


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_every_truncation_is_rejected(cls):
    payload = encode(SAMPLES[cls])
    for cut in range(len(payload)):
        with pytest.raises(Rejected):
            decode(cls, payload[:cut])


def test_trailing_bytes_are_rejected():
    with pytest.raises(Rejected):
        decode(Tick, encode(SAMPLES[Tick]) + b"\x00")


def test_a_message_of_another_type_is_rejected():
    with pytest.raises(Rejected):
        decode(Sense, encode(SAMPLES[Tick]))
    with pytest.raises(Rejected):
        decode(Cmd, encode(SAMPLES[Nbr]))


def test_deeply_nested_payload_is_rejected():
    with pytest.raises(Rejected):
        decode(Goal, b"\x91" * 60000 + b"\x01")


def test_invalid_utf8_string_is_rejected():
    # A map {"v": 1, <str of invalid UTF-8>: 1}
    payload = b"\x82\xa1v\x01\xa2\xff\xfe\x01"
    with pytest.raises(Rejected):
        decode(Tick, payload)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cls=st.sampled_from(MESSAGE_TYPES), payload=st.binary(max_size=512))
def test_random_bytes_only_ever_raise_rejected(cls, payload):
    try:
        msg = decode(cls, payload)
    except Rejected:
        return
    assert type(msg) is cls  # astronomically unlikely, but a valid message is not an error


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=400, deadline=None)
@given(cls=st.sampled_from(MESSAGE_TYPES), data=st.data())
def test_random_maps_with_the_right_version_only_ever_raise_rejected(cls, data):
    fields = names(cls)
    keys = st.sampled_from(fields) | st.text(max_size=6)
    mapping = data.draw(st.dictionaries(keys, msgpack_values, max_size=len(fields) + 2))
    mapping["v"] = SCHEMA_VERSION
    try:
        msg = decode(cls, msgpack.packb(mapping, use_bin_type=True))
    except Rejected:
        return
    assert type(msg) is cls


@settings(max_examples=300, deadline=None)
@given(cls=st.sampled_from(MESSAGE_TYPES), data=st.data())
def test_corrupted_valid_payloads_only_ever_raise_rejected(cls, data):
    payload = bytearray(encode(SAMPLES[cls]))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(payload) - 1))
        payload[i] = data.draw(st.integers(0, 255))
    try:
        msg = decode(cls, bytes(payload))
    except Rejected:
        return
    assert type(msg) is cls


# --- JSON Schemas ----------------------------------------------------------------------


def conforms(value, schema) -> bool:
    """A small JSON Schema checker for the keywords json_schema emits."""
    if "anyOf" in schema:
        return any(conforms(value, s) for s in schema["anyOf"])
    if "const" in schema:
        return value == schema["const"] and type(value) is type(schema["const"])
    kind = schema.get("type")
    if kind == "object":
        if type(value) is not dict:
            return False
        if any(name not in value for name in schema.get("required", ())):
            return False
        return all(conforms(value[k], s) for k, s in schema.get("properties", {}).items() if k in value)
    if kind == "array" and "prefixItems" in schema:  # a nested message: its fields in order
        items = schema["prefixItems"]
        return (
            type(value) is list
            and len(value) >= schema["minItems"]
            and all(conforms(v, s) for v, s in zip(value, items))
        )
    if kind == "array":
        return type(value) is list and all(conforms(v, schema["items"]) for v in value)
    if kind == "number":
        return type(value) in (int, float)
    if kind == "integer":
        return type(value) is int
    if kind == "string":
        return type(value) is str
    if kind == "boolean":
        return type(value) is bool
    if kind == "null":
        return value is None
    raise AssertionError(f"unexpected schema {schema}")


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_json_schema_describes_the_payload(cls):
    schema = json_schema(cls)
    json.dumps(schema)  # a plain JSON document
    assert schema["$schema"].startswith("https://json-schema.org/")
    assert schema["type"] == "object"
    assert cls.__name__ in schema["title"]
    assert set(schema["properties"]) == {"v", *names(cls)}
    assert schema["properties"]["v"] == {"const": SCHEMA_VERSION}
    assert set(schema["required"]) == {"v", *required(cls)}
    for name, prop in schema["properties"].items():
        assert prop, name
    data = msgpack.unpackb(encode(SAMPLES[cls]), raw=False)
    assert conforms(data, schema)


def test_json_schema_field_types():
    tick = json_schema(Tick)["properties"]
    assert tick["tick"] == {"type": "integer"}
    assert tick["t"] == {"type": "number"}
    sense = json_schema(Sense)["properties"]
    assert sense["ranges"] == {"type": "array", "items": {"type": "number"}}
    assert sense["in_range"] == {"type": "array", "items": {"type": "integer"}}
    goal = json_schema(Goal)["properties"]
    assert goal["waypoints"] == {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}
    assert sorted(s["type"] for s in goal["target"]["anyOf"]) == ["array", "null"]
    assert goal["assignment"] == {"type": "object"}
    assert json_schema(Stats)["properties"]["final"] == {"type": "boolean"}
    assert json_schema(Nbr)["properties"]["role"] == {"type": "string"}
    carried = json_schema(Cmd)["properties"]["nbr"]["anyOf"]
    nested = next(s for s in carried if s.get("type") == "array")
    nbr = json_schema(Nbr)
    assert nested["prefixItems"] == [nbr["properties"][name] for name in names(Nbr)]
    assert nested["minItems"] == len(nbr["required"]) - 1  # all but v
    assert {"type": "null"} in carried
    assert json_schema(Sense)["properties"]["nbr"] == {"type": "array", "items": nested}
    assert conforms(ROW, nested) and not conforms(ROW[:5], nested) and not conforms(to_dict(BROADCAST), nested)


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_json_schema_refuses_what_decode_refuses(cls):
    schema = json_schema(cls)
    hints = typing.get_type_hints(cls)
    name = next(n for n, tp in hints.items() if tp in (int, str, float, dict))
    wrong = {int: "x", str: 1, float: "x", dict: [1]}[hints[name]]
    data = {"v": SCHEMA_VERSION, **to_dict(SAMPLES[cls]), name: wrong}
    assert not conforms(data, schema)
    with pytest.raises(Rejected):
        decode(cls, msgpack.packb(data, use_bin_type=True))


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_payloads_validate_against_their_schema(cls):
    jsonschema = pytest.importorskip("jsonschema")
    schema = json_schema(cls)
    jsonschema.validators.validator_for(schema).check_schema(schema)
    jsonschema.validate(msgpack.unpackb(encode(SAMPLES[cls]), raw=False), schema)
    if cls in (Cmd, Sense):  # a broadcast as a map is not what the schema says travels
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(
                {**msgpack.unpackb(encode(SAMPLES[cls]), raw=False), "nbr": [to_dict(BROADCAST)]}, schema
            )
