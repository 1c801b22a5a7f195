"""Windows from before the engine started: positioned afterwards, as recovered fixes.

When the centre restarts, the agents resend the batches its predecessor may not have
positioned (their resend window after a link loss). Their samples are for windows that
closed before this engine started, so the live rule drops them as late
(``docs/algorithm.md``, "Windows"). This is a separate, later path: samples of windows
older than the engine's first live window, captured within ``lookback_s`` of the engine's
clock, are collected here instead; once no sample has come for a window during
``settle_s``, it is resolved with the per-window methods and its fixes are marked
``recovered``. The tracker is not rewound: recovered fixes carry no ``filtered``, and each
method's k = 1 history is that of the recovered windows alone, in window order.

Memory is bounded by ``max_windows`` (vehicle, window) accumulators; what does not fit is
refused (``overflow``).
"""

from __future__ import annotations

import math

from service.engine.windows import Window


class Recovery:
    """The recoverable windows: samples by window index and vehicle, with when (engine
    time, s) each index last took one."""

    def __init__(
        self,
        window_s: float,
        lookback_s: float,
        settle_s: float,
        max_windows: int,
        max_samples: int,
    ) -> None:
        self.window_s = window_s
        self.lookback_s = lookback_s
        self.settle_s = settle_s
        self.max_windows = max_windows
        self.max_samples = max_samples
        self.by_index: dict[int, dict[str, Window]] = {}
        self._touched: dict[int, float] = {}
        self.count = 0
        """(vehicle, window) accumulators held now."""
        self.live_start: int | None = None
        """The first window index whose late samples are dropped as late (set at the
        engine's first close with windows open, a few windows after it)."""

    def recoverable(self, ts: float, now: float) -> bool:
        """Whether a late sample captured at ``ts`` belongs here: a window from before the
        engine's first live one, within ``lookback_s`` of the engine's clock ``now``.

        Until the engine has had a live window (``live_start`` None), every window it
        closed was empty, so any late sample is of its past: a restarted centre closes
        empty windows from its first tick, and its agents' resent batches may only come
        once its zenoh session has asked them for their history, some windows later."""
        if self.lookback_s <= 0.0 or ts < now - self.lookback_s:
            return False
        return self.live_start is None or math.floor(ts / self.window_s) < self.live_start

    def open(self, now: float) -> bool:
        """Whether any sample could still be recoverable at ``now``: once the windows
        before the first live one are all more than ``lookback_s`` old, none can."""
        if self.lookback_s <= 0.0:
            return False
        return self.live_start is None or now - self.lookback_s < self.live_start * self.window_s

    def add(self, vehicle: str, ap_id: str, rssi: float, ts: float, now: float) -> str | None:
        """Keep one sample; ``None``, or ``overflow`` when the bounds are reached."""
        index = math.floor(ts / self.window_s)
        windows = self.by_index.get(index)
        if windows is None:
            windows = self.by_index[index] = {}
        window = windows.get(vehicle)
        if window is None:
            if self.count >= self.max_windows:
                return "overflow"
            window = windows[vehicle] = Window()
            self.count += 1
        samples = window.rssi.get(ap_id)
        if samples is None:
            window.rssi[ap_id] = [rssi]
        elif len(samples) < self.max_samples:
            samples.append(rssi)
        else:
            return "overflow"
        window.ts_sum += ts
        window.count += 1
        self._touched[index] = now
        return None

    def settled(self, now: float) -> list[tuple[int, dict[str, Window]]]:
        """Take out, in window order, the windows no sample has come to for ``settle_s``."""
        due = sorted(i for i, at in self._touched.items() if now - at >= self.settle_s)
        out = []
        for index in due:
            del self._touched[index]
            windows = self.by_index.pop(index, {})
            self.count -= len(windows)
            out.append((index, windows))
        return out
