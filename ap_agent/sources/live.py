"""``live:IFACE``: capture on a monitor-mode interface with scapy's ``AsyncSniffer``.

scapy's sockets normally dissect every frame (about 1,600 frames/s here, too slow for a
busy roadside); the sockets below hand the sniffer the raw bytes instead, and each frame
goes through the same parser as a pcap replay (:func:`ap_agent.frames.classify`).

The sniffer can also be given a capture file instead of an interface
(:meth:`LiveSource.from_file`): the same sniffer thread, callback and parser read it, so
the live path is tested on real captures without a radio.

Needs scapy (the ``live`` extra) and, for an interface, the right to open a packet
socket (root or CAP_NET_RAW). The interface must already be in monitor mode with
radiotap headers (``iw dev wlan1 set type monitor``): the agent checks, it does not
reconfigure the radio.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from scapy.arch.linux import L2ListenSocket
from scapy.data import MTU
from scapy.error import Scapy_Exception
from scapy.sendrecv import AsyncSniffer

from ap_agent.frames import LINKTYPE_IEEE802_11_RADIOTAP, MALFORMED, FrameSelection, classify
from ap_agent.sources.base import FrameSink, SourceError
from ap_agent.sources.pcap import CaptureReader, Record

if TYPE_CHECKING:
    from ap_agent.settings import AgentSettings

log = logging.getLogger(__name__)

ARPHRD_IEEE80211_RADIOTAP: Final = 803
"""Linux hardware type of a monitor-mode interface that prepends radiotap headers."""

_JOIN_POLL: Final = 0.2
"""Seconds between looks at the stop event while the sniffer runs."""


class _Captured:
    """What the sockets below hand to the sniffer: raw bytes, not a dissected packet.

    The sniffer only sets ``sniffed_on`` and passes the object to the callback.
    """

    __slots__ = ("data", "linktype", "sniffed_on", "time")

    def __init__(self, linktype: int, ts: float, data: bytes) -> None:
        self.linktype = linktype
        self.time = ts
        self.data = data
        self.sniffed_on: Any = None


class _RawInterfaceSocket(L2ListenSocket):
    """A packet socket on one interface that does not dissect what it receives."""

    # The sniffer only sets ``sniffed_on`` on what recv returns and passes it to the
    # callback, so a plain object can stand in for scapy's Packet.
    def recv(self, x: int = MTU, **_kwargs: Any) -> _Captured | None:  # type: ignore[override]
        _cls, data, ts = self.recv_raw(x)
        if not data:
            return None
        # recv_raw falls back to the socket's last-packet time; wall time if even that
        # is missing.
        return _Captured(LINKTYPE_IEEE802_11_RADIOTAP, time.time() if ts is None else ts, data)


class _CaptureFileSocket:
    """A capture file posing as a scapy socket (always readable; EOFError at its end)."""

    nonblocking_socket = True
    iface = None

    def __init__(self, reader: CaptureReader) -> None:
        self._reader = reader
        self._records: Iterator[Record] = reader.records()

    @staticmethod
    def select(sockets: list[Any], _remain: float | None = None) -> list[Any]:
        return sockets

    def recv(self, _x: int = MTU) -> _Captured:
        try:
            linktype, ts, data = next(self._records)
        except StopIteration:
            raise EOFError from None
        return _Captured(linktype, ts, data)

    def close(self) -> None:
        self._reader.close()


class LiveSource:
    """Frames from a sniffer thread, parsed as they arrive, into the sink."""

    def __init__(
        self,
        selection: FrameSelection,
        *,
        interface_socket: _RawInterfaceSocket | None = None,
        capture_file: Path | None = None,
    ) -> None:
        """Exactly one of an opened interface socket (:meth:`open_interface`) or a
        capture file (:meth:`from_file`)."""
        if (interface_socket is None) == (capture_file is None):
            raise ValueError("give exactly one of interface_socket and capture_file")
        self.selection = selection
        self._interface_socket = interface_socket
        self._capture_file = capture_file
        if interface_socket is not None:
            self._description = f"live:{interface_socket.iface}"
        else:
            self._description = f"live-file:{capture_file}"

    @classmethod
    def open_interface(cls, iface: str, selection: FrameSelection) -> LiveSource:
        """Open a packet socket on ``iface``; :class:`SourceError` if unusable."""
        # scapy warns on stderr about link types it cannot dissect (a monitor interface
        # it does not know, or the wrong interface): the check below says it in one line.
        scapy_log = logging.getLogger("scapy.runtime")
        level = scapy_log.level
        scapy_log.setLevel(logging.ERROR)
        try:
            sock = _RawInterfaceSocket(iface=iface)
        except OSError as exc:
            raise SourceError(f"cannot capture on {iface}: {exc.strerror or exc}") from None
        except (Scapy_Exception, ValueError) as exc:
            raise SourceError(f"cannot capture on {iface}: {exc}") from None
        finally:
            scapy_log.setLevel(level)
        hardware_type = sock.ins.getsockname()[3]
        if hardware_type != ARPHRD_IEEE80211_RADIOTAP:
            sock.close()
            raise SourceError(
                f"{iface} is not a monitor-mode interface with radiotap headers "
                f"(hardware type {hardware_type}, needs {ARPHRD_IEEE80211_RADIOTAP})"
            )
        return cls(selection, interface_socket=sock)

    @classmethod
    def from_file(cls, path: Path, selection: FrameSelection) -> LiveSource:
        """The live path reading a capture file instead of an interface (for tests).

        :class:`SourceError` if ``path`` is not a readable capture.
        """
        CaptureReader(path).close()
        return cls(selection, capture_file=path)

    @property
    def description(self) -> str:
        return self._description

    def run(self, sink: FrameSink, stop: threading.Event) -> None:
        """Sniff until ``stop`` (or, for a file, its end); frames are parsed on the
        sniffer's thread and handed to ``sink`` there."""
        selection = self.selection
        add = sink.add
        skip = sink.skip

        def on_frame(captured: _Captured) -> None:
            try:
                result = classify(captured.linktype, captured.data, selection)
            except Exception:  # the parser is total; this only guards the agent's life
                log.exception("frame parser failed on a %d-byte frame", len(captured.data))
                skip(MALFORMED)
                return
            if isinstance(result, str):
                skip(result)
            else:
                add(result[0], result[1], captured.time)

        opened: _RawInterfaceSocket | _CaptureFileSocket
        if self._interface_socket is not None:
            opened = self._interface_socket
        else:
            assert self._capture_file is not None
            opened = _CaptureFileSocket(CaptureReader(self._capture_file, skip))
        sniffer = AsyncSniffer(opened_socket=opened, prn=on_frame, store=False)
        sniffer.start()
        try:
            while sniffer.thread is not None and sniffer.thread.is_alive():
                if stop.wait(_JOIN_POLL):
                    break
        finally:
            if sniffer.running:
                try:
                    sniffer.stop(join=False)
                except Scapy_Exception as exc:
                    log.debug("sniffer already stopping: %s", exc)
            if sniffer.thread is not None:
                sniffer.thread.join()
            opened.close()
        if sniffer.exception is not None:
            raise SourceError(f"{self._description}: capture failed: {sniffer.exception}")


def open_source(argument: str, settings: AgentSettings) -> LiveSource:
    """``live:IFACE`` with the settings' frame selection."""
    # Linux interface names are at most 15 bytes and never contain a slash.
    if not argument or "/" in argument or len(argument.encode()) > 15:
        raise SourceError(f"{argument!r} is not an interface name")
    return LiveSource.open_interface(argument, settings.frames)
