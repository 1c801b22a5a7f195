"""``pcap:FILE``: replay a pcap or pcapng capture of radiotap 802.11 frames.

The file reader is the standard library's: a capture is a sequence of small headers
and frame bytes, and reading them with :mod:`struct` keeps the agent free of scapy
(which the AP box only needs for live capture) and fast (``bench/bench_pcap.py``).

Formats: classic pcap in either byte order with microsecond or nanosecond timestamps,
and pcapng (https://www.ietf.org/archive/id/draft-ietf-opsawg-pcapng-03.html) with any
number of sections and interfaces, ``if_tsresol`` and ``if_tsoffset``; Enhanced, Simple
and the obsolete Packet blocks carry frames, other blocks are skipped.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, TYPE_CHECKING, Final

from ap_agent.frames import LINKTYPE_IEEE802_11_RADIOTAP, MALFORMED, FrameSelection, classify
from ap_agent.sources.base import FrameSink, SourceError

if TYPE_CHECKING:
    from ap_agent.settings import AgentSettings

log = logging.getLogger(__name__)

NO_TIMESTAMP: Final = "no_timestamp"
"""Skip cause: a pcapng Simple Packet Block, which has no capture time."""

Record = tuple[int, float, bytes]
"""One captured frame: ``(link type, capture time in seconds since the epoch, bytes)``."""

_MAX_FRAME: Final = 1 << 18
"""Largest frame accepted, bytes (libpcap's own snapshot limit is 262,144)."""
_MAX_BLOCK: Final = 1 << 24
"""Largest pcapng block accepted, bytes; anything bigger means a corrupt length field."""

_PCAP_MAGIC: Final = {
    b"\xd4\xc3\xb2\xa1": ("<", 1e-6),
    b"\xa1\xb2\xc3\xd4": (">", 1e-6),
    b"\x4d\x3c\xb2\xa1": ("<", 1e-9),
    b"\xa1\xb2\x3c\x4d": (">", 1e-9),
}
_PCAPNG_SHB: Final = b"\x0a\x0d\x0d\x0a"
_PCAPNG_BYTE_ORDER: Final = 0x1A2B3C4D

_BLOCK_IDB: Final = 1
_BLOCK_PB: Final = 2
_BLOCK_SPB: Final = 3
_BLOCK_EPB: Final = 6
_SHB_TYPE: Final = 0x0A0D0D0A
_OPT_TSRESOL: Final = 9
_OPT_TSOFFSET: Final = 14


class CaptureReader:
    """Iterates over the frames of one capture file, in file order.

    Frames it cannot deliver are reported to ``on_skip`` with a cause: :data:`MALFORMED`
    for a damaged block and for a file that ends mid-record or has a corrupt length
    (reading stops there, with a warning saying why), :data:`NO_TIMESTAMP` for pcapng
    Simple Packet Blocks.
    """

    def __init__(self, path: Path, on_skip: Callable[[str], None] = lambda _cause: None) -> None:
        """Open ``path`` and check its header; :class:`SourceError` if it is no capture."""
        self.path = path
        self._on_skip = on_skip
        try:
            self._file: IO[bytes] = path.open("rb")
        except OSError as exc:
            raise SourceError(f"cannot read {path}: {exc.strerror or exc}") from None
        head = self._file.read(24)
        if head[:4] in _PCAP_MAGIC:
            if len(head) < 24:
                self.close()
                raise SourceError(f"{path}: truncated pcap header")
            self.format = "pcap"
            endian, self._scale = _PCAP_MAGIC[head[:4]]
            self._endian = endian
            # The low 16 bits are the link type; newer files use upper bits for FCS info.
            self.linktype: int | None = struct.unpack(endian + "I", head[20:24])[0] & 0xFFFF
        elif head[:4] == _PCAPNG_SHB:
            self.format = "pcapng"
            self.linktype = None
            self._file.seek(0)
        else:
            self.close()
            raise SourceError(f"{path} is not a pcap or pcapng file")

    def close(self) -> None:
        """Close the file (idempotent)."""
        self._file.close()

    def __enter__(self) -> CaptureReader:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def records(self) -> Iterator[Record]:
        """Every frame in the file as ``(linktype, ts, data)``."""
        if self.format == "pcap":
            return self._pcap_records()
        return self._pcapng_records()

    def _stop(self, problem: str) -> None:
        self._on_skip(MALFORMED)
        log.warning("%s: %s; stopped reading there", self.path, problem)

    def _pcap_records(self) -> Iterator[Record]:
        read = self._file.read
        unpack = struct.Struct(self._endian + "IIII").unpack
        scale = self._scale
        linktype = self.linktype
        assert linktype is not None
        while True:
            header = read(16)
            if len(header) < 16:
                if header:
                    self._stop("truncated record header at the end")
                return
            seconds, fraction, caplen, _wirelen = unpack(header)
            if caplen > _MAX_FRAME:
                self._stop(f"record of {caplen} bytes (corrupt length)")
                return
            data = read(caplen)
            if len(data) < caplen:
                self._stop("truncated record at the end")
                return
            yield linktype, seconds + fraction * scale, data

    def _pcapng_records(self) -> Iterator[Record]:
        read = self._file.read
        endian = "<"
        # Per interface of the current section: (link type, seconds per tick, offset s).
        interfaces: list[tuple[int, float, int]] = []
        while True:
            head = read(8)
            if len(head) < 8:
                if head:
                    self._stop("truncated block header at the end")
                return
            if head[:4] == _PCAPNG_SHB:
                magic = read(4)
                if len(magic) < 4:
                    self._stop("truncated section header at the end")
                    return
                if struct.unpack("<I", magic)[0] == _PCAPNG_BYTE_ORDER:
                    endian = "<"
                elif struct.unpack(">I", magic)[0] == _PCAPNG_BYTE_ORDER:
                    endian = ">"
                else:
                    self._stop("section header with an unknown byte-order magic")
                    return
                block_type = _SHB_TYPE
                length = struct.unpack(endian + "I", head[4:8])[0]
                body_prefix = magic
            else:
                block_type, length = struct.unpack(endian + "II", head)
                body_prefix = b""
            if length < 12 or length % 4 or length > _MAX_BLOCK:
                self._stop(f"block of {length} bytes (corrupt length)")
                return
            body = body_prefix + read(length - 8 - len(body_prefix))
            if len(body) < length - 8:
                self._stop("truncated block at the end")
                return
            body = body[:-4]  # the trailing copy of the block length
            if block_type == _SHB_TYPE:
                interfaces = []
            elif block_type == _BLOCK_IDB:
                interfaces.append(_interface(body, endian))
            elif block_type in (_BLOCK_EPB, _BLOCK_PB):
                if len(body) < 20:
                    self._stop("packet block shorter than its fixed fields")
                    return
                if block_type == _BLOCK_EPB:
                    interface, high, low, caplen, _ = struct.unpack_from(endian + "IIIII", body)
                else:
                    interface, _drops, high, low, caplen, _ = struct.unpack_from(
                        endian + "HHIIII", body
                    )
                data = body[20 : 20 + caplen]
                if interface >= len(interfaces) or len(data) < caplen:
                    # One bad block: its length framing is intact, so read on.
                    self._on_skip(MALFORMED)
                    continue
                linktype, tick, offset = interfaces[interface]
                yield linktype, ((high << 32) | low) * tick + offset, data
            elif block_type == _BLOCK_SPB:
                self._on_skip(NO_TIMESTAMP)


def _interface(body: bytes, endian: str) -> tuple[int, float, int]:
    """(link type, seconds per timestamp tick, timestamp offset in seconds) of an IDB."""
    if len(body) < 8:
        return -1, 1e-6, 0
    linktype = struct.unpack_from(endian + "H", body)[0]
    tick = 1e-6
    offset = 0
    at = 8
    while at + 4 <= len(body):
        code, size = struct.unpack_from(endian + "HH", body, at)
        value = body[at + 4 : at + 4 + size]
        if code == 0:
            break
        if code == _OPT_TSRESOL and size >= 1:
            resolution = value[0]
            tick = 2.0 ** -(resolution & 0x7F) if resolution & 0x80 else 10.0**-resolution
        elif code == _OPT_TSOFFSET and size >= 8:
            offset = struct.unpack(endian + "q", value[:8])[0]
        at += 4 + ((size + 3) & ~3)
    return linktype, tick, offset


class PcapSource:
    """Replays a capture file into a sink, paced by its timestamps."""

    _STOP_CHECK_EVERY = 256
    """Frames between looks at the stop event when replaying flat out."""

    def __init__(
        self,
        path: Path,
        *,
        selection: FrameSelection = FrameSelection.PROBE,
        speed: float = 1.0,
        retime: bool = False,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        """Check that ``path`` is a readable capture (:class:`SourceError` if not).

        ``speed``: replay pace as a multiple of capture time (0: as fast as possible).
        ``retime``: stamp each frame with ``wall_clock()`` when it is replayed instead of
        its capture time, so that a replay looks live to the centre at any speed.
        """
        if speed < 0:
            raise ValueError("speed must be >= 0")
        with CaptureReader(path) as reader:
            if reader.linktype is not None and reader.linktype != LINKTYPE_IEEE802_11_RADIOTAP:
                raise SourceError(
                    f"{path} has link type {reader.linktype}; the agent needs 802.11 with "
                    f"radiotap ({LINKTYPE_IEEE802_11_RADIOTAP})"
                )
        self.path = path
        self.selection = selection
        self.speed = speed
        self.retime = retime
        self._wall_clock = wall_clock

    @property
    def description(self) -> str:
        return f"pcap:{self.path}"

    def run(self, sink: FrameSink, stop: threading.Event) -> None:
        """Replay every frame (or until ``stop``); skipped frames are counted by cause."""
        with CaptureReader(self.path, sink.skip) as reader:
            self._replay(reader.records(), sink, stop)

    def _replay(self, records: Iterator[Record], sink: FrameSink, stop: threading.Event) -> None:
        selection = self.selection
        speed = self.speed
        retime = self.retime
        wall_clock = self._wall_clock
        add = sink.add
        skip = sink.skip
        first_ts: float | None = None
        start = 0.0
        countdown = self._STOP_CHECK_EVERY
        for linktype, ts, data in records:
            if speed > 0:
                if first_ts is None:
                    first_ts, start = ts, time.monotonic()
                # Sleep only when more than a millisecond ahead: finer sleeps cost more
                # in wake-ups than they buy in timing.
                delay = start + (ts - first_ts) / speed - time.monotonic()
                if delay > 0.001 and stop.wait(delay):
                    return
            countdown -= 1
            if not countdown:
                # A replay that never needs to sleep (flat out, or behind) looks here.
                countdown = self._STOP_CHECK_EVERY
                if stop.is_set():
                    return
            result = classify(linktype, data, selection)
            if isinstance(result, str):
                skip(result)
            else:
                add(result[0], result[1], wall_clock() if retime else ts)


def open_source(argument: str, settings: AgentSettings) -> PcapSource:
    """``pcap:FILE`` with the settings' frame selection, speed and retiming."""
    return PcapSource(
        Path(argument),
        selection=settings.frames,
        speed=settings.speed,
        retime=settings.retime,
    )
