"""The only module that touches Zenoh: sessions, keys, publishers, liveliness.

Every process is a client of the router that the supervisor (or `swarmrt router`)
hosts; endpoints are explicit and default to 127.0.0.1, multicast scouting and shared
memory are off, and the lease is short so a hung process is noticed within about two
seconds.
"""

from __future__ import annotations

import json
import socket
import sys
import threading
import traceback
import typing

import zenoh

from swarmrt.core.messages import Rejected, decode

LEASE_MS = 2000
CONNECT_TIMEOUT_MS = 10000
LOCALHOST = "127.0.0.1"
AUDIT = False  # child processes turn this on: their stderr is their log file


def free_endpoint(host: str = LOCALHOST) -> str:
    """A TCP endpoint on a port that is free right now."""
    with socket.socket() as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"


def is_loopback_endpoint(endpoint: str) -> bool:
    host = endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


class Keys:
    """Every key of docs/architecture.md, "Keys", under `swarmrt/{run}/`."""

    def __init__(self, run: str):
        self.run = run
        self.prefix = f"swarmrt/{run}"
        self.all = f"{self.prefix}/**"
        self.tick = f"{self.prefix}/tick"
        self.truth = f"{self.prefix}/truth"
        self.world_info = f"{self.prefix}/world/info"
        self.goal = f"{self.prefix}/goal"
        self.event = f"{self.prefix}/event"
        self.ctl = f"{self.prefix}/ctl"
        self.stats_all = f"{self.prefix}/stats/**"
        self.alive_all = f"{self.prefix}/alive/**"
        self.sense_all = f"{self.prefix}/sense/*"
        self.cmd_all = f"{self.prefix}/cmd/*"
        self.nbr_all = f"{self.prefix}/nbr/**"

    def sense(self, agent_id: int) -> str:
        return f"{self.prefix}/sense/{agent_id}"

    def cmd(self, agent_id: int) -> str:
        return f"{self.prefix}/cmd/{agent_id}"

    def nbr(self, cx: int, cy: int, agent_id: int) -> str:
        return f"{self.prefix}/nbr/{cx}/{cy}/{agent_id}"

    def nbr_cell(self, cx: int, cy: int) -> str:
        return f"{self.prefix}/nbr/{cx}/{cy}/*"

    def stats(self, role: str, ident: int) -> str:
        return f"{self.prefix}/stats/{role}/{ident}"

    def alive(self, role: str, ident: int) -> str:
        return f"{self.prefix}/alive/{role}/{ident}"

    def channel(self, key: str) -> str:
        """A key without the run prefix: the name of its channel in a log."""
        return key[len(self.prefix) + 1 :] if key.startswith(self.prefix + "/") else key

    @staticmethod
    def last_int(key: str) -> int:
        return int(key.rsplit("/", 1)[1])


def _config(
    mode: str, listen: typing.Sequence[str], connect: typing.Sequence[str], zenoh_config: str | None
) -> zenoh.Config:
    config = zenoh.Config.from_file(zenoh_config) if zenoh_config else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("connect/timeout_ms", json.dumps(CONNECT_TIMEOUT_MS))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    config.insert_json5("transport/link/tx/lease", json.dumps(LEASE_MS))
    # No shared memory: with it processes run zenoh's watchdog threads, which wake every
    # 50 ms, and its receive path costs more (off, an agent's CPU per tick at 10 Hz
    # measured 7-9 % less). A query in a shared buffer is also dropped if its receiver
    # stalls past the watchdog's period, leaving its `get` to wait out its timeout.
    config.insert_json5("transport/shared_memory/enabled", "false")
    return config


class NewestReader:
    """The thread behind `Bus.subscribe_newest`; undeclaring closes the ring, which ends it."""

    def __init__(self, sub: zenoh.Subscriber, callback: typing.Callable[[bytes], None]):
        self._sub = sub
        self._thread = threading.Thread(target=self._read, args=(sub.handler, callback), name="newest", daemon=True)
        self._thread.start()

    @staticmethod
    def _read(ring, callback: typing.Callable[[bytes], None]) -> None:
        while True:
            try:
                sample = ring.recv()  # waits without the GIL
            except zenoh.ZError:  # undeclared: the ring is closed
                return
            callback(sample.payload.to_bytes())

    def undeclare(self) -> None:
        """Close the ring and wait for the callback under way, if any, to return."""
        self._sub.undeclare()
        if threading.current_thread() is not self._thread:
            self._thread.join()


