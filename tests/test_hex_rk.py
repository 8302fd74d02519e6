"""Tests of fecrk.elements.hex_rk: the RK / coupled Gauss-point force kernel.

Each test asserts numbers that would change if the maths were wrong: the patch test (linear velocity
-> exact L at RK and blended points on a distorted grid), linear consistency of the internal force,
equality with the FE kernel at s = 1.01 on a regular grid, objectivity under a finite rigid rotation,
hourglass forces, the inverted-point failure code, and the stable time step against the largest
eigenvalue of the assembled system.
"""
import numpy as np
import pytest

from fecrk.elements import hex_fe
from fecrk.meshfree import rk
from fecrk.elements import hex_rk
from fecrk.elements.hex_ops import volume_gradients
from fecrk.materials import LinearElastic

D2FB = np.array([0, 1, 3, 2, 4, 5, 7, 6])  # DOLFINx tensor-product vertex order -> FB order
MAT = LinearElastic(density=2400.0, youngs_modulus=30e9, poissons_ratio=0.2)


# --------------------------------------------------------------------------------------------------
# The SIMD batch path of 8-node rows against the point-by-point loop
# --------------------------------------------------------------------------------------------------


def rk_loop(points, rows, geometry, tables, state, materials, controls, force, simd_rows=True):
    """hex_rk.rk_forces with a fresh scratch (the solver reuses one)."""
    return hex_rk.rk_forces(points, rows, geometry, tables, state, materials, controls, force,
                            hex_rk.make_rk_scratch(), simd_rows)

def kcc_materials(num_cells):
    from fecrk.materials.kcc import KCCConcrete
    mat = KCCConcrete.from_fc(40e6)
    return mat, (np.zeros(num_cells, dtype=np.int64), np.array([mat.kind], dtype=np.int64), mat.params[None, :].copy(),
                 np.array([mat.density]))


def both_paths(tables, cells, x, v, state, mats, ctrl, rows=None):
    """rk_forces with and without the SIMD row path on copies of ``state``: (returns, forces, states)."""
    points = np.arange(len(cells))
    rows = points if rows is None else rows
    out = []
    for simd in (True, False):
        st = tuple(a.copy() for a in state)
        force = np.zeros_like(x)
        res = rk_loop(points, rows, (cells, x, v), tables, st, mats, ctrl, force, simd)
        out.append((res, force, st))
    return out


@pytest.mark.parametrize("material", ["elastic", "kcc"])
def test_simd_rows_equal_point_by_point_loop_bit_for_bit(material):
    """Regular grid at s = 1.01 (every row 8 nodes, the cell's vertices in its order): the SIMD batch path
    gives the point-by-point loop's forces, stresses, history, energies and time step exactly, through
    the elastic fast path and the material dispatch (KCC loading past its elastic limit), and also
    when the row entries are not in cell order (the hourglass then gathers the cell again)."""
    X, cells = hex_grid((5, 4, 3), spacing=(0.01, 0.012, 0.009))
    nc = len(cells)
    points = np.arange(nc)
    tables = point_tables(X, cells, points, 1.01)
    off, nodes = tables[0], tables[1]
    assert np.all(np.diff(off) == 8)
    np.testing.assert_array_equal(nodes.reshape(-1, 8), cells)          # rows in cell order
    rng = np.random.default_rng(5)
    x = warp(X, 2e-4) + 1e-5 * rng.standard_normal(X.shape)
    v = 2.0 * rng.standard_normal(X.shape) - 30.0 * X                     # compressing, with hourglass modes
    dt = 2e-7
    if material == "elastic":
        mats = make_materials(nc)
        state = make_state(nc, SIGMA0)
    else:
        mat, mats = kcc_materials(nc)
        state = list(make_state(nc, -0.9 * 40e6 * np.array([1, 1, 1, 0, 0, 0])))
        state[1] = np.tile(mat.initial_history(), (nc, 1))
        state[2][:] = mat.wave_modulus()
        state = tuple(state)
        v = v * 40.0
    state[5][:] = 1e3 * rng.standard_normal(state[5].shape)              # previous hourglass / bulk forces
    ctrl = controls(dt, hourglass=0.1, bq=1.5, bl=0.06)
    shuffled = tuple(a.copy() for a in tables)
    for k in range(nc):                                                  # reverse every row's entries
        sl = slice(off[k], off[k + 1])
        for a in shuffled[1:4]:
            a[sl] = a[sl][::-1]
    for tab in (tables, shuffled):
        (r_simd, f_simd, st_simd), (r_loop, f_loop, st_loop) = both_paths(tab, cells, x, v, state, mats, ctrl)
        assert r_simd[6] == hex_rk.FAIL_NONE
        assert r_simd == r_loop
        np.testing.assert_array_equal(f_simd, f_loop)
        for a, b in zip(st_simd, st_loop):
            np.testing.assert_array_equal(a, b)
        assert r_simd[1] > 0.0 and np.abs(f_simd).max() > 0.0
    if material == "kcc":
        assert np.any(st_simd[1] != state[1])                            # the material did update history
    # the first call (dt = 0) too
    (r_simd, f_simd, _), (r_loop, f_loop, _) = both_paths(tables, cells, x, v, state, mats, controls(0.0, 0.1))
    assert r_simd == r_loop
    np.testing.assert_array_equal(f_simd, f_loop)


def test_simd_rows_report_the_same_failure_as_the_loop():
    """An inverted point in a batch: both paths name the same point and code, and add the same forces of
    the points before it."""
    X, cells = hex_grid(3)
    nc = len(cells)
    tables = point_tables(X, cells, np.arange(nc), 1.01)
    x = X.copy()
    bad = 13
    x[cells[bad]] = X[cells[bad]].mean(axis=0) - 2.0 * (X[cells[bad]] - X[cells[bad]].mean(axis=0))
    (r_simd, f_simd, _), (r_loop, f_loop, _) = both_paths(tables, cells, x, np.zeros_like(X),
                                                         make_state(nc, SIGMA0), make_materials(nc),
                                                         controls(1e-6, 0.1))
    assert r_simd[5] == r_loop[5] == bad and r_simd[6] == r_loop[6] == hex_rk.FAIL_RK_JACOBIAN
    assert r_simd[:3] == r_loop[:3]
    np.testing.assert_array_equal(f_simd, f_loop)


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------

