"""The zenoh ingest queue is bounded in batches and in payload bytes, on a real session.

A ``ZenohBus`` listens on an ephemeral loopback port and a zenoh client session of this
process puts observation payloads on its key. While the test holds the event loop (a
plain ``time.sleep`` inside the coroutine) the drain task cannot run, so what the zenoh
callback threads do with each payload is all there is: append it, or drop it and count
it under its bound. Letting the loop go then ingests exactly the payloads appended, in
order, and frees their bytes.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from service.adapters.zenoh_bus import ZenohBus
from service.engine import Registry
from service.settings import CentreSettings

KEY = "rssi/v1/obs/L-0000"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def client(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return zenoh.open(config)


def payload(tag: int, size: int) -> bytes:
    """``size`` bytes that say which put they were."""
    head = f"{tag:06d}".encode()
    return head + b"x" * (size - len(head))


def hold_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Wait on this thread, the event loop's: the drain task cannot run meanwhile."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


async def until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Wait with the event loop running (the drain task ingests)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        await asyncio.sleep(0.01)
    return predicate()


class Harness:
    def __init__(self, bus: ZenohBus) -> None:
        self.bus = bus
        self.session: zenoh.Session | None = None
        self.ingested: list[tuple[bytes, str]] = []
        self.arrivals: list[float] = []
        self.expired_before: float | None = None
        """Batches that arrived before this (s since the epoch) have expired."""
        self.asked: list[tuple[str, float]] = []

    async def ingest(
        self, payload: bytes, now: float, *, key_ap_id: str, arrived_at: float
    ) -> None:
        assert arrived_at <= now
        self.ingested.append((payload, key_ap_id))
        self.arrivals.append(arrived_at)

    def expired(self, ap_id: str, arrived_at: float, now: float) -> bool:
        assert arrived_at <= now
        self.asked.append((ap_id, arrived_at))
        return self.expired_before is not None and arrived_at < self.expired_before

    def put(self, data: bytes) -> None:
        assert self.session is not None
        self.session.put(KEY, data, congestion_control=zenoh.CongestionControl.BLOCK)

    def seen(self) -> int:
        """Payloads the callback has appended or dropped."""
        return self.bus.queue_depth + self.bus.dropped

    def status(self) -> dict[str, Any]:
        return self.bus.status()

    async def close(self) -> None:
        await self.bus.stop()
        if self.session is not None:
            self.session.close()  # type: ignore[no-untyped-call]


async def open_harness(tmp_path: Path, **changes: Any) -> Harness:
    port = free_port()
    settings = CentreSettings(
        database_url=f"sqlite+aiosqlite:///{tmp_path / 'unused.db'}",
        zenoh_enabled=True,
        zenoh_mode="peer",
        zenoh_listen=[f"tcp/127.0.0.1:{port}"],
        zenoh_scouting=False,
        **changes,
    )
    bus = ZenohBus(settings)
    harness = Harness(bus)
    try:
        await bus.start(harness.ingest, harness.expired)
        bus.follow_registry(Registry())
        harness.session = client(f"tcp/127.0.0.1:{port}")
        # The client's puts reach the bus's subscriber once the subscription is known to
        # it: a ping at a time until one is ingested (none is left in flight after it).
        deadline = time.monotonic() + 15.0
        while not harness.ingested:
            assert time.monotonic() < deadline, "no put reached the bus"
            harness.put(b"ping")
            await until(lambda: bool(harness.ingested), 0.5)
    except BaseException:
        await harness.close()
        raise
    harness.ingested.clear()
    harness.arrivals.clear()
    harness.asked.clear()
    return harness


@pytest.fixture
async def small_budget(tmp_path: Path) -> AsyncIterator[Harness]:
    harness = await open_harness(tmp_path, zenoh_queue_bytes=10_000, zenoh_queue_size=100)
    yield harness
    await harness.close()


async def test_a_payload_beyond_the_byte_budget_is_dropped_and_counted(
    small_budget: Harness,
) -> None:
    h = small_budget
    assert h.bus.dropped == 0
    for tag in range(4):  # 3,000 bytes each: the fourth would make 12,000 of 10,000
        h.put(payload(tag, 3_000))
    h.put(payload(4, 1_000))  # exactly fills the budget
    h.put(payload(5, 1))  # one byte too many
    assert hold_until(lambda: h.seen() == 6), h.status()
    status = h.status()
    assert status["queue_depth"] == 4
    assert status["queue_bytes"] == 10_000
    assert status["queue_bytes_capacity"] == 10_000
    assert status["queue_dropped"] == 2
    assert status["queue_dropped_bytes"] == 2
    assert status["queue_dropped_full"] == 0
    assert status["queue_dropped_payload_bytes"] == 3_006

    # The loop runs: exactly the payloads appended are ingested, in order; the bytes free.
    assert await until(lambda: len(h.ingested) == 4)
    assert [data[:6] for data, _ in h.ingested] == [b"000000", b"000001", b"000002", b"000004"]
    assert {ap for _, ap in h.ingested} == {"L-0000"}
    assert h.bus.queue_bytes == 0
    assert h.status()["batches_received"] >= 4

    # Room again for a payload of the whole budget.
    h.put(payload(6, 10_000))
    assert await until(lambda: len(h.ingested) == 5)
    assert h.bus.dropped == 2


async def test_a_payload_larger_than_the_whole_budget_is_dropped_even_when_nothing_waits(
    small_budget: Harness,
) -> None:
    h = small_budget
    h.put(payload(0, 10_001))
    assert hold_until(lambda: h.seen() == 1), h.status()
    status = h.status()
    assert (status["queue_depth"], status["queue_bytes"]) == (0, 0)
    assert (status["queue_dropped"], status["queue_dropped_bytes"]) == (1, 1)
    assert status["queue_dropped_payload_bytes"] == 10_001
    # Nothing was held back: the next payload that fits goes through.
    h.put(payload(1, 500))
    assert await until(lambda: len(h.ingested) == 1)
    assert h.ingested[0][0] == payload(1, 500)
    assert h.bus.dropped == 1


async def test_the_batch_count_bound_still_holds_under_the_byte_budget(tmp_path: Path) -> None:
    h = await open_harness(tmp_path, zenoh_queue_bytes=1_000_000, zenoh_queue_size=3)
    try:
        for tag in range(5):
            h.put(payload(tag, 100))
        assert hold_until(lambda: h.seen() == 5), h.status()
        status = h.status()
        assert (status["queue_depth"], status["queue_bytes"]) == (3, 300)
        assert (status["queue_dropped"], status["queue_dropped_full"]) == (2, 2)
        assert status["queue_dropped_bytes"] == 0
        assert await until(lambda: len(h.ingested) == 3)
        assert [data[:6] for data, _ in h.ingested] == [b"000000", b"000001", b"000002"]
        assert h.bus.queue_bytes == 0
    finally:
        await h.close()


async def test_a_batch_beyond_the_largest_is_dropped_and_one_of_the_largest_taken_whole(
    tmp_path: Path,
) -> None:
    """The largest batch (1 MiB by default, as over HTTP) is taken in one piece; a flood
    batch of 100,000 observations (6.5 MB) is dropped before anything decodes it."""
    h = await open_harness(tmp_path)
    try:
        assert h.status()["queue_bytes_capacity"] == 64 * 1024 * 1024
        flood = payload(0, 6_500_000)
        largest = payload(1, 1_048_576)
        h.put(flood)
        h.put(largest)
        assert hold_until(lambda: h.seen() == 2), h.status()
        assert h.bus.queue_bytes == len(largest)
        status = h.status()
        assert (status["queue_dropped"], status["queue_dropped_too_large"]) == (1, 1)
        assert (status["queue_dropped_full"], status["queue_dropped_bytes"]) == (0, 0)
        assert status["queue_dropped_payload_bytes"] == len(flood)
        assert await until(lambda: len(h.ingested) == 1)
        assert h.ingested[0][0] == largest
        assert h.bus.queue_bytes == 0
    finally:
        await h.close()


async def test_batches_that_can_feed_no_window_are_dropped_unread_and_the_rest_go_in(
    small_budget: Harness,
) -> None:
    """The drain asks, per batch, whether it has expired (the centre's ``batch_expired``,
    given the AP of its key and its arrival time); an expired batch is counted and never
    ingested, and the batches after it go in, in order."""
    h = small_budget
    for tag in range(3):
        h.put(payload(tag, 100))
    assert hold_until(lambda: h.seen() == 3), h.status()
    time.sleep(0.05)
    h.expired_before = time.time()  # the three waiting have expired; what comes next not
    h.put(payload(3, 100))
    assert hold_until(lambda: h.seen() == 4), h.status()
    assert await until(lambda: len(h.ingested) == 1)
    assert [data[:6] for data, _ in h.ingested] == [b"000003"]
    assert h.arrivals[0] >= h.expired_before
    status = h.status()
    assert status["queue_expired"] == 3
    assert (status["queue_depth"], status["queue_bytes"], status["queue_dropped"]) == (0, 0, 0)
    assert [ap for ap, _ in h.asked] == ["L-0000"] * 4
    assert [arrived < h.expired_before for _, arrived in h.asked] == [True, True, True, False]
