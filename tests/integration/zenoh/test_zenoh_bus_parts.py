"""The zenoh bus on a real session, its parts wired by hand as the composition root does:
stopping waits for the puts still queued at most ``zenoh_stop_timeout_s``, however long
the database timeout is."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import pytest
from zenoh_support import free_port, zenoh_centre_settings

from service.adapters.zenoh_bus import ZenohBus
from service.engine import PositionFix

PUT_S = 0.2
"""How long each put of the slow bus takes (s)."""


class SlowBus(ZenohBus):
    """A bus whose every put takes ``PUT_S``, as on a congested link."""

    def put(self, key: str, payload: str) -> None:
        time.sleep(PUT_S)
        super().put(key, payload)


def fix(n: int) -> PositionFix:
    return PositionFix(
        mac=f"02:00:00:00:00:{n:02x}",
        ts=float(n),
        window=n,
        method="patent",
        road_id="r",
        subgrid_id="s",
        k=1,
        case="k1_no_history",
        x=None,
        y=None,
        s=None,
        t=None,
        aps={},
        lam=2.5,
        a_dbm=-40.0,
    )


async def test_stop_gives_up_on_queued_puts_after_the_zenoh_stop_timeout(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    settings = zenoh_centre_settings(
        f"sqlite+aiosqlite:///{tmp_path / 'unused.db'}",
        free_port(),
        database_timeout_s=60.0,
        zenoh_stop_timeout_s=0.3,
    )
    bus = SlowBus(settings)

    async def ignore(_payload: bytes, _now: float, *, key_ap_id: str, arrived_at: float) -> None:
        del key_ap_id, arrived_at

    await bus.start(ignore)
    queued = 50  # 10 s of puts
    bus.publish([(fix(n), "{}") for n in range(queued)])
    caplog.set_level(logging.WARNING, "service.adapters.zenoh_bus")
    started = time.monotonic()
    await bus.stop()
    elapsed = time.monotonic() - started
    # The stop timeout, a put in progress and the session's close; not the database's 60 s
    # nor the 10 s the queue would take.
    assert elapsed < 5.0
    (record,) = [r for r in caplog.records if "puts unsent" in r.getMessage()]
    unsent = int(record.getMessage().split(" with ")[1].split()[0])
    assert 0 < unsent < queued