def hex_grid(n, spacing=(1.0, 1.0, 1.0), jitter=0.0, seed=0):
    """Hexahedra on a (nx, ny, nz) grid, FB vertex order; interior nodes moved by +-jitter/2 cells."""
    n = (n, n, n) if np.isscalar(n) else tuple(n)
    spacing = np.asarray(spacing, dtype=float)
    ijk = np.stack(np.meshgrid(*[np.arange(m + 1) for m in n], indexing="ij"), -1).reshape(-1, 3)
    X = ijk * spacing
    if jitter:
        rng = np.random.default_rng(seed)
        interior = np.all((ijk > 0) & (ijk < np.array(n)), axis=1)
        X[interior] += jitter * (rng.random((interior.sum(), 3)) - 0.5) * spacing
    node = lambda i, j, k: (i * (n[1] + 1) + j) * (n[2] + 1) + k  # noqa: E731
    ci, cj, ck = (a.ravel() for a in np.meshgrid(*[np.arange(m) for m in n], indexing="ij"))
    cells = np.stack([node(ci + (v & 1), cj + ((v >> 1) & 1), ck + ((v >> 2) & 1)) for v in range(8)], 1)
    return X, np.ascontiguousarray(cells[:, D2FB]).astype(np.int64)


def point_tables(X, cells, points, support, R=1.0):
    Xc = hex_rk.cell_centroids(cells[points], X)
    T = rk.build_rk_tables(X, rk.nodal_spacing(X, cells), Xc, support)
    return hex_rk.build_point_tables(cells, X, points, R, T)


def make_state(num_cells, stress0=None, volume0=None):
    """Kernel state tuple; volume0 (reference volumes) makes FE points use the current density too."""
    stress = np.zeros((num_cells, 6))
    if stress0 is not None:
        stress[:] = stress0
    v0 = np.zeros(num_cells) if volume0 is None else np.asarray(volume0, float).copy()
    return (stress, np.zeros((num_cells, 1)), np.full(num_cells, MAT.wave_modulus()), np.zeros(num_cells), v0,
            np.zeros((num_cells, 13)))


def make_materials(num_cells):
    return (np.zeros(num_cells, dtype=np.int64), np.array([MAT.kind], dtype=np.int64),
            MAT.params[None, :].copy(), np.array([MAT.density]))


def controls(dt, hourglass=0.0, bq=0.0, bl=0.0):
    return (float(dt), float(hourglass), float(bq), float(bl), False)


def voigt(S):
    return np.array([S[0, 0], S[1, 1], S[2, 2], S[0, 1], S[1, 2], S[2, 0]])


def tensor(s):
    return np.array([[s[0], s[3], s[5]], [s[3], s[1], s[4]], [s[5], s[4], s[2]]])


def warp(X, amp=0.05):
    """A smooth non-affine map of the reference coordinates (a "current configuration")."""
    return X + amp * np.stack([np.sin(X[:, 1] + 0.3 * X[:, 2]), np.sin(0.7 * X[:, 0] + X[:, 2]),
                               np.cos(X[:, 0] - 0.5 * X[:, 1])], 1)


A_GEN = np.array([[0.3, -0.7, 0.2], [0.5, -0.4, 0.9], [-0.6, 0.1, 0.25]])  # 1/s, includes spin
C_GEN = np.array([0.2, -0.1, 0.3])                                          # m/s


def linear_motion(x_mid, A, c, dt):
    """v = A x_mid + c at mid-step and the end-of-step x = x_mid + dt/2 v (so L = A exactly)."""
    v = x_mid @ A.T + c
    return x_mid + 0.5 * dt * v, v


# --------------------------------------------------------------------------------------------------
# Small dense helpers
# --------------------------------------------------------------------------------------------------

def test_max_eigenvalue_matches_numpy():
    rng = np.random.default_rng(0)
    for _ in range(20):
        B = rng.standard_normal((3, 3))
        S = B @ B.T
        lam = hex_rk.sym3_max_eigenvalue(S[0, 0], S[1, 1], S[2, 2], S[0, 1], S[1, 2], S[0, 2])
        assert lam == pytest.approx(np.linalg.eigvalsh(S)[-1], rel=1e-12)
    assert hex_rk.sym3_max_eigenvalue(2.0, 5.0, 3.0, 0.0, 0.0, 0.0) == 5.0
    assert hex_rk.sym3_max_eigenvalue(4.0, 4.0, 4.0, 0.0, 0.0, 0.0) == 4.0


def test_max_eigenvalue_upper_bound_is_tight_and_never_below():
    """sym3_max_eigenvalue_upper >= sym3_max_eigenvalue as computed, within 2.5e-7 of the spread p,
    on random matrices and on the near-degenerate ones of box cells (r near +-1, near-isotropic)."""
    rng = np.random.default_rng(3)
    cases = []
    for _ in range(2000):
        B = rng.standard_normal((3, 3))
        cases.append(B @ B.T)
    for eps in (1e-2, 1e-5, 1e-8, 1e-11):
        for lam in ([1.0, 1.0, 1.0 - eps], [1.0, 1.0 - eps, 1.0 - eps], [1.0, 1.0 + eps, 1.0 - eps]):
            for _ in range(200):
                Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
                cases.append(5e3 * (Q * np.asarray(lam)) @ Q.T)
    for S in cases:
        args = (S[0, 0], S[1, 1], S[2, 2], S[0, 1], S[1, 2], S[0, 2])
        lam = hex_rk.sym3_max_eigenvalue(*args)
        upper = hex_rk.sym3_max_eigenvalue_upper(*args)
        q = np.trace(S) / 3.0
        p = np.sqrt(np.sum((S - q * np.eye(3)) ** 2) / 6.0)
        assert lam <= upper <= lam + 2.5e-7 * p + 1e-15 * abs(lam)
    assert hex_rk.sym3_max_eigenvalue_upper(2.0, 5.0, 3.0, 0.0, 0.0, 0.0) == 5.0


