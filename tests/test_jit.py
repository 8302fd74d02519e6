"""fecrk.jit.StepKernel: the same results as the dispatcher, without Python-level typing after the first call.

Why it exists, measured here on numba 0.56: 2000 direct calls of the kernel below with fresh six-array
tuples sent 332 of them back to Python's typeof (about 200 us each in a solver run).
"""
import numba
import numpy as np
from numba.core import dispatcher

from fecrk.jit import StepKernel


@numba.njit(cache=False)
def _weighted_sum(points, arrays, scale, out):
    a, b, c, d, e, f = arrays
    total = 0.0
    for p in points:
        out[p] = scale * (a[p] + b[p] + c[p] + d[p] + e[p] + f[p])
        total += out[p]
    return total, points.shape[0]


def test_same_results_and_no_python_typing_after_the_first_call(monkeypatch):
    rng = np.random.default_rng(0)
    arrays = tuple(rng.standard_normal(50) for _ in range(6))        # a six-array tuple, as the state bundle
    points = np.arange(0, 50, 3, dtype=np.int64)
    kernel = StepKernel(_weighted_sum)
    out_a, out_b = np.zeros(50), np.zeros(50)
    assert kernel(points, arrays, 2.0, out_a) == _weighted_sum(points, arrays, 2.0, out_b)
    assert np.array_equal(out_a, out_b)
    calls = []
    original = dispatcher.Dispatcher.typeof_pyval
    monkeypatch.setattr(dispatcher.Dispatcher, "typeof_pyval", lambda self, val: calls.append(val) or original(self, val))
    for k in range(200):                     # fresh tuples and arrays of the same types, as every step builds them
        fresh = tuple(a.copy() for a in arrays)
        total, n = kernel(points[: 1 + k % 10].copy(), fresh, 0.5, out_a)
        assert n == 1 + k % 10 and np.isclose(total, 0.5 * sum(a[points[:n]].sum() for a in fresh))
    assert calls == []


def test_falls_back_to_the_dispatcher_when_no_overload_matches():
    kernel = StepKernel(_weighted_sum)
    kernel._resolved = True                  # as if the overload lookup had failed: every call dispatches
    out = np.zeros(3)
    arrays = tuple(np.ones(3) for _ in range(6))
    assert kernel(np.arange(3, dtype=np.int64), arrays, 1.0, out) == (18.0, 3)
    assert kernel._entry is None
