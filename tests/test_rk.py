"""Tests of fecrk.meshfree.rk: the cubic B-spline kernel, linear Lagrangian RK shape functions and CSR tables.

Every test asserts numbers that would change if the maths were wrong: reproducing conditions (Eqs. 9,
18), derivatives against finite differences, the trilinear-FE equivalence at s <= 1.5 claimed in
DESIGN.md, neighbour sets against brute force, and the set-up errors.
"""
import time

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fecrk.meshfree import rk


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------

def hex_grid(n, spacing=(1.0, 1.0, 1.0), jitter=0.0, seed=0):
    """n^3 hexahedra (DOLFINx vertex order); interior nodes moved by up to +-jitter/2 cell sizes."""
    spacing = np.asarray(spacing, dtype=float)
    g = np.arange(n + 1)
    ijk = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    X = ijk * spacing
    if jitter:
        rng = np.random.default_rng(seed)
        interior = np.all((ijk > 0) & (ijk < n), axis=1)
        X[interior] += jitter * (rng.random((interior.sum(), 3)) - 0.5) * spacing
    node = lambda i, j, k: (i * (n + 1) + j) * (n + 1) + k  # noqa: E731  (matches meshgrid 'ij')
    c = np.arange(n)
    ci, cj, ck = (a.ravel() for a in np.meshgrid(c, c, c, indexing="ij"))
    # Local vertex v at ((v&1), (v>>1)&1, (v>>2)&1): DOLFINx's tensor-product order.
    cells = np.stack([node(ci + (v & 1), cj + ((v >> 1) & 1), ck + ((v >> 2) & 1)) for v in range(8)], 1)
    return X, cells


def trilinear_points(X, cells, num, seed=1):
    """Random points inside random cells (images of random reference points under the trilinear map)."""
    rng = np.random.default_rng(seed)
    which = rng.integers(len(cells), size=num)
    xi = rng.random((num, 3))
    pts = np.zeros((num, 3))
    for v in range(8):
        bits = np.array([v & 1, (v >> 1) & 1, (v >> 2) & 1])
        N = np.prod(np.where(bits, xi, 1.0 - xi), axis=1)
        pts += N[:, None] * X[cells[which, v]]
    return pts


def eq5_direct(z):
    """Eq. (5) written out independently, in the paper's (expanded) polynomial form."""
    z = np.abs(np.asarray(z, dtype=float))
    return np.piecewise(
        z, [z <= 0.5, (z > 0.5) & (z <= 1.0), z > 1.0],
        [lambda t: 2 / 3 - 4 * t**2 + 4 * t**3, lambda t: 4 / 3 - 4 * t + 4 * t**2 - 4 / 3 * t**3, 0.0])


def as_dicts(tables):
    """List (per point) of {node: (psi, dpsi_dX)}."""
    out = []
    for p in range(tables.num_points):
        sl = slice(tables.offsets[p], tables.offsets[p + 1])
        out.append({int(I): (v, d) for I, v, d in zip(tables.nodes[sl], tables.psi[sl], tables.dpsi_dX[sl])})
    return out


@pytest.fixture(scope="module")
def distorted():
    X, cells = hex_grid(6, spacing=(0.1, 0.15, 0.12), jitter=0.35, seed=3)
    return X, cells, rk.nodal_spacing(X, cells)


# --------------------------------------------------------------------------------------------------
# Kernel
# --------------------------------------------------------------------------------------------------

def test_kernel_matches_eq5_and_is_c2():
    z = np.concatenate([np.linspace(0.0, 1.3, 1301), [0.5, 1.0, 1.0 + 1e-15, 2.0, 7.0]])
    mine = np.array([rk.cubic_bspline(t) for t in z])
    np.testing.assert_allclose(mine, eq5_direct(z), rtol=0, atol=1e-15)  # expanded form cancels near z = 1
    assert rk.cubic_bspline(0.0) == pytest.approx(2 / 3, abs=1e-16)
    assert rk.cubic_bspline(0.5) == pytest.approx(1 / 6, abs=1e-16)
    assert rk.cubic_bspline(1.0) == 0.0
    # Derivative against central differences of the independent Eq. 5, away from z = 0 (|z| kink).
    zz = np.linspace(0.01, 1.2, 300)
    d = 1e-6
    fd = (eq5_direct(zz + d) - eq5_direct(zz - d)) / (2 * d)
    np.testing.assert_allclose([rk.cubic_bspline_dz(t) for t in zz], fd, rtol=0, atol=1e-8)
    # C2 at the joins: value, slope and curvature agree from both sides (phi'' = -8 + 24z | 8 - 8z).
    for zj, left, right in [(0.5, -8 + 24 * 0.5, 8 - 8 * 0.5), (1.0, 8 - 8 * 1.0, 0.0)]:
        assert left == pytest.approx(right)
        assert rk.cubic_bspline_dz(zj - 1e-12) == pytest.approx(rk.cubic_bspline_dz(zj + 1e-12), abs=1e-10)


