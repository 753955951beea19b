"""`Bus.subscribe_newest`: a realtime agent that fell behind answers only the newest sense
(docs/architecture.md, "Realtime"), and undeclaring ends its reader."""

from __future__ import annotations

import threading

import pytest
from conftest import wait_until

from swarmrt.transport.bus import Bus, free_endpoint

pytestmark = pytest.mark.integration


@pytest.fixture
def buses():
    endpoint = free_endpoint()
    router = Bus.router("newest", [endpoint])
    reader, writer = Bus.client("newest", [endpoint]), Bus.client("newest", [endpoint])
    yield reader, writer
    for bus in (writer, reader, router):
        bus.close()


def test_a_busy_reader_gets_only_the_newest_of_what_queued(buses):
    reader, writer = buses
    key = reader.keys.sense(0)
    got: list[bytes] = []
    release = threading.Event()

    def slow(payload: bytes) -> None:
        got.append(payload)
        if payload == b"first":
            release.wait()  # holds the reader while the others arrive

    handle = reader.subscribe_newest(key, slow)
    wait_until(lambda: writer.put(key, b"probe") or got, 10, "the subscription to match")
    writer.put(key, b"first")
    wait_until(lambda: b"first" in got, 5, "the first sample")
    for i in range(5):
        writer.put(key, f"queued {i}".encode())
    writer.flush()
    reader.flush()  # its answer comes behind the samples on the reader's link: all are in the ring
    release.set()
    wait_until(lambda: b"queued 4" in got, 5, "the newest sample")
    assert [p for p in got if p != b"probe"] == [b"first", b"queued 4"]
    reader.undeclare(handle)
    assert not [t for t in threading.enumerate() if t.name == "newest"]  # undeclared, its reader thread ended
