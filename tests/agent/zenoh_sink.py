"""A stand-in for the centre's zenoh side, run as its own process by the agent tests.

Listens on one endpoint (peer or router mode, scouting off), subscribes to every
agent's observation batches the way the centre does (advanced subscriber with history,
late-publisher detection and heartbeat recovery) and to their liveliness tokens, and
writes one JSON line per event on stdout: ``{"event": "ready"}`` once declared, then
``{"event": "batch", "payload": "..."}``, ``{"event": "alive", "key": ..., "kind":
"PUT"|"DELETE"}`` and ``{"event": "miss", "nb": N}``. Runs until SIGTERM or SIGKILL.

Usage: ``python zenoh_sink.py ENDPOINT [peer|router]``
"""

from __future__ import annotations

import json
import signal
import sys
import threading

import zenoh
import zenoh.ext

from ap_agent.wire import liveliness_selector, obs_selector

_lock = threading.Lock()


def emit(record: dict[str, object]) -> None:
    line = json.dumps(record)
    with _lock:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


def main() -> None:
    endpoint = sys.argv[1]
    mode = sys.argv[2] if len(sys.argv) > 2 else "peer"
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("connect/endpoints", "[]")
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with zenoh.open(config) as session:
        subscriber = zenoh.ext.declare_advanced_subscriber(
            session,
            obs_selector(),
            lambda sample: emit({"event": "batch", "payload": sample.payload.to_string()}),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=10_000),
            recovery=zenoh.ext.RecoveryConfig(heartbeat=True, periodic_queries=None),
            subscriber_detection=True,
        )
        misses = subscriber.sample_miss_listener(
            lambda miss: emit({"event": "miss", "nb": miss.nb})
        )
        alive = session.liveliness().declare_subscriber(
            liveliness_selector(),
            lambda sample: emit(
                {
                    "event": "alive",
                    "key": str(sample.key_expr),
                    "kind": "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE",
                }
            ),
            history=True,
        )
        emit({"event": "ready"})
        done.wait()
        alive.undeclare()
        misses.undeclare()
        subscriber.undeclare()


if __name__ == "__main__":
    main()