class Bus:
    """One process's Zenoh session, bound to one run's keys.

    Every key expression the process declares interest in (subscribe, get, liveliness)
    is written to its log as `bus: <kind> <key>`, so what a process can read is auditable
    from outside — the test that agents never read ground truth relies on it.
    """

    def __init__(self, session: zenoh.Session, run: str):
        self.session = session
        self.keys = Keys(run)
        self.rejected = 0
        self.callback_errors = 0
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._declared: list = []
        self._lock = threading.Lock()
        self._reject_reasons: dict[str, int] = {}

    @classmethod
    def router(cls, run: str, listen: typing.Sequence[str], zenoh_config: str | None = None) -> Bus:
        """Open a router session (the supervisor's, or `swarmrt router`)."""
        return cls(zenoh.open(_config("router", listen, [], zenoh_config)), run)

    @classmethod
    def client(cls, run: str, connect: typing.Sequence[str], zenoh_config: str | None = None) -> Bus:
        """Open a client session behind a router."""
        return cls(zenoh.open(_config("client", [], connect, zenoh_config)), run)

    # --- publishing ---------------------------------------------------------------

    def publisher(self, key: str) -> zenoh.Publisher:
        """A cached publisher: blocking congestion control (nothing dropped silently), express.

        Declared under the lock: an agent puts from its sense reader and its node's thread."""
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None:
                    pub = self.session.declare_publisher(
                        key, congestion_control=zenoh.CongestionControl.BLOCK, express=False
                    )
                    self._publishers[key] = pub
        return pub

    @staticmethod
    def _audit(kind: str, key: str) -> None:
        if AUDIT:
            print(f"bus: {kind} {key}", file=sys.stderr, flush=True)

    def put(self, key: str, payload: bytes) -> None:
        self.publisher(key).put(payload)

    def drop_publisher(self, key: str) -> None:
        pub = self._publishers.pop(key, None)
        if pub is not None:
            pub.undeclare()

    # --- receiving ----------------------------------------------------------------

    def _guard(self, callback):
        """Zenoh prints and swallows callback exceptions: count them and log them ourselves."""

        def guarded(*args):
            try:
                callback(*args)
            except Exception:
                self.callback_errors += 1
                traceback.print_exc(file=sys.stderr)

        return guarded

    def subscribe(self, key: str, callback: typing.Callable[[str, bytes], None], direct: bool = True):
        """Call `callback(key, payload)` for every sample on `key` (a key expression).

        `direct` runs the callback on Zenoh's network thread (`indirect=False`): the
        default of zenoh hands every sample to an extra Python thread per subscriber,
        which measured as most of an agent's CPU time. Direct callbacks must be short
        and never block. A session that routes for others (the supervisor's) must not
        use them: while its callback waits for the GIL, routing for everyone waits.
        """

        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.payload.to_bytes())

        return self._declare_subscriber(key, on_sample, direct)

    def subscribe_payloads(self, key: str, callback: typing.Callable[[bytes], None], direct: bool = True):
        """Like `subscribe`, for a callback that needs no key: `callback(payload)`. The
        hot paths (senses, commands, a node's inbox) then never turn a key into a str."""

        def on_sample(sample: zenoh.Sample) -> None:
            callback(sample.payload.to_bytes())

        return self._declare_subscriber(key, on_sample, direct)

    def subscribe_samples(self, key: str, callback: typing.Callable[[str, bytes, int], None], direct: bool = False):
        """Like `subscribe`, with the sample's timestamp: `callback(key, payload, stamp_ns)`.

        The stamp is the router's HLC time as it forwarded the sample, within a fraction
        of a millisecond of the sender's put. Stamping in every client instead
        (`timestamping/enabled`) measured 8-10 % of the lockstep throughput at 50 agents.

        For firehose subscribers (the recorder) the default indirect callback measured
        cheaper than a direct one (0.57 vs 1.29 CPU-s for 80k samples at 10k/s).
        """

        def on_sample(sample: zenoh.Sample) -> None:
            ts = sample.timestamp
            stamp = ts.get_time_as_ntp64().as_nanos() if ts is not None else 0
            callback(str(sample.key_expr), sample.payload.to_bytes(), stamp)

        return self._declare_subscriber(key, on_sample, direct)

    def subscribe_newest(self, key: str, callback: typing.Callable[[bytes], None]) -> NewestReader:
        """Call `callback(payload)` on a thread of its own with the newest sample on `key`:
        the samples that arrive while it runs are kept in zenoh's ring of one
        (`RingChannel(1)`), so after it returns it gets only the last of them.

        No Python runs on Zenoh's thread: it only stores the sample and wakes the reader.
        """
        self._audit("subscribe", key)
        reader = NewestReader(
            self.session.declare_subscriber(key, zenoh.handlers.RingChannel(1)), self._guard(callback)
        )
        self._declared.append(reader)
        return reader

    def _declare_subscriber(self, key: str, on_sample: typing.Callable[[zenoh.Sample], None], direct: bool):
        self._audit("subscribe", key)
        sub = self.session.declare_subscriber(key, zenoh.handlers.Callback(self._guard(on_sample), indirect=not direct))
        self._declared.append(sub)
        return sub

    def decode(self, cls, payload: bytes):
        """Decode a payload or count it as rejected and return None."""
        try:
            return decode(cls, payload)
        except Rejected as exc:
            with self._lock:
                self.rejected += 1
                reason = str(exc)
                seen = self._reject_reasons.get(reason, 0)
                self._reject_reasons[reason] = seen + 1
            if seen == 0:
                print(f"rejected a payload: {reason}", file=sys.stderr, flush=True)
            return None

    def rejected_by_type(self) -> dict[str, int]:
        """Rejected payloads so far, by message kind (the part of the reason before `:`)."""
        with self._lock:
            reasons = list(self._reject_reasons.items())
        by_type: dict[str, int] = {}
        for reason, n in reasons:
            kind = reason.split(":", 1)[0]
            by_type[kind] = by_type.get(kind, 0) + n
        return by_type

    def undeclare(self, handle) -> None:
        if handle in self._declared:
            self._declared.remove(handle)
        handle.undeclare()

    # --- queries ------------------------------------------------------------------

    def serve(self, key: str, answer: typing.Callable[[], bytes | None]):
        """Answer `get` on `key` with the current payload (for late joiners)."""

        def on_query(query: zenoh.Query) -> None:
            payload = answer()
            if payload is not None:
                query.reply(key, payload)

        self._audit("queryable", key)
        q = self.session.declare_queryable(key, self._guard(on_query))
        self._declared.append(q)
        return q

    def fetch(self, key: str, timeout: float = 2.0) -> list[bytes]:
        """Payloads of every reply to a `get` on `key`."""
        out = []
        self._audit("get", key)
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
        return out

    # --- liveliness ---------------------------------------------------------------

    def declare_alive(self, role: str, ident: int):
        token = self.session.liveliness().declare_token(self.keys.alive(role, ident))
        self._declared.append(token)
        return token

    def watch_alive(
        self, on_change: typing.Callable[[str, int, bool], None], pattern: str | None = None, direct: bool = True
    ):
        """Call `on_change(role, id, alive)` as processes appear and vanish (with history)."""

        def on_sample(sample: zenoh.Sample) -> None:
            parts = str(sample.key_expr).rsplit("/", 2)
            on_change(parts[1], int(parts[2]), sample.kind == zenoh.SampleKind.PUT)

        handler = zenoh.handlers.Callback(self._guard(on_sample), indirect=not direct)
        key = pattern or self.keys.alive_all
        self._audit("liveliness-subscribe", key)
        sub = self.session.liveliness().declare_subscriber(key, handler, history=True)
        self._declared.append(sub)
        return sub

    def flush(self, timeout: float = 5.0) -> None:
        """Wait until the router has everything this session put.

        Closing a session drops what is still queued (measured: the last ~1000 messages
        of a fast replay, now and then). A query travels behind the puts on the same
        link, so its (empty) answer means the router has them all.
        """
        try:
            for _ in self.session.get(f"{self.keys.prefix}/flush", timeout=timeout):
                pass
        except Exception:  # a router already gone has nothing left to receive
            pass

    def close(self) -> None:
        """Flush what was put, undeclare everything, close the session."""
        if self._publishers:
            self.flush()
        for handle in reversed(self._declared):
            try:
                handle.undeclare()
            except Exception:
                pass
        self._declared.clear()
        for pub in self._publishers.values():
            try:
                pub.undeclare()
            except Exception:
                pass
        self._publishers.clear()
        self.session.close()
