"""A focused parser for 802.11 frames behind a radiotap header: transmitter and dBm signal.

The agent needs three things from each captured frame: its type (to select probe
requests, management frames or all frames), its transmitter address (802.11 ``addr2``)
and the radiotap "dBm antenna signal". This module reads exactly those, straight from
the bytes, instead of dissecting every field as scapy does (about 1,600 frames/s here,
against several hundred thousand for this parser: ``bench/bench_pcap.py``).

Nothing here raises on bad input: :func:`dissect` returns a :class:`Dissected` frame or
a skip cause (a short string, one of :data:`SKIP_CAUSES`), so a capture full of damaged
frames costs counters, never the agent.

Radiotap layout (https://www.radiotap.org): ``it_version`` (u8, 0), ``it_pad`` (u8),
``it_len`` (u16 LE, whole header), then presence bitmaps (u32 LE) chained by bit 31;
bits 29 and 30 of a bitmap say the next one starts a new radiotap or vendor namespace.
Field data follows the bitmaps, each field aligned to its natural size relative to the
start of the header. The combined signal is the first "dBm antenna signal" (bit 5,
s8); later radiotap namespaces repeat it per antenna, as tshark's comma-separated
``radiotap.dbm_antsignal`` shows.
"""

from __future__ import annotations

import struct
from enum import StrEnum
from typing import Final, NamedTuple

LINKTYPE_IEEE802_11: Final = 105
"""pcap link type of bare 802.11 frames (no radio header, so no signal strength)."""
LINKTYPE_IEEE802_11_RADIOTAP: Final = 127
"""pcap link type of 802.11 frames behind a radiotap header."""

# -- skip causes (counter labels) -------------------------------------------------------

NO_RADIOTAP: Final = "no_radiotap"
"""The frame has no radiotap header (another link type, or not radiotap version 0)."""
MALFORMED: Final = "malformed"
"""Truncated or inconsistent radiotap or 802.11 header."""
RADIOTAP_UNSUPPORTED: Final = "radiotap_unsupported"
"""The signal could only be reached through radiotap fields this parser does not know."""
NOT_SELECTED: Final = "not_selected"
"""A frame type outside the selection (``--frames``)."""
NO_TRANSMITTER: Final = "no_transmitter"
"""A control frame that carries no transmitter address (ACK, CTS)."""
BAD_FCS: Final = "bad_fcs"
"""Radiotap flags say the frame check sequence failed: its addresses cannot be trusted."""
NO_SIGNAL: Final = "no_signal"
"""No dBm antenna signal in the radiotap header (for example, frames the AP sent)."""

SKIP_CAUSES: Final = (
    NO_RADIOTAP,
    MALFORMED,
    RADIOTAP_UNSUPPORTED,
    NOT_SELECTED,
    NO_TRANSMITTER,
    BAD_FCS,
    NO_SIGNAL,
)

# -- 802.11 frame control ---------------------------------------------------------------

TYPE_MANAGEMENT: Final = 0
TYPE_CONTROL: Final = 1
TYPE_DATA: Final = 2
SUBTYPE_PROBE_REQUEST: Final = 4

# Control subtypes whose addr2 is a transmitter address (IEEE 802.11-2020, 9.3.1):
# Trigger, TACK, Beamforming Report Poll, NDP Announcement, BlockAckReq, BlockAck,
# PS-Poll, RTS, CF-End, CF-End+CF-Ack. ACK and CTS carry only the receiver address; a
# Control Wrapper's addr2 belongs to the wrapped frame's layout, so it is left out.
_CONTROL_WITH_TA: Final = frozenset({2, 3, 4, 5, 8, 9, 10, 11, 14, 15})

_ADDR2_END: Final = 16
"""Bytes of 802.11 header up to the end of addr2: fc(2) duration(2) addr1(6) addr2(6)."""


class FrameSelection(StrEnum):
    """Which frames become observations (``--frames``)."""

    PROBE = "probe"
    """Probe requests only: what a vehicle's on-board unit or a phone sends unprompted."""
    MGMT = "mgmt"
    """Every management frame (probe requests, association, authentication, beacons...)."""
    ALL = "all"
    """Every frame that carries a transmitter address (management, data, most control)."""


class Dissected(NamedTuple):
    """What the agent reads from one radiotap frame."""

    fc_type: int
    """802.11 frame type: 0 management, 1 control, 2 data, 3 extension."""
    fc_subtype: int
    """802.11 frame subtype (4 is a probe request when ``fc_type`` is 0)."""
    transmitter: str | None
    """addr2, lower-case colon form; ``None`` for frames without one (ACK, CTS)."""
    signal_dbm: int | None
    """First radiotap dBm antenna signal, dBm, as captured (not range-checked)."""
    bad_fcs: bool
    """Radiotap flags mark a failed frame check sequence."""


