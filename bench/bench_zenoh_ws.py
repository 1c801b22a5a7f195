"""End-to-end throughput and latency: agents → zenoh → centre → WebSocket.

Run: ``python bench/bench_zenoh_ws.py --vehicles 1000 --rate 100000 [--duration 20]
[--versus-bare]``.

Three kinds of process on loopback:

* the centre, ``rssi-centre serve`` (real uvicorn, SQLite history, zenoh listening on an
  ephemeral port, advance interval ``--advance`` s);
* ``--publishers`` agent processes (this script with ``--publisher``), each playing a
  share of the road's APs as the real agent does: one zenoh client session, per AP an
  ``AdvancedPublisher`` (cache, heartbeat miss detection, publisher detection, congestion
  control BLOCK) and a liveliness token, one JSON batch per AP every ``--period`` s. The
  synthetic road is a regular layout (``rssi-centre``'s layout endpoint) with
  ``--vehicles`` parked vehicles spread over its subgrids, each heard by its subgrid's
  four APs at the RSSI of the log-distance model, frames spread evenly so that the road
  as a whole offers ``--rate`` observations per second; batches are built from
  pre-encoded observation strings (the agent's own encoding is not what is measured);
* this process: a WebSocket client of ``/v1/ws/positions`` receiving every fix.

Figures, over the ``--duration`` s after ``--warmup`` s:

* sustained observations/s: the centre's accepted observations (``/metrics``) over the
  measured interval, against the offered rate;
* drops: batches dropped by the zenoh ingest queue or lost beyond recovery, sequence
  gaps, observations rejected (``late``, ``overflow``, ``clock_skew``...), fixes dropped
  for the WebSocket client, history drops;
* latency of a fix on the WebSocket from the moment its window may close: a fix's
  window is ``w = floor(ts / window_s)``; the engine may close it once the clock passes
  ``(w + 1)·window_s + grace_s``; latency is the fix's arrival time at this client minus
  that deadline. It includes the advance loop's granularity (up to ``--advance`` s, the
  interval at which the centre looks for due windows), the engine's work on every window
  due at that moment, serialization, the WebSocket send and the client's receive.
  p50, p99 and max over all fixes of the measured interval;
* the centre's resident memory (its process and any children, from ``/proc``), sampled
  every 5 s of the measured interval: at its start, its most, at its end and, when it
  lasts longer than 2 minutes, the end against the first sample after 2 minutes (a
  bounded centre levels off: ``--duration 600`` at ``--vehicles 10000`` is the
  10-minute check).

``--versus-bare`` measures the centre against the limit in the same run: first the same
publishers, at the same offered rate, put into a bare zenoh subscriber (this script with
``--bare-subscriber``: one peer session listening on an endpoint of its own, one plain
subscriber of ``rssi/v1/obs/**`` whose callback only decodes each batch with orjson and
counts its observations) for ``--warmup`` + ``--duration`` s, then the centre as above;
it prints the observations per second each took over its measured interval and the
centre's as a fraction of the bare subscriber's. To measure each at its own maximum, offer
more than either takes (``--rate``); the publishers fall behind on a busy machine rather
than queue (their ``late_ticks``), so the bare rate is what these publishers get through
zenoh on this machine. The centre is up (idle) during the bare phase.

``--search`` finds the centre's own maximum instead of taking it at one offered rate: one
full run per rate (the centre started afresh each time), up by ``--search-factor`` from
``--rate`` while the centre keeps up (at least 99% accepted, nothing dropped or rejected),
down while it does not, then ``--search-steps`` bisections; with ``--versus-bare`` the
bare subscriber runs once, first, at ``--bare-rate``, and the fraction is the centre's
accepted rate at the highest offered rate it kept up with over the bare subscriber's. An
overloaded centre is no measure of its maximum: once its queue holds more than the grace
period, what it takes is late.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


RSS_EVERY_S = 5.0
"""How often the centre's resident memory is sampled while measured (s)."""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


# -- the publisher process ------------------------------------------------------------------


