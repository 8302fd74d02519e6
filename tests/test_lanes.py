"""The lane intrinsics (fecrk.lanes) against plain Python: tuples from arrays, first-segment selects."""
import math

import numba
import numpy as np
import pytest

from fecrk.lanes import segment_selector, tuple_loader

# a tuple of two tables behind a 3-value header: keys 0, -1, -2.5, -4, -7 (decreasing), values 10 ... 14
HEADER = 3
KEYS = [0.0, -1.0, -2.5, -4.0, -7.0]
VALUES = [10.0, 11.5, 12.0, 13.25, 14.0]
TABLE = np.array([7.0, 8.0, 9.0] + KEYS + VALUES)
N_SEG = len(KEYS) - 1

_load = tuple_loader(TABLE.size)
_load_short = tuple_loader(4)
_last = segment_selector(HEADER, N_SEG, ">=", (HEADER, HEADER + len(KEYS)))
_given = segment_selector(HEADER, N_SEG, "<", (HEADER + len(KEYS),), default=(-1.0, -2.0))


@numba.njit
def _loaded(arr):
    return _load(arr)


@numba.njit
def _loaded_short(arr):
    return _load_short(arr)


@numba.njit
def _select_last(arr, x):
    return _last(_load(arr), x)


@numba.njit
def _select_given(arr, x):
    return _given(_load(arr), x)


def _first_segment(test, n, default):
    """The loop the selects stand for: for j: if test(j): break, else the default."""
    for j in range(n):
        if test(j):
            return j
    return default


def test_tuple_loader_gives_the_first_values_of_the_array_in_order():
    assert _loaded(TABLE) == tuple(TABLE)
    assert _loaded_short(TABLE) == tuple(TABLE[:4])
    # a strided view: the loads follow the array's strides
    view = np.arange(20.0)[::3]
    assert _loaded_short(view) == (0.0, 3.0, 6.0, 9.0)


@pytest.mark.parametrize("x", [0.5, 0.0, -0.5, -1.0, -1.0 - 1e-15, -3.0, -4.0, -6.9, -7.0, -8.0, -1e300])
def test_segment_selector_is_the_loop_that_breaks_at_the_first_lower_end_reached(x):
    j = _first_segment(lambda j: x >= KEYS[j + 1], N_SEG, N_SEG - 1)
    expected = (KEYS[j], KEYS[j + 1], VALUES[j], VALUES[j + 1])
    assert _select_last(TABLE, x) == expected


@pytest.mark.parametrize("x", [-9.0, -7.0, -5.0, -4.0, -2.5, -1.0, -0.5, 0.0, 1.0])
def test_segment_selector_takes_its_default_when_no_segment_passes(x):
    j = _first_segment(lambda j: x < KEYS[j + 1], N_SEG, None)
    expected = (-1.0, -2.0) if j is None else (VALUES[j], VALUES[j + 1])
    assert _select_given(TABLE, x) == expected


def test_a_nan_passes_no_ordered_compare():
    assert _select_last(TABLE, math.nan) == (KEYS[-2], KEYS[-1], VALUES[-2], VALUES[-1])
    assert _select_given(TABLE, math.nan) == (-1.0, -2.0)


def test_the_factories_refuse_layouts_they_cannot_build():
    with pytest.raises(ValueError, match="n must be >= 1"):
        tuple_loader(0)
    with pytest.raises(ValueError, match="compare must be one of"):
        segment_selector(0, 2, "==", (0,))
    with pytest.raises(ValueError, match="n_segments must be >= 1"):
        segment_selector(0, 0, "<", (0,))
    with pytest.raises(ValueError, match="default needs 2 values"):
        segment_selector(0, 2, "<", (0,), default=(1.0,))
    # a tuple too short for the table: a typing error, not a read past its end
    too_far = segment_selector(HEADER, TABLE.size - HEADER, ">=", (HEADER,))

    @numba.njit
    def select_too_far(arr, x):
        return too_far(_load(arr), x)

    with pytest.raises(numba.TypingError):
        select_too_far(TABLE, -1.0)
