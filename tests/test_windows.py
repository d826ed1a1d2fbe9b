"""Source-frame windows follow DESIGN.md: t-1 and t+1, clipped ends use one side."""
import pytest

from pipeline.windows import source_frames


def test_interior_frames_use_both_neighbours():
    assert source_frames(5, 10) == [4, 6]
    assert source_frames(5, 10, step=2) == [3, 7]


def test_ends_use_the_two_nearest_on_one_side():
    assert source_frames(0, 10) == [1, 2]
    assert source_frames(9, 10) == [8, 7]


def test_too_short_sequence():
    with pytest.raises(ValueError, match="at least"):
        source_frames(0, 2)
