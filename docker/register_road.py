"""Register a simulated road in a centre: the road, its APs and its subgrids.

The compose deployment runs this once, in the centre's image, when the centre is
healthy (the ``register-road`` service): the simulated agents publish what the APs of
their scenario's road hear, and the centre positions only registered APs. It takes the
agents' own source spec (``--source sim:default``, ``sim:/etc/rssi/road.toml@START``), so
both sides describe the same road: ids, MACs and positions come from the simulator
(``RoadSimulator(scenario).road``), A and λ0 from the scenario's ``[centre]`` table.

Idempotent: what is already registered as the simulator describes it is left alone, the
rest is created; an id registered differently (another MAC, position, road or APs) is an
error, since changing it could break a road someone else set up. The work is
``service.registration`` (which ``rssi-centre demo`` uses too); this is its command line.
The write token comes from ``CENTRE_TOKEN``.

Exit status: 0 when the road is registered, 1 on a conflict or when the centre cannot be
reached in ``--wait`` seconds, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from service.registration import (
    CentreClient,
    RegistrationError,
    describe,
    register,
    simulated_road,
)

TOKEN_ENV = "CENTRE_TOKEN"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="register_road.py",
        description="Register a simulated road (road, APs, subgrids) in a running centre.",
    )
    parser.add_argument(
        "--source",
        default="sim:default",
        help="the agents' source spec, sim:NAME_OR_PATH[@START] (default sim:default)",
    )
    parser.add_argument(
        "--centre",
        default="http://centre:8000",
        help="the centre's base URL (default http://centre:8000)",
    )
    parser.add_argument(
        "--name", default=None, help="the road's name (default: simulated road (SCENARIO))"
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=120.0,
        help="seconds to wait for the centre to answer (default 120)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    centre = CentreClient(args.centre, os.environ.get(TOKEN_ENV) or None)
    try:
        road, default_name = simulated_road(args.source)
        centre.wait_until_up(args.wait, token_hint=f"the token in {TOKEN_ENV}")
        created = register(centre, road, args.name or default_name)
    except RegistrationError as exc:
        sys.stderr.write(f"register_road: {exc}\n")
        return 1
    except OSError as exc:
        sys.stderr.write(f"register_road: lost the centre at {centre.base_url}: {exc}\n")
        return 1
    sys.stdout.write(f"{describe(road, created)} registered at {centre.base_url}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
