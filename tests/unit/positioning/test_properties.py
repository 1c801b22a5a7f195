"""Properties of the fusion over random roads: any heading in [0, 2π), both handednesses,
irregular surveyed quadrilaterals, and distances that include near-tangent and contained
pairs.

* Noiseless distances to a point inside the subgrid: k = 4 returns that point.
* Rotating and translating the whole road rotates and translates every fix.
* No input that passes validation produces NaN or infinity, in fusion or the baselines.
* The patent's corrected closed form for k = 1 agrees with the vector form.
* The distance strategy reaches every case name (so the properties cover every case).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, Phase, assume, event, find, given, settings
from hypothesis import strategies as st

from service.positioning import (
    CASES,
    LABELS,
    Subgrid,
    fuse,
    least_squares,
    three_point_weighted_centroid,
)
from service.positioning.geometry import (
    ADJACENT_PAIRS,
    DEFAULT_EPSILON_M,
    INSIDE_TOLERANCE_M,
    SAME_SIDE_PAIRS,
    intersection_points,
    midpoint,
)

Point = tuple[float, float]


@dataclass(frozen=True)
class Road:
    """A subgrid in its road frame: origin, heading θ, handedness and the four corners."""

    subgrid: Subgrid
    origin: Point
    theta: float
    hand: float
    length: float
    width: float

    def site(self, s: float, t: float) -> Point:
        ux, uy = math.cos(self.theta), math.sin(self.theta)
        vx, vy = -uy * self.hand, ux * self.hand
        return (self.origin[0] + s * ux + t * vx, self.origin[1] + s * uy + t * vy)


@st.composite
def roads(draw: st.DrawFn, min_size: float = 4.0, max_size: float = 60.0) -> Road:
    theta = draw(st.floats(min_value=0.0, max_value=2 * math.pi, exclude_max=True))
    hand = draw(st.sampled_from([1.0, -1.0]))
    origin = (
        draw(st.floats(min_value=-5000.0, max_value=5000.0)),
        draw(st.floats(min_value=-5000.0, max_value=5000.0)),
    )
    length = draw(st.floats(min_value=min_size, max_value=max_size))
    width = draw(st.floats(min_value=min_size, max_value=max_size / 2))
    jitter = draw(st.floats(min_value=0.0, max_value=0.1)) * min(length, width)
    offsets = [
        draw(st.floats(min_value=-jitter, max_value=jitter)) if jitter > 0 else 0.0
        for _ in range(8)
    ]
    corners_st = [(0.0, 0.0), (length, 0.0), (length, width), (0.0, width)]
    tmp = Road(Subgrid((0, 0), (1, 0), (1, 1), (0, 1)), origin, theta, hand, length, width)
    corners = [
        tmp.site(s + offsets[2 * n], t + offsets[2 * n + 1]) for n, (s, t) in enumerate(corners_st)
    ]
    try:
        subgrid = Subgrid(*corners)
    except ValueError:
        assume(False)
        raise  # unreachable: assume(False) aborts the example
    return Road(subgrid, origin, theta, hand, length, width)


def inside_point(subgrid: Subgrid, sigma: float, tau: float) -> Point:
    """Bilinear interpolation of the corners: inside a convex quadrilateral."""
    a, b, c, d = subgrid.a, subgrid.b, subgrid.c, subgrid.d
    return (
        (1 - sigma) * (1 - tau) * a[0]
        + sigma * (1 - tau) * b[0]
        + sigma * tau * c[0]
        + (1 - sigma) * tau * d[0],
        (1 - sigma) * (1 - tau) * a[1]
        + sigma * (1 - tau) * b[1]
        + sigma * tau * c[1]
        + (1 - sigma) * tau * d[1],
    )


@dataclass(frozen=True)
class Window:
    road: Road
    distances: dict[str, float]
    previous: Point | None
    heading: Point | None


@st.composite
def windows(draw: st.DrawFn) -> Window:
    """A subgrid, a subset of its APs and their distances, a previous fix and a heading.

    Distances start from a true point inside the subgrid times a log-normal-ish factor; one
    pair may then be twisted into near-tangency (external, within a few ε) or containment
    (internal tangency included), so those rare relations occur often.
    """
    road = draw(roads())
    g = road.subgrid
    truth = inside_point(
        g, draw(st.floats(min_value=0.0, max_value=1.0)), draw(st.floats(0.0, 1.0))
    )
    labels = draw(
        st.lists(st.sampled_from(LABELS), min_size=1, max_size=4, unique=True).map(sorted)
    )
    distances = {
        label: max(0.5, math.dist(truth, g.aps[label]) * draw(st.floats(0.3, 2.5)))
        for label in labels
    }
    if len(labels) >= 2:
        i, j = draw(st.sampled_from(list(itertools.combinations(labels, 2))))
        l = math.dist(g.aps[i], g.aps[j])
        twist = draw(st.sampled_from(["none", "tangent", "contained", "internal"]))
        if twist == "tangent":
            share = draw(st.floats(0.05, 0.95))
            delta = draw(st.floats(-3 * DEFAULT_EPSILON_M, 3 * DEFAULT_EPSILON_M))
            distances[i] = share * l
            distances[j] = (1 - share) * l + delta
        elif twist in ("contained", "internal"):
            small = draw(st.floats(0.5, 10.0))
            extra = 0.0 if twist == "internal" else draw(st.floats(0.0, 20.0))
            distances[i], distances[j] = l + small + extra, small
    previous = None
    if draw(st.booleans()):
        previous = road.site(
            draw(st.floats(-0.5 * road.length, 1.5 * road.length)),
            draw(st.floats(-0.5 * road.width, 1.5 * road.width)),
        )
    heading = None
    if draw(st.booleans()):
        phi = draw(st.floats(0.0, 2 * math.pi))
        heading = (math.cos(phi), math.sin(phi))
    return Window(road, distances, previous, heading)


def decision_margin(w: Window) -> float:
    """How far the input is from any discrete decision of the fusion (m).

    Rigid motions change the last bits of every coordinate; an input within rounding of a
    threshold (tangency ε, containment, the inside test, a "nearer" or "ahead" comparison)
    may legitimately go either way. The invariance property holds away from them.
    """
    g, d = w.road.subgrid, w.distances
    margins = [math.inf]
    for i, j in itertools.combinations(d, 2):
        ci, cj = g.aps[i], g.aps[j]
        l = math.dist(ci, cj)
        margins.append(abs(abs(d[i] + d[j] - l) - DEFAULT_EPSILON_M))
        margins.append(abs(l - abs(d[i] - d[j])))
        margins.append(abs(d[i] + d[j] - l))
        if d[i] + d[j] > l > abs(d[i] - d[j]):
            p, q = intersection_points(ci, d[i], cj, d[j])
            for point in (p, q):
                for k in range(4):
                    e0, e1 = g.aps[LABELS[k]], g.aps[LABELS[(k + 1) % 4]]
                    ex, ey = e1[0] - e0[0], e1[1] - e0[1]
                    n = math.hypot(ex, ey)
                    side = (ex * (point[1] - e0[1]) - ey * (point[0] - e0[0])) / n
                    margins.append(abs(abs(side) - INSIDE_TOLERANCE_M))
                    margins.append(abs(side))
            targets = [g.aps[label] for label in LABELS if label not in (i, j)]
            targets.append(midpoint(targets[0], targets[1]))
            for target in targets:
                margins.append(abs(math.dist(p, target) - math.dist(q, target)))
            if frozenset((i, j)) in SAME_SIDE_PAIRS:
                n_i = g.normals[i]
                into = [(pt[0] - ci[0]) * n_i[0] + (pt[1] - ci[1]) * n_i[1] for pt in (p, q)]
                margins.append(abs(into[0] - into[1]))
        if frozenset((i, j)) in SAME_SIDE_PAIRS:
            margins.append(abs(d[i] - d[j]))
    if len(d) == 1 and w.previous is not None:
        (label,) = d
        c = g.aps[label]
        dist = math.dist(w.previous, c)
        margins.append(abs(dist - d[label]))
        margins.append(dist)
        if dist > d[label]:
            heading = w.heading or g.u
            hn = math.hypot(*heading)
            # |(M₊ − M₋)·h| = 2·r·sin φ·|e⊥·h|
            e = ((w.previous[0] - c[0]) / dist, (w.previous[1] - c[1]) / dist)
            sin_phi = math.sqrt(max(0.0, 1 - (d[label] / dist) ** 2))
            gap = 2 * d[label] * sin_phi * abs(-e[1] * heading[0] + e[0] * heading[1]) / hn
            margins.append(abs(gap - 1e-9))
    return min(margins)


def rigid(p: Point, alpha: float, shift: Point) -> Point:
    ca, sa = math.cos(alpha), math.sin(alpha)
    return (ca * p[0] - sa * p[1] + shift[0], sa * p[0] + ca * p[1] + shift[1])


@given(roads(), st.floats(0.03, 0.97), st.floats(0.03, 0.97))
def test_k4_noiseless_returns_the_point(road: Road, sigma: float, tau: float) -> None:
    g = road.subgrid
    truth = inside_point(g, sigma, tau)
    d = {label: math.dist(truth, g.aps[label]) for label in LABELS}
    for i, j, _k, _l in ADJACENT_PAIRS:
        # Away from ε-tangency, where the tangent point would replace the true one.
        assume(d[i] + d[j] - math.dist(g.aps[i], g.aps[j]) > 5 * DEFAULT_EPSILON_M)
    for clamp in (True, False):
        fix = fuse(g, d, clamp=clamp)
        assert fix.case == "k4"
        assert fix.position is not None
        assert math.dist(fix.position, truth) <= 1e-6


@settings(suppress_health_check=[HealthCheck.filter_too_much])
@given(
    windows(),
    st.floats(0.0, 2 * math.pi, exclude_max=True),
    st.floats(-1e4, 1e4),
    st.floats(-1e4, 1e4),
    st.booleans(),
)
def test_rigid_motion_moves_every_fix(
    w: Window, alpha: float, sx: float, sy: float, clamp: bool
) -> None:
    assume(decision_margin(w) > 1e-7)
    g = w.road.subgrid
    moved = Subgrid(*(rigid(p, alpha, (sx, sy)) for p in (g.a, g.b, g.c, g.d)))
    previous = None if w.previous is None else rigid(w.previous, alpha, (sx, sy))
    heading = None if w.heading is None else rigid(w.heading, alpha, (0.0, 0.0))
    before = fuse(g, w.distances, w.previous, w.heading, clamp=clamp)
    after = fuse(moved, w.distances, previous, heading, clamp=clamp)
    event(before.case)
    assert after.case == before.case
    if before.position is None:
        assert after.position is None
    else:
        assert after.position is not None
        assert math.dist(after.position, rigid(before.position, alpha, (sx, sy))) <= 1e-6


@st.composite
def extreme_windows(draw: st.DrawFn) -> tuple[Subgrid, dict[str, float], Point | None, Point]:
    """Anything validation lets through: subgrids from millimetres to 100 km, distances
    over the whole accepted range (0, 1e6] m, subnormals included, any previous fix."""
    road = draw(roads(min_size=1e-3, max_size=1e5))
    labels = draw(st.lists(st.sampled_from(LABELS), min_size=1, max_size=4, unique=True))
    d = {label: draw(st.floats(min_value=0.0, max_value=1e6, exclude_min=True)) for label in labels}
    coord = st.floats(min_value=-1e9, max_value=1e9)
    previous = draw(st.none() | st.tuples(coord, coord))
    heading = draw(st.tuples(st.floats(-1e300, 1e300), st.floats(-1e300, 1e300)))
    return road.subgrid, d, previous, heading


@settings(max_examples=300)
@given(extreme_windows())
def test_no_valid_input_gives_nan_or_infinity(
    window: tuple[Subgrid, dict[str, float], Point | None, Point],
) -> None:
    g, d, previous, heading = window
    results = [
        fuse(g, d, previous, heading),
        fuse(g, d, previous, heading, clamp=False),
        three_point_weighted_centroid(g, d),
        three_point_weighted_centroid(g, d, clamp=False),
        least_squares(g, d),
        least_squares(g, d, clamp=False),
    ]
    for fix in results:
        for point in (fix.position, fix.unclamped):
            if point is not None:
                assert all(math.isfinite(c) for c in point), (fix.case, point)
        if fix.position is not None:
            assert g.contains(fix.position) or fix.position == fix.unclamped


def k1_closed_form(c: Point, r: float, previous: Point, slope: float) -> Point:
    """The patent's eq. 3, 4 with the typo corrected, in its own frame (road along y, the
    road towards +x from the AP): the fix for the tangent line of slope Δ through p'."""
    x_r, y_r = c
    x_p, y_p = previous
    x_m = (x_r + slope * y_r - slope * y_p + slope * slope * x_p) / (slope * slope + 1)
    y_m = slope * (x_m - x_p) + y_p
    return ((x_m + x_r + r) / 2, (y_m + y_r) / 2)