@pytest.mark.parametrize("length", [8, 27, 125])
def test_long_row_sums_equal_ordered_sums_to_round_off(length):
    """The reassociated (vectorised) row sums of long rows equal the ordered ones and numpy to round-off;
    the two are separate compilations (numba caches by function name, so a shared name would mix them)."""
    rng = np.random.default_rng(length)
    n_nodes = 200
    x = rng.standard_normal((n_nodes, 3))
    v = rng.standard_normal((n_nodes, 3))
    nodes = rng.permutation(n_nodes)[:length + 5].astype(np.int32)
    dpsi = rng.standard_normal((length + 5, 3))
    k0, k1 = 3, 3 + length
    F_ref = x[nodes[k0:k1]].T @ dpsi[k0:k1]
    S_ref = v[nodes[k0:k1]].T @ dpsi[k0:k1]
    for fn in (hex_rk._row_deformation, hex_rk._row_deformation_long):
        F, S = fn(nodes, dpsi, x, v, k0, k1)
        np.testing.assert_allclose(np.reshape(F, (3, 3)), F_ref, rtol=0, atol=1e-13 * np.abs(F_ref).max())
        np.testing.assert_allclose(np.reshape(S, (3, 3)), S_ref, rtol=0, atol=1e-13 * np.abs(S_ref).max())
    Finv = tuple(np.linalg.inv(np.eye(3) + 0.2 * rng.standard_normal((3, 3))).ravel())
    g = dpsi[k0:k1] @ np.reshape(Finv, (3, 3))
    G = g.T @ g
    ref = (G[0, 0], G[1, 1], G[2, 2], G[0, 1], G[1, 2], G[0, 2], np.linalg.norm(g, axis=1).sum())
    ordered = hex_rk._row_step_sums(dpsi, k0, k1, Finv)
    long = hex_rk._row_step_sums_long(dpsi, k0, k1, Finv)
    np.testing.assert_allclose(ordered, ref, rtol=1e-13)
    np.testing.assert_allclose(long, ref, rtol=1e-13)
    assert "fastmath" in hex_rk._row_step_sums_long.targetoptions
    assert "fastmath" not in hex_rk._row_step_sums.targetoptions
    assert hex_rk._row_step_sums_long.py_func.__qualname__ != hex_rk._row_step_sums.py_func.__qualname__


@pytest.mark.parametrize("tr_d", [0.0, 3.0, -40.0, -4e4])
def test_step_exceeds_agrees_with_point_time_step(tr_d):
    """The sqrt-free test step >= D is point_time_step(...) >= D, away from a 1e-12 band at equality."""
    rho, modulus, bq, bl = 2400.0, 3.3e10, 1.5, 0.06
    c = np.sqrt(modulus / rho)
    for length in (1e-3, 0.02, 0.5):
        dt = hex_fe.point_time_step(length, 1.0, modulus, rho, tr_d, bq, bl)
        for factor in (0.5, 1.0 - 1e-9, 1.0 + 1e-9, 2.0):
            assert hex_rk.step_exceeds(length, c, tr_d, bq, bl, factor * dt) == (factor < 1.0)


def test_loop_step_is_the_exact_minimum_over_points():
    """The RK loop evaluates the exact eigenvalue only where a bound cannot rule a point out: its
    dt_min and dt_point equal the minimum over single-point calls (which always evaluate it), also
    when the steps differ only by round-off (a homogeneous deformation of a regular grid)."""
    ctrl = controls(1e-7, hourglass=0.1, bq=1.5, bl=0.06)
    Q, _ = np.linalg.qr(np.random.default_rng(7).standard_normal((3, 3)))
    cases = [(0.4, 0.3, 1.01, None), (0.4, 0.3, 2.0, None),
             (0.0, 0.0, 1.01, Q * np.array([1.0, 1.0, 0.99])),      # lambda_max separated (r near 1)
             (0.0, 0.0, 1.01, Q * np.array([1.0, 0.99, 0.99]))]     # two largest equal (r near -1)
    for jitter, spread, support, M in cases:
        X, cells = hex_grid(4, jitter=jitter, seed=11)
        nc = len(cells)
        points = np.arange(nc)
        x = warp(X, 0.03) if M is None else X @ M.T
        v = (5.0 * np.sin(X) if M is None else 0.0 * X) - np.array([0.0, 0.0, 1.0]) * X   # compressing
        tables = point_tables(X, cells, points, support)
        state = make_state(nc)
        state[2][:] *= 1.0 + spread * np.random.default_rng(2).random(nc)
        singles = []
        for p in points:
            st = tuple(a.copy() for a in state)
            out = hex_rk.rk_point(p, p, (cells, x, v), tables, st, make_materials(nc), ctrl,
                               hex_rk.make_rk_scratch(), np.zeros_like(X))
            singles.append(out[3])
        st = tuple(a.copy() for a in state)
        out = rk_loop(points, points, (cells, x, v), tables, st, make_materials(nc), ctrl,
                                   np.zeros_like(X))
        assert out[6] == hex_fe.FAIL_NONE
        assert out[3] == min(singles) and out[4] == int(np.argmin(singles))


# --------------------------------------------------------------------------------------------------
# Rows: FE row, blending, tables
# --------------------------------------------------------------------------------------------------