def run_publisher(options: dict[str, Any]) -> None:
    """Publish the synthetic road's batches for this process's APs until SIGTERM."""
    import zenoh

    from ap_agent.publisher import declare_batch_publisher
    from ap_agent.wire import liveliness_key, obs_key

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([options["endpoint"]]))
    period = float(options["period"])
    # Per AP: the pre-encoded beginning of each observation it hears, and how many
    # frames per second each of those vehicles sends it.
    heard: dict[str, list[str]] = options["heard"]
    frames_per_s = float(options["frames_per_s"])
    boot = time.time_ns()
    with zenoh.open(config) as session:
        publishers = {
            ap_id: declare_batch_publisher(session, obs_key(ap_id), 600, 0.5) for ap_id in heard
        }
        tokens = [session.liveliness().declare_token(liveliness_key(a)) for a in heard]
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        seq = dict.fromkeys(heard, 0)
        credit = dict.fromkeys(heard, 0.0)
        cursor = dict.fromkeys(heard, 0)
        published = observations = 0
        tick_end = math.ceil(time.time() / period) * period
        late_ticks = 0
        while not stop.is_set():
            delay = tick_end - time.time()
            if delay > 0:
                stop.wait(delay)
            elif delay < -period:
                # This process fell behind (a busy machine): stamp the frames of the period
                # just ended rather than a stale one, as an agent's capture clock would.
                late_ticks += 1
                tick_end = math.floor(time.time() / period) * period
            t0, t1 = tick_end - period, tick_end
            tick_end += period
            for ap_id, prefixes in heard.items():
                credit[ap_id] += frames_per_s * period * len(prefixes)
                count = int(credit[ap_id])
                credit[ap_id] -= count
                if not count:
                    continue
                start = cursor[ap_id]
                n = len(prefixes)
                step = (t1 - t0) / count
                parts = [
                    f"{prefixes[(start + i) % n]}{t0 + (i + 0.5) * step:.6f}}}"
                    for i in range(count)
                ]
                cursor[ap_id] = (start + count) % n
                payload = (
                    f'{{"v":1,"ap_id":"{ap_id}","boot":{boot},"seq":{seq[ap_id]},'
                    f'"sent_at":{time.time():.6f},"obs":[{",".join(parts)}]}}'
                )
                seq[ap_id] += 1
                publishers[ap_id].put(payload)
                published += 1
                observations += count
        for token in tokens:
            token.undeclare()
        for publisher in publishers.values():
            publisher.undeclare()
    sys.stdout.write(
        json.dumps({"batches": published, "observations": observations, "late_ticks": late_ticks})
        + "\n"
    )
    sys.stdout.flush()


# -- the bare subscriber process ------------------------------------------------------------


def run_bare_subscriber(options: dict[str, Any]) -> None:
    """The limit the centre is measured against: one zenoh peer session listening where
    the publishers connect, one plain subscriber of every observation key whose callback
    decodes each batch with orjson and counts it, nothing else. On each ``mark`` line on
    stdin it prints the counts so far as JSON; ``stop`` (or the end of stdin) ends it."""
    import orjson
    import zenoh

    from ap_agent.wire import obs_selector

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([options["endpoint"]]))
    lock = threading.Lock()
    counts = {"batches": 0, "observations": 0}

    def on_sample(sample: Any) -> None:
        batch = orjson.loads(sample.payload.to_bytes())
        with lock:
            counts["batches"] += 1
            counts["observations"] += len(batch["obs"])

    with zenoh.open(config) as session:
        subscriber = session.declare_subscriber(obs_selector(), on_sample)
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        for line in sys.stdin:
            if line.strip() != "mark":
                break
            with lock:
                snapshot = {"t": time.time(), **counts}
            sys.stdout.write(json.dumps(snapshot) + "\n")
            sys.stdout.flush()
        subscriber.undeclare()


# -- the driver -----------------------------------------------------------------------------


def centre_command() -> list[str]:
    script = Path(sys.executable).with_name("rssi-centre")
    return [str(script)] if script.exists() else [sys.executable, "-m", "service.cli"]


def scrape(client: Any) -> dict[str, float]:
    from prometheus_client.parser import text_string_to_metric_families

    values: dict[str, float] = {}
    for family in text_string_to_metric_families(client.get("/metrics").text):
        for sample in family.samples:
            label = ",".join(f"{k}={v}" for k, v in sorted(sample.labels.items()))
            values[f"{sample.name}{{{label}}}" if label else sample.name] = sample.value
    return values