# -- radiotap ---------------------------------------------------------------------------

# (alignment, size) in bytes of the radiotap-namespace fields by presence bit 0..27.
# Bit 28 starts TLVs (the rest of the header); 29..31 are namespace and extension bits.
_RADIOTAP_FIELDS: Final[tuple[tuple[int, int], ...]] = (
    (8, 8),  # 0 TSFT
    (1, 1),  # 1 Flags
    (1, 1),  # 2 Rate
    (2, 4),  # 3 Channel
    (1, 2),  # 4 FHSS
    (1, 1),  # 5 dBm antenna signal
    (1, 1),  # 6 dBm antenna noise
    (2, 2),  # 7 Lock quality
    (2, 2),  # 8 TX attenuation
    (2, 2),  # 9 dB TX attenuation
    (1, 1),  # 10 dBm TX power
    (1, 1),  # 11 Antenna
    (1, 1),  # 12 dB antenna signal
    (1, 1),  # 13 dB antenna noise
    (2, 2),  # 14 RX flags
    (2, 2),  # 15 TX flags
    (1, 1),  # 16 RTS retries
    (1, 1),  # 17 data retries
    (4, 8),  # 18 XChannel
    (1, 3),  # 19 MCS
    (4, 8),  # 20 A-MPDU status
    (2, 12),  # 21 VHT
    (8, 12),  # 22 timestamp
    (2, 12),  # 23 HE
    (2, 12),  # 24 HE-MU
    (2, 6),  # 25 HE-MU-other-user
    (1, 1),  # 26 0-length PSDU
    (2, 4),  # 27 L-SIG
)
_BIT_TLV: Final = 28
_BIT_RADIOTAP_NS: Final = 1 << 29
_BIT_VENDOR_NS: Final = 1 << 30
_BIT_EXT: Final = 1 << 31
_FLAGS_BAD_FCS: Final = 0x40
_FIELD_SIGNAL: Final = 5
_FIELD_FLAGS: Final = 1

_HEADER = struct.Struct("<BxHI")
_U16 = struct.Struct("<H")


def _fast_offsets(residue: int) -> tuple[tuple[int, int], ...]:
    """For each combination of presence bits 0..4: (offset of Flags, offset of signal).

    Offsets are relative to where field data begins, for data beginning at an offset
    congruent to ``residue`` modulo 8 (alignment depends on nothing else); Flags' offset
    is -1 when it is absent. Precomputed because bits 0..4 are all that precede the
    signal in the first namespace, which is where nearly every driver puts it.
    """
    table = []
    for bits in range(32):
        offset = residue
        flags_at = -1
        for bit in range(5):
            if bits & (1 << bit):
                align, size = _RADIOTAP_FIELDS[bit]
                offset = (offset + align - 1) & -align
                if bit == _FIELD_FLAGS:
                    flags_at = offset - residue
                offset += size
        table.append((flags_at, offset - residue))
    return tuple(table)


# Field data starts at 4 + 4 * (number of bitmaps), so at 0 or 4 modulo 8.
_FAST_BY_RESIDUE: Final = {0: _fast_offsets(0), 4: _fast_offsets(4)}


def _walk_radiotap(data: bytes, words: list[int], start: int, it_len: int) -> tuple[int, int]:
    """Locate Flags and signal by walking every namespace: ``(flags_at, signal_at)``.

    Offsets are -1 when absent; ``signal_at`` is -2 when the walk met a field it cannot
    size, -3 when the header is inconsistent (field data beyond ``it_len``).
    """
    offset = start
    flags_at = -1
    in_radiotap = True
    new_namespace = True
    for word in words:
        if in_radiotap:
            if new_namespace is False and word & 0x1FFFFFFF:
                # Bits 32 and up of the radiotap namespace are undefined: cannot size them.
                return flags_at, -2
            for bit in range(_BIT_TLV + 1):
                if not word & (1 << bit):
                    continue
                if bit == _BIT_TLV:
                    return flags_at, -2
                align, size = _RADIOTAP_FIELDS[bit]
                offset = (offset + align - 1) & -align
                if offset + size > it_len:
                    return flags_at, -3
                if bit == _FIELD_FLAGS and flags_at < 0:
                    flags_at = offset
                elif bit == _FIELD_SIGNAL:
                    return flags_at, offset
                offset += size
        elif new_namespace:
            # Vendor namespace: OUI(3) sub_namespace(1) skip_length(u16), then its data.
            offset = (offset + 1) & -2
            if offset + 6 > it_len:
                return flags_at, -3
            offset += 6 + _U16.unpack_from(data, offset + 4)[0]
        if word & _BIT_RADIOTAP_NS:
            in_radiotap, new_namespace = True, True
        elif word & _BIT_VENDOR_NS:
            in_radiotap, new_namespace = False, True
        else:
            new_namespace = False
    return flags_at, -1