def test_fe_row_is_uniform_gradient_and_reproduces_linear_fields():
    X, cells = hex_grid(2, jitter=0.5, seed=4)
    Xe = X[cells[3]]
    N, dN, vol = hex_rk.fe_row(Xe)
    b = np.empty((8, 3))
    assert vol == pytest.approx(volume_gradients(Xe, b))
    np.testing.assert_array_equal(N, 0.125)
    np.testing.assert_allclose(dN.sum(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(Xe.T @ dN, np.eye(3), atol=1e-14)
    with pytest.raises(ValueError, match="non-positive"):
        hex_rk.fe_row(Xe[[4, 5, 6, 7, 0, 1, 2, 3]])  # upside down: negative volume


def test_blend_rows_union_partition_of_unity_and_end_values():
    X, cells = hex_grid(4, jitter=0.4, seed=2)
    p = 21
    T = rk.build_rk_tables(X, rk.nodal_spacing(X, cells), hex_rk.cell_centroids(cells[[p]], X), 1.6)
    rk_nodes, rk_psi, rk_dpsi = T.nodes, T.psi, T.dpsi_dX
    N, dN, _ = hex_rk.fe_row(X[cells[p]])
    Xc = X[cells[p]].mean(axis=0)
    for R in (0.0, 0.3, 1.0):
        nodes, psi, dpsi = hex_rk.blend_rows(cells[p], dN, rk_nodes, rk_psi, rk_dpsi, R)
        assert len(np.unique(nodes)) == len(nodes)
        assert psi.sum() == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(psi @ X[nodes], Xc, atol=1e-13)        # value reproduction
        np.testing.assert_allclose(dpsi.sum(axis=0), 0.0, atol=1e-13)
        np.testing.assert_allclose(X[nodes].T @ dpsi, np.eye(3), atol=1e-13)
        if R == 0.0:
            assert sorted(nodes) == sorted(cells[p]) and len(nodes) == 8
        elif R == 1.0:
            np.testing.assert_array_equal(nodes, rk_nodes)
            np.testing.assert_array_equal(psi, rk_psi)
        else:
            assert set(nodes) == set(rk_nodes) | set(cells[p])
    with pytest.raises(ValueError, match="R"):
        hex_rk.blend_rows(cells[p], dN, rk_nodes, rk_psi, rk_dpsi, 1.5)


def test_build_point_tables_rows_match_blend_rows():
    X, cells = hex_grid(4, jitter=0.4, seed=2)
    points = np.array([5, 21, 40, 63])
    R = np.array([1.0, 0.3, 0.0, 0.7])
    T = rk.build_rk_tables(X, rk.nodal_spacing(X, cells), hex_rk.cell_centroids(cells[points], X), 2.0)
    off, nodes, psi, dpsi, V0 = hex_rk.build_point_tables(cells, X, points, R, T)
    for k, p in enumerate(points):
        _, dN, vol = hex_rk.fe_row(X[cells[p]])
        sl = slice(T.offsets[k], T.offsets[k + 1])
        n_ref, psi_ref, d_ref = hex_rk.blend_rows(cells[p], dN, T.nodes[sl], T.psi[sl], T.dpsi_dX[sl], R[k])
        row = slice(off[k], off[k + 1])
        np.testing.assert_array_equal(nodes[row], n_ref)
        np.testing.assert_array_equal(psi[row], psi_ref)
        np.testing.assert_array_equal(dpsi[row], d_ref)
        assert V0[k] == vol
    assert np.diff(off)[2] == 8
    with pytest.raises(ValueError, match="R must be in"):
        hex_rk.build_point_tables(cells, X, points, [1.0, -0.1, 0.0, 0.5], T)


# --------------------------------------------------------------------------------------------------
# Patch test and linear consistency
# --------------------------------------------------------------------------------------------------

PATCH_CASES = [(1.01, 1.0), (1.6, 1.0), (2.0, 1.0), (1.6, 0.0), (1.6, 0.3), (2.0, 0.3)]


@pytest.mark.parametrize("support,R", PATCH_CASES)
def test_patch_linear_velocity_gives_exact_gradient(support, R):
    """v = A x_mid + c on a distorted, non-affinely deformed grid: L = A at every point."""
    X, cells = hex_grid(5, jitter=0.5, seed=7)
    nc = len(cells)
    points = np.arange(nc)
    tables = point_tables(X, cells, points, support, R)
    dt = 1e-7
    x, v = linear_motion(warp(X), A_GEN, C_GEN, dt)
    geometry = (cells, x, v)
    state = make_state(nc)
    mats = make_materials(nc)
    scratch = hex_rk.make_rk_scratch()
    force = np.zeros_like(X)
    worst = 0.0
    for k, p in enumerate(points):
        out = hex_rk.rk_point(p, k, geometry, tables, state, mats, controls(dt), scratch, force)
        assert out[4] == hex_rk.FAIL_NONE
        L, deps = scratch[0], scratch[1]
        worst = max(worst, np.abs(L - A_GEN).max() / np.abs(A_GEN).max())
        np.testing.assert_allclose(deps, voigt(0.5 * (A_GEN + A_GEN.T)) * dt, rtol=0,
                                   atol=1e-12 * np.abs(A_GEN).max() * dt)
    print(f"s = {support}, R = {R}: max |L - A| / |A| = {worst:.2e}")
    assert worst < 1e-12


@pytest.mark.parametrize("support,R", PATCH_CASES)
def test_constant_stress_forces_are_linearly_consistent(support, R):
    """sum_I f_I = 0 and sum_I f_I (x) x_I = sigma V (V = sum_p J_p V0_p) for a constant stress."""
    X, cells = hex_grid(5, jitter=0.5, seed=7)
    nc = len(cells)
    points = np.arange(nc)
    tables = point_tables(X, cells, points, support, R)
    sigma0 = np.array([3.0, -2.0, 1.5, 0.7, -0.4, 0.9]) * 1e6
    for x in (X, warp(X)):
        state = make_state(nc, sigma0)
        force = np.zeros_like(X)
        out = rk_loop(points, points, (cells, x, np.zeros_like(X)), tables, state,
                                   make_materials(nc), controls(0.0), force)
        assert out[6] == hex_rk.FAIL_NONE and out[5] == -1
        vol = state[3].sum()
        scale = np.abs(sigma0).max() * vol
        np.testing.assert_allclose(force.sum(axis=0), 0.0, atol=1e-12 * scale)
        np.testing.assert_allclose(force.T @ x, tensor(sigma0) * vol, rtol=0, atol=1e-12 * scale)
        # interior nodes of the reference grid: exact for FE rows (sum_p b_pI = 0), not for RK rows
        interior = np.flatnonzero(np.all((X > 0.2) & (X < 4.8), axis=1))
        resid = np.abs(force[interior]).max() / (np.abs(sigma0).max() * (vol / nc) ** (2 / 3))
        reference = x is X
        print(f"s = {support}, R = {R}, {'reference' if reference else 'warped'} x: "
              f"max interior-node force / (sigma h^2) = {resid:.2e}")
        if R == 0.0 and reference:
            assert resid < 1e-13
    # the reference volume is the exact mesh volume
    assert tables[4].sum() == pytest.approx(125.0, rel=1e-13)


# --------------------------------------------------------------------------------------------------
# Equality with the FE kernel
# --------------------------------------------------------------------------------------------------

def fe_and_rk(X, cells, x, v, dt, stress0, support=1.01, hourglass=0.1, bq=1.5, bl=0.06):
    """Run fe_point and rk_point on every cell; per-cell forces, deps, stress and returns of both."""
    nc = len(cells)
    points = np.arange(nc)
    tables = point_tables(X, cells, points, support)
    ctrl = controls(dt, hourglass, bq, bl)
    geometry = (cells, x, v)
    st_fe, st_rk = make_state(nc, stress0, tables[4]), make_state(nc, stress0)
    mats = make_materials(nc)
    scratch_rk = hex_rk.make_rk_scratch()
    fl = np.empty((8, 3))
    lam, mu = MAT.lame
    res = []
    for p in points:
        s_before = st_fe[0][p].copy()
        out_fe = hex_fe.fe_point(p, geometry, st_fe, mats, ctrl, fl)
        f_fe = np.zeros_like(X)
        np.add.at(f_fe, cells[p], fl)
        deps_fe = hooke_strain_increment(st_fe, p, s_before, lam, mu, geometry, dt)
        f_rk = np.zeros_like(X)
        out_rk = hex_rk.rk_point(p, p, geometry, tables, st_rk, mats, ctrl, scratch_rk, f_rk)
        res.append((out_fe, out_rk, f_fe, f_rk, deps_fe, scratch_rk[1].copy()))
    return res, st_fe, st_rk, tables


def hooke_strain_increment(st, p, s_before, lam, mu, geometry, dt):
    """FE strain increment of point p recomputed from the mid-step uniform gradient (test only)."""
    cells, x, v = geometry
    b = np.zeros((8, 3))
    from fecrk.elements import hex_ops
    vol = hex_ops.volume_gradients(x[cells[p]] - 0.5 * dt * v[cells[p]], b)
    L = v[cells[p]].T @ b / vol
    E = 0.5 * (L + L.T) * dt
    return np.array([E[0, 0], E[1, 1], E[2, 2], E[0, 1], E[1, 2], E[2, 0]])


def assert_same(res, st_fe, st_rk, rtol=1e-12, same_dt=True):
    for out_fe, out_rk, f_fe, f_rk, deps_fe, deps_rk in res:
        assert out_fe[4] == out_rk[4] == hex_fe.FAIL_NONE
        np.testing.assert_allclose(f_rk, f_fe, rtol=0, atol=rtol * np.abs(f_fe).max())
        np.testing.assert_allclose(deps_rk, deps_fe, rtol=0, atol=rtol * np.abs(deps_fe).max())
        e_scale = abs(out_fe[0]) + abs(out_fe[2])   # energies: hourglass is round-off here
        for a, b in zip(out_rk[:3], out_fe[:3]):
            assert a == pytest.approx(b, rel=0, abs=rtol * e_scale)
        if same_dt:
            assert out_rk[3] == pytest.approx(out_fe[3], rel=rtol)
    np.testing.assert_allclose(st_rk[0], st_fe[0], rtol=0, atol=rtol * np.abs(st_fe[0]).max())
    np.testing.assert_allclose(st_rk[3], st_fe[3], rtol=rtol)
    np.testing.assert_allclose(st_rk[2], st_fe[2], rtol=rtol)


SIGMA0 = np.array([-5.0, 2.0, -1.0, 1.2, -0.8, 0.5]) * 1e6


@pytest.mark.parametrize("motion", ["uniaxial", "general_affine"])
def test_rk_at_s101_equals_fe_on_regular_grid(motion):
    """DESIGN.md: at s = 1.01 on a regular grid the RK point is the FE point (affine motion).

    Forces, strain increments, stresses, volumes and energies agree to round-off; the time step too
    while the cells stay boxes (uniaxial). A sheared cell (general affine) is a parallelepiped, where
    FE's V / A_max and the RK length (gradient based, see fecrk.elements.hex_rk) differ by design.
    """
    X, cells = hex_grid((3, 4, 3), spacing=(0.10, 0.12, 0.09))
    dt = 2e-6
    if motion == "uniaxial":
        x_mid = X * np.array([1.02, 1.0, 1.0])
        A = np.diag([-50.0, 0.0, 0.0])   # compression rate: bulk viscosity is active
        c = np.zeros(3)
    else:
        F0 = np.array([[1.05, 0.1, -0.03], [0.02, 0.97, 0.08], [-0.06, 0.04, 1.01]])
        x_mid = X @ F0.T + np.array([0.3, -0.2, 0.1])
        A = 100.0 * A_GEN
        c = 10.0 * C_GEN
    x, v = linear_motion(x_mid, A, c, dt)
    res, st_fe, st_rk, tables = fe_and_rk(X, cells, x, v, dt, SIGMA0)
    assert np.all(np.diff(tables[0]) == 8)
    assert any(r[0][2] > 0 for r in res) or motion == "general_affine"  # bulk viscosity did work
    assert_same(res, st_fe, st_rk, same_dt=motion == "uniaxial")
    ratio = [r[1][3] / r[0][3] for r in res]
    print(f"{motion}: dt_rk / dt_fe in [{min(ratio):.4f}, {max(ratio):.4f}]")


def test_rk_at_s101_differs_from_fe_on_distorted_cells():
    X, cells = hex_grid(3, spacing=(0.1, 0.1, 0.1), jitter=0.5, seed=11)
    dt = 2e-6
    x, v = linear_motion(X * np.array([1.02, 1.0, 1.0]), np.diag([-50.0, 0.0, 0.0]), np.zeros(3), dt)
    res, st_fe, st_rk, _ = fe_and_rk(X, cells, x, v, dt, SIGMA0, hourglass=0.0)
    df = max(np.abs(r[3] - r[2]).max() / np.abs(r[2]).max() for r in res)
    ddt = max(abs(r[1][3] / r[0][3] - 1.0) for r in res)
    print(f"distorted cells, s = 1.01: max relative force difference RK vs FE = {df:.3e}, "
          f"dt difference = {ddt:.3e}")
    assert df > 1e-4
    # linear velocity: both are exact, so the strain increments still agree
    for r in res:
        np.testing.assert_allclose(r[5], r[4], rtol=0, atol=1e-12 * np.abs(r[4]).max())


# --------------------------------------------------------------------------------------------------
# Objectivity, hourglass, failure
# --------------------------------------------------------------------------------------------------

def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.parametrize("support,R", [(1.01, 1.0), (2.0, 1.0), (1.6, 0.3)])
def test_rigid_rotation_gives_zero_strain_and_rotates_prestress(support, R):
    X, cells = hex_grid(4, jitter=0.4, seed=3)
    nc = len(cells)
    points = np.arange(nc)
    tables = point_tables(X, cells, points, support, R)
    Q = rotation([1.0, 2.0, -0.5], 0.6)   # a large finite increment
    dt = 1e-3
    x_old = warp(X)
    x_new = x_old @ Q.T
    v = (x_new - x_old) / dt
    state = make_state(nc, SIGMA0)
    scratch = hex_rk.make_rk_scratch()
    force = np.zeros_like(X)
    expected = voigt(Q @ tensor(SIGMA0) @ Q.T)
    err = 0.0
    for p in points:
        out = hex_rk.rk_point(p, p, (cells, x_new, v), tables, state, make_materials(nc), controls(dt),
                           scratch, force)
        assert out[4] == hex_rk.FAIL_NONE
        assert np.abs(scratch[1]).max() < 1e-12
        err = max(err, np.abs(state[0][p] - expected).max() / np.abs(SIGMA0).max())
        assert abs(out[0]) < 1e-12 * np.abs(SIGMA0).max() * state[3][p]
    print(f"rotation 0.6 rad, s = {support}, R = {R}: max |sigma - Q sigma0 Q^T| / |sigma0| = {err:.1e}")
    # E |deps| / |sigma0| = 30e9 * 8e-16 / 5e6 = 5e-12: the elastic response to the round-off strain
    # (FE points give the same 5e-12); the rotation itself is exact
    assert err < 1e-11


def test_hourglass_mode_is_resisted_and_linear_field_is_not():
    X, cells = hex_grid(4, jitter=0.4, seed=5)
    nc = len(cells)
    p = 21  # an interior cell
    points = np.array([p])
    tables = point_tables(X, cells, points, 1.6)
    scratch = hex_rk.make_rk_scratch()
    dt = 1e-6
    gamma_base = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])  # xi*eta*zeta mode
    v = np.zeros_like(X)
    v[cells[p], 1] = 0.5 * gamma_base
    force = np.zeros_like(X)
    out = hex_rk.rk_point(p, 0, (cells, X + 0.5 * dt * v, v), tables, make_state(nc),
                       make_materials(nc), controls(dt, hourglass=0.1), scratch, force)
    assert out[4] == hex_rk.FAIL_NONE
    assert out[1] > 0.0
    # the hourglass force is the cell's: it sits on its 8 vertices and does the dissipated work
    f_hg = force.copy()
    force0 = np.zeros_like(X)
    hex_rk.rk_point(p, 0, (cells, X + 0.5 * dt * v, v), tables, make_state(nc), make_materials(nc),
                 controls(dt, hourglass=0.0), scratch, force0)
    f_hg -= force0
    others = np.setdiff1d(np.arange(len(X)), cells[p])
    assert np.abs(f_hg[others]).max() == 0.0
    assert np.abs(f_hg[cells[p]]).max() > 0.0
    # accounted as the trapezoidal work (f_old + f_new) / 2 . v dt, with f_old = 0 in a fresh state
    assert 0.5 * np.sum(f_hg * v) * dt == pytest.approx(out[1], rel=1e-12)
    # a linear field: no hourglass power
    x, vl = linear_motion(X, 10.0 * A_GEN, C_GEN, dt)
    force = np.zeros_like(X)
    out = hex_rk.rk_point(p, 0, (cells, x, vl), tables, make_state(nc), make_materials(nc),
                       controls(dt, hourglass=0.1), scratch, force)
    rho_c = np.sqrt(MAT.density * MAT.wave_modulus())
    ref = 0.1 * rho_c * np.abs(vl).max() ** 2 * dt  # hourglass energy scale of an O(1) mode (J / m^2)
    assert abs(out[1]) < 1e-12 * ref


