"""The host's backlash model: the play operator and the estimate tracked over readings."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from harvestd.control.backlash import BacklashEstimate, play

B = math.radians(0.2)


def test_play_holds_inside_the_gap_and_trails_by_half_beyond() -> None:
    assert play(0.0, 0.0, B) == 0.0
    assert play(0.4 * B, 0.0, B) == 0.0  # the gap is taken up, the joint has not moved
    assert play(0.5 * B, 0.0, B) == 0.0
    assert play(2.0 * B, 0.0, B) == pytest.approx(1.5 * B)
    assert play(-2.0 * B, 0.0, B) == pytest.approx(-1.5 * B)
    assert play(1.0, 1.3, 0.0) == 1.0  # no backlash: the joint is the counted angle


def test_a_reversal_crosses_the_whole_gap_before_the_joint_moves() -> None:
    estimate = BacklashEstimate(0.0, B).update(0.0, 0.0)
    for counted in (B, 2.0 * B, 3.0 * B):  # driven up: the joint trails by B / 2
        estimate = estimate.update(0.0, counted)
    assert estimate.believed[1] == pytest.approx(2.5 * B)
    # Back down by less than the gap: the joint stays.
    estimate = estimate.update(0.0, 2.1 * B)
    assert estimate.believed[1] == pytest.approx(2.5 * B)
    # Past it: the joint leads the counted angle by B / 2 (driven from above).
    estimate = estimate.update(0.0, 1.0 * B)
    assert estimate.believed[1] == pytest.approx(1.5 * B)


def test_the_first_reading_is_the_middle_of_the_gap() -> None:
    estimate = BacklashEstimate(B, B)
    with pytest.raises(ValueError, match="no counter reading"):
        _ = estimate.believed
    assert estimate.update(0.01, -0.02).believed == (0.01, -0.02)


@given(st.lists(st.floats(-0.5, 0.5), min_size=1, max_size=40))
def test_the_joint_is_never_farther_than_half_the_gap_from_the_counted_angle(
    path: list[float],
) -> None:
    estimate = BacklashEstimate(B, 2.0 * B)
    for counted in path:
        estimate = estimate.update(counted, -counted)
        pan, tilt = estimate.believed
        assert abs(pan - counted) <= 0.5 * B + 1e-15
        assert abs(tilt + counted) <= B + 1e-15