def total(values: dict[str, float], name: str) -> float:
    return sum(v for k, v in values.items() if k == name or k.startswith(name + "{"))


def plan_road(vehicles: int, per_subgrid: int) -> int:
    """APs per line for a layout with about ``per_subgrid`` vehicles per subgrid."""
    subgrids = max(1, math.ceil(vehicles / per_subgrid))
    return subgrids + 1


def build_traffic(
    layout: dict[str, Any], vehicles: int, seed: int
) -> tuple[dict[str, list[str]], dict[str, str]]:
    """Per AP the pre-encoded start of each observation it hears; vehicle MAC → subgrid."""
    rng = random.Random(seed)
    aps = {a["id"]: a for a in layout["aps"]}
    subgrids = layout["subgrids"]
    heard: dict[str, list[str]] = {a: [] for a in aps}
    where: dict[str, str] = {}
    for v in range(vehicles):
        subgrid = subgrids[v % len(subgrids)]
        quad = [aps[a] for a in subgrid["ap_ids"]]
        xs, ys = [a["x"] for a in quad], [a["y"] for a in quad]
        x = min(xs) + (max(xs) - min(xs)) * rng.uniform(0.2, 0.8)
        y = min(ys) + (max(ys) - min(ys)) * rng.uniform(0.2, 0.8)
        mac = ":".join(f"{o:02x}" for o in (0x02, 0xBE, *v.to_bytes(4, "big")))
        where[mac] = subgrid["id"]
        for ap in quad:
            d = max(0.5, math.hypot(ap["x"] - x, ap["y"] - y))
            rssi = max(-120.0, min(0.0, subgrid["a_dbm"] - 10 * subgrid["lambda0"] * math.log10(d)))
            heard[ap["id"]].append(f'{{"mac":"{mac}","rssi":{rssi:.2f},"ts":')
    for prefixes in heard.values():
        rng.shuffle(prefixes)
    return {a: p for a, p in heard.items() if p}, where


async def read_fixes(
    url: str, window_s: float, grace_s: float, stop: asyncio.Event, counted: list[int]
) -> list[tuple[float, float]]:
    """Receive fixes until ``stop``: ``(deadline, latency)`` of each (s); ``counted[0]``
    is kept at the number received so far."""
    import websockets.asyncio.client

    latencies: list[tuple[float, float]] = []
    async with websockets.asyncio.client.connect(url, max_queue=None, max_size=None) as ws:
        while not stop.is_set():
            try:
                message = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            now = time.time()
            counted[0] += 1
            fix = json.loads(message)
            deadline = (math.floor(fix["ts"] / window_s) + 1) * window_s + grace_s
            latencies.append((deadline, now - deadline))
    return latencies


def start_publishers(
    args: argparse.Namespace,
    work: Path,
    env: dict[str, str],
    endpoint: str,
    heard: dict[str, list[str]],
    frames_per_s: float,
    tag: str,
) -> list[subprocess.Popen[bytes]]:
    """``--publishers`` publisher processes, the road's APs shared out among them,
    connected to ``endpoint``; returns once every one is ready."""
    ap_ids = sorted(heard)
    shares = [ap_ids[i :: args.publishers] for i in range(args.publishers)]
    publishers = []
    for n, share in enumerate(shares):
        options = {
            "endpoint": endpoint,
            "period": args.period,
            "frames_per_s": frames_per_s,
            "heard": {a: heard[a] for a in share},
        }
        options_file = work / f"publisher-{tag}-{n}.json"
        options_file.write_text(json.dumps(options))
        process = subprocess.Popen(
            [sys.executable, __file__, "--publisher", str(options_file)],
            stdout=subprocess.PIPE,
            env=env,
        )
        publishers.append(process)
    for process in publishers:
        assert process.stdout is not None
        assert process.stdout.readline().strip() == b"ready"
    return publishers


def stop_publishers(publishers: list[subprocess.Popen[bytes]]) -> list[dict[str, Any]]:
    """SIGTERM every publisher; what each says it published."""
    for process in publishers:
        process.send_signal(signal.SIGTERM)
    reports = []
    for process in publishers:
        out, _ = process.communicate(timeout=30)
        reports.append(json.loads(out.decode().strip().splitlines()[-1]))
    return reports


