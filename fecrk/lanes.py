"""numba intrinsics for SIMD lane loops: an array's first values as a tuple, and table segments by selects.

Why intrinsics: a lane loop (:func:`fecrk.jit.simd_batch`) must see the material parameters as values and each
table lookup as straight-line selects, so that LLVM vectorises it. Written in Python as numba-inlined helpers
(``inline="always"``), a 114-value tuple or a 9-segment table search is a callee of some 500 IR statements, and
numba 0.56 inlines a callee by deep-copying it statement by statement, each copy taking the callee's whole
variable scope along (``InlineWorker.inline_ir``, ``copy_ir``): measured, 19 to 45 s per such call site, most of
the K&C screen's 118 s cold compile. An intrinsic emits the same LLVM instructions (loads; ordered compares and
selects) directly, in milliseconds, and the arithmetic around it is untouched, so results are the same bit for
bit. The factories bake the table layout (offsets and lengths) into each intrinsic, so a lane loop calls it with
values only.
"""
from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

#: the ordered float compares a selector can test (llvmlite spells them as Python does)
_COMPARES = ("<", "<=", ">", ">=")


def tuple_loader(n: int):
    """An intrinsic ``load(arr) -> UniTuple(float64, n)``: arr[0], ..., arr[n - 1] of a 1-D float64 array, as
    values (one load each, no bounds check: the caller guarantees ``len(arr) >= n``)."""
    if n < 1:
        raise ValueError(f"tuple_loader: n must be >= 1, got {n}")

    @intrinsic
    def load(typingctx, arr):
        if not (isinstance(arr, types.Array) and arr.ndim == 1 and arr.dtype == types.float64):
            return None
        ret = types.UniTuple(types.float64, n)

        def codegen(context, builder, sig, args):
            aryty = sig.args[0]
            ary = context.make_array(aryty)(context, builder, value=args[0])
            values = [builder.load(cgutils.get_item_pointer(context, builder, aryty, ary,
                                                            [context.get_constant(types.intp, i)]))
                      for i in range(n)]
            return context.make_tuple(builder, ret, values)

        return ret(arr), codegen

    return load


def segment_selector(key_offset: int, n_segments: int, compare: str, value_offsets: tuple[int, ...],
                     default=None):
    """An intrinsic ``select(prm, x) -> UniTuple(float64, 2 * len(value_offsets))`` for a tuple ``prm`` of
    tables: the ends (v[j], v[j + 1]) of each table ``v = prm[offset:]`` in ``value_offsets``, at the first
    segment j (0 ... n_segments - 1) with ``x <compare> prm[key_offset + j + 1]``, as ``for j: if test: break``
    finds it.

    When no segment passes: the last segment's ends when ``default`` is None, else the values of ``default``
    (a tuple of 2 * len(value_offsets) floats). Compares are ordered (a NaN x passes none), as numba's
    float compares are; the selects run from the last segment to the first, so the first passing one wins."""
    if compare not in _COMPARES:
        raise ValueError(f"segment_selector: compare must be one of {_COMPARES}, got {compare!r}")
    if n_segments < 1:
        raise ValueError(f"segment_selector: n_segments must be >= 1, got {n_segments}")
    n_out = 2 * len(value_offsets)
    if default is not None and len(default) != n_out:
        raise ValueError(f"segment_selector: default needs {n_out} values, got {len(default)}")

    @intrinsic
    def select(typingctx, prm, x):
        if not (isinstance(prm, types.UniTuple) and prm.dtype == types.float64 and x == types.float64):
            return None
        needed = max([key_offset + n_segments] + [v + n_segments for v in value_offsets]) + 1
        if prm.count < needed:
            return None
        ret = types.UniTuple(types.float64, n_out)

        def codegen(context, builder, sig, args):
            tup, xv = args

            def ends(j):
                out = []
                for v in value_offsets:
                    out += [builder.extract_value(tup, v + j), builder.extract_value(tup, v + j + 1)]
                return out

            if default is None:
                acc = ends(n_segments - 1)
                last = n_segments - 2
            else:
                acc = [ir.Constant(ir.DoubleType(), float(d)) for d in default]
                last = n_segments - 1
            for j in range(last, -1, -1):
                hit = builder.fcmp_ordered(compare, xv, builder.extract_value(tup, key_offset + j + 1))
                acc = [builder.select(hit, e, a) for e, a in zip(ends(j), acc)]
            return context.make_tuple(builder, ret, acc)

        return ret(prm, x), codegen

    return select
