"""Baselines, road layouts, and what the public API does with bad input."""

from __future__ import annotations

import math
import re

import pytest

from service.positioning import (
    Subgrid,
    fuse,
    least_squares,
    regular_lines,
    subgrids_from_lines,
    three_point_weighted_centroid,
)

RECT = Subgrid((0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0))


def _distances_to(point: tuple[float, float], labels: str) -> dict[str, float]:
    return {label: math.dist(point, RECT.aps[label]) for label in labels}


def test_three_point_takes_the_three_nearest() -> None:
    """A, B, D are nearest (5, 5)... with D moved away by its range: A 5, B 15, C 30, D 7:
    the three nearest are A, D, B; C is left out, so the answer is the same without C."""
    with_c = {"A": 5.0, "B": 15.0, "C": 30.0, "D": 7.0}
    without_c = {"A": 5.0, "B": 15.0, "D": 7.0}
    fix = three_point_weighted_centroid(RECT, with_c)
    assert fix.case == "three_point"
    assert fix.k == 4
    assert fix.position == three_point_weighted_centroid(RECT, without_c).position


def test_three_point_ties_follow_label_order() -> None:
    """All four at 12 m: A, B, C are taken (D loses the tie)."""
    four = three_point_weighted_centroid(RECT, dict.fromkeys("ABCD", 12.0))
    abc = three_point_weighted_centroid(RECT, dict.fromkeys("ABC", 12.0))
    assert four.position == abc.position


def test_three_point_hand_worked() -> None:
    """A, B, C at 2 m: every pair separate, each gives the midpoint of its facing points:
    AB (10, 0), BC (20, 5), AC (10, 5); equal weights 1/4: centroid (40/3, 10/3)."""
    fix = three_point_weighted_centroid(RECT, dict.fromkeys("ABC", 2.0))
    assert fix.position == pytest.approx((40 / 3, 10 / 3))


def test_three_point_tangent_pair() -> None:
    """A 4, B 16.005 (tangent), D 6 gives the tangent point (3.9975, 0) for AB."""
    d = {"A": 4.0, "B": 16.005, "D": 6.0}
    w_ab, w_ad, w_bd = 1 / 20.005, 1 / 10.0, 1 / 22.005
    # AD: a = (100 + 16 − 36)/20 = 4, h = 0: (0, 4) twice. BD separate? 22.005 < √500 = 22.36:
    # yes: inverse-distance point of B + 16.005·e and D − 6·e, e = (−2, 1)/√5.
    ex, ey = -2 / math.sqrt(5), 1 / math.sqrt(5)
    f_b = (20 + 16.005 * ex, 16.005 * ey)
    f_d = (0 - 6 * ex, 10 - 6 * ey)
    p_bd = ((f_b[0] * 6 + f_d[0] * 16.005) / 22.005, (f_b[1] * 6 + f_d[1] * 16.005) / 22.005)
    expected = (
        (3.9975 * w_ab + 0.0 * w_ad + p_bd[0] * w_bd) / (w_ab + w_ad + w_bd),
        (0.0 * w_ab + 4.0 * w_ad + p_bd[1] * w_bd) / (w_ab + w_ad + w_bd),
    )
    assert three_point_weighted_centroid(RECT, d).position == pytest.approx(expected)


@pytest.mark.parametrize("method", [three_point_weighted_centroid, least_squares])
def test_baselines_need_three_aps(method: object) -> None:
    fix = method(RECT, {"A": 5.0, "B": 6.0})  # type: ignore[operator]
    assert fix.position is None
    assert fix.case == "too_few_aps"
    assert fix.k == 2


@pytest.mark.parametrize("labels", ["ABCD", "ABC", "BCD", "ACD"])
def test_least_squares_noiseless_recovers_the_point(labels: str) -> None:
    truth = (7.0, 3.0)
    fix = least_squares(RECT, _distances_to(truth, labels))
    assert fix.case == "least_squares"
    assert fix.position == pytest.approx(truth, abs=1e-6)


def test_least_squares_clamps_and_iteration_limit() -> None:
    far = {"A": 40.0, "B": 30.0, "C": 35.0, "D": 45.0}
    unclamped = least_squares(RECT, far, clamp=False)
    assert unclamped.position is not None
    assert not RECT.contains(unclamped.position)
    clamped = least_squares(RECT, far)
    assert clamped.position is not None
    assert RECT.contains(clamped.position)
    # One step from the centre is not yet the optimum.
    one = least_squares(RECT, _distances_to((2.0, 8.0), "ABCD"), max_iterations=1)
    assert one.position is not None
    assert math.dist(one.position, (2.0, 8.0)) > 1e-3


def test_least_squares_survives_a_rejected_step() -> None:
    """Inconsistent ranges from the centre: the first full Gauss-Newton step overshoots,
    LM raises its damping and still ends at a local minimum no worse than the start."""
    d = {"A": 0.5, "B": 0.5, "C": 30.0, "D": 0.5}
    fix = least_squares(RECT, d, clamp=False)
    assert fix.position is not None

    def cost(p: tuple[float, float]) -> float:
        return sum((math.dist(p, RECT.aps[label]) - r) ** 2 for label, r in d.items())

    assert cost(fix.position) <= cost(RECT.centre)


