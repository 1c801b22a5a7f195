"""The shared radio likelihood: its reading model refuses what it cannot weigh, and its
batched evaluation (chunks, heard and silent columns, grids) gives every row the numbers
it would get alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.positioning.radio import ReadingModel, WindowReading
from tests.unit.positioning.test_bayes import AP_S, AP_T, radio, window


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"outlier_loss_max_db": 0.0}, "outlier_loss_max_db must be a positive number"),
        ({"detection_range_m": math.nan}, "detection_range_m must be a positive number"),
        ({"systematic_fraction": -0.1}, r"systematic_fraction must be a number >= 0"),
        ({"systematic_min_db": math.inf}, r"systematic_min_db must be a number >= 0"),
        ({"outlier_probability": -0.5}, r"outlier_probability must be in \[0, 1\]"),
        ({"max_heard": 0}, "max_heard must be at least 1"),
        ({"max_silent": -1}, "max_silent at least 0"),
    ],
)
def test_reading_model_refuses_what_it_cannot_weigh(
    changes: dict[str, float], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        ReadingModel(**changes)  # type: ignore[arg-type]


def test_the_defaults_are_a_valid_model() -> None:
    model = ReadingModel()
    assert model.max_heard >= 1
    assert 0.0 <= model.outlier_probability <= 1.0


def _windows(count: int, seed: int) -> list[WindowReading]:
    """Windows anywhere on the test road, heard by 1 to 10 APs (reach 8-60 m)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        s, t = rng.uniform(0.0, 200.0), rng.uniform(-11.0, -1.0)
        samples = int(rng.integers(1, 20))
        w = window(s, t, 4.0, rng, reach=float(rng.uniform(8.0, 60.0)), samples=samples)
        if not w.ap_index:
            w = window(s, t, 4.0, rng, reach=200.0, samples=samples)
        out.append(w)
    return out


def test_a_batch_gives_every_row_what_it_gets_alone() -> None:
    # 77 rows: more than two chunks and a short last one; rows of 1 to 10 heard APs.
    model = radio(sigma_db=4.0)
    windows = _windows(77, seed=3)
    alive = np.ones(len(AP_S), dtype=bool)
    alive[[3, 15]] = False
    rng = np.random.default_rng(4)
    s = rng.uniform(-30.0, 230.0, (77, 50)).astype(np.float32)
    t = rng.uniform(-12.0, 0.0, (77, 50)).astype(np.float32)
    batch = model.log_likelihood(model.layout(windows, alive), s, t)
    for row, w in enumerate(windows):
        alone = model.log_likelihood(model.layout([w], alive), s[row : row + 1], t[row : row + 1])
        np.testing.assert_allclose(batch[row], alone[0], rtol=0, atol=1e-4)


def test_the_grid_gives_the_flattened_grid_bit_for_bit() -> None:
    model = radio(sigma_db=4.0)
    windows = _windows(70, seed=5)
    layout = model.layout(windows, np.ones(len(AP_S), dtype=bool))
    rng = np.random.default_rng(6)
    along = np.sort(rng.uniform(-30.0, 230.0, (70, 9)), axis=1).astype(np.float32)
    across = np.array([-11.0, -6.0, -0.5], dtype=np.float32)
    grid = model.log_likelihood_grid(layout, along, across)
    # Across-major: point j·along + i is (along[:, i], across[j]).
    s = np.tile(along, (1, 3))
    t = np.broadcast_to(np.repeat(across, 9), s.shape).astype(np.float32)
    np.testing.assert_array_equal(grid, model.log_likelihood(layout, s, t))


def test_a_silent_ap_adds_only_its_chance_of_missing_the_vehicle() -> None:
    # One heard AP (index 5, s = 100 m); with silence weighed, each live AP nearby that
    # did not hear adds log(1 - P(d)) and no reading term.
    heard = WindowReading(0.0, [5], [-60.0], [3])
    s = np.array([[90.0, 100.0, 125.0]], dtype=np.float32)
    t = np.array([[-3.0, -6.0, -9.0]], dtype=np.float32)
    alive = np.ones(len(AP_S), dtype=bool)
    with_silence = radio(max_silent=4)
    layout = with_silence.layout([heard], alive)
    silent = layout.index[0, layout.heard :]
    assert len(silent) == 4
    assert 5 not in silent.tolist()
    d = np.hypot(AP_S[silent][:, None] - s[0][None, :], AP_T[silent][:, None] - t[0][None, :])
    expected = np.log1p(-with_silence.detection.probability(d)).sum(axis=0)
    without = radio(max_silent=0)
    gained = with_silence.log_likelihood(layout, s, t) - without.log_likelihood(
        without.layout([heard], alive), s, t
    )
    # The detection table's bins are 1.2% wide in distance.
    np.testing.assert_allclose(gained[0], expected, rtol=0.02, atol=0.02)