def test_inverted_point_returns_failure_code_not_nan():
    X, cells = hex_grid(3)
    nc = len(cells)
    points = np.arange(nc)
    tables = point_tables(X, cells, points, 1.6)
    x = X.copy()
    x[:, 2] *= -1.0   # mirror: det F = -1 everywhere
    force = np.zeros_like(X)
    out = rk_loop(points, points, (cells, x, np.zeros_like(X)), tables, make_state(nc),
                               make_materials(nc), controls(1e-6), force)
    assert out[6] == hex_rk.FAIL_RK_JACOBIAN and out[5] == 0
    assert np.all(np.isfinite(force)) and np.abs(force).max() == 0.0
    assert hex_rk.FAIL_RK_JACOBIAN not in hex_fe.FAIL_MESSAGES
    assert "det F" in hex_rk.FAIL_MESSAGES_RK[hex_rk.FAIL_RK_JACOBIAN]
    # only one point inverted (mid-step already): its id is reported, earlier points were added
    x = X.copy()
    v = np.zeros_like(X)
    bad = 13
    x[cells[bad]] = X[cells[bad]].mean(axis=0) - 2.0 * (X[cells[bad]] - X[cells[bad]].mean(axis=0))
    out = rk_loop(points, points, (cells, x, v), tables, make_state(nc, SIGMA0),
                               make_materials(nc), controls(1e-6), np.zeros_like(X))
    assert out[5] == bad and out[6] == hex_rk.FAIL_RK_JACOBIAN
    # a non-finite material response is FAIL_MATERIAL (geometry fine, stress state poisoned)
    state = make_state(nc)
    state[0][4, 1] = np.nan
    force = np.zeros_like(X)
    out = rk_loop(points, points, (cells, X, np.zeros_like(X)), tables, state,
                               make_materials(nc), controls(1e-6), force)
    assert out[6] == hex_rk.FAIL_MATERIAL and out[5] == 4
    assert np.all(np.isfinite(force))


