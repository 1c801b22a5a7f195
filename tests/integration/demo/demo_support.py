"""Running ``rssi-centre demo`` as its own process on ephemeral ports, and looking for
anything it left behind.

:func:`start_demo` runs the installed ``rssi-centre demo --no-view`` with free ports
(never 7447 or 8000), its own database and work directory under the test's ``tmp_path``,
and none of this machine's ``RSSI_*`` variables; a thread keeps every output line.
:meth:`DemoRun.leftovers` lists the processes still alive that the demo started: the ids
in its ``pids.json``, and any process whose command line names the run's zenoh
endpoint or work directory (so grandchildren count too).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
BIN = Path(sys.executable).parent

DASHBOARD_LINE = re.compile(r"^dashboard: (\S+)$", re.MULTILINE)
FIRST_FIX_LINE = re.compile(r"^first fix ([\d.]+) s after the start", re.MULTILINE)
SUMMARY_LINE = re.compile(
    r"^demo: ran .*first fix ([\d.]+) s after the start; (\d+) fixes \(([\d.]+)/s\) of "
    r"(\d+) vehicles; mean error against the truth: patent fix ([\d.]+) m \(n = (\d+)\), "
    r"tracker ([\d.]+) m \(n = (\d+)\)$",
    re.MULTILINE,
)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def free_ports(count: int) -> list[int]:
    """``count`` distinct free ports, none of them the demo's defaults."""
    ports: set[int] = set()
    while len(ports) < count:
        port = free_port()
        if port not in (7447, 8000):
            ports.add(port)
    return sorted(ports)


def _cmdline(pid: int) -> str | None:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    return raw.replace(b"\0", b" ").decode(errors="replace").strip()


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


@dataclass
class DemoRun:
    """One ``rssi-centre demo`` process and what it printed."""

    process: subprocess.Popen[str]
    workdir: Path
    database: Path
    http_port: int
    zenoh_port: int
    lines: list[str] = field(default_factory=list)
    _reader: threading.Thread | None = None

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip("\n"))

    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, pattern: re.Pattern[str], timeout_s: float) -> re.Match[str]:
        """The first match of ``pattern`` in the output, waiting up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            match = pattern.search(self.output())
            if match is not None:
                return match
            if self.process.poll() is not None and self._reader is not None:
                self._reader.join(5)
                match = pattern.search(self.output())
                if match is not None:
                    return match
                raise AssertionError(
                    f"the demo exited ({self.process.returncode}) before "
                    f"{pattern.pattern!r}:\n{self.output()}"
                )
            if time.monotonic() > deadline:
                raise AssertionError(f"no {pattern.pattern!r} in {timeout_s} s:\n{self.output()}")
            time.sleep(0.2)

    def wait(self, timeout_s: float) -> int:
        """The exit status, once the demo has ended and its output is read."""
        status = self.process.wait(timeout_s)
        if self._reader is not None:
            self._reader.join(10)
        if self.process.stdout is not None and not self._reader_alive():
            self.process.stdout.close()
        return status

    def _reader_alive(self) -> bool:
        return self._reader is not None and self._reader.is_alive()

    def dashboard_url(self, timeout_s: float = 60.0) -> str:
        return self.wait_for(DASHBOARD_LINE, timeout_s).group(1)

    def started_pids(self) -> dict[str, int]:
        """Every process the demo says it started (``pids.json``), by name."""
        record = json.loads((self.workdir / "pids.json").read_text(encoding="utf-8"))
        pids = {"centre": int(record["centre"])} if record.get("centre") else {}
        pids.update({name: int(pid) for name, pid in record.get("agents", {}).items()})
        return pids

    def leftovers(self) -> list[str]:
        """``pid: command line`` of every process of this run still alive."""
        markers = (f"127.0.0.1:{self.zenoh_port}", str(self.workdir), str(self.database))
        found = {}
        for pid in self.started_pids().values():
            if _alive(pid):
                found[pid] = _cmdline(pid) or "?"
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            cmdline = _cmdline(int(entry.name))
            if cmdline and any(m in cmdline for m in markers) and _alive(int(entry.name)):
                found[int(entry.name)] = cmdline
        return [f"{pid}: {cmdline}" for pid, cmdline in sorted(found.items())]

    def stop(self, timeout_s: float = 60.0) -> int:
        """SIGINT (Ctrl-C) unless it has ended; its exit status. SIGKILL to it and to every
        process it started when it does not end in time, so no test leaks processes."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
        try:
            return self.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill_all()
            raise

    def kill_all(self) -> None:
        """SIGKILL to the demo and the process groups of everything it started."""
        self.process.kill()
        self.wait(30)
        try:
            pids = self.started_pids().values()
        except (OSError, ValueError):
            pids = []
        for pid in pids:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)


def start_demo(tmp_path: Path, *arguments: str) -> DemoRun:
    """``rssi-centre demo --no-view`` on free ports with files under ``tmp_path``."""
    http_port, zenoh_port = free_ports(2)
    workdir = tmp_path / "demo-work"
    database = tmp_path / "demo.db"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RSSI_")}
    argv = [
        str(BIN / "rssi-centre"),
        "demo",
        "--no-view",
        "--http-port",
        str(http_port),
        "--zenoh-port",
        str(zenoh_port),
        "--database",
        str(database),
        "--workdir",
        str(workdir),
        *arguments,
    ]
    process = subprocess.Popen(
        argv,
        cwd=tmp_path,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        encoding="utf-8",
        errors="replace",
    )
    run = DemoRun(process, workdir, database, http_port, zenoh_port)
    run._reader = threading.Thread(target=run._read, name="demo-output", daemon=True)
    run._reader.start()
    return run