def test_box_kernel_is_tensor_product_with_per_direction_support():
    rng = np.random.default_rng(0)
    X_I = np.array([0.3, -0.2, 1.0])
    a = np.array([0.2, 0.5, 0.3])
    grad = np.zeros(3)
    for _ in range(50):
        X = X_I + (rng.random(3) - 0.5) * 2.4 * a
        z = np.abs(X - X_I) / a
        expect = np.prod(eq5_direct(z))
        assert rk.box_kernel(X, X_I, a, grad) == pytest.approx(expect, abs=1e-15)
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1e-7
            fd = (np.prod(eq5_direct(np.abs(X + e - X_I) / a)) - np.prod(eq5_direct(np.abs(X - e - X_I) / a))) / 2e-7
            assert grad[j] == pytest.approx(fd, abs=1e-6)


# --------------------------------------------------------------------------------------------------
# Nodal spacing
# --------------------------------------------------------------------------------------------------

def test_nodal_spacing_regular_grid_is_cell_size():
    X, cells = hex_grid(4, spacing=(0.1, 0.2, 0.05))
    h = rk.nodal_spacing(X, cells)
    np.testing.assert_allclose(h, np.broadcast_to([0.1, 0.2, 0.05], h.shape), rtol=1e-14)


def test_nodal_spacing_distorted_grid_against_brute_force(distorted):
    X, cells, h = distorted
    extent = X[cells].max(axis=1) - X[cells].min(axis=1)
    for n in [0, 7, 50, 100, len(X) - 1]:
        touching = np.flatnonzero((cells == n).any(axis=1))
        np.testing.assert_array_equal(h[n], extent[touching].max(axis=0))
    assert np.all(h > 0)


# --------------------------------------------------------------------------------------------------
# Shape functions
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("support", [1.01, 1.5, 2.0, 3.0])
def test_reproducing_conditions_on_distorted_grid(distorted, support):
    X, cells, h = distorted
    pts = np.concatenate([trilinear_points(X, cells, 300, seed=7), X[cells].mean(axis=1)])
    T = rk.build_rk_tables(X, h, pts, support)
    assert T.offsets.dtype == np.int64 and T.offsets.shape == (len(pts) + 1,)
    assert T.nodes.dtype == np.int32 and T.psi.shape == T.nodes.shape and T.dpsi_dX.shape == (len(T.nodes), 3)
    assert np.all(T.neighbour_counts >= 8) and np.all(np.isfinite(T.condition))
    XI = X[T.nodes]

    def rowsum(v):
        return np.add.reduceat(v, T.offsets[:-1], axis=0)

    # Each sum is compared with the sum of the absolute values of its terms (the round-off scale).
    err = np.abs(rowsum(T.psi) - 1.0) / rowsum(np.abs(T.psi))
    assert err.max() < 1e-12
    err = np.abs(rowsum(T.psi[:, None] * XI) - pts) / rowsum(np.abs(T.psi[:, None] * XI))
    assert err.max() < 1e-12
    scale = rowsum(np.abs(T.dpsi_dX))
    assert (np.abs(rowsum(T.dpsi_dX)) / scale).max() < 1e-12
    for k in range(3):
        got = rowsum(T.dpsi_dX * XI[:, k:k + 1])  # (P, 3): sum_I dPsi_I/dX_j X_Ik
        expect = np.zeros_like(got)
        expect[:, k] = 1.0
        err = np.abs(got - expect) / rowsum(np.abs(T.dpsi_dX * XI[:, k:k + 1]))
        assert err.max() < 1e-12, (k, err.max())


@pytest.mark.parametrize("support", [1.01, 1.6])
def test_derivatives_match_finite_differences(distorted, support):
    X, cells, h = distorted
    pts = trilinear_points(X, cells, 12, seed=11)
    delta = 1e-6 * h.min()
    base = as_dicts(rk.build_rk_tables(X, h, pts, support))
    worst = 0.0
    for j in range(3):
        e = np.zeros(3)
        e[j] = delta
        plus = as_dicts(rk.build_rk_tables(X, h, pts + e, support))
        minus = as_dicts(rk.build_rk_tables(X, h, pts - e, support))
        for p in range(len(pts)):
            scale = max(abs(d[j]) for _, d in base[p].values())
            for I, (_, d) in base[p].items():
                fd = (plus[p].get(I, (0.0,))[0] - minus[p].get(I, (0.0,))[0]) / (2 * delta)
                worst = max(worst, abs(d[j] - fd) / scale)
    assert worst < 1e-6