@given(
    roads(),
    st.sampled_from(LABELS),
    st.floats(0.5, 40.0),
    st.floats(-80.0, 80.0),
    st.floats(-80.0, 80.0),
    st.floats(0.0, 2 * math.pi),
)
def test_k1_closed_form_agrees_with_vector_form(
    road: Road, label: str, r: float, ps: float, pt: float, phi: float
) -> None:
    g = road.subgrid
    previous = road.site(ps, pt)
    heading = (math.cos(phi), math.sin(phi))
    c = g.aps[label]
    assume(math.dist(previous, c) > r * 1.001)
    fix = fuse(g, {label: r}, previous, heading, clamp=False)
    assert fix.case == "k1"
    assert fix.position is not None
    # The patent's frame: x along the AP's inward normal, y along the road.
    n = g.normals[label]
    y_axis = (-n[1], n[0])

    def to_patent(p: Point) -> Point:
        return (p[0] * n[0] + p[1] * n[1], p[0] * y_axis[0] + p[1] * y_axis[1])

    c_p, prev_p, fix_p = to_patent(c), to_patent(previous), to_patent(fix.position)
    # The chosen tangent point M = 2·p − P, with P = c + r·n, i.e. (x_r + r, y_r).
    m = (2 * fix_p[0] - (c_p[0] + r), 2 * fix_p[1] - c_p[1])
    a, b = prev_p[0] - c_p[0], prev_p[1] - c_p[1]
    assume(abs(a * a - r * r) > 1e-3 * r * r)  # Δ± undefined where a² = r² (vertical tangent)
    root = r * math.sqrt(a * a + b * b - r * r)
    slopes = [(a * b + root) / (a * a - r * r), (a * b - root) / (a * a - r * r)]
    assume(abs(m[0] - prev_p[0]) > 1e-6)
    chosen = (m[1] - prev_p[1]) / (m[0] - prev_p[0])
    slope = min(slopes, key=lambda s: abs(s - chosen))
    assert slope == pytest.approx(chosen, rel=1e-6, abs=1e-6)
    expected = k1_closed_form(c_p, r, prev_p, slope)
    assert math.dist(expected, fix_p) <= 1e-6 * max(1.0, math.dist(prev_p, c_p))


@pytest.mark.parametrize("case", CASES)
def test_distance_strategy_reaches_every_case(case: str) -> None:
    # Generation only: any example of the case proves it reachable, so the (costly)
    # shrinking of the first one found to a minimal one is skipped.
    found = find(
        windows(),
        lambda w: fuse(w.road.subgrid, w.distances, w.previous, w.heading).case == case,
        settings=settings(max_examples=5000, database=None, phases=[Phase.generate]),
    )
    assert fuse(found.road.subgrid, found.distances, found.previous, found.heading).case == case
