"""Nodal sums whose result does not depend on the order of their terms (option ``reproducible_sums``).

A node's force is a sum over the cells, points, bars, facets and contacts that touch it. In floating
point that sum depends on the order of its terms, and the order follows the local numbering and the
partition: 1 and 2 ranks differ in the last bits, and after softening those bits decide which points
reach the conversion threshold first. LS-DYNA offers the same choice (``*CONTROL_PARALLEL``, CONST = 1:
"consistent results regardless of the number of processors", at some cost).

With ``reproducible_sums`` every term ``t`` added to a node is split exactly into three parts on fixed
grids, ``t = hi + mid + lo + r``: ``hi`` a multiple of :data:`Q_HI` (1024 N), ``mid`` of
:data:`Q_MID` (2^-34 N) with ``|mid| <= Q_HI / 2``, ``lo`` of :data:`Q_LO` (2^-78 N, about 3e-24 N) with
``|lo| <= Q_MID / 2``, and ``|r| <= Q_LO / 2`` dropped. Each part goes to its own accumulator ("bin").
Sums of multiples of one grid spacing are exact in binary64 while they stay below 2^53 spacings, so each
bin's sum is exact, whatever the order and however the ranks split it: up to 1024 terms per node, each
below 2^53 N (9e15 N; a node here sees at most a few hundred terms of at most a few MN). The node's total is
``(hi + mid) + lo``, the same bits on any number of ranks. Its error against the exact sum of the terms
is at most 1024 x 2^-79 N plus one rounding: far below the rounding of ordinary summation for forces
above about 1e-8 N, and in absolute terms 1e-21 N.

Accumulators: a quantity with ``k`` components per node is a (n, k) array when summed plainly and a
(n, 3 k) array of bins when summed exactly ([hi_0 .. hi_k-1, mid_0 .., lo_0 ..]); :func:`deposit` does
either. The grids assume SI units (N, kg): masses use the same spacings in kg.
"""
from __future__ import annotations

import numba
import numpy as np

#: Grid spacings of the three bins (N, or kg for masses): powers of two, 44 bits apart
Q_HI = 2.0 ** 10
Q_MID = 2.0 ** -34
Q_LO = 2.0 ** -78

# Adding and subtracting 1.5 * 2^52 q rounds a value below 2^51 q to the nearest multiple of q (binary64,
# round to nearest; numba does not reassociate without fastmath)
_ROUND_HI = 1.5 * 2.0 ** 52 * Q_HI
_ROUND_MID = 1.5 * 2.0 ** 52 * Q_MID
_ROUND_LO = 1.5 * 2.0 ** 52 * Q_LO

#: Bins per component of an exact accumulator
BINS = 3


@numba.njit(inline="always")
def split(value):
    """(hi, mid, lo): ``value`` on the three grids, each part exact (see the module docstring)."""
    hi = (value + _ROUND_HI) - _ROUND_HI
    rest = value - hi
    mid = (rest + _ROUND_MID) - _ROUND_MID
    rest = rest - mid
    lo = (rest + _ROUND_LO) - _ROUND_LO
    return hi, mid, lo


@numba.njit(inline="always")
def deposit(acc, n, i, value, ncomp):
    """``acc[n, i] += value`` for a plain (n, ncomp) accumulator; into the three bins of component ``i``
    for an exact (n, 3 ncomp) one."""
    if acc.shape[1] == ncomp:
        acc[n, i] += value
    else:
        hi, mid, lo = split(value)
        acc[n, i] += hi
        acc[n, i + ncomp] += mid
        acc[n, i + 2 * ncomp] += lo


@numba.njit(inline="always")
def deposit3(acc, n, fx, fy, fz):
    """:func:`deposit` of a 3-vector (N) into node ``n`` of a force accumulator of either kind."""
    deposit(acc, n, 0, fx, 3)
    deposit(acc, n, 1, fy, 3)
    deposit(acc, n, 2, fz, 3)


@numba.njit(cache=True)
def deposit_at(acc, nodes, values, ncomp, component):
    """``acc[nodes[k], component] += values[k]`` for every k, plainly or into bins (set-up sums such as
    the lumped mass; ``np.add.at`` for either kind of accumulator)."""
    for k in range(nodes.shape[0]):
        deposit(acc, nodes[k], component, values[k], ncomp)


@numba.njit(cache=True)
def combine(acc, ncomp, out, stop):
    """``out[n, i] = (hi + mid) + lo`` of an exact accumulator for nodes ``0 .. stop - 1`` (the same
    bits on every rank once the bins are complete)."""
    for n in range(stop):
        for i in range(ncomp):
            out[n, i] = (acc[n, i] + acc[n, i + ncomp]) + acc[n, i + 2 * ncomp]


def accumulator(num_nodes: int, ncomp: int, exact: bool) -> np.ndarray:
    """A zeroed accumulator of ``ncomp`` components per node: (n, ncomp), or (n, 3 ncomp) bins."""
    return np.zeros((num_nodes, ncomp * (BINS if exact else 1)))


def totals(acc: np.ndarray, ncomp: int) -> np.ndarray:
    """The (n, ncomp) values an accumulator holds: itself when plain, the combined bins when exact."""
    if acc.shape[1] == ncomp:
        return acc
    out = np.empty((acc.shape[0], ncomp))
    combine(acc, ncomp, out, acc.shape[0])
    return out


def component_sum(acc: np.ndarray, ncomp: int, i: int) -> float:
    """Sum over this rank's entries of component ``i`` of an accumulator of either kind (no copy)."""
    if acc.shape[1] == ncomp:
        return float(np.sum(acc[:, i]))
    return float(sum(np.sum(acc[:, i + b * ncomp]) for b in range(BINS)))
