"""Road layouts: APs at equal spacing on two parallel lines, subgrids from consecutive pairs.

Patent step 11: APs stand on both sides of the road at equal spacing along straight lines.
Subgrid n takes APs n and n+1 of the first line as A and B (travel order) and APs n+1 and n
of the second line as C and D, so C is across from B and D across from A.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from service.positioning.geometry import Point, Subgrid, check_point


@dataclass(frozen=True, slots=True)
class RoadLines:
    """The two AP lines of a straight road (site frame, m).

    ``line_ab`` is the line of the A and B APs (road-frame t = 0), ``line_dc`` the other
    (t = width); both in travel order.
    """

    line_ab: tuple[Point, ...]
    line_dc: tuple[Point, ...]


def regular_lines(
    origin: Sequence[float],
    heading_rad: float,
    spacing_m: float,
    count: int,
    width_m: float,
) -> RoadLines:
    """``count`` APs per line at ``spacing_m`` from ``origin`` along ``heading_rad``.

    The heading is the travel direction, counter-clockwise from +x (rad). The second line is
    ``width_m`` to the left of the first when ``width_m > 0`` and to the right when it is
    negative, so both handednesses can be built. Raises ``ValueError`` naming the bad value.
    """
    ox, oy = check_point("origin", origin)
    if not math.isfinite(heading_rad):
        raise ValueError(f"heading must be finite, got {heading_rad!r}")
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise ValueError(f"spacing must be a positive number of metres, got {spacing_m!r}")
    if not (math.isfinite(width_m) and width_m != 0.0):
        raise ValueError(f"width must be a non-zero number of metres, got {width_m!r}")
    if count < 2:
        raise ValueError(f"count must be at least 2 APs per line, got {count!r}")
    ux, uy = math.cos(heading_rad), math.sin(heading_rad)
    vx, vy = -uy, ux
    line_ab = tuple((ox + n * spacing_m * ux, oy + n * spacing_m * uy) for n in range(count))
    line_dc = tuple((x + width_m * vx, y + width_m * vy) for x, y in line_ab)
    return RoadLines(line_ab, line_dc)


def subgrids_from_lines(
    line_ab: Sequence[Sequence[float]], line_dc: Sequence[Sequence[float]]
) -> list[Subgrid]:
    """Subgrids of consecutive AP pairs: ``Subgrid(ab[n], ab[n+1], dc[n+1], dc[n])``.

    Both lines in travel order, with the same number (≥ 2) of APs; each subgrid carries its
    side lengths ``l_AB``, ``l_BC``, ``l_CD``, ``l_DA``. Raises ``ValueError`` for lines of
    different or too small length, or for a subgrid that :class:`Subgrid` rejects (the
    message says which).
    """
    if len(line_ab) != len(line_dc):
        raise ValueError(
            f"the AP lines differ in length: {len(line_ab)} against {len(line_dc)} APs"
        )
    if len(line_ab) < 2:
        raise ValueError(f"each AP line needs at least 2 APs, got {len(line_ab)}")
    subgrids = []
    for n in range(len(line_ab) - 1):
        try:
            subgrids.append(Subgrid(line_ab[n], line_ab[n + 1], line_dc[n + 1], line_dc[n]))
        except ValueError as exc:
            raise ValueError(f"subgrid {n}: {exc}") from None
    return subgrids