def test_regular_lines_and_subgrids() -> None:
    lines = regular_lines((100.0, 50.0), math.pi / 2, 25.0, 4, 12.0)
    assert lines.line_ab[3] == pytest.approx((100.0, 125.0))
    assert lines.line_dc[0] == pytest.approx((88.0, 50.0))  # left of +y is −x
    subgrids = subgrids_from_lines(lines.line_ab, lines.line_dc)
    assert len(subgrids) == 3
    g = subgrids[1]
    assert g.a == pytest.approx(lines.line_ab[1])
    assert g.b == pytest.approx(lines.line_ab[2])
    assert g.c == pytest.approx(lines.line_dc[2])
    assert g.d == pytest.approx(lines.line_dc[1])
    assert g.side_lengths == pytest.approx({"AB": 25.0, "BC": 12.0, "CD": 25.0, "DA": 12.0})
    assert g.u == pytest.approx((0.0, 1.0), abs=1e-12)


def test_regular_lines_other_handedness() -> None:
    lines = regular_lines((0.0, 0.0), 0.0, 10.0, 2, -8.0)
    (g,) = subgrids_from_lines(lines.line_ab, lines.line_dc)
    assert g.v == pytest.approx((0.0, -1.0))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (((0.0, 0.0), math.nan, 10.0, 3, 5.0), "heading must be finite"),
        (((0.0, 0.0), 0.0, 0.0, 3, 5.0), "spacing must be a positive"),
        (((0.0, 0.0), 0.0, 10.0, 1, 5.0), "count must be at least 2"),
        (((0.0, 0.0), 0.0, 10.0, 3, 0.0), "width must be a non-zero"),
        (((0.0, math.inf), 0.0, 10.0, 3, 5.0), "origin (0.0, inf) is not finite"),
    ],
)
def test_regular_lines_rejects(args: tuple, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ValueError, match=re.escape(message)):
        regular_lines(*args)


def test_subgrids_from_lines_rejects() -> None:
    with pytest.raises(ValueError, match="differ in length: 3 against 2"):
        subgrids_from_lines([(0, 0), (1, 0), (2, 0)], [(0, 1), (1, 1)])
    with pytest.raises(ValueError, match="at least 2 APs"):
        subgrids_from_lines([(0, 0)], [(0, 1)])
    with pytest.raises(ValueError, match="subgrid 1: APs A and B coincide"):
        subgrids_from_lines([(0, 0), (1, 0), (1, 0)], [(0, 1), (1, 1), (2, 1)])


BAD_DISTANCES = [
    ({"A": math.nan}, "distance of A must be finite and in (0, 1e+06] m, got nan"),
    ({"A": 5.0, "B": math.inf}, "distance of B must be finite"),
    ({"C": 0.0}, "distance of C must be finite and in (0, 1e+06] m, got 0.0"),
    ({"D": -3.0}, "got -3.0"),
    ({"A": 2e6}, "got 2000000.0"),
    ({"A": "far"}, "distance of A is not a number: 'far'"),
    ({"E": 5.0}, "unknown AP label 'E': labels are A, B, C and D"),
    ({}, "distances is empty: at least one AP must have been heard"),
    ([5.0], "distances must map AP labels to metres"),
]


@pytest.mark.parametrize(("distances", "message"), BAD_DISTANCES)
@pytest.mark.parametrize("method", [fuse, three_point_weighted_centroid, least_squares])
def test_bad_distances_raise_naming_the_value(
    method: object, distances: object, message: str
) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        method(RECT, distances)  # type: ignore[operator]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"previous": (math.nan, 1.0)}, "previous (nan, 1.0) is not finite"),
        ({"previous": "here"}, "previous must be an (x, y) pair"),
        ({"heading": (1.0, math.inf)}, "heading (1.0, inf) is not finite"),
        ({"heading": (1.0,)}, "heading must be an (x, y) pair"),
        ({"epsilon": -0.1}, "epsilon must be a finite number >= 0 m, got -0.1"),
        ({"epsilon": math.nan}, "epsilon must be a finite number"),
    ],
)
def test_bad_fuse_arguments(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        fuse(RECT, {"A": 5.0}, **kwargs)  # type: ignore[arg-type]


def test_tiny_and_huge_headings_normalise() -> None:
    tiny = fuse(RECT, {"A": 5.0}, previous=(10.0, 5.0), heading=(5e-324, 0.0))
    huge = fuse(RECT, {"A": 5.0}, previous=(10.0, 5.0), heading=(1e300, 1e300))
    assert tiny.position == pytest.approx((2.0, 1.0))
    assert huge.position is not None
    assert all(math.isfinite(c) for c in huge.position)