def bare_phase(
    args: argparse.Namespace,
    work: Path,
    env: dict[str, str],
    heard: dict[str, list[str]],
    frames_per_s: float,
) -> dict[str, Any]:
    """The same publishers, at the same offered rate, into the bare subscriber
    (:func:`run_bare_subscriber`) on an endpoint of its own: observations decoded per
    second over ``--duration`` s after ``--warmup`` s."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    options_file = work / "bare-subscriber.json"
    options_file.write_text(json.dumps({"endpoint": endpoint}))
    subscriber = subprocess.Popen(
        [sys.executable, __file__, "--bare-subscriber", str(options_file)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=env,
    )
    publishers: list[subprocess.Popen[bytes]] = []
    assert subscriber.stdin is not None
    assert subscriber.stdout is not None

    def mark() -> dict[str, float]:
        assert subscriber.stdin is not None
        assert subscriber.stdout is not None
        subscriber.stdin.write(b"mark\n")
        subscriber.stdin.flush()
        snapshot: dict[str, float] = json.loads(subscriber.stdout.readline())
        return snapshot

    try:
        assert subscriber.stdout.readline().strip() == b"ready"
        publishers = start_publishers(args, work, env, endpoint, heard, frames_per_s, "bare")
        time.sleep(args.warmup)
        before = mark()
        time.sleep(args.duration)
        after = mark()
        reports = stop_publishers(publishers)
    finally:
        for process in publishers:
            if process.poll() is None:
                process.kill()
        with contextlib.suppress(BrokenPipeError):
            subscriber.stdin.write(b"stop\n")
            subscriber.stdin.close()
        try:
            subscriber.wait(30)
        except subprocess.TimeoutExpired:
            subscriber.kill()
    elapsed = after["t"] - before["t"]
    return {
        "rate": (after["observations"] - before["observations"]) / elapsed,
        "batches_per_s": (after["batches"] - before["batches"]) / elapsed,
        "elapsed": elapsed,
        "publishers": reports,
    }


def tree_rss_bytes(pid: int) -> int:
    """Resident memory of a process and all its descendants (bytes), from ``/proc``: the
    centre's, whatever processes it runs."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            # The command name may hold spaces: the fields after its closing ")" are fixed.
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            children.setdefault(parent, []).append(int(stat.parent.name))
    total, todo = 0, [pid]
    page = os.sysconf("SC_PAGE_SIZE")
    while todo:
        current = todo.pop()
        with contextlib.suppress(OSError, ValueError, IndexError):
            total += int(Path(f"/proc/{current}/statm").read_text().split()[1]) * page
        todo.extend(children.get(current, []))
    return total


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))
    return ordered[index]


