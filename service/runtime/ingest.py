"""The ingest path: one observation batch in, its good observations into the engine.

:meth:`Ingest.ingest_batch` is the one ingest every transport runs (``POST
/v1/observations`` and the zenoh subscriber await it as :meth:`Ingest.ingest_batch_sliced`,
which lets the event loop run between slices of a large batch): it decodes a batch with
:func:`ap_agent.wire.decode_raw_batch`, drops a batch whose AP is not the one its sender
speaks for (the zenoh key's, ``key_mismatch``; a bound HTTP token's, ``ap_not_allowed``),
unknown and not owned APs, duplicate batches and forged numbering (``seq_jump``,
``boot_conflict``: :mod:`service.engine.sequence`), checks each capture time against the
clock, feeds the engine, and counts every reject by cause, logging each cause at most
once a minute.

Per owned AP it also remembers whether its batches are being taken: :meth:`Ingest.unaccepted`
lists the APs whose batches kept arriving for a while with not one observation accepted
(every one a duplicate, a key mismatch, late, ...), for ``/v1/health``.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import logging
from collections import Counter
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Final

from ap_agent.wire import BatchRejectedError, RejectCause, decode_raw_batch
from service.engine import Engine, SequenceTracker, SeqVerdict
from service.runtime.interfaces import Clock
from service.runtime.logs import RateLimitedLog
from service.runtime.registry import RegistryKeeper

log = logging.getLogger(__name__)

KEY_MISMATCH: Final = RejectCause.KEY_MISMATCH
AP_NOT_ALLOWED: Final = RejectCause.AP_NOT_ALLOWED
SEQ_JUMP: Final = RejectCause.SEQ_JUMP
BOOT_CONFLICT: Final = RejectCause.BOOT_CONFLICT

BATCH_CAUSES = frozenset(
    {
        "bad_json",
        "bad_version",
        "bad_schema",
        KEY_MISMATCH,
        AP_NOT_ALLOWED,
        "unknown_ap",
        "not_owned",
        "duplicate",
        SEQ_JUMP,
        BOOT_CONFLICT,
    }
)
"""Reject causes that drop a whole batch; the others drop single observations."""

_NEUTRAL_CAUSES = frozenset({"other_road_ap"})
"""Observation causes that say nothing about the AP's own batches (it heard another road's
AP): a batch rejected only for these neither is nor spoils an accepted one."""
_SEQUENCE_CAUSES: Final = {
    SeqVerdict.DUPLICATE: "duplicate",
    SeqVerdict.JUMP: SEQ_JUMP,
    SeqVerdict.CONFLICT: BOOT_CONFLICT,
}

CLIENT_OBSERVATION_CAUSES = frozenset(
    {"bad_observation", "bad_mac", "bad_rssi", "bad_ts", "clock_skew"}
)
"""Observation causes that are the sender's fault (``late`` and ``overflow`` are not)."""

_MAX_REPORT_ERRORS = 20

SLICE_OBSERVATIONS: Final = 2_000
"""Observations the engine takes from one batch before :meth:`Ingest.ingest_batch_sliced`
lets the event loop run (about 5 ms of ingest here)."""

LEAD_MEMORY_S: Final = 30.0
"""How long an AP's largest clock lead is kept against smaller ones (s): a clock that is
set back shows within this."""


def pseudonymiser(secret: bytes) -> Callable[[str], str]:
    """Keyed hash of a vehicle MAC, shaped as a locally administered unicast MAC."""

    @lru_cache(maxsize=65536)
    def pseudonym(mac: str) -> str:
        digest = hmac.new(secret, mac.encode(), hashlib.sha256).digest()
        octets = bytearray(digest[:6])
        octets[0] = (octets[0] | 0x02) & 0xFE
        return ":".join(f"{o:02x}" for o in octets)

    return pseudonym


@dataclass(slots=True)
class IngestReport:
    """What became of one batch: observations taken, rejects by cause, why."""

    ap_id: str | None
    observations: int = 0
    """Valid observations the batch carried (after the wire checks)."""
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    batch_cause: str | None = None
    """Set when the whole batch was dropped: its cause."""
    detail: str | None = None
    errors: list[str] = field(default_factory=list)

    @property
    def duplicate(self) -> bool:
        return self.batch_cause == "duplicate"

    @property
    def forbidden(self) -> bool:
        """The sender may not speak for the batch's AP (its token is bound to others)."""
        return self.batch_cause == AP_NOT_ALLOWED

    @property
    def client_error(self) -> bool:
        """The sender's fault: a rejected envelope or AP, or no usable observation at all."""
        if self.batch_cause is not None:
            return self.batch_cause != "duplicate"
        if self.accepted:
            return False
        client = sum(n for c, n in self.rejected.items() if c in CLIENT_OBSERVATION_CAUSES)
        return client > 0 and client == sum(self.rejected.values())


