"""Gaps and duplicates of observation batches per ``(ap_id, boot, seq)``.

An agent numbers its batches 0, 1, 2, … from each boot. A repeated ``(ap_id, boot, seq)``
is a duplicate (a re-delivery, or history replayed to a restarted subscriber); a jump
forward leaves a gap that a later recovery may fill. Memory is bounded: per AP only the
``boots_per_ap`` most recently seen boots, and per boot only the last ``horizon`` sequence
numbers, are kept.

The numbering is trusted: a batch with a forged huge ``seq`` would make the real ones of
its boot look like duplicates. Only authenticated agents may publish observations (zenoh
access control, the HTTP write token), which is where that is stopped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum


class SeqVerdict(Enum):
    NEW = "new"
    """First time this batch is seen, in order."""
    RECOVERED = "recovered"
    """A batch that was missing (a gap) has arrived."""
    DUPLICATE = "duplicate"
    """Seen before, or too old to tell: drop it."""


@dataclass(slots=True)
class _BootState:
    highest: int
    missing: set[int] = field(default_factory=set)


@dataclass(slots=True)
class SequenceTracker:
    """Classifies each batch header and counts gaps, recoveries and duplicates."""

    horizon: int = 100_000
    boots_per_ap: int = 4
    """Boots remembered per AP, the least recently seen forgotten first."""
    gaps: int = 0
    """Batches found missing so far (each counted once, when the jump is seen)."""
    recovered: int = 0
    duplicates: int = 0
    _boots: dict[str, dict[int, _BootState]] = field(default_factory=dict)

    def check(self, ap_id: str, boot: int, seq: int) -> SeqVerdict:
        """Verdict for one batch header; updates the counters."""
        boots = self._boots.setdefault(ap_id, {})
        state = boots.pop(boot, None)
        if state is None:
            # A boot not seen (lately) is a new run of the agent, whatever its number: a
            # clock set back gives a smaller one, and must not silence the AP.
            state = _BootState(highest=seq)
            # A first batch with seq > 0 means the start of this boot was missed.
            self._mark_missing(state, 0, seq)
            boots[boot] = state
            while len(boots) > self.boots_per_ap:
                del boots[next(iter(boots))]  # the least recently seen
            return SeqVerdict.NEW
        boots[boot] = state  # now the most recently seen
        if seq > state.highest:
            self._mark_missing(state, state.highest + 1, seq)
            state.highest = seq
            return SeqVerdict.NEW
        if seq in state.missing:
            state.missing.discard(seq)
            self.recovered += 1
            return SeqVerdict.RECOVERED
        self.duplicates += 1
        return SeqVerdict.DUPLICATE

    @property
    def outstanding(self) -> int:
        """Missing batches not (yet) recovered, within the horizon."""
        return sum(len(s.missing) for boots in self._boots.values() for s in boots.values())

    def _mark_missing(self, state: _BootState, first: int, end: int) -> None:
        count = end - first
        if count <= 0:
            return
        self.gaps += count
        start = max(first, end - self.horizon)
        state.missing.update(range(start, end))
        floor = end - self.horizon
        if state.missing and min(state.missing) < floor:
            state.missing = {s for s in state.missing if s >= floor}