def run(args: argparse.Namespace) -> dict[str, Any]:
    """One run at ``args.rate``: its figures printed; the sustained rate, whether it kept
    up with nothing dropped, and the bare subscriber's figures (``--versus-bare``)."""
    import httpx

    work = Path(tempfile.mkdtemp(prefix="bench-zenoh-ws-"))
    http_port, zenoh_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RSSI_")}
    env["PYTHONUNBUFFERED"] = "1"
    centre_log = (work / "centre.log").open("wb")
    command = [
        *centre_command(),
        "serve",
        "--host", "127.0.0.1",
        "--port", str(http_port),
        "--database-url", f"sqlite:///{work / 'centre.db'}",
        "--zenoh-listen", endpoint,
        "--advance-interval-s", str(args.advance),
        "--window-s", str(args.window),
        "--grace-s", str(args.grace),
        "--registry-refresh-s", "0",
        "--log-level", "warning",
        *args.centre_arg,
    ]  # fmt: skip
    centre = subprocess.Popen(command, stdout=centre_log, stderr=subprocess.STDOUT, env=env)
    publishers: list[subprocess.Popen[bytes]] = []
    bare: dict[str, Any] | None = None
    try:
        base = f"http://127.0.0.1:{http_port}"
        with httpx.Client(base_url=base, timeout=30) as client:
            deadline = time.monotonic() + 30
            while True:
                with contextlib.suppress(httpx.TransportError):
                    if client.get("/v1/health").status_code == 200:
                        break
                if centre.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError((work / "centre.log").read_text())
                time.sleep(0.2)
            assert client.post("/v1/roads", json={"id": "bench"}).status_code == 201
            count = plan_road(args.vehicles, args.per_subgrid)
            response = client.post(
                "/v1/roads/bench/layout",
                json={
                    "spacing_m": 20.0, "count": count, "width_m": 12.0,
                    "a_dbm": -40.0, "lambda0": 2.7,
                },
            )  # fmt: skip
            assert response.status_code == 201, response.text
            layout = response.json()
            heard, _where = build_traffic(layout, args.vehicles, args.seed)
            links = sum(len(p) for p in heard.values())
            frames_per_s = args.rate / links
            if args.versus_bare:
                bare_rate = args.bare_rate or args.rate
                bare = bare_phase(args, work, env, heard, bare_rate / links)
            publishers = start_publishers(args, work, env, endpoint, heard, frames_per_s, "centre")

            stop = asyncio.Event()
            counted = [0]
            results: dict[str, Any] = {}

            async def drive() -> None:
                reader = asyncio.create_task(
                    read_fixes(
                        base.replace("http", "ws") + "/v1/ws/positions",
                        args.window,
                        args.grace,
                        stop,
                        counted,
                    )
                )
                await asyncio.sleep(args.warmup)
                results["before"] = await asyncio.to_thread(scrape, client)
                results["t0"] = time.time()
                profiler = None
                if args.profile:
                    # Sampling the centre (its Python threads, native frames too) while measured.
                    profiler = subprocess.Popen(
                        [
                            str(Path(sys.executable).with_name("py-spy")), "record",
                            "--pid", str(centre.pid), "--duration", str(int(args.duration)),
                            "--rate", "250", "--format", "raw", "--output", str(args.profile),
                        ],
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )  # fmt: skip
                # The centre's memory over the measured time, every RSS_EVERY_S (and at its
                # end): a bounded centre levels off after the first minutes.
                rss: list[tuple[float, int]] = [(0.0, tree_rss_bytes(centre.pid))]
                end = time.monotonic() + args.duration
                while (left := end - time.monotonic()) > 0:
                    await asyncio.sleep(min(RSS_EVERY_S, left))
                    # Off the loop, which reads the fixes whose latency is measured.
                    sample = await asyncio.to_thread(tree_rss_bytes, centre.pid)
                    rss.append((time.time() - results["t0"], sample))
                results["rss"] = rss
                results["after"] = await asyncio.to_thread(scrape, client)
                results["t1"] = time.time()
                results["health"] = (await asyncio.to_thread(client.get, "/v1/health")).json()
                if profiler is not None:
                    await asyncio.to_thread(profiler.wait, 60)
                # The fixes of windows due before t1 arrive shortly after it. Then every fix
                # the engine has emitted so far must reach the client (or be counted as a
                # WebSocket drop): wait for them, 5 s at most.
                await asyncio.sleep(1.0)
                emitted = total(await asyncio.to_thread(scrape, client), "rssi_fixes_total")
                waited = time.monotonic() + 5.0
                while counted[0] < emitted and time.monotonic() < waited:
                    await asyncio.sleep(0.05)
                stop.set()
                latencies = await reader
                received = counted[0]
                results["emitted"] = emitted
                results["latencies"] = [
                    lat for due, lat in latencies if results["t0"] <= due <= results["t1"]
                ]
                results["received"] = received

            asyncio.run(drive())
            publisher_reports = stop_publishers(publishers)
            final = scrape(client)
    finally:
        for process in publishers:
            if process.poll() is None:
                process.kill()
        centre.send_signal(signal.SIGTERM)
        try:
            centre.wait(60)
        except subprocess.TimeoutExpired:
            centre.kill()
        centre_log.close()

    before, after = results["before"], results["after"]
    elapsed = results["t1"] - results["t0"]
    accepted = (
        after["rssi_observations_accepted_total"] - before["rssi_observations_accepted_total"]
    )
    fixes = total(after, "rssi_fixes_total") - total(before, "rssi_fixes_total")
    latencies = results["latencies"]
    rejected = {
        k.split("cause=")[1].rstrip("}"): v
        for k, v in final.items()
        if k.startswith("rssi_rejected_total{") and v
    }
    drops = {
        "zenoh queue": final["rssi_zenoh_queue_dropped_total"],
        "zenoh expired": final.get("rssi_zenoh_queue_expired_total", 0.0),
        "zenoh missed": final["rssi_zenoh_batches_missed_total"],
        "sequence gaps": final["rssi_sequence_gaps_total"],
        "rejected": sum(rejected.values()),
        "ws dropped": final["rssi_ws_dropped_total"],
        "history dropped": final["rssi_history_dropped_total"],
    }
    print(f"vehicles {args.vehicles:,}, subgrids {len(layout['subgrids'])}, APs {len(heard)}")
    print(
        f"offered {args.rate:,.0f} obs/s ({args.publishers} publisher processes, batches every "
        f"{args.period} s, {frames_per_s:.2f} frames/s per vehicle and AP)"
    )
    print(
        f"sustained {accepted / elapsed:,.0f} obs/s accepted over {elapsed:.1f} s; "
        f"{fixes / elapsed:,.0f} fixes/s; WebSocket received {results['received']:,} fixes "
        f"in all (the engine had emitted {results['emitted']:,.0f} when the client stopped)"
    )
    print("drops: " + ", ".join(f"{k} {v:,.0f}" for k, v in drops.items()))
    print(
        "windows drafted ahead of their close: "
        f"used {final.get('rssi_window_drafts_total{outcome=used}', 0):,.0f}, "
        f"stale {final.get('rssi_window_drafts_total{outcome=stale}', 0):,.0f}"
    )
    if rejected:
        print("rejected by cause: " + ", ".join(f"{k} {v:,.0f}" for k, v in rejected.items()))
    print(
        f"zenoh queue depth at the end {results['health']['zenoh']['queue_depth']}, "
        f"engine lag {results['health']['engine']['lag_s'] * 1000:.1f} ms"
    )
    if latencies:
        print(
            f"latency window close → WebSocket (n={len(latencies):,}): "
            f"p50 {statistics.median(latencies) * 1000:.1f} ms, "
            f"p99 {percentile(latencies, 0.99) * 1000:.1f} ms, "
            f"max {max(latencies) * 1000:.1f} ms (advance interval {args.advance * 1000:.0f} ms)"
        )
    print("publishers: " + "; ".join(json.dumps(r) for r in publisher_reports))
    rss = results["rss"]
    at_two = next(((t, b) for t, b in rss if t >= 120.0), None)
    line = (
        f"centre RSS (its processes): {rss[0][1] / 2**20:,.0f} MiB at the start of the measured "
        f"time, {max(b for _, b in rss) / 2**20:,.0f} MiB at most, "
        f"{rss[-1][1] / 2**20:,.0f} MiB at its end ({rss[-1][0]:.0f} s)"
    )
    if at_two is not None and rss[-1][0] > at_two[0]:
        line += (
            f"; {at_two[1] / 2**20:,.0f} MiB after {at_two[0]:.0f} s, so the end is "
            f"{100 * (rss[-1][1] / at_two[1] - 1):+.1f}% of that"
        )
    print(line)
    target = accepted / elapsed >= 0.99 * args.rate and not any(drops.values())
    print(f"nothing dropped at the offered rate: {'yes' if target else 'NO'}")
    if bare is not None:
        print(
            f"bare subscriber (orjson decode only), same publishers and offered rate: "
            f"{bare['rate']:,.0f} obs/s decoded over {bare['elapsed']:.1f} s "
            f"({bare['batches_per_s']:,.0f} batches/s); publishers: "
            + "; ".join(json.dumps(r) for r in bare["publishers"])
        )
        print(
            f"centre / bare subscriber: {accepted / elapsed:,.0f} / {bare['rate']:,.0f} obs/s "
            f"= {accepted / elapsed / bare['rate']:.3f} of the limit in this run"
        )
    return {"sustained": accepted / elapsed, "kept_up": target, "bare": bare}