def test_regular_grid_centroids_reproduce_trilinear_fe():
    """DESIGN.md: at s <= 1.5 a centroid sees exactly its 8 nodes, Psi = 1/8, dPsi/dX = +-1/(4h)."""
    n = 5
    spacing = np.array([0.1, 0.2, 0.05])
    X, cells = hex_grid(n, spacing=spacing)
    h = rk.nodal_spacing(X, cells)
    centroids = X[cells].mean(axis=1)
    bits = np.array([[v & 1, (v >> 1) & 1, (v >> 2) & 1] for v in range(8)])
    fe_grad = (2 * bits - 1) / (4 * spacing)  # dN_v/dX_j at the centroid of a trilinear hex
    for support in (1.0, 1.01, 1.5):
        T = rk.build_rk_tables(X, h, centroids, support)
        assert np.all(T.neighbour_counts == 8)
        for c in range(len(cells)):
            sl = slice(T.offsets[c], T.offsets[c + 1])
            order = np.argsort(T.nodes[sl])
            fe_order = np.argsort(cells[c])
            np.testing.assert_array_equal(T.nodes[sl][order], cells[c][fe_order])
            np.testing.assert_allclose(T.psi[sl], 0.125, rtol=0, atol=1e-15)
            np.testing.assert_allclose(T.dpsi_dX[sl][order], fe_grad[fe_order],
                                       rtol=0, atol=1e-14 / spacing.min())
    T = rk.build_rk_tables(X, h, centroids, 2.0)
    ijk = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    interior = np.all((ijk >= 1) & (ijk <= n - 2), axis=1)
    assert np.all(T.neighbour_counts[interior] == 64)
    assert np.all(T.neighbour_counts[~interior] < 64)
    # At s = 2 the values are no longer FE's: the centre 8 nodes carry less than 1/8 each.
    c = int(np.flatnonzero(interior)[0])
    own = np.isin(T.nodes[T.offsets[c]:T.offsets[c + 1]], cells[c])
    assert np.all(T.psi[T.offsets[c]:T.offsets[c + 1]][own] < 0.125 - 1e-3)


def test_neighbours_equal_brute_force_boxes(distorted):
    X, cells, h = distorted
    pts = trilinear_points(X, cells, 200, seed=5)
    s = 1.7
    T = rk.build_rk_tables(X, h, pts, s)
    inside = np.all(np.abs(pts[:, None, :] - X[None, :, :]) < (1 - rk.SUPPORT_EDGE_TOL) * s * h[None], axis=2)
    for p in range(len(pts)):
        np.testing.assert_array_equal(np.sort(T.nodes[T.offsets[p]:T.offsets[p + 1]]), np.flatnonzero(inside[p]))


def test_candidate_search_falls_back_when_k_is_underestimated():
    """Points denser than the sampled k get an exact ball query: nothing is dropped."""
    rng = np.random.default_rng(2)
    nodes = np.concatenate([rng.random((3000, 3)), 0.5 + 0.01 * rng.random((400, 3))])
    pts = np.concatenate([rng.random((5000, 3)), [[0.505, 0.505, 0.505]]])
    tree = cKDTree(nodes)
    r = 0.05
    offsets, cand = rk._candidate_neighbours(tree, pts, r)
    for p in list(range(0, 5000, 250)) + [5000]:
        expect = np.flatnonzero(np.max(np.abs(nodes - pts[p]), axis=1) <= r)
        np.testing.assert_array_equal(np.sort(cand[offsets[p]:offsets[p + 1]]), expect)
    assert offsets[-1] - offsets[-2] >= 400