def dissect(data: bytes) -> Dissected | str:
    """Read type, transmitter, signal and FCS status of one radiotap frame.

    ``data`` is a whole captured frame, radiotap header first. Returns the frame, or a
    skip cause: :data:`NO_RADIOTAP`, :data:`MALFORMED` or :data:`RADIOTAP_UNSUPPORTED`.
    A missing signal or transmitter is reported in the result, not as a cause, so that
    :func:`select` can count frames outside the selection first.
    """
    size = len(data)
    if size < 8:
        return MALFORMED
    version, it_len, word = _HEADER.unpack_from(data)
    if version != 0:
        return NO_RADIOTAP
    if it_len < 8 or it_len > size:
        return MALFORMED
    words = [word]
    offset = 4
    while word & _BIT_EXT:
        offset += 4
        if offset + 4 > it_len:
            return MALFORMED
        word = int.from_bytes(data[offset : offset + 4], "little")
        words.append(word)
    start = offset + 4
    first = words[0]
    flags_rel, signal_rel = _FAST_BY_RESIDUE[start & 7][first & 0x1F]
    flags_at = start + flags_rel if flags_rel >= 0 else -1
    if first & (1 << _FIELD_SIGNAL):
        signal_at = start + signal_rel
        if signal_at >= it_len:
            return MALFORMED
    elif any(w & _BIT_RADIOTAP_NS for w in words[:-1]):
        # A later radiotap namespace may carry the signal: walk everything before it.
        flags_at, signal_at = _walk_radiotap(data, words, start, it_len)
        if signal_at == -2:
            return RADIOTAP_UNSUPPORTED
        if signal_at == -3:
            return MALFORMED
    else:
        signal_at = -1
    if flags_at >= it_len:
        return MALFORMED

    if size < it_len + 2:
        return MALFORMED
    fc = data[it_len]
    fc_type = (fc >> 2) & 0x3
    fc_subtype = fc >> 4
    if fc & 0x3:
        # Protocol version other than 0: not a frame this parser (or tshark) can read.
        return MALFORMED
    if fc_type in (TYPE_MANAGEMENT, TYPE_DATA) or (
        fc_type == TYPE_CONTROL and fc_subtype in _CONTROL_WITH_TA
    ):
        if size < it_len + _ADDR2_END:
            return MALFORMED
        transmitter: str | None = data[it_len + 10 : it_len + 16].hex(":")
    else:
        transmitter = None
    signal = None
    if signal_at >= 0:
        signal = data[signal_at]
        if signal > 127:
            signal -= 256
    bad_fcs = flags_at >= 0 and bool(data[flags_at] & _FLAGS_BAD_FCS)
    return Dissected(fc_type, fc_subtype, transmitter, signal, bad_fcs)


def select(frame: Dissected, selection: FrameSelection) -> tuple[str, int] | str:
    """``(transmitter, signal_dbm)`` of a dissected frame, or why it is skipped.

    Causes, in the order they are checked: :data:`NOT_SELECTED`, :data:`NO_TRANSMITTER`,
    :data:`BAD_FCS`, :data:`NO_SIGNAL`. The signal is not range-checked here: that is
    the sink's job, the same for every source.
    """
    if selection is FrameSelection.PROBE:
        if frame.fc_type != TYPE_MANAGEMENT or frame.fc_subtype != SUBTYPE_PROBE_REQUEST:
            return NOT_SELECTED
    elif selection is FrameSelection.MGMT and frame.fc_type != TYPE_MANAGEMENT:
        return NOT_SELECTED
    transmitter = frame.transmitter
    if transmitter is None:
        return NO_TRANSMITTER
    if frame.bad_fcs:
        return BAD_FCS
    signal = frame.signal_dbm
    if signal is None:
        return NO_SIGNAL
    return transmitter, signal


def classify(linktype: int, data: bytes, selection: FrameSelection) -> tuple[str, int] | str:
    """One captured frame to ``(transmitter, signal_dbm)`` or a skip cause.

    The single entry point both the pcap and the live source use.
    """
    if linktype != LINKTYPE_IEEE802_11_RADIOTAP:
        return NO_RADIOTAP
    frame = dissect(data)
    if isinstance(frame, str):
        return frame
    return select(frame, selection)