# --------------------------------------------------------------------------------------------------
# Stable time step
# --------------------------------------------------------------------------------------------------

def critical_dt(X, cells, tables, points):
    """2 / omega_max of the assembled 1-point system with the FE lumped mass (the solver's)."""
    lam, mu = MAT.lame
    D = np.zeros((6, 6))
    D[:3, :3] = lam
    D[np.arange(3), np.arange(3)] = lam + 2 * mu
    D[np.arange(3, 6), np.arange(3, 6)] = mu
    off, nodes, _, dpsi, V0 = tables
    N = len(X)
    K = np.zeros((3 * N, 3 * N))
    for k, p in enumerate(points):
        nd = nodes[off[k]:off[k + 1]]
        g = dpsi[off[k]:off[k + 1]]
        B = np.zeros((6, 3 * len(nd)))
        B[0, 0::3], B[1, 1::3], B[2, 2::3] = g[:, 0], g[:, 1], g[:, 2]
        B[3, 0::3], B[3, 1::3] = g[:, 1], g[:, 0]
        B[4, 1::3], B[4, 2::3] = g[:, 2], g[:, 1]
        B[5, 0::3], B[5, 2::3] = g[:, 2], g[:, 0]
        dofs = (3 * nd[:, None] + np.arange(3)).ravel()
        K[np.ix_(dofs, dofs)] += V0[k] * B.T @ D @ B
    m = np.zeros(N)
    for p in points:
        np.add.at(m, cells[p], MAT.density * V0[p] / 8.0)
    s = 1.0 / np.sqrt(np.repeat(m, 3))
    return 2.0 / np.sqrt(np.linalg.eigvalsh(K * s[:, None] * s[None, :])[-1])


