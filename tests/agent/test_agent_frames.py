"""The capture reader and frame parser against tshark's listing of real captures, frame
by frame, and against scapy's own reader; and never a crash on damaged input."""

from __future__ import annotations

import struct
import threading
from collections import Counter
from pathlib import Path

import pytest
from agent_support import (
    ALL_CAPTURES,
    BIG,
    CRAFTED,
    EXTHDR,
    ListingRow,
    expected_from_listing,
    header_malformed,
    load_listing,
    same_heard,
)
from hypothesis import given
from hypothesis import strategies as st

from ap_agent.frames import (
    LINKTYPE_IEEE802_11,
    LINKTYPE_IEEE802_11_RADIOTAP,
    MALFORMED,
    NO_RADIOTAP,
    SKIP_CAUSES,
    Dissected,
    FrameSelection,
    classify,
    dissect,
)
from ap_agent.publisher import Batcher
from ap_agent.sources.base import SourceError
from ap_agent.sources.pcap import CaptureReader, PcapSource, Record


def read_all(path: Path) -> tuple[list[Record], list[str]]:
    skipped: list[str] = []
    with CaptureReader(path, skipped.append) as reader:
        return list(reader.records()), skipped


def replay(path: Path, selection: FrameSelection) -> Batcher:
    sink = Batcher(max_batch=1_000_000, buffer_batches=1)
    PcapSource(path, selection=selection, speed=0).run(sink, threading.Event())
    return sink


def current(sink: Batcher) -> list[tuple[str, float, float]]:
    sink.cut()
    batch = sink.take()
    return [] if batch is None else batch.obs


def test_the_committed_captures_are_all_listed() -> None:
    names = {p.name for p in ALL_CAPTURES}
    assert {
        "probe-requests_sc6-61_2022-10-19_anonymized.pcap",
        "tcpdump_ieee802.11_exthdr.pcap",
        "tcpdump_ieee802.11_exthdr.pcapng",
        "tcpdump_ieee802.11_exthdr.nsec.pcap",
        "tcpdump_ieee802.11_meshid.pcap",
        "tcpdump_ieee802.11_meshid.nsec.pcapng",
        "crafted.pcap",
    } <= names
    for path in ALL_CAPTURES:
        assert path.with_name(path.name + ".tshark.tsv").is_file()


@pytest.mark.parametrize("capture", ALL_CAPTURES, ids=lambda p: p.name)
def test_every_frame_parses_as_tshark_lists_it(capture: Path) -> None:
    records, skipped = read_all(capture)
    rows = load_listing(capture)
    assert skipped == []
    assert len(records) == len(rows)
    for (linktype, ts, data), row in zip(records, rows, strict=True):
        assert linktype == LINKTYPE_IEEE802_11_RADIOTAP
        assert abs(ts - row.time) < 1e-6, row
        frame = dissect(data)
        if header_malformed(row):
            assert frame == MALFORMED, row
            continue
        assert isinstance(frame, Dissected), (row, frame)
        assert_same_frame(frame, row)


def assert_same_frame(frame: Dissected, row: ListingRow) -> None:
    assert (frame.fc_type << 4 | frame.fc_subtype) == row.type_subtype, row
    assert frame.transmitter == row.ta, row
    if frame.fc_type == 0:
        assert frame.transmitter == row.sa, row  # management frames: SA is the transmitter
    assert frame.signal_dbm == (row.signals[0] if row.signals else None), row
    assert frame.bad_fcs == bool(row.bad_fcs), row


@pytest.mark.parametrize("selection", list(FrameSelection), ids=str)
@pytest.mark.parametrize("capture", ALL_CAPTURES, ids=lambda p: p.name)
def test_replay_publishes_exactly_what_the_listing_says(
    capture: Path, selection: FrameSelection
) -> None:
    want, want_skipped = expected_from_listing(load_listing(capture), selection.value)
    sink = replay(capture, selection)
    got = current(sink)
    assert same_heard(got, want)
    counts = sink.counts()
    skipped = Counter({k.removeprefix("skipped."): v for k, v in counts.items() if "skipped." in k})
    assert skipped == want_skipped
    assert counts["observations"] == len(want)


def test_the_big_capture_in_numbers() -> None:
    sink = replay(BIG, FrameSelection.PROBE)
    got = current(sink)
    assert len(got) == 8375
    assert min(r for _, r, _ in got) == -99
    assert max(r for _, r, _ in got) == -33
    assert sink.counts()["observations"] == 8375


def test_crafted_edge_cases_count_by_cause() -> None:
    sink = replay(CRAFTED, FrameSelection.ALL)
    counts = sink.counts()
    assert counts["skipped.rssi_out_of_range"] == 2  # +15 and -128 dBm
    assert counts["skipped.bad_fcs"] == 1
    assert counts["skipped.no_signal"] == 1
    assert counts["skipped.malformed"] == 2  # addr2 cut short; it_len beyond the frame
    rssi = sorted(r for _, r, _ in current(sink))
    assert rssi == [-120.0, -72.0, -61.0, -50.0, -47.0, -44.0, 0.0]


@pytest.mark.parametrize("capture", ALL_CAPTURES, ids=lambda p: p.name)
def test_reader_agrees_with_scapys_raw_reader(capture: Path) -> None:
    from scapy.utils import RawPcapReader

    records, _ = read_all(capture)
    with RawPcapReader(str(capture)) as theirs:
        their_records = list(theirs)
    assert len(records) == len(their_records)
    for (_linktype, ts, data), (their_data, meta) in zip(records, their_records, strict=True):
        assert data == their_data
        if hasattr(meta, "tshigh"):  # pcapng: (tshigh, tslow) in units of tsresol
            their_ts = ((meta.tshigh << 32) | meta.tslow) / meta.tsresol
        else:
            their_ts = meta.sec + meta.usec / (1e9 if "nsec" in capture.name else 1e6)
        assert abs(ts - their_ts) < 1e-6


