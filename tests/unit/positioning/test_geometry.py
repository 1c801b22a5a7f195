"""Geometric primitives and the Subgrid: relations, points, inside test, clamp, road frame."""

from __future__ import annotations

import math
import re

import pytest

from service.positioning import PairRelation, Subgrid, pair_relation
from service.positioning.geometry import (
    intersection_points,
    inverse_distance_point,
    nearer,
    segment_points,
    tangent_point,
)

RECT = Subgrid((0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0))
O = (0.0, 0.0)
X10 = (10.0, 0.0)


@pytest.mark.parametrize(
    ("di", "dj", "relation"),
    [
        (4.0, 6.0, PairRelation.TANGENT),  # exact external tangency
        (4.0, 6.009, PairRelation.TANGENT),  # within ε above
        (4.0, 5.991, PairRelation.TANGENT),  # within ε below
        (4.0, 5.98, PairRelation.SEPARATE),
        (15.0, 5.0, PairRelation.CONTAINED),  # internal tangency counts as contained
        (20.0, 1.0, PairRelation.CONTAINED),
        (1.0, 20.0, PairRelation.CONTAINED),
        (7.0, 7.0, PairRelation.INTERSECTING),
    ],
)
def test_pair_relation(di: float, dj: float, relation: PairRelation) -> None:
    assert pair_relation(O, di, X10, dj) is relation
    assert pair_relation(X10, dj, O, di) is relation


def test_tangency_tolerance_is_a_parameter() -> None:
    assert pair_relation(O, 4.0, X10, 6.05, epsilon=0.1) is PairRelation.TANGENT
    assert pair_relation(O, 4.0, X10, 6.05) is PairRelation.INTERSECTING


def test_intersection_points_lie_on_both_circles() -> None:
    p, q = intersection_points((1.0, 2.0), 7.0, (9.0, -3.0), 6.0)
    for point in (p, q):
        assert math.dist(point, (1.0, 2.0)) == pytest.approx(7.0)
        assert math.dist(point, (9.0, -3.0)) == pytest.approx(6.0)
    # "+" first: c_i + a·e + h·e⊥ is to the left of the ray from c_i to c_j.
    e = (8.0, -5.0)
    assert e[0] * (p[1] - 2.0) - e[1] * (p[0] - 1.0) > 0


def test_intersection_points_of_just_separate_circles_collapse() -> None:
    """h = sqrt(max(0, ...)) keeps rounding from producing NaN."""
    p, q = intersection_points(O, 4.0, X10, 6.0)
    assert p == pytest.approx((4.0, 0.0))
    assert q == pytest.approx((4.0, 0.0))


def test_tangent_point_is_symmetric() -> None:
    assert tangent_point(O, 4.0, X10, 6.004) == pytest.approx((3.998, 0.0))
    assert tangent_point(X10, 6.004, O, 4.0) == pytest.approx((3.998, 0.0))


def test_segment_points_separate() -> None:
    (fi, fj) = segment_points(O, 2.0, X10, 3.0)
    assert (*fi, *fj) == pytest.approx((2.0, 0.0, 7.0, 0.0))


def test_segment_points_contained_use_the_ray_from_the_big_centre() -> None:
    """Big circle at the origin (r 20), small at (10, 0) r 1: both points on +x."""
    fi, fj = segment_points(O, 20.0, X10, 1.0)
    assert (*fi, *fj) == pytest.approx((20.0, 0.0, 11.0, 0.0))
    # Named the other way round, the same two points come back in call order.
    fi, fj = segment_points(X10, 1.0, O, 20.0)
    assert (*fi, *fj) == pytest.approx((11.0, 0.0, 20.0, 0.0))


def test_inverse_distance_point_weighs_the_nearer_ap_more() -> None:
    """(2, 0)·3 + (7, 0)·2 over 5 = (4, 0): nearer the (2, 0) point of the nearer AP."""
    assert inverse_distance_point(O, 2.0, X10, 3.0) == pytest.approx((4.0, 0.0))
    assert inverse_distance_point(X10, 3.0, O, 2.0) == pytest.approx((4.0, 0.0))
    # Contained: (20, 0)·1 + (11, 0)·20 over 21.
    assert inverse_distance_point(O, 20.0, X10, 1.0) == pytest.approx((240.0 / 21.0, 0.0))


def test_nearer_tie_takes_first() -> None:
    assert nearer((1.0, 0.0), (-1.0, 0.0), O) == (1.0, 0.0)
    assert nearer((2.0, 0.0), (-1.0, 0.0), O) == (-1.0, 0.0)