@dataclass(slots=True)
class APIntake:
    """One AP's batches since the last one of its observations was accepted."""

    since: float | None = None
    """When the first batch arrived that had none accepted, after the last that had (None:
    the last batch had observations accepted)."""
    last: float = 0.0
    """When its last batch arrived."""
    batches: int = 0
    """Batches since ``since``."""
    rejected: Counter[str] = field(default_factory=Counter)
    """What became of them: batch causes per batch, observation causes per observation."""


@dataclass(frozen=True, slots=True)
class Unaccepted:
    """An AP whose batches arrive and have had no observation accepted for a while."""

    ap_id: str
    since: float
    batches: int
    rejected: dict[str, int]

    def describe(self, now: float) -> str:
        """One line: which AP, for how long, why."""
        causes = ", ".join(f"{c} {n}" for c, n in sorted(self.rejected.items()))
        return (
            f"AP {self.ap_id}: {self.batches} batches in {now - self.since:.0f} s, "
            f"no observation accepted ({causes or 'nothing decoded'})"
        )


@dataclass
class IngestStats:
    """Ingest counters since start: batches and observations, rejects by cause."""

    batches: int = 0
    observations: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    """Batches for the batch causes, observations for the others."""


@dataclass(slots=True)
class _Admitted:
    """A batch that passed the batch checks: its report so far and the columns (MACs,
    RSSI in dBm, capture times in s since the epoch) of its observations to feed."""

    ap_id: str
    report: IngestReport
    columns: tuple[Sequence[str], Sequence[float], Sequence[float]]


