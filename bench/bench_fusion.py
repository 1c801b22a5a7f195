"""Fixes per second of the positioning core, per k and per baseline, on one core.

Run: ``python bench/bench_fusion.py [--seconds 2]``. Inputs are noisy distances to random
points of a 20 m × 12 m subgrid, drawn once, so the timing measures fusion alone.
"""

from __future__ import annotations

import argparse
import itertools
import math
import random
import time
from collections.abc import Callable

from service.positioning import Subgrid, fuse, least_squares, three_point_weighted_centroid


def _inputs(k: int, n: int, rng: random.Random) -> list[dict[str, float]]:
    labels = "ABCD"
    subgrid_aps = {"A": (0.0, 0.0), "B": (20.0, 0.0), "C": (20.0, 12.0), "D": (0.0, 12.0)}
    out = []
    for _ in range(n):
        px, py = rng.uniform(0, 20), rng.uniform(0, 12)
        heard = rng.sample(labels, k)
        out.append(
            {
                label: max(
                    0.5, math.dist((px, py), subgrid_aps[label]) * rng.lognormvariate(0, 0.3)
                )
                for label in sorted(heard)
            }
        )
    return out


def _rate(
    call: Callable[[dict[str, float]], object], inputs: list[dict[str, float]], seconds: float
) -> float:
    done = 0
    start = time.perf_counter()
    for d in itertools.cycle(inputs):
        call(d)
        done += 1
        if done % 1000 == 0 and time.perf_counter() - start >= seconds:
            break
    return done / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    args = parser.parse_args()
    rng = random.Random(1)
    subgrid = Subgrid((0.0, 0.0), (20.0, 0.0), (20.0, 12.0), (0.0, 12.0))
    previous = (10.0, 6.0)
    print(f"{'method':<28} {'fixes/s':>12}")
    for k in (4, 3, 2, 1):
        inputs = _inputs(k, 2000, rng)
        rate = _rate(lambda d: fuse(subgrid, d, previous), inputs, args.seconds)
        print(f"{'fuse k=' + str(k):<28} {rate:>12,.0f}")
    for k in (4, 3):
        inputs = _inputs(k, 2000, rng)
        for name, method in (
            ("three_point", three_point_weighted_centroid),
            ("least_squares", least_squares),
        ):
            rate = _rate(lambda d, m=method: m(subgrid, d), inputs, args.seconds)
            print(f"{name + ' k=' + str(k):<28} {rate:>12,.0f}")


if __name__ == "__main__":
    main()
