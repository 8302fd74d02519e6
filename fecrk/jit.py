"""Calling a compiled kernel every step without numba's per-call type dispatch (numba specifics, here only).

numba's dispatcher types every argument of every call. Arrays take a C fast path; a tuple of arrays is
typed through its fingerprint and a cache lookup, and on numba 0.56 that lookup misses for tuples of
five or more arrays on some calls: in a coupled uuc run (16 cells, 3066 steps) 461 calls of the FE and
RK kernels went back to Python's ``typeof`` at about 200 us each, 4-7% of the run. A force contributor
calls its kernel with arguments of the same types every step (its own arrays), so
:class:`StepKernel` resolves the compiled overload on the first call and calls its native entry point
from then on.
"""
from __future__ import annotations

import numba


class StepKernel:
    """A numba dispatcher called with arguments of fixed types, without per-call type dispatch.

    The first call goes through the dispatcher (it compiles, or loads from the cache) and looks up
    the overload for the arguments' types; later calls go straight to it. The argument types must
    not change between calls (same dtypes, dimensions, layouts and tuple structure): pass every
    argument explicitly, defaults included. If the overload cannot be found, every call goes through
    the dispatcher as usual.
    """

    def __init__(self, dispatcher):
        self.dispatcher = dispatcher
        self._entry = None
        self._resolved = False

    def __call__(self, *args):
        if self._entry is not None:
            return self._entry(*args)
        result = self.dispatcher(*args)
        if not self._resolved:
            self._resolved = True
            signature = tuple(numba.typeof(a) for a in args)
            compiled = self.dispatcher.overloads.get(signature)
            self._entry = getattr(compiled, "entry_point", None)
        return result
