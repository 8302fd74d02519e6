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


# ---- fecrk.jit.simd_batch: the SIMD batch loops keep their vector code on every numba -------------------------

@numba.njit
def _lane(w, i):
    return w[numba.uint64(i)]


@numba.njit(inline="always")
def _lane_pair(w, row, c):
    """Binds ``w`` in the caller (numba-inlined), as the batch phases' helpers do: an NRT incref / decref
    there, around calls LLVM inlines later."""
    return _lane(w, row * 8 + c), _lane(w, (row + 1) * 8 + c)


def _toy_phase(w, nb):
    for c in range(nb):
        a, b = _lane_pair(w, 0, c)
        d, e = _lane_pair(w, 2, c)
        w[numba.uint64(32 + c)] = np.sqrt(a * a * a + b * b) / (1.0 + d) + e


def test_simd_batch_loop_is_vectorised_and_gives_the_same_bits():
    """With NRT the toy loop holds NRT calls per iteration, which numba >= 0.57 prunes only after LLVM's loop
    vectoriser (measured: the ``plain`` build below is scalar on numba 0.68.1, vectorised on 0.56.4);
    simd_batch compiles it without them: 4-lane vectors on both, the same results."""
    from fecrk.jit import simd_batch
    kernel = simd_batch(_toy_phase, cache=False)
    plain = numba.njit(cache=False, error_model="numpy")(_toy_phase)
    w = np.random.default_rng(1).random(40)
    w_plain = w.copy()
    kernel(w, 8)
    plain(w_plain, 8)
    assert np.array_equal(w, w_plain)
    assert "<4 x double>" in kernel.inspect_llvm(kernel.signatures[0])


def test_the_batch_phases_are_compiled_without_nrt():
    from fecrk.elements import hex_fe, hex_rk
    for kernel in (hex_fe._kinematics, hex_fe.elastic_batch, hex_fe._forces_batch, hex_fe.hourglass_forces_batch,
                   hex_rk._rows8_kinematics, hex_rk._rows8_forces):
        assert kernel.targetoptions.get("_nrt") is False, kernel.py_func.__name__


def test_ir_locations_are_shared_by_deep_copies_on_old_numba_only():
    import copy

    from numba.core import ir

    from fecrk import jit

    loc = ir.Loc("kernel.py", 12, 3)
    loc.lines = ["x\n"] * 1000                 # a Loc that was printed holds its file's lines
    var = ir.Var(ir.Scope(None, loc), "a", loc)
    copied = copy.deepcopy(var)
    assert copied is not var and copied.scope is not var.scope and copied.name == "a"
    if jit._numba_version() < jit._LOC_COPY_FIXED_IN:
        assert copied.loc is loc
        assert jit.share_ir_locations()
    else:
        assert not jit.share_ir_locations()
    assert copied.loc == loc
