"""A zenoh router for the scale-out test, as its own process: a Python session in router
mode listening on one loopback endpoint, scouting off. It relays for client sessions
(the centres and the agents). Writes ``ready`` on stdout once open; runs until SIGTERM.

Usage: ``python zenoh_router.py ENDPOINT``
"""

from __future__ import annotations

import json
import signal
import sys
import threading

import zenoh


def main() -> None:
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
    config.insert_json5("connect/endpoints", "[]")
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with zenoh.open(config):
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        done.wait()


if __name__ == "__main__":
    main()
