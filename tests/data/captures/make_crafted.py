"""Writes crafted.pcap: real 802.11 frames behind edge-case radiotap headers.

The 802.11 part of every frame is the first probe request of the real capture
probe-requests_sc6-61_2022-10-19_anonymized.pcap (or a data/RTS frame built from its
addresses); the radiotap headers exercise what the real captures do not: readings out of
[-120, 0] dBm, a failed FCS, the signal only in a later radiotap namespace (after a TSFT
and after a vendor namespace), truncated frames and an inconsistent header length.
tshark lists the result independently (make-listings.sh), and the tests compare the
agent's parser with that listing frame by frame.

Run from this directory: ``python make_crafted.py`` (standard library only).
"""

from __future__ import annotations

import struct
from pathlib import Path

HERE = Path(__file__).parent
REAL = HERE / "probe-requests_sc6-61_2022-10-19_anonymized.pcap"
BASE_TS = 1_700_000_000


def first_probe_request() -> bytes:
    """The 802.11 bytes (after radiotap) of the first frame of the real capture."""
    raw = REAL.read_bytes()
    caplen = struct.unpack_from("<I", raw, 24 + 8)[0]
    frame = raw[24 + 16 : 24 + 16 + caplen]
    it_len = struct.unpack_from("<H", frame, 2)[0]
    return frame[it_len:]


def radiotap(words: list[int], fields: bytes) -> bytes:
    """A radiotap header: version 0, the presence words, then pre-aligned field bytes."""
    length = 4 + 4 * len(words) + len(fields)
    bitmaps = b"".join(struct.pack("<I", w) for w in words)
    return struct.pack("<BBH", 0, 0, length) + bitmaps + fields


def frames() -> list[tuple[str, bytes]]:
    probe = first_probe_request()
    sa = probe[10:16]
    bssid = probe[16:22]
    # To-DS data: addr1 BSSID, addr2 the station, addr3 BSSID; an LLC/SNAP header with
    # the IEEE local experimental EtherType and four payload bytes.
    llc = b"\xaa\xaa\x03\x00\x00\x00\x88\xb5" + b"\x00" * 4
    data_frame = bytes([0x08, 0x01, 0, 0]) + bssid + sa + bssid + b"\x10\x00" + llc
    rts = bytes([0xB4, 0x00, 0x20, 0x01]) + bssid + sa
    channel = struct.pack("<HH", 2412, 0x00A0)
    s8 = struct.Struct("<b").pack
    out: list[tuple[str, bytes]] = []
    # 1. +15 dBm: an impossible reading (seen in a public capture).
    out.append(("plus15", radiotap([0x0000002A], b"\x00\x00" + channel + s8(15)) + probe))
    # 2. -128 dBm: below the range some drivers use as "no reading".
    out.append(("minus128", radiotap([0x0000002A], b"\x00\x00" + channel + s8(-128)) + probe))
    # 3. Flags with bad FCS (0x40) and FCS present (0x10); FCS bytes appended.
    out.append(("badfcs", radiotap([0x00000022], b"\x50" + s8(-50)) + probe + b"\x00\x00\x00\x00"))
    # 4. Good FCS flag, signal -50 (the control case for 3).
    out.append(("goodfcs", radiotap([0x00000022], b"\x10" + s8(-50)) + probe + b"\x12\x34\x56\x78"))
    # 5. Signal only in the second radiotap namespace; the first has TSFT (8-aligned)
    #    and Flags. Header: 4 + 2 words (8) = 12, pad to 16, TSFT 16..24, Flags 24,
    #    signal 25.
    words = [(1 << 0) | (1 << 1) | (1 << 29) | (1 << 31), 1 << 5]
    fields = b"\x00" * 4 + struct.pack("<Q", 123456789) + b"\x00" + s8(-61)
    out.append(("second_namespace", radiotap(words, fields) + probe))
    # 6. A vendor namespace between the first and the signal-carrying namespace.
    #    Words: [Flags | vendor-next | ext], [radiotap-next | ext], [signal]; data at 16:
    #    Flags 16, pad to 18, vendor OUI(3) subns(1) skip_length=5 (u16) 18..24, vendor
    #    data 24..29, signal 29.
    words = [(1 << 1) | (1 << 30) | (1 << 31), (1 << 29) | (1 << 31), 1 << 5]
    fields = b"\x00" + b"\x00" + b"\x00\x11\x22" + b"\x01" + struct.pack("<H", 5) + b"\xee" * 5
    out.append(("vendor_namespace", radiotap(words, fields + s8(-72)) + probe))
    # 7. A data frame (type 2) heard at -44 dBm: an observation with --frames all only.
    out.append(("data", radiotap([0x00000020], s8(-44)) + data_frame))
    # 8. An RTS (control, with a transmitter) at -47 dBm.
    out.append(("rts", radiotap([0x00000020], s8(-47)) + rts))
    # 9. A probe request without any signal field.
    out.append(("no_signal", radiotap([0x00000008], channel) + probe))
    # 10. The 802.11 header cut inside addr2.
    out.append(("cut_addr2", radiotap([0x00000020], s8(-40)) + probe[:13]))
    # 11. it_len larger than the frame.
    header = bytearray(radiotap([0x00000020], s8(-40)))
    header[2:4] = struct.pack("<H", 200)
    out.append(("it_len_too_big", bytes(header) + probe[:20]))
    # 12. The minimum legal radiotap header with signal, then a probe request: the
    #     common case in its shortest form.
    out.append(("minimal", radiotap([0x00000020], s8(-120)) + probe))
    # 13. 0 dBm: the top of the accepted range.
    out.append(("zero_dbm", radiotap([0x00000020], s8(0)) + probe))
    return out


def main() -> None:
    records = []
    for index, (_name, frame) in enumerate(frames()):
        records.append(struct.pack("<IIII", BASE_TS + index, 250_000, len(frame), len(frame)))
        records.append(frame)
    header = struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 127)
    (HERE / "crafted.pcap").write_bytes(header + b"".join(records))


if __name__ == "__main__":
    main()