class Ingest:
    """Validates batches against the registry the engine has, and feeds the engine."""

    def __init__(
        self,
        engine: Engine,
        registry: RegistryKeeper,
        max_clock_skew_s: float,
        clock: Clock,
        *,
        recovery_batches: int = 0,
    ) -> None:
        """``recovery_batches``: the batches asked of each agent's cache on zenoh
        (``zenoh_history_samples``); a missing batch may still arrive that far back, so
        the sequence tracker's horizon is at least that."""
        self._engine = engine
        self._registry = registry
        self._skew_s = max_clock_skew_s
        self._clock = clock
        self.sequences = SequenceTracker(started_at=clock(), clock_margin_s=max_clock_skew_s)
        self.sequences.horizon = max(self.sequences.horizon, recovery_batches)
        self.stats = IngestStats()
        self.intake: dict[str, APIntake] = {}
        """Per owned AP that sent something: its batches since one was last accepted."""
        self._leads: dict[str, tuple[float, float]] = {}
        """Per AP, its clock lead (see :meth:`clock_lead`) and when it was taken."""
        self._reject_log = RateLimitedLog(log)

    def ingest_batch(
        self,
        payload: bytes | str | dict[str, Any],
        now: float | None = None,
        *,
        key_ap_id: str | None = None,
        allowed_ap_ids: Collection[str] | None = None,
    ) -> IngestReport:
        """Validate one observation batch and feed its good observations to the engine.

        ``key_ap_id`` is the AP of the zenoh key the batch was put on (what follows
        ``{prefix}/v1/obs/``), ``allowed_ap_ids`` the APs an HTTP sender's token is bound
        to; None: not checked.

        The batch is dropped as a whole for a bad envelope (``bad_json``, ``bad_version``,
        ``bad_schema``), an ``ap_id`` other than the key's (``key_mismatch``) or outside
        the token's (``ap_not_allowed``), an AP that is not registered (``unknown_ap``) or
        not on an owned road (``not_owned``), a repeated ``(ap_id, boot, seq)``
        (``duplicate``), and numbering that cannot be the AP's while its batches flow
        (``seq_jump``, ``boot_conflict``). Single observations are dropped for the wire
        causes (``bad_observation``, ``bad_mac``, ``bad_rssi``, ``bad_ts``), a capture
        time further than ``max_clock_skew_s`` from ``now`` (s since the epoch; the
        clock's when None) (``clock_skew``; not for an older sample of a window from
        before the engine started, within its ``recovery_lookback_s``, which a restarted
        centre's agents resend and the engine recovers: ``Engine.recoverable``) and the
        engine's causes (``late``, ``overflow``, ...). Every cause is counted and logged
        at most once a minute.
        """
        now = self._clock() if now is None else now
        admitted = self._admit(payload, now, key_ap_id, allowed_ap_ids)
        if isinstance(admitted, IngestReport):
            return admitted
        macs, values, times = admitted.columns
        if macs:
            self._feed(admitted, macs, values, times)
        return self._finish(admitted, now)

    async def ingest_batch_sliced(
        self,
        payload: bytes | str | dict[str, Any],
        now: float | None = None,
        *,
        key_ap_id: str | None = None,
        allowed_ap_ids: Collection[str] | None = None,
        arrived_at: float | None = None,
    ) -> IngestReport:
        """:meth:`ingest_batch` for the transports, on the event loop: the engine takes a
        large batch's observations :data:`SLICE_OBSERVATIONS` at a time, and the loop runs
        between slices, so that one batch of many thousand MACs (an AP's flood, forged or
        not) cannot hold back a window's close, and its fixes, for the whole of it.

        A window that closes between two slices takes the later slices' samples of it as
        ``late``, as it would had they arrived then; everything else is as
        :meth:`ingest_batch`."""
        now = self._clock() if now is None else now
        admitted = self._admit(payload, now, key_ap_id, allowed_ap_ids, arrived_at)
        if isinstance(admitted, IngestReport):
            return admitted
        macs, values, times = admitted.columns
        step = SLICE_OBSERVATIONS
        for start in range(0, len(macs), step):
            if start:
                await asyncio.sleep(0)
            stop = start + step
            self._feed(admitted, macs[start:stop], values[start:stop], times[start:stop])
        return self._finish(admitted, now)

    def _admit(
        self,
        payload: bytes | str | dict[str, Any],
        now: float,
        key_ap_id: str | None,
        allowed_ap_ids: Collection[str] | None,
        arrived_at: float | None = None,
    ) -> IngestReport | _Admitted:
        """Decode and check one batch: the report of a batch dropped as a whole, or its
        report so far and the columns of its observations within the clock skew. The
        AP's clock lead is noted from them (``arrived_at``: when the batch arrived, if it
        waited in a queue; else ``now``)."""
        registry = self._registry
        sender = key_ap_id if key_ap_id in registry.owned_aps else None
        try:
            batch = decode_raw_batch(payload)
        except BatchRejectedError as exc:
            return self._reject_batch(None, exc.cause, exc.detail, now, sender)
        except RecursionError:
            # json.loads gives up on absurdly deep nesting with RecursionError, not ValueError.
            return self._reject_batch(None, "bad_json", "payload nests too deeply", now, sender)
        ap_id = batch.ap_id
        if key_ap_id is not None and ap_id != key_ap_id:
            why = f"ap_id {ap_id!r} on the observation key of {key_ap_id!r}"
            return self._reject_batch(ap_id, KEY_MISMATCH, why, now, sender)
        if allowed_ap_ids is not None and ap_id not in allowed_ap_ids:
            allowed = ", ".join(sorted(allowed_ap_ids))
            why = f"ap_id {ap_id!r}: this token may post batches of {allowed} only"
            return self._reject_batch(ap_id, AP_NOT_ALLOWED, why, now)
        if ap_id not in registry.owned_aps:
            if ap_id in registry.all_aps:
                why = f"ap_id: AP {ap_id!r} is on a road this centre does not position"
                return self._reject_batch(ap_id, "not_owned", why, now)
            return self._reject_batch(ap_id, "unknown_ap", f"ap_id: AP {ap_id!r} is unknown", now)
        verdict = self.sequences.check(ap_id, batch.boot, batch.seq, now)
        if not verdict.taken:
            refused = _SEQUENCE_CAUSES[verdict]
            what = f"batch (boot {batch.boot}, seq {batch.seq}) of AP {ap_id!r}"
            if verdict is SeqVerdict.DUPLICATE:
                why = f"{what} was seen before"
            elif verdict is SeqVerdict.JUMP:
                why = f"{what}: seq is far from its boot's while the AP's batches flow"
            else:
                why = f"{what}: another boot of the AP is publishing"
            return self._reject_batch(ap_id, refused, why, now, ap_id)
        report = IngestReport(ap_id, len(batch.obs), 0, batch.rejected)
        report.errors.extend(batch.errors[:_MAX_REPORT_ERRORS])
        if not batch.obs:
            return _Admitted(ap_id, report, ((), (), ()))
        columns = self._within_skew(batch.obs, now, report)
        if columns[2]:
            lead = max(columns[2]) - (now if arrived_at is None else arrived_at)
            held = self._leads.get(ap_id)
            if held is None or lead >= held[0] or now - held[1] > LEAD_MEMORY_S:
                self._leads[ap_id] = (lead, now)
        return _Admitted(ap_id, report, columns)

    def _feed(
        self,
        admitted: _Admitted,
        macs: Sequence[str],
        values: Sequence[float],
        times: Sequence[float],
    ) -> None:
        """Observations of an admitted batch into the engine, counted in its report."""
        report = admitted.report
        causes = self._engine.observe_batch(admitted.ap_id, macs, values, times)
        report.accepted += len(macs)
        if causes:
            report.accepted -= causes.total()
            report.rejected.update(causes)

    def _finish(self, admitted: _Admitted, now: float) -> IngestReport:
        """Count and log what became of an admitted batch."""
        stats = self.stats
        ap_id = admitted.ap_id
        report = admitted.report
        rejected = report.rejected
        accepted = report.accepted
        stats.batches += 1
        stats.observations += accepted
        if accepted or not rejected.keys() <= _NEUTRAL_CAUSES:
            self._note(ap_id, now, accepted > 0, rejected)
        for cause, count in rejected.items():
            stats.rejected[cause] += count
            # An example only when it cannot belong to another cause of this batch.
            example = f": {report.errors[0]}" if len(rejected) == 1 and report.errors else ""
            self._reject_log.warning(
                cause, now, "rejected %d observations of AP %s (%s)%s", count, ap_id, cause, example
            )
        return report

    def clock_lead(self, ap_id: str) -> float | None:
        """How far the newest capture time of an AP's batches ran ahead of their arrival
        (s): the AP's clock's lead on the centre's, less its batches' own delay (negative
        when it is behind, or slow to publish). The largest of its batches' (their newest
        sample kept by the clock-skew rule) over about :data:`LEAD_MEMORY_S`, so that one
        batch that arrived late (a resend, a stall) does not lower it; ``None`` before the
        AP's first such batch."""
        held = self._leads.get(ap_id)
        return None if held is None else held[0]

    def _within_skew(
        self, obs: list[tuple[str, float, float]], now: float, report: IngestReport
    ) -> tuple[Sequence[str], Sequence[float], Sequence[float]]:
        """A batch's observations as columns (MACs, RSSI, capture times), in order, without
        those whose capture time is more than the skew from ``now`` (counted in
        ``report`` as ``clock_skew``). Resent after a restart, a sample may be older than
        the skew allows and still be for a window the engine recovers (within its
        look-back): that one is kept. The wire checks leave only finite times."""
        macs, values, times = zip(*obs, strict=True)
        skew = self._skew_s
        lo, hi = now - skew, now + skew
        if lo <= min(times) and max(times) <= hi:
            return macs, values, times
        recoverable = self._engine.recoverable
        kept = []
        errors = report.errors
        skewed = 0
        for n, ts in enumerate(times):
            if lo <= ts <= hi or (ts < lo and recoverable(ts)):
                kept.append(n)
                continue
            skewed += 1
            if len(errors) < _MAX_REPORT_ERRORS:
                errors.append(
                    f"ts {ts!r} is {ts - now:+.1f} s from the centre's clock (limit ±{skew:g} s)"
                )
        if skewed:
            report.rejected["clock_skew"] += skewed
        return [macs[n] for n in kept], [values[n] for n in kept], [times[n] for n in kept]

    def unaccepted(self, now: float, within_s: float) -> list[Unaccepted]:
        """The owned APs whose batches have arrived for at least ``within_s`` seconds,
        the last within ``within_s``, with not one observation accepted, by id."""
        owned = self._registry.owned_aps
        return [
            Unaccepted(ap_id, intake.since, intake.batches, dict(intake.rejected))
            for ap_id, intake in sorted(self.intake.items())
            if intake.since is not None
            and now - intake.since >= within_s
            and now - intake.last <= within_s
            and ap_id in owned
        ]

    def _note(self, ap_id: str, now: float, accepted: bool, causes: Counter[str]) -> None:
        """What became of one batch of an owned AP."""
        intake = self.intake.get(ap_id)
        if intake is None:
            intake = self.intake[ap_id] = APIntake()
        intake.last = now
        if accepted:
            intake.since = None
            intake.batches = 0
            intake.rejected.clear()
            return
        if intake.since is None:
            intake.since = now
        intake.batches += 1
        intake.rejected.update(causes)

    def _reject_batch(
        self, ap_id: str | None, cause: str, detail: str, now: float, sender: str | None = None
    ) -> IngestReport:
        """Drop a whole batch; ``sender`` is the owned AP it is charged to, if any."""
        self.stats.rejected[cause] += 1
        if sender is not None:
            self._note(sender, now, False, Counter({cause: 1}))
        self._reject_log.warning(
            cause,
            now,
            "rejected a batch from %s (%s): %s",
            ap_id or "an unknown sender",
            cause,
            detail,
        )
        report = IngestReport(ap_id, batch_cause=cause, detail=detail)
        report.rejected[cause] += 1
        return report