def test_big_endian_pcap_reads_the_same(tmp_path: Path) -> None:
    records, _ = read_all(EXTHDR)
    raw = EXTHDR.read_bytes()
    swapped = bytearray(struct.pack(">IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 127))
    at = 24
    while at < len(raw):
        sec, usec, caplen, wirelen = struct.unpack_from("<IIII", raw, at)
        swapped += struct.pack(">IIII", sec, usec, caplen, wirelen)
        swapped += raw[at + 16 : at + 16 + caplen]
        at += 16 + caplen
    path = tmp_path / "big-endian.pcap"
    path.write_bytes(bytes(swapped))
    assert read_all(path) == (records, [])


def test_a_truncated_capture_delivers_what_precedes_the_cut(tmp_path: Path) -> None:
    raw = BIG.read_bytes()
    path = tmp_path / "cut.pcap"
    path.write_bytes(raw[: len(raw) // 2])
    records, skipped = read_all(path)
    full, _ = read_all(BIG)
    assert records == full[: len(records)]
    assert len(records) > 4000
    assert skipped == [MALFORMED]
    sink = replay(path, FrameSelection.PROBE)
    assert sink.counts()["skipped.malformed"] == 1
    assert sink.counts()["observations"] == len(records)


def test_a_corrupt_record_length_stops_reading_with_a_count(tmp_path: Path) -> None:
    raw = bytearray(EXTHDR.read_bytes())
    first_caplen = struct.unpack_from("<I", raw, 24 + 8)[0]
    second = 24 + 16 + first_caplen
    struct.pack_into("<I", raw, second + 8, 0x7FFFFFFF)
    path = tmp_path / "corrupt.pcap"
    path.write_bytes(bytes(raw))
    records, skipped = read_all(path)
    assert len(records) == 1
    assert skipped == [MALFORMED]


def test_pcapng_damaged_block_is_skipped_and_reading_goes_on(tmp_path: Path) -> None:
    pcapng = EXTHDR.with_suffix(".pcapng")
    raw = bytearray(pcapng.read_bytes())
    good, _ = read_all(pcapng)
    # Find the first Enhanced Packet Block and point it at an interface that does not exist.
    at = 0
    while True:
        block_type, length = struct.unpack_from("<II", raw, at)
        if block_type == 6:
            struct.pack_into("<I", raw, at + 8, 7)
            break
        at += length
    path = tmp_path / "bad-block.pcapng"
    path.write_bytes(bytes(raw))
    records, skipped = read_all(path)
    assert skipped == [MALFORMED]
    assert records == good[1:]


def test_not_a_capture_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("hello, this is not a capture file at all")
    with pytest.raises(SourceError, match="not a pcap or pcapng file"):
        PcapSource(path)
    with pytest.raises(SourceError, match="cannot read"):
        PcapSource(tmp_path / "missing.pcap")


def test_a_capture_without_radiotap_is_refused(tmp_path: Path) -> None:
    raw = bytearray(EXTHDR.read_bytes())
    struct.pack_into("<I", raw, 20, LINKTYPE_IEEE802_11)
    path = tmp_path / "no-radiotap.pcap"
    path.write_bytes(bytes(raw))
    with pytest.raises(SourceError, match="link type 105"):
        PcapSource(path)


def test_frames_of_other_link_types_count_as_without_radiotap() -> None:
    records, _ = read_all(EXTHDR)
    assert classify(LINKTYPE_IEEE802_11, records[0][2], FrameSelection.ALL) == NO_RADIOTAP


def _real_frames() -> list[bytes]:
    frames: list[bytes] = []
    for capture in (EXTHDR, CRAFTED, EXTHDR.with_name("tcpdump_ieee802.11_meshid.pcap")):
        frames += [data for _, _, data in read_all(capture)[0]]
    return frames


REAL_FRAMES = _real_frames()


@given(st.binary(max_size=300), st.sampled_from(list(FrameSelection)))
def test_arbitrary_bytes_never_crash_the_parser(data: bytes, selection: FrameSelection) -> None:
    result = classify(LINKTYPE_IEEE802_11_RADIOTAP, data, selection)
    assert result in SKIP_CAUSES or (isinstance(result, tuple) and len(result) == 2)


@given(
    st.sampled_from(REAL_FRAMES),
    st.lists(st.tuples(st.integers(0, 400), st.integers(0, 255)), max_size=6),
    st.integers(0, 400),
)
def test_damaged_real_frames_never_crash_the_parser(
    frame: bytes, flips: list[tuple[int, int]], cut: int
) -> None:
    damaged = bytearray(frame)
    for at, value in flips:
        if at < len(damaged):
            damaged[at] = value
    result = classify(LINKTYPE_IEEE802_11_RADIOTAP, bytes(damaged[:cut]), FrameSelection.ALL)
    if isinstance(result, tuple):
        mac, signal = result
        assert len(mac) == 17
        assert -128 <= signal <= 127
    else:
        assert result in SKIP_CAUSES


@given(st.binary(max_size=2000))
def test_arbitrary_files_never_crash_the_reader(data: bytes) -> None:
    import tempfile

    for magic in (b"\xd4\xc3\xb2\xa1", b"\x0a\x0d\x0d\x0a"):
        with tempfile.NamedTemporaryFile(suffix=".pcap") as file:
            file.write(magic + data)
            file.flush()
            try:
                reader = CaptureReader(Path(file.name))
            except SourceError:
                continue
            with reader:
                for linktype, ts, frame in reader.records():
                    assert isinstance(linktype, int)
                    assert isinstance(ts, float)
                    assert isinstance(frame, bytes)