@pytest.mark.parametrize("jitter", [0.0, 0.5])
def test_time_step_estimate_against_assembled_eigenvalue(jitter):
    """min_p dt_p is at most the true stable step (within FE's own margin) and not far below it."""
    X, cells = hex_grid(5, jitter=jitter, seed=5)
    nc = len(cells)
    points = np.arange(nc)
    c = np.sqrt(MAT.wave_modulus() / MAT.density)
    ratios = {}
    for support in (1.01, 1.6, 2.0):
        tables = point_tables(X, cells, points, support)
        out = rk_loop(points, points, (cells, X.copy(), np.zeros_like(X)), tables,
                                   make_state(nc), make_materials(nc), controls(0.0), np.zeros_like(X))
        ratios[support] = critical_dt(X, cells, tables, points) / out[3]
    print(f"jitter {jitter}: dt_crit / min dt_p = " + ", ".join(f"s={s}: {r:.3f}" for s, r in ratios.items()))
    for r in ratios.values():
        assert 0.97 < r < 1.5
    if jitter == 0.0:
        # regular grid at s = 1.01: exactly FE's dt = h / c
        tables = point_tables(X, cells, points, 1.01)
        out = rk_loop(points, points, (cells, X.copy(), np.zeros_like(X)), tables,
                                   make_state(nc), make_materials(nc), controls(0.0), np.zeros_like(X))
        assert out[3] == pytest.approx(1.0 / c, rel=1e-13)


def test_wider_supports_soften_a_1d_bar():
    """1D bar (n x 1 x 1 cells, nodes of a station moving together): dt_crit(s) >= h/c."""
    n = 30
    X, cells = hex_grid((n, 1, 1))
    points = np.arange(n)
    c = np.sqrt(MAT.wave_modulus() / MAT.density)
    station = np.rint(X[:, 0]).astype(int)
    result = {}
    for support in (1.01, 1.6, 2.0):
        off, nodes, _, dpsi, V0 = point_tables(X, cells, points, support)
        K = np.zeros((n + 1, n + 1))
        for p in points:
            d = np.zeros(n + 1)
            np.add.at(d, station[nodes[off[p]:off[p + 1]]], dpsi[off[p]:off[p + 1], 0])
            K += V0[p] * MAT.wave_modulus() * np.outer(d, d)
        m = np.full(n + 1, MAT.density)
        m[[0, -1]] *= 0.5
        s = 1.0 / np.sqrt(m)
        result[support] = 2.0 / np.sqrt(np.linalg.eigvalsh(K * s[:, None] * s[None, :])[-1]) * c
    print("1D bar dt_crit / (h/c): " + ", ".join(f"s={s}: {r:.3f}" for s, r in result.items()))
    assert result[1.01] == pytest.approx(1.0, rel=1e-3)
    assert 1.0 < result[1.6] < result[2.0]


# --------------------------------------------------------------------------------------------------
# The fast kernel against a slow, textbook numpy implementation of one point step
# --------------------------------------------------------------------------------------------------

FB_XI = np.array([[-1, 1, 1, -1, -1, 1, 1, -1], [-1, -1, 1, 1, -1, -1, 1, 1],
                  [-1, -1, -1, -1, 1, 1, 1, 1]], dtype=float)   # FB node signs (xi, eta, zeta)


def reference_uniform_gradient(xe):
    """b_I = int dN_I/dx dOmega and V of a trilinear hexahedron by 2x2x2 Gauss quadrature (exact:
    adj(J) grad_xi N is at most cubic in each parametric coordinate)."""
    b = np.zeros((8, 3))
    vol = 0.0
    for g in np.array(np.meshgrid(*[[-1, 1]] * 3, indexing="ij")).reshape(3, -1).T / np.sqrt(3.0):
        dN = np.empty((8, 3))     # dN_I / dxi_j
        for j in range(3):
            dN[:, j] = FB_XI[j] / 8.0
            for k in range(3):
                if k != j:
                    dN[:, j] *= 1.0 + FB_XI[k] * g[k]
        J = xe.T @ dN             # dx_i / dxi_j
        detJ = np.linalg.det(J)
        b += dN @ np.linalg.inv(J) * detJ
        vol += detJ
    return b, vol


