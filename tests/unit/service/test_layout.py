"""plan_layout: ids from templates, MACs from the scheme, geometry of regular_lines."""

from __future__ import annotations

import pytest

from service.adapters.http.layout import (
    TemplateError,
    default_mac_prefix,
    layout_mac,
    plan_layout,
    render_id,
)
from service.engine import APInfo, Registry, RoadInfo, SubgridInfo


def test_templates_take_road_line_and_a_padded_index() -> None:
    assert render_id("{road}-{line}-{n:03d}", "f", "r1", "L", 7) == "r1-L-007"
    assert render_id("{line}{n}", "f", "r1", "R", 12) == "R12"
    assert render_id("S{n:04d}", "f", "r", "", 3) == "S0003"


@pytest.mark.parametrize(
    "template",
    ["{road.__class__}", "{n!r}", "{x}", "{line:03d}", "{n:4d}", "a/{n}", "{{n}}", "", "-{n}"],
)
def test_anything_else_is_refused_naming_the_field(template: str) -> None:
    with pytest.raises(TemplateError, match=r"^ap_id_template: "):
        render_id(template, "ap_id_template", "r1", "L", 1)


def test_macs_follow_the_scheme() -> None:
    assert layout_mac("0A:1B:9E", "L", 3) == "0a:1b:9e:4c:00:03"
    assert layout_mac("0a:1b:9e", "R", 258) == "0a:1b:9e:52:01:02"
    prefix = default_mac_prefix("north")
    assert prefix.startswith("0a:")
    assert prefix == default_mac_prefix("north")
    assert prefix != default_mac_prefix("south")


def test_layout_is_a_valid_registry_in_patent_order() -> None:
    layout = plan_layout(
        "r1", (10.0, 5.0), 90.0, 20.0, 4, 12.0, ("L", "R"), "{line}-{n}", "S-{n}", None
    )
    assert [a.ap_id for a in layout.aps] == ["L-0", "L-1", "L-2", "L-3", "R-0", "R-1", "R-2", "R-3"]
    by_id = {a.ap_id: a for a in layout.aps}
    assert (round(by_id["L-2"].x, 9), round(by_id["L-2"].y, 9)) == (10.0, 45.0)
    assert (round(by_id["R-2"].x, 9), round(by_id["R-2"].y, 9)) == (-2.0, 45.0)  # left of +y
    assert [s.ap_ids for s in layout.subgrids] == [
        ("L-0", "L-1", "R-1", "R-0"),
        ("L-1", "L-2", "R-2", "R-1"),
        ("L-2", "L-3", "R-3", "R-2"),
    ]
    assert [s.order for s in layout.subgrids] == [0, 1, 2]
    registry = Registry.validated(
        [RoadInfo("r1", 10.0, 5.0, 1.5707963267948966)],
        [APInfo(a.ap_id, a.mac, "r1", a.x, a.y) for a in layout.aps],
        [SubgridInfo(s.subgrid_id, "r1", s.ap_ids, -40.0, 2.7) for s in layout.subgrids],
    )
    assert len(registry.geometry) == 3


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"width_m": 0.0}, "width"),
        ({"line_names": ("L", "l")}, "line_names"),
        ({"ap_id_template": "AP"}, "ap_id_template"),
        ({"subgrid_id_template": "S"}, "subgrid_id_template"),
        ({"count": 70_000}, "count"),
        ({"count": 10_000, "spacing_m": 10_000.0}, "reach 9.999e.07 m from the site origin"),
    ],
)
def test_bad_layouts_say_why(changes: dict[str, object], message: str) -> None:
    args: dict[str, object] = {
        "road_id": "r1",
        "origin": (0.0, 0.0),
        "heading_deg": 0.0,
        "spacing_m": 20.0,
        "count": 3,
        "width_m": 12.0,
        "line_names": ("L", "R"),
        "ap_id_template": "{line}-{n}",
        "subgrid_id_template": "S-{n}",
        "mac_prefix": None,
    }
    args.update(changes)
    with pytest.raises(ValueError, match=message):
        plan_layout(**args)  # type: ignore[arg-type]