def test_deformation_gradient_of_affine_motion(distorted):
    X, cells, h = distorted
    pts = X[cells].mean(axis=1)
    T = rk.build_rk_tables(X, h, pts, 1.3)
    A = np.array([[1.1, 0.2, -0.05], [0.03, 0.9, 0.1], [-0.2, 0.05, 1.3]])
    x = X @ A.T + np.array([1.0, -2.0, 0.5])
    F = np.zeros((3, 3))
    for p in range(len(pts)):
        rk.deformation_gradient(T.offsets, T.nodes, T.dpsi_dX, x, p, F)
        np.testing.assert_allclose(F, A, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("support", [0.99, 3.01, float("nan"), -1.0])
def test_support_outside_range_is_value_error(support):
    X, cells = hex_grid(2)
    with pytest.raises(ValueError, match=r"support = .* outside the allowed range \[1, 3\]"):
        rk.build_rk_tables(X, rk.nodal_spacing(X, cells), X[cells].mean(axis=1), support)


def test_point_on_node_plane_at_s_1_is_singular_and_names_a_fix():
    X, cells = hex_grid(3, spacing=(0.1, 0.1, 0.1))
    h = rk.nodal_spacing(X, cells)
    pts = np.array([[0.15, 0.15, 0.15], [0.15, 0.15, 0.1]])  # a centroid, then a point on the plane z = 0.1
    with pytest.raises(rk.RKSetupError) as info:
        rk.build_rk_tables(X, h, pts, 1.0)
    err = info.value
    assert err.point_index == 1 and err.neighbour_count == 4 and err.num_failing == 1
    assert not np.isfinite(err.condition) or err.condition > 1e8
    assert err.suggested_support == 1.01
    msg = str(err)
    assert "point 1" in msg and "X = (0.15, 0.15, 0.1)" in msg and "s = 1.01" in msg
    assert isinstance(err, ValueError)
    # The suggestion does work (poorly conditioned, as the support edge is 1% away).
    T = rk.build_rk_tables(X, h, pts, 1.01)
    assert 1e3 < T.condition[1] < 1e8
    # A tighter cond_limit turns that into an error quoting the condition number.
    with pytest.raises(rk.RKSetupError, match=r"condition number .* > cond_limit 1000"):
        rk.build_rk_tables(X, h, pts, 1.01, cond_limit=1e3)


def test_point_beyond_a_corner_has_too_few_neighbours():
    X, cells = hex_grid(3, spacing=(0.1, 0.1, 0.1))
    h = rk.nodal_spacing(X, cells)
    pts = np.array([[0.15, 0.15, 0.15], [-0.03, -0.03, -0.03], [-0.031, -0.031, -0.031]])
    with pytest.raises(rk.RKSetupError) as info:
        rk.build_rk_tables(X, h, pts, 1.01)
    err = info.value
    assert err.point_index == 1 and err.neighbour_count == 1 and err.num_failing == 2
    assert err.suggested_support == 1.5  # nodes 0.13 away need a > 0.13, i.e. s > 1.3
    msg = str(err)
    assert "X = (-0.03, -0.03, -0.03)" in msg and "only 1 neighbour" in msg and "s = 1.5" in msg
    assert "2 points fail" in msg
    far = np.array([[5.0, 5.0, 5.0]])
    with pytest.raises(rk.RKSetupError, match="outside the mesh") as info:
        rk.build_rk_tables(X, h, far, 1.01)
    assert info.value.neighbour_count == 0 and info.value.suggested_support is None


def test_bad_inputs_are_value_errors():
    X, cells = hex_grid(2)
    h = rk.nodal_spacing(X, cells)
    pts = X[cells].mean(axis=1)
    with pytest.raises(ValueError, match="node_h"):
        rk.build_rk_tables(X, np.zeros_like(h), pts, 1.01)
    with pytest.raises(ValueError, match="point_X"):
        rk.build_rk_tables(X, h, np.full((2, 3), np.nan), 1.01)
    with pytest.raises(ValueError, match="cell_nodes"):
        rk.nodal_spacing(X, cells[:, :4])
    empty = rk.build_rk_tables(X, h, np.zeros((0, 3)), 1.01)
    assert empty.num_points == 0 and empty.offsets.tolist() == [0]


# --------------------------------------------------------------------------------------------------
# Size and speed at 64,000 points
# --------------------------------------------------------------------------------------------------

def test_build_at_64000_centroids_reports_memory_and_time():
    X, cells = hex_grid(40, spacing=(0.025, 0.025, 0.025))
    h = rk.nodal_spacing(X, cells)
    centroids = X[cells].mean(axis=1)
    Xs, cs = hex_grid(2)
    rk.build_rk_tables(Xs, rk.nodal_spacing(Xs, cs), Xs[cs].mean(axis=1), 1.01)  # load kernels before timing
    for support in (1.01, 2.0):
        t0 = time.perf_counter()
        T = rk.build_rk_tables(X, h, centroids, support)
        elapsed = time.perf_counter() - t0
        print(f"\nRK set-up, 64,000 centroids, s = {support}: {elapsed:.2f} s, "
              f"{T.bytes_per_point:.0f} B/point, {T.neighbour_counts.mean():.1f} neighbours/point, "
              f"max condition {T.condition.max():.3g}")
        assert T.num_points == 64000
        if support == 1.01:
            assert np.all(T.neighbour_counts == 8)
            assert T.bytes_per_point <= 2048
            np.testing.assert_allclose(T.psi, 0.125, atol=1e-15)
        else:
            assert T.neighbour_counts.max() == 64
