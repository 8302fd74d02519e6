"""numba specifics, here only: calling a compiled kernel every step without numba's per-call type dispatch,
the compile options of the SIMD batch loops, and a compile-time fix for numba < 0.59's inliner.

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
from numba.core import ir

#: the first numba version whose inliner no longer deep-copies variables' source locations (numba issue 9204)
_LOC_COPY_FIXED_IN = (0, 59)


def _numba_version() -> tuple:
    return tuple(int(x) for x in numba.__version__.split(".")[:2])


def share_ir_locations() -> bool:
    """Make ``copy.deepcopy`` of a numba IR source location (``numba.core.ir.Loc``) return it, on numba < 0.59;
    returns whether it applied. The machine code does not change; only the compile gets faster.

    Why: a helper marked ``inline="always"`` is inlined by deep-copying its IR statement by statement, and each
    statement's copy takes the callee's variable scope along, every variable with its ``Loc``; a ``Loc`` that
    has been printed once holds its whole source file's lines, which are copied too. On numba 0.56 that was 87 %
    of the cold compile of a uuc run (593 of 685 s, most in ``hex_fe``'s hourglass and rotation helpers,
    measured with the inliner timed per callee); with this, the same run's inlining took half as long. numba
    0.59 stopped copying the locations of variables (numba pull request 9245, for issue 9204). A ``Loc`` is
    never mutated after it is made (its ``lines`` is a cache of the file), so sharing it is safe. Applied on
    import of this module; the element, material, contact and coupling kernels import it, and the helpers of
    ``hex_ops`` and ``exact_sum`` are inlined into them."""
    if _numba_version() >= _LOC_COPY_FIXED_IN:
        return False
    ir.Loc.__deepcopy__ = _same_location
    return True


def _same_location(loc, memo):
    return loc


share_ir_locations()


def simd_batch(func, cache: bool = True):
    """``numba.njit`` for a SIMD batch loop over the structure-of-arrays scratch (numpy error model, no
    NRT reference counting; ``cache`` as numba's).

    numba increfs and decrefs an array wherever a numba-inlined helper (``inline="always"``) binds it, so
    a batch loop that hands ``w`` to such helpers holds ``NRT_incref`` / ``NRT_decref`` calls per
    iteration. numba 0.56 (legacy pass manager) inlines in its first, cheap pass and prunes those pairs
    before the full -O3 pass, so its loop vectoriser never sees them. numba >= 0.57 runs the cheap pass
    at -O0 of LLVM's new pass manager (always-inline only) and appends the pruning to the end of the
    -O3 pipeline, after the loop vectoriser: "loop not vectorized: call instruction cannot be
    vectorized", and numba 0.68 ran the kinematics and force phases scalar (docs/current_stack.md, "Speed
    on the two stacks"). Without NRT the calls are never emitted; the loops allocate nothing, so they
    need none. The arithmetic is unchanged: results are the same bit for bit.
    """
    return numba.njit(cache=cache, error_model="numpy", _nrt=False)(func)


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