def test_subgrid_frame_and_side_lengths() -> None:
    assert RECT.u == (1.0, 0.0)
    assert RECT.v == (0.0, 1.0)
    assert RECT.normals == {"A": (0.0, 1.0), "B": (0.0, 1.0), "C": (0.0, -1.0), "D": (0.0, -1.0)}
    assert RECT.side_lengths == {"AB": 20.0, "BC": 10.0, "CD": 20.0, "DA": 10.0}
    assert RECT.centre == (10.0, 5.0)
    assert "Subgrid(a=(0.0, 0.0)" in repr(RECT)


def test_subgrid_of_other_handedness() -> None:
    """D to the right of A → B: v points −y, normals follow, the quadrilateral is clockwise."""
    mirrored = Subgrid((0.0, 0.0), (20.0, 0.0), (20.0, -10.0), (0.0, -10.0))
    assert mirrored.v == (0.0, -1.0)
    assert mirrored.normals["C"] == (0.0, 1.0)
    assert mirrored.contains((5.0, -5.0))
    assert not mirrored.contains((5.0, 5.0))
    assert mirrored.to_road((5.0, -4.0)) == pytest.approx((5.0, 4.0))


def test_irregular_surveyed_subgrid() -> None:
    """Surveyed positions need not form a rectangle."""
    g = Subgrid((0.0, 0.0), (21.0, 0.4), (19.5, 11.0), (0.3, 9.2))
    assert g.l_BC == pytest.approx(math.hypot(1.5, 10.6))
    assert g.contains((10.0, 5.0))


def test_contains_boundary_and_tolerance() -> None:
    assert RECT.contains((0.0, 0.0))
    assert RECT.contains((20.0, 5.0))
    assert RECT.contains((10.0, -0.9e-6))
    assert not RECT.contains((10.0, -1.1e-6))
    assert not RECT.contains((25.0, 5.0))


def test_clamp_moves_outside_points_to_the_nearest_boundary_point() -> None:
    assert RECT.clamp((5.0, 5.0)) == (5.0, 5.0)
    assert RECT.clamp((5.0, -3.0)) == pytest.approx((5.0, 0.0))
    assert RECT.clamp((25.0, 15.0)) == pytest.approx((20.0, 10.0))
    assert RECT.clamp((-1.0, 4.0)) == pytest.approx((0.0, 4.0))
    skew = Subgrid((0.0, 0.0), (10.0, 0.0), (12.0, 10.0), (-8.0, 10.0))
    # Nearest point of the slanted edge DA for a point left of it.
    p = skew.clamp((-10.0, 0.0))
    assert skew.contains(p)
    ex, ey = 8.0 / math.hypot(8, 10), -10.0 / math.hypot(8, 10)  # unit vector D → A
    along = (-10.0 + 8.0) * ex + (0.0 - 10.0) * ey
    assert p == pytest.approx((-8.0 + along * ex, 10.0 + along * ey))


def test_road_frame_round_trip() -> None:
    g = Subgrid((3.0, 4.0), (3.0 + 16.0, 4.0 + 12.0), (3.0 + 10.0, 4.0 + 20.0), (-3.0, 12.0))
    s, t = g.to_road((3.0 + 8.0 - 3.0, 4.0 + 6.0 + 4.0))
    assert (s, t) == pytest.approx((10.0, 5.0))
    assert g.from_road(s, t) == pytest.approx((8.0, 14.0))


@pytest.mark.parametrize(
    ("corners", "message"),
    [
        (((0, 0), (0, 0), (20, 10), (0, 10)), "APs A and B coincide"),
        (((0, 0), (20, 0), (20, 10), (20, 10.0000001)), "APs C and D coincide"),
        (((0, 0), (20, 0), (20, 10), (30, 0)), "D (30.0, 0.0) lies on line AB"),
        (((0, 0), (20, 0), (20, -10), (0, 10)), "C (20.0, -10.0) is not on D's side"),
        (((0, 0), (20, 0), (0, 10), (20, 10)), "self-crossing or not convex"),
        (((0, 0), (20, 0), (5, 2), (0, 10)), "not convex at C"),
        (((0, 0), (20, 0), (20, 10), (float("nan"), 10)), "AP D (nan, 10.0) is not finite"),
        (((0, 0), (20, 0), (20, 10), (0, float("inf"))), "is not finite"),
        (((0, 0), (20, 0), (20, 10), (0, 2e9)), "exceeds 1e+09 m"),
        (((0, 0), (20, 0), (20, 10), (0, 1, 2)), "AP D must be an (x, y) pair"),
        (((0, 0), (20, 0), (20, 10), "ab"), "AP D must be an (x, y) pair"),
        (((0, 0), (20, 0), (20, 10), None), "AP D must be an (x, y) pair"),
        (((0, 0), (20, 0), ("x", 1), (0, 10)), "AP C must be an (x, y) pair"),
    ],
)
def test_subgrid_rejects_bad_quadrilaterals(corners: tuple, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ValueError, match=re.escape(message)):
        Subgrid(*corners)
