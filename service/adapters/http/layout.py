"""A road's regular layout of APs and subgrids, from spacing, count, width and id/MAC schemes.

Pure: the REST handler checks the result against the registry and stores it. Geometry
comes from :func:`service.positioning.regular_lines` and follows
:func:`service.positioning.subgrids_from_lines`: subgrid n is (A, B, C, D) =
(line1[n], line1[n+1], line2[n+1], line2[n]).
"""

from __future__ import annotations

import hashlib
import math
import re
from dataclasses import dataclass

from ap_agent.wire import is_valid_ap_id
from service.adapters.http.models import MAX_COORDINATE_M
from service.positioning import regular_lines

_PLACEHOLDER = re.compile(r"\{(road|line|n)(?::0(\d{1,2})d)?\}")


class TemplateError(ValueError):
    """An id template with an unknown placeholder, or one that renders a bad id."""


def render_id(template: str, field: str, road: str, line: str, n: int) -> str:
    """Fill ``{road}``, ``{line}`` and ``{n}`` / ``{n:03d}`` in; nothing else is allowed.

    Raises :class:`TemplateError` (a ``ValueError``) naming ``field`` for a template with
    other braces or one whose result is not a valid id.
    """

    def fill(match: re.Match[str]) -> str:
        name, width = match.group(1), match.group(2)
        if width is None:
            return {"road": road, "line": line, "n": str(n)}[name]
        if name != "n":
            raise TemplateError(f"{field}: only {{n}} takes a width, got {match.group(0)!r}")
        return str(n).zfill(int(width))

    rendered = _PLACEHOLDER.sub(fill, template)
    leftover = _PLACEHOLDER.sub("", template)
    if "{" in leftover or "}" in leftover:
        raise TemplateError(
            f"{field}: the only placeholders are {{road}}, {{line}} and {{n}} (as {{n:03d}}), "
            f"got {template!r}"
        )
    if not is_valid_ap_id(rendered):
        raise TemplateError(f"{field}: {template!r} gives {rendered!r}, which is not a valid id")
    return rendered


def default_mac_prefix(road_id: str) -> str:
    """``0a:hh:hh``: locally administered, ``hh:hh`` from the BLAKE2b hash of the road id."""
    digest = hashlib.blake2b(road_id.encode(), digest_size=2).digest()
    return f"0a:{digest[0]:02x}:{digest[1]:02x}"


def layout_mac(prefix: str, line: str, index: int) -> str:
    """``{prefix}:LL:ii:ii``: ``LL`` the line letter's ASCII code, ``ii:ii`` the index."""
    return f"{prefix.lower()}:{ord(line):02x}:{index >> 8:02x}:{index & 0xFF:02x}"


@dataclass(frozen=True, slots=True)
class PlannedAP:
    ap_id: str
    mac: str
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class PlannedSubgrid:
    subgrid_id: str
    ap_ids: tuple[str, str, str, str]
    order: int


@dataclass(frozen=True, slots=True)
class Layout:
    aps: tuple[PlannedAP, ...]
    subgrids: tuple[PlannedSubgrid, ...]


def plan_layout(
    road_id: str,
    origin: tuple[float, float],
    heading_deg: float,
    spacing_m: float,
    count: int,
    width_m: float,
    line_names: tuple[str, str],
    ap_id_template: str,
    subgrid_id_template: str,
    mac_prefix: str | None,
) -> Layout:
    """APs of both lines (line 1 first, each in travel order) and the subgrids between.

    Raises ``ValueError`` naming the problem: a bad template, coincident line names, more
    than 65536 APs a line, or geometry that :func:`regular_lines` rejects.
    """
    if line_names[0].lower() == line_names[1].lower():
        raise ValueError(f"line_names: the two lines need different letters, got {line_names}")
    if count > 0x10000:
        raise ValueError(f"count: at most 65536 APs per line fit the MAC scheme, got {count}")
    lines = regular_lines(origin, math.radians(heading_deg), spacing_m, count, width_m)
    far = max(max(abs(x), abs(y)) for x, y in (*lines.line_ab, *lines.line_dc))
    if far > MAX_COORDINATE_M:
        raise ValueError(
            f"count: {count} APs {spacing_m:g} m apart reach {far:.4g} m from the site "
            f"origin, beyond the ±{MAX_COORDINATE_M:g} m every AP must stay within"
        )
    prefix = mac_prefix or default_mac_prefix(road_id)
    aps: list[PlannedAP] = []
    ids: list[list[str]] = []
    for line, points in zip(line_names, (lines.line_ab, lines.line_dc), strict=True):
        line_ids = []
        for n, (x, y) in enumerate(points):
            ap_id = render_id(ap_id_template, "ap_id_template", road_id, line, n)
            aps.append(PlannedAP(ap_id, layout_mac(prefix, line, n), x, y))
            line_ids.append(ap_id)
        ids.append(line_ids)
    first, second = ids
    subgrids = tuple(
        PlannedSubgrid(
            render_id(subgrid_id_template, "subgrid_id_template", road_id, "", n),
            (first[n], first[n + 1], second[n + 1], second[n]),
            n,
        )
        for n in range(count - 1)
    )
    seen: set[str] = set()
    for ap in aps:
        if ap.ap_id in seen:
            raise ValueError(f"ap_id_template: {ap_id_template!r} gives {ap.ap_id!r} twice")
        seen.add(ap.ap_id)
    if len({s.subgrid_id for s in subgrids}) != len(subgrids):
        raise ValueError(f"subgrid_id_template: {subgrid_id_template!r} does not give distinct ids")
    return Layout(tuple(aps), subgrids)