def search(args: argparse.Namespace) -> int:
    """``--search``: the centre's highest offered rate that it keeps up with (at least 99%
    accepted, nothing dropped or rejected), one full run per rate, the centre started
    afresh each time: up by ``--search-factor`` from ``--rate`` while it keeps up (down
    while it does not), then ``--search-steps`` bisections between the last rate kept up
    with and the first not. The bare subscriber (``--versus-bare``) runs once, first, at
    ``--bare-rate``."""
    tried: list[tuple[float, bool, float]] = []
    bare: dict[str, Any] | None = None

    def attempt(rate: float) -> bool:
        nonlocal bare
        print(f"\n=== centre at {rate:,.0f} obs/s offered", flush=True)
        one = run(argparse.Namespace(**{**vars(args), "rate": rate}))
        if bare is None:
            bare = one["bare"]
            args.versus_bare = False
        tried.append((rate, one["kept_up"], one["sustained"]))
        return bool(one["kept_up"])

    rate = args.rate
    if attempt(rate):
        good, bad = rate, None
        while bad is None:
            rate *= args.search_factor
            if attempt(rate):
                good = rate
            else:
                bad = rate
    else:
        good, bad = None, rate
        while good is None and rate > 1000:
            rate /= args.search_factor
            if attempt(rate):
                good = rate
            else:
                bad = rate
    for _ in range(args.search_steps if good is not None else 0):
        middle = (good + bad) / 2
        if attempt(middle):
            good = middle
        else:
            bad = middle
    print("\n=== search")
    for rate, kept_up, sustained in sorted(tried):
        print(
            f"offered {rate:,.0f} obs/s: {sustained:,.0f} accepted/s, "
            f"{'kept up' if kept_up else 'did NOT keep up'}"
        )
    kept = max(((r, s) for r, k, s in tried if k), default=(0.0, 0.0))
    best = kept[1]
    print(
        f"centre's highest offered rate kept up with (nothing dropped): {kept[0]:,.0f} obs/s, "
        f"{best:,.0f} accepted/s measured"
    )
    if bare is not None:
        print(
            f"bare subscriber (orjson decode only) at {args.bare_rate or args.rate:,.0f} "
            f"obs/s offered: {bare['rate']:,.0f} obs/s decoded; centre / bare = "
            f"{best / bare['rate']:.3f}"
        )
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=100_000.0, help="observations/s offered")
    parser.add_argument("--duration", type=float, default=20.0, help="measured seconds")
    parser.add_argument("--warmup", type=float, default=4.0, help="seconds before measuring")
    parser.add_argument("--window", type=float, default=1.0, help="window_s of the centre")
    parser.add_argument("--grace", type=float, default=0.5, help="grace_s of the centre")
    parser.add_argument("--advance", type=float, default=0.01, help="advance_interval_s")
    parser.add_argument("--period", type=float, default=0.1, help="batch period of each AP")
    parser.add_argument("--per-subgrid", type=int, default=20, help="vehicles per subgrid")
    parser.add_argument("--publishers", type=int, default=1, help="publisher processes")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--centre-arg",
        action="append",
        default=[],
        help="one more argument for rssi-centre serve (repeat: --centre-arg=--history-flush-s "
        "--centre-arg=1)",
    )
    parser.add_argument(
        "--profile", type=Path, help="sample the centre with py-spy while measuring (raw output)"
    )
    parser.add_argument(
        "--versus-bare",
        action="store_true",
        help="first the same publishers at the same offered rate into a bare zenoh subscriber "
        "that only decodes the batches with orjson, then the centre; print the centre's "
        "sustained rate as a fraction of the bare subscriber's (offer more than either takes "
        "to measure each at its maximum)",
    )
    parser.add_argument(
        "--bare-rate",
        type=float,
        help="observations/s offered to the bare subscriber (default: --rate)",
    )
    parser.add_argument(
        "--search",
        action="store_true",
        help="find the centre's highest rate kept up with, from --rate (see search())",
    )
    parser.add_argument("--search-factor", type=float, default=1.25)
    parser.add_argument("--search-steps", type=int, default=2)
    parser.add_argument("--publisher", help=argparse.SUPPRESS)
    parser.add_argument("--bare-subscriber", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.publisher:
        run_publisher(json.loads(Path(args.publisher).read_text()))
        return 0
    if args.bare_subscriber:
        run_bare_subscriber(json.loads(Path(args.bare_subscriber).read_text()))
        return 0
    if args.search:
        return search(args)
    run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