def reference_rk_point(p, k, cells, x, v, tables, stress0, modulus0, dt, hg, bq, bl):
    """One RK point step, written out plainly (LinearElastic MAT): returns (force (N, 3), stress,
    L, deps, volume, (d_int, d_hg, d_bv, dt_p))."""
    off, nodes, _, dpsi, V0 = tables
    nd = nodes[off[k]:off[k + 1]]
    D = dpsi[off[k]:off[k + 1]]
    lam, mu = MAT.lame
    rho = MAT.density
    # mid-step kinematics: L = sum v (x) dPsi/dx_mid
    x_mid = x[nd] - 0.5 * dt * v[nd]
    F_mid = x_mid.T @ D
    g_mid = D @ np.linalg.inv(F_mid)
    L = v[nd].T @ g_mid
    vol_mid = np.linalg.det(F_mid) * V0[k]
    # Hughes-Winget: Q = (I - W dt / 2)^-1 (I + W dt / 2), then Hooke with deps = sym(L) dt
    W = 0.5 * (L - L.T)
    Q = np.linalg.solve(np.eye(3) - 0.5 * dt * W, np.eye(3) + 0.5 * dt * W)
    E = 0.5 * (L + L.T) * dt
    s_rot = Q @ tensor(stress0) @ Q.T
    s_new = s_rot + lam * np.trace(E) * np.eye(3) + 2.0 * mu * E
    modulus = lam + 2.0 * mu
    c = np.sqrt(modulus / rho)
    d_int = 0.5 * np.sum((s_rot + s_new) * E) * vol_mid
    tr_d = np.trace(L)
    q = 0.0
    if tr_d < 0.0:
        h = vol_mid ** (1.0 / 3.0)
        q = rho * V0[k] / vol_mid * h * (bq * h * tr_d ** 2 - bl * c * tr_d)     # current density
    d_bv = -0.5 * q * tr_d * dt * vol_mid        # trapezoid; the previous step's q is 0 here
    # end of step: f_I = (sigma - qI) dPsi_I/dx J V0
    F = x[nd].T @ D
    vol = np.linalg.det(F) * V0[k]
    g = D @ np.linalg.inv(F)
    force = np.zeros_like(x)
    np.add.at(force, nd, g @ (s_new - q * np.eye(3)) * vol)
    # FB viscous hourglass control of the cell (gamma_a orthogonal to the linear fields)
    xe, ve = x[cells[p]], v[cells[p]]
    b, vol_cell = reference_uniform_gradient(xe)
    base = np.array([FB_XI[1] * FB_XI[2], FB_XI[2] * FB_XI[0], FB_XI[0] * FB_XI[1],
                     FB_XI[0] * FB_XI[1] * FB_XI[2]])
    gamma = base - (base @ xe) @ b.T / vol_cell
    qa = gamma @ ve
    rho_cur = rho * V0[k] / vol_cell
    a_h = 0.25 * hg * rho_cur * c * vol_cell ** (2.0 / 3.0)
    force[cells[p]] += a_h * gamma.T @ qa
    d_hg = 0.5 * a_h * np.sum(qa ** 2) * dt      # trapezoid; the previous step's H is 0 here
    dt_hg = rho_cur * vol_cell / (32.0 * a_h) if a_h > 0 else np.inf
    # time step: L_p = 2 / sqrt(n_eff lambda_max(sum g g^T))
    norms = np.linalg.norm(g, axis=1)
    n_eff = norms.sum() ** 2 / np.sum(norms ** 2)
    length = 2.0 / np.sqrt(n_eff * np.linalg.eigvalsh(g.T @ g)[-1])
    qb = bl * c + bq * length * abs(tr_d) if tr_d < 0.0 else 0.0
    dt_p = min(length / (qb + np.sqrt(qb ** 2 + c ** 2)), dt_hg)
    return force, voigt(s_new), L, voigt(E), vol, (d_int, d_hg, d_bv, dt_p)


@pytest.mark.parametrize("R", [1.0, 0.3])
def test_kernel_matches_numpy_reference_on_distorted_cell(R):
    """rk_point (fast algebra: F_mid = F - dt/2 S, L = S F_mid^-1, first-Piola forces, Walsh
    hourglass) equals the textbook step to round-off at s = 1.6 on a distorted, non-affinely moving
    cell with compression (bulk viscosity), prestress, spin and an hourglass component."""
    X, cells = hex_grid(4, jitter=0.5, seed=9)
    nc = len(cells)
    p = 26                                     # an interior cell
    points = np.array([p])
    tables = point_tables(X, cells, points, 1.6, R)
    assert np.diff(tables[0])[0] > 8
    dt = 2e-5
    x_mid = warp(X, 0.08)
    v = x_mid @ (A_GEN - 0.6 * np.eye(3)).T + C_GEN + 0.3 * np.sin(2.0 * x_mid[:, [1, 2, 0]])
    v[cells[p]] += 0.2 * np.outer(FB_XI[0] * FB_XI[1] * FB_XI[2], [0.3, -1.0, 0.5])
    x = x_mid + 0.5 * dt * v
    hg, bq, bl = 0.1, 1.5, 0.06
    state = make_state(nc, SIGMA0)
    scratch = hex_rk.make_rk_scratch()
    force = np.zeros_like(X)
    out = hex_rk.rk_point(p, 0, (cells, x, v), tables, state, make_materials(nc), controls(dt, hg, bq, bl),
                       scratch, force)
    assert out[4] == hex_rk.FAIL_NONE
    f_ref, s_ref, L_ref, e_ref, vol_ref, ret_ref = reference_rk_point(
        p, 0, cells, x, v, tables, SIGMA0, MAT.wave_modulus(), dt, hg, bq, bl)
    assert ret_ref[2] > 0.0 and ret_ref[1] > 0.0          # bulk viscosity and hourglass are active
    tol = 1e-12
    np.testing.assert_allclose(force, f_ref, rtol=0, atol=tol * np.abs(f_ref).max())
    np.testing.assert_allclose(state[0][p], s_ref, rtol=0, atol=tol * np.abs(s_ref).max())
    np.testing.assert_allclose(scratch[0], L_ref, rtol=0, atol=tol * np.abs(L_ref).max())
    np.testing.assert_allclose(scratch[1], e_ref, rtol=0, atol=tol * np.abs(e_ref).max())
    assert state[3][p] == pytest.approx(vol_ref, rel=tol)
    for a, b in zip(out[:4], ret_ref):
        assert a == pytest.approx(b, rel=tol)
    # the hourglass part alone is the reference's too
    f0 = np.zeros_like(X)
    hex_rk.rk_point(p, 0, (cells, x, v), tables, make_state(nc, SIGMA0), make_materials(nc),
                 controls(dt, 0.0, bq, bl), scratch, f0)
    f0_ref = reference_rk_point(p, 0, cells, x, v, tables, SIGMA0, MAT.wave_modulus(), dt, 0.0, bq, bl)[0]
    np.testing.assert_allclose(force - f0, f_ref - f0_ref, rtol=0, atol=tol * np.abs(f_ref - f0_ref).max())
