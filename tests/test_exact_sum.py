"""Reproducible nodal sums (fecrk.exact_sum, option ``reproducible_sums``): the bins give the same bits in any
order of the terms, that result is the correctly rounded sum of the terms (to the dropped 2^-79 N parts),
and a plain accumulator is ordinary addition. The solver-level checks (1 and 2 ranks bit for bit) are in
test_slab_blast.py and test_solver.py."""
import math

import numpy as np
import pytest

from fecrk import exact_sum
from fecrk.meshfree import rk


def _sum_in_order(values, order, exact):
    acc = exact_sum.accumulator(1, 1, exact)
    exact_sum.deposit_at(acc, np.zeros(len(order), np.int64), values[order], 1, 0)
    return exact_sum.totals(acc, 1)[0, 0]


def test_bins_do_not_depend_on_the_order_and_round_the_exact_sum():
    rng = np.random.default_rng(7)
    n = 400
    # nodal force terms from 1e-12 to 1e8 N of both signs, with large cancellations
    values = rng.standard_normal(n) * 10.0 ** rng.uniform(-12, 8, n)
    values = np.concatenate([values, -values[:100] * (1 + 1e-9)])
    exact = math.fsum(values)
    results = {_sum_in_order(values, rng.permutation(values.size), True) for _ in range(30)}
    plain = {_sum_in_order(values, rng.permutation(values.size), False) for _ in range(30)}
    assert len(results) == 1
    assert len(plain) > 1                      # ordinary summation does depend on the order here
    got = results.pop()
    # terms are kept to 2^-79 N each: the bins' total is fsum's to one rounding
    assert abs(got - exact) <= abs(exact) * 2.0 ** -52 + values.size * 2.0 ** -79


def test_split_is_exact_and_on_its_grids():
    rng = np.random.default_rng(3)
    for value in np.concatenate([rng.standard_normal(200) * 10.0 ** rng.uniform(-20, 12, 200), [0.0, -0.0]]):
        acc = exact_sum.accumulator(1, 1, True)
        exact_sum.deposit_at(acc, np.zeros(1, np.int64), np.array([value]), 1, 0)
        hi, mid, lo = acc[0]
        assert hi % exact_sum.Q_HI == 0.0 and mid % exact_sum.Q_MID == 0.0 and lo % exact_sum.Q_LO == 0.0
        assert abs(mid) <= exact_sum.Q_HI / 2 and abs(lo) <= exact_sum.Q_MID / 2
        assert abs(math.fsum([hi, mid, lo]) - value) <= exact_sum.Q_LO / 2


def test_plain_accumulator_is_ordinary_addition():
    rng = np.random.default_rng(1)
    nodes = rng.integers(0, 5, 50)
    values = rng.standard_normal(50)
    acc = exact_sum.accumulator(5, 3, False)
    exact_sum.deposit_at(acc, nodes, values, 3, 2)
    expected = np.zeros(5)
    for n, v in zip(nodes, values):
        expected[n] += v
    assert np.array_equal(acc[:, 2], expected) and not acc[:, :2].any()
    assert exact_sum.component_sum(acc, 3, 2) == pytest.approx(values.sum(), rel=1e-14)


def test_rk_rows_keyed_by_input_index_do_not_depend_on_the_numbering():
    """The same nodes numbered two ways give the same rows, entry for entry, bit for bit, when the rows are
    ordered by a numbering-free key (what 1 and 2 ranks need)."""
    n = 4
    g = np.arange(n + 1) * 0.1
    X = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    X = X + 0.01 * np.random.default_rng(0).random(X.shape)
    key = np.arange(len(X), dtype=np.int64)              # the "input index"
    perm = np.random.default_rng(1).permutation(len(X))  # a local numbering: local k is input perm[k]
    h = np.full(len(X), 0.1)
    points = np.random.default_rng(2).random((20, 3)) * 0.4
    a = rk.build_rk_tables(X, h, points, 1.7, node_key=key)
    b = rk.build_rk_tables(X[perm], h, points, 1.7, node_key=key[perm])
    c = rk.build_rk_tables(X[perm], h, points, 1.7)
    assert np.array_equal(a.offsets, b.offsets)
    assert np.array_equal(a.nodes, perm[b.nodes])
    assert np.array_equal(a.psi, b.psi) and np.array_equal(a.dpsi_dX, b.dpsi_dX)
    # without the key the rows follow the tree's order of the numbering: the same set, other rounding
    assert np.allclose(np.sort(a.psi), np.sort(c.psi), rtol=1e-12, atol=1e-15)


@pytest.mark.skipif(__import__("mpi4py").MPI.COMM_WORLD.size > 1, reason="serial comparison")
def test_slab_with_reproducible_sums_matches_plain_sums_to_round_off():
    """The coarse regular quarter slab (hexahedra, bars, follower pressure, symmetry planes) to 0.5 ms,
    before any conversion: exact and plain sums give the same run to round-off, and the same mass."""
    from fecrk.run import run_scene
    from test_slab_blast import REGULAR
    out = {}
    for exact in (False, True):
        solver, result = run_scene("slab-blast", dict(REGULAR, t_end=0.5e-3, progress_interval=0,
                                                      reproducible_sums=exact))
        out[exact] = (result.summary, solver.mass.copy(), solver.x.copy())
    (s0, m0, x0), (s1, m1, x1) = out[False], out[True]
    assert s1["steps"] == s0["steps"] and s0["rk_points"] == 0
    assert np.allclose(m1, m0, rtol=1e-14, atol=0.0)
    scale = np.max(np.abs(x0 - solver.mesh.X))
    assert scale > 1e-3                                 # the slab moved (m)
    assert np.max(np.abs(x1 - x0)) <= 1e-10 * scale
    assert s1["final_deflection_top_m"] == pytest.approx(s0["final_deflection_top_m"], rel=1e-10)
    assert s1["momentum_balance_error"] <= 1e-6 and s1["mass_error"] <= 1e-12


@pytest.mark.slow
def test_threaded_fe_gather_with_reproducible_sums_gives_the_serial_bits():
    """threads = 2 gathers the FE forces by node from per-cell blocks (another order than the serial scatter):
    with reproducible sums both give the same bits (slow: compiles the threaded kernel)."""
    from fecrk.run import run_scene
    out = {}
    for threads in (1, 2):
        solver, result = run_scene("wave-bar", dict(cells=40, threads=threads, reproducible_sums=True,
                                                    progress_interval=0))
        out[threads] = (solver.x.copy(), solver.v.copy(), result.summary["steps"])
    assert out[1][2] == out[2][2] > 10
    assert np.array_equal(out[1][0], out[2][0]) and np.array_equal(out[1][1], out[2][1])
    assert np.max(np.abs(out[1][1])) > 0.1          # the pulse is in the bar (m/s)


def test_reproducible_sums_refuses_what_is_not_a_bool_naming_the_field():
    from fecrk.options import OptionError, SolverOptions
    from fecrk.scenes import SCENES
    from fecrk.scenes.base import SceneError
    with pytest.raises(OptionError, match="reproducible_sums"):
        SolverOptions(t_end=1e-3, reproducible_sums=1).validate()
    with pytest.raises(SceneError, match="reproducible_sums"):
        SCENES["slab-blast"].configure({"reproducible_sums": "maybe"})
    assert SCENES["slab-blast"].configure({"reproducible_sums": "true"})["reproducible_sums"] is True
