"""How fast the agent turns a capture into observations, on one core.

Usage: ``.venv/bin/python bench/bench_pcap.py [--capture FILE] [--repeat N]``

Measures, on the big real capture by default (8,375 radiotap probe requests), the best of
``--repeat`` runs of:

- ``read``: the capture reader alone (:class:`ap_agent.sources.pcap.CaptureReader`);
- ``read+parse``: reader and frame parser (:func:`ap_agent.frames.classify`): the
  figure the issue asks to be at least 100,000 frames/s;
- ``pcap source``: the whole replay path at ``--speed 0`` into the batcher (range
  checks, batching), as the agent runs it;
- ``scapy raw+parse``: scapy's ``RawPcapReader`` feeding the same parser;
- ``scapy dissect``: scapy's full dissection (``rdpcap``, then the transmitter and the
  signal read from the dissected layers), on the first 2,000 frames.

Exits 1 when ``read+parse`` is under 100,000 frames/s.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from ap_agent.frames import FrameSelection, classify
from ap_agent.publisher import Batcher
from ap_agent.sources.pcap import CaptureReader, PcapSource

ROOT = Path(__file__).resolve().parents[1]
BIG = ROOT / "tests/data/captures/probe-requests_sc6-61_2022-10-19_anonymized.pcap"
REQUIRED = 100_000


def best_rate(run: Callable[[], int], repeat: int) -> float:
    """Frames per second of the fastest of ``repeat`` runs (each returns its frame count)."""
    best = 0.0
    for _ in range(repeat):
        started = time.perf_counter()
        frames = run()
        best = max(best, frames / (time.perf_counter() - started))
    return best


def read_only(path: Path) -> int:
    with CaptureReader(path) as reader:
        return sum(1 for _ in reader.records())


def read_and_parse(path: Path) -> int:
    selection = FrameSelection.PROBE
    frames = 0
    with CaptureReader(path) as reader:
        for linktype, _ts, data in reader.records():
            classify(linktype, data, selection)
            frames += 1
    return frames


def pcap_source(path: Path) -> int:
    sink = Batcher(max_batch=200, buffer_batches=1_000_000)
    PcapSource(path, speed=0).run(sink, threading.Event())
    counts = sink.counts()
    return counts["observations"] + sum(v for k, v in counts.items() if "skipped." in k)


def scapy_raw_and_parse(path: Path) -> int:
    from scapy.utils import RawPcapReader

    frames = 0
    with RawPcapReader(str(path)) as reader:
        for data, meta in reader:
            # pcapng metadata carries each frame's link type; classic pcap has one.
            linktype = getattr(meta, "linktype", None) or reader.linktype
            classify(linktype, data, FrameSelection.PROBE)
            frames += 1
    return frames


def scapy_dissect(path: Path, count: int) -> int:
    from scapy.layers.dot11 import Dot11, RadioTap
    from scapy.utils import rdpcap

    packets = rdpcap(str(path), count=count)
    for packet in packets:
        _ = packet[Dot11].addr2, packet[RadioTap].dBm_AntSignal
    return len(packets)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--capture", type=Path, default=BIG)
    parser.add_argument("--repeat", type=int, default=10)
    args = parser.parse_args()
    path: Path = args.capture
    frames = read_only(path)
    print(f"{path.name}: {frames} frames, best of {args.repeat} runs, one core")
    rows = [
        ("read", best_rate(lambda: read_only(path), args.repeat)),
        ("read+parse", best_rate(lambda: read_and_parse(path), args.repeat)),
        ("pcap source", best_rate(lambda: pcap_source(path), args.repeat)),
        ("scapy raw+parse", best_rate(lambda: scapy_raw_and_parse(path), args.repeat)),
        ("scapy dissect", best_rate(lambda: scapy_dissect(path, 2000), 1)),
    ]
    for name, rate in rows:
        print(f"  {name:16} {rate:>12,.0f} frames/s")
    parse_rate = dict(rows)["read+parse"]
    if parse_rate < REQUIRED:
        print(f"read+parse is under {REQUIRED:,} frames/s", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
