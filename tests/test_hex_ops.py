"""FE Gauss-point kernel: the fast scalar path of fecrk.elements.hex_fe against a plain numpy reference.

Run: .venv/bin/python -m pytest -q tests/test_hex_ops.py
"""
import numpy as np
import pytest

from fecrk.elements import hex_ops
from fecrk.elements import hex_fe

LAM, MU, RHO = 8.0e9, 12.0e9, 2400.0
CORNERS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                    [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)


def box(n, h=1.0):
    """Structured n^3 hexahedra in FB node order: (nodes (m, 3), cells (n^3, 8))."""
    g = np.arange(n + 1) * h
    X = np.array([[x, y, z] for z in g for y in g for x in g])
    idx = lambda i, j, k: i + (n + 1) * (j + (n + 1) * k)  # noqa: E731
    cells = [[idx(i + a, j + b, k + c) for a, b, c in ((0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                                                       (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1))]
             for k in range(n) for j in range(n) for i in range(n)]
    return X, np.array(cells, dtype=np.int64)


def random_cell(rng, distortion=0.15):
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    scale = np.diag(rng.uniform(0.5, 2.0, 3))
    return 0.01 * (CORNERS * 0.5 + distortion * rng.uniform(-1, 1, (8, 3))) @ scale @ q.T + 0.01 * rng.standard_normal(3)


def run(x, v, cells, stress, dt, hg, lam=LAM, mu=MU, check_corners=True, parallel=False):
    """One kernel call; returns (force, stress, out tuple, wave modulus, volume)."""
    n_pts = cells.shape[0]
    # volume0 = 0: reference density (the kernel's state before the first call); memory starts at 0
    st = (stress.copy(), np.zeros((n_pts, 1)), np.full(n_pts, lam + 2 * mu), np.zeros(n_pts), np.zeros(n_pts),
          np.zeros((n_pts, 13)))
    mats = (np.zeros(n_pts, dtype=np.int64), np.zeros(1, dtype=np.int64), np.array([[lam, mu]]), np.array([RHO]))
    ctrl = (dt, hg, 1.5, 0.06, check_corners)
    pts = np.arange(n_pts, dtype=np.int64)
    f = np.zeros_like(x)
    if parallel:
        off, ent = hex_fe.node_point_csr(cells, pts, x.shape[0])
        out = hex_fe.fe_forces_parallel(pts, (cells, x, v), st, mats, ctrl, f, np.zeros((n_pts, 8, 3)), off, ent, 3,
                                        np.empty((3, hex_fe.SCRATCH_SIZE)), np.empty((3, 7)))
    else:
        out = hex_fe.fe_forces_serial(pts, (cells, x, v), st, mats, ctrl, f)
    return f, st[0], out, st[2], st[3]


def voigt(s):
    return np.array([[s[0], s[3], s[5]], [s[3], s[1], s[4]], [s[5], s[4], s[2]]])


def reference_point(xe, ve, s0, dt, hg, lam=LAM, mu=MU, rho=RHO, bq=1.5, bl=0.06):
    """Straightforward numpy FE point step (FB operators, Hughes-Winget, Hooke, FB hourglass)."""
    b = np.zeros((8, 3))
    sigma = voigt(s0)
    q = tr_d = d_int = d_bv = 0.0
    modulus = lam + 2 * mu
    if dt > 0:
        vol_mid = hex_ops.volume_gradients(xe - 0.5 * dt * ve, b)
        L = ve.T @ b / vol_mid
        deps = 0.5 * (L + L.T) * dt
        A = 0.25 * (L - L.T) * dt
        Q = np.linalg.solve(np.eye(3) - A, np.eye(3) + A)
        s_rot = Q @ sigma @ Q.T
        sigma = s_rot + lam * np.trace(deps) * np.eye(3) + 2 * mu * deps
        d_int = 0.5 * np.sum((s_rot + sigma) * deps) * vol_mid
        tr_d = np.trace(deps) / dt
        c = np.sqrt(modulus / rho)
        le = vol_mid ** (1 / 3)
        if tr_d < 0:
            q = rho * le * (bq * le * tr_d ** 2 - bl * c * tr_d)
        d_bv = -0.5 * q * tr_d * dt * vol_mid       # trapezoid with the previous q = 0
    vol = hex_ops.volume_gradients(xe, b)
    f = b @ (sigma - q * np.eye(3))
    c = np.sqrt(modulus / rho)
    power = 0.0
    if hg > 0:
        gamma = np.zeros((4, 8))
        hex_ops.hourglass_shape_vectors(xe, b, vol, gamma)
        a_h = 0.25 * hg * rho * c * vol ** (2 / 3)
        qa = gamma @ ve                    # (4, 3)
        f += a_h * gamma.T @ qa
        power = 0.5 * a_h * np.sum(qa ** 2)      # trapezoid with the previous hourglass forces = 0
    length = vol / hex_ops.max_face_area(xe)
    qb = bl * c + bq * length * abs(tr_d) if tr_d < 0 else 0.0
    dt_p = length / (qb + np.sqrt(qb ** 2 + c ** 2))
    if hg > 0:
        dt_p = min(dt_p, rho * vol / (32.0 * a_h))
    s = np.array([sigma[0, 0], sigma[1, 1], sigma[2, 2], sigma[0, 1], sigma[1, 2], sigma[2, 0]])
    return f, s, d_int, power * dt, d_bv, dt_p, vol


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


@pytest.mark.parametrize("hg", [0.0, 0.1])
@pytest.mark.parametrize("compress", [False, True])
def test_fast_path_matches_reference(hg, compress):
    rng = np.random.default_rng(7 + int(compress))
    for trial in range(20):
        xe = random_cell(rng)
        ve = rng.standard_normal((8, 3))
        if compress:   # make tr D < 0 so that bulk viscosity acts
            ve -= 3.0 * (xe - xe.mean(0)) / 0.01
        s0 = 1e6 * rng.standard_normal(6)
        dt = 1e-7
        f, s, out, _, vol = run(xe, ve, np.arange(8, dtype=np.int64)[None], s0[None], dt, hg)
        assert out[6] == hex_fe.FAIL_NONE
        fr, sr, d_int, d_hg, d_bv, dt_p, vr = reference_point(xe, ve, s0, dt, hg)
        assert rel(f, fr) < 1e-12
        assert rel(s[0], sr) < 1e-12
        assert rel(vol[0], vr) < 1e-12
        assert abs(out[0] - d_int) <= 1e-12 * abs(d_int)
        assert abs(out[1] - d_hg) <= 1e-12 * abs(d_hg)
        assert abs(out[2] - d_bv) <= 1e-12 * max(abs(d_bv), 1e-300)
        assert abs(out[3] - dt_p) <= 1e-12 * dt_p
        if compress:
            assert out[2] > 0.0
        if hg > 0:
            assert out[1] > 0.0


def test_serial_scatter_equals_point_by_point_blocks():
    """The scattering loop and point-by-point block writes give the same forces and state."""
    rng = np.random.default_rng(3)
    X, cells = box(4, 0.01)
    x = X + 0.0008 * rng.standard_normal(X.shape)
    v = rng.standard_normal(X.shape)
    s0 = 1e6 * rng.standard_normal((cells.shape[0], 6))
    f, s, out, _, vol = run(x, v, cells, s0, 1e-7, 0.1)
    nc = cells.shape[0]
    st = (s0.copy(), np.zeros((nc, 1)), np.full(nc, LAM + 2 * MU), np.zeros(nc), np.zeros(nc), np.zeros((nc, 13)))
    mats = (np.zeros(cells.shape[0], dtype=np.int64), np.zeros(1, dtype=np.int64), np.array([[LAM, MU]]),
            np.array([RHO]))
    fl = np.empty((8, 3))
    f_ref = np.zeros_like(x)
    e = np.zeros(3)
    for p in range(cells.shape[0]):
        o = hex_fe.fe_point(p, (cells, x, v), st, mats, (1e-7, 0.1, 1.5, 0.06, True), fl)
        assert o[4] == hex_fe.FAIL_NONE
        e += o[:3]
        np.add.at(f_ref, cells[p], fl)
    assert np.array_equal(s, st[0])
    assert np.array_equal(vol, st[3])
    assert rel(f, f_ref) < 1e-14
    assert rel(out[:3], e) < 1e-14


def test_b_properties():
    rng = np.random.default_rng(11)
    for trial in range(10):
        xe = random_cell(rng, 0.2)
        b = np.zeros((8, 3))
        vol = hex_ops.volume_gradients(xe, b)
        assert vol > 0
        assert np.max(np.abs(b.sum(0))) <= 1e-13 * np.max(np.abs(b))
        assert rel(xe.T @ b, vol * np.eye(3)) < 1e-12
        h = 1e-6 * np.max(np.abs(xe - xe.mean(0)))
        fd = np.zeros((8, 3))
        for node in range(8):
            for i in range(3):
                xp, xm = xe.copy(), xe.copy()
                xp[node, i] += h
                xm[node, i] -= h
                fd[node, i] = (hex_ops.volume_gradients(xp, np.zeros((8, 3))) - hex_ops.volume_gradients(xm, np.zeros((8, 3)))) / (2 * h)
        assert rel(fd, b) < 1e-7
        # Walsh scalar path gives the same volume and gradients
        A = hex_ops.walsh_forward_t(*[tuple(r) for r in xe])
        out = hex_ops.volume_derivatives_t(*A[1:7])
        assert rel(out[6], vol) < 1e-14
        lam = np.array([[1, sx, sy, sz, sy * sz, sz * sx, sx * sy, sx * sy * sz] for sx, sy, sz in CORNERS])
        G = np.vstack([np.zeros(3), np.array(out[:6]), np.zeros(3)])
        assert rel(lam @ G, b) < 1e-13


def test_patch_linear_velocity():
    """v = A x + c (linear in the mid-step geometry): grad v = A at every point, no hourglass power."""
    rng = np.random.default_rng(5)
    X, cells = box(4, 0.01)
    x_mid = X + 0.001 * rng.uniform(-1, 1, X.shape)
    A = rng.standard_normal((3, 3))
    c = rng.standard_normal(3)
    v = x_mid @ A.T + c
    dt = 1e-6
    x_end = x_mid + 0.5 * dt * v
    for p in range(cells.shape[0]):
        xe, ve = x_mid[cells[p]], v[cells[p]]
        Ax = hex_ops.walsh_forward_t(*[tuple(r) for r in xe])
        Bv = hex_ops.walsh_forward_t(*[tuple(r) for r in ve])
        G = hex_ops.volume_derivatives_t(*Ax[1:7])
        L = np.array(hex_ops.velocity_gradient_t(*Bv[1:7], *G[:6], G[6]))
        assert rel(L, A) < 1e-12
    # Kernel: stress increment of zero initial stress is Hooke of sym(A) dt; hourglass power ~ 0
    f, s, out, _, _ = run(x_end, v, cells, np.zeros((cells.shape[0], 6)), dt, 0.1)
    assert out[6] == hex_fe.FAIL_NONE
    D = 0.5 * (A + A.T) * dt
    expect = LAM * np.trace(D) * np.eye(3) + 2 * MU * D
    for p in range(cells.shape[0]):
        assert rel(voigt(s[p]), expect) < 1e-10
    v_rand = rng.standard_normal(v.shape)
    _, _, out_rand, _, _ = run(x_end, v_rand, cells, np.zeros((cells.shape[0], 6)), dt, 0.1)
    assert out[1] <= 1e-20 * out_rand[1]


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_rigid_rotation_rotates_prestress():
    rng = np.random.default_rng(2)
    X, cells = box(2, 0.01)
    X = X + 0.001 * rng.uniform(-1, 1, X.shape)
    s0 = 1e6 * rng.standard_normal(6)
    stress = np.tile(s0, (cells.shape[0], 1))
    n_steps, dt = 40, 1e-4
    axis = rng.standard_normal(3)
    R = rotation(axis, 0.5 * np.pi / n_steps)
    x = X.copy()
    for step in range(n_steps):
        x_new = x @ R.T
        v = (x_new - x) / dt
        # strain increment of the step is zero: mid-step grad v is skew
        for p in range(cells.shape[0]):
            Ax = hex_ops.walsh_forward_t(*[tuple(r) for r in 0.5 * (x + x_new)[cells[p]]])
            Bv = hex_ops.walsh_forward_t(*[tuple(r) for r in v[cells[p]]])
            G = hex_ops.volume_derivatives_t(*Ax[1:7])
            L = np.array(hex_ops.velocity_gradient_t(*Bv[1:7], *G[:6], G[6]))
            assert np.max(np.abs(0.5 * (L + L.T))) * dt < 1e-13
        # tiny moduli: the stress only rotates (the material check needs a positive modulus)
        _, stress, out, _, _ = run(x_new, v, cells, stress, dt, 0.0, lam=0.0, mu=1e-3)
        assert out[6] == hex_fe.FAIL_NONE
        x = x_new
    Rt = rotation(axis, 0.5 * np.pi)
    expect = Rt @ voigt(s0) @ Rt.T
    for p in range(cells.shape[0]):
        sp = voigt(stress[p])
        assert rel(sp, expect) < 1e-10
        for inv in (np.trace, lambda m: np.trace(m @ m), np.linalg.det):
            assert abs(inv(sp) - inv(voigt(s0))) <= 1e-12 * abs(inv(voigt(s0))) + 1e-12 * np.linalg.norm(s0) ** (
                1 if inv is np.trace else 2 if inv is not np.linalg.det else 3)


def test_rotate_stress_matches_scalar():
    rng = np.random.default_rng(4)
    s = rng.standard_normal(6)
    w = rng.standard_normal(3) * 0.3
    a = s.copy()
    hex_fe.rotate_stress(a, *w)
    assert np.array_equal(a, np.array(hex_fe.rotate_stress_t(*s, *w)))


@pytest.mark.parametrize("mode", range(4))
def test_hourglass_mode_dissipates(mode):
    X, cells = box(1, 0.01)
    for i in range(3):
        v = np.zeros((8, 3))
        v[cells[0], i] = hex_ops.HOURGLASS_BASE[mode]  # FB local order -> global nodes
        f, _, out, _, _ = run(X, v, cells, np.zeros((1, 6)), 1e-7, 0.1)
        assert out[6] == hex_fe.FAIL_NONE
        assert out[1] > 0.0
        # the accounted dissipation is the trapezoidal work (f_old + f_new) / 2 . v dt; f_old = 0 here
        f_no, _, _, _, _ = run(X, v, cells, np.zeros((1, 6)), 1e-7, 0.0)
        assert 0.5 * np.sum((f - f_no) * v) * 1e-7 == pytest.approx(out[1], rel=1e-10)


def test_serial_parallel_agree():
    rng = np.random.default_rng(9)
    X, cells = box(5, 0.01)
    x = X + 0.0008 * rng.standard_normal(X.shape)
    v = rng.standard_normal(X.shape)
    s0 = 1e6 * rng.standard_normal((cells.shape[0], 6))
    for dt, hg in ((1e-7, 0.1), (1e-7, 0.0), (0.0, 0.1)):
        fs, ss, os_, ms, vs = run(x, v, cells, s0, dt, hg)
        fp, sp, op, mp, vp = run(x, v, cells, s0, dt, hg, parallel=True)
        assert rel(fp, fs) < 1e-13
        assert np.array_equal(ss, sp) and np.array_equal(vs, vp) and np.array_equal(ms, mp)
        assert op[3] == os_[3] and op[4] == os_[4] and op[5] == os_[5] == -1
        for a, b in zip(op[:3], os_[:3]):
            assert abs(a - b) <= 1e-13 * max(abs(b), 1e-300)


@pytest.mark.parametrize("n, bad_cell", [(3, 13), (5, 100)])
def test_failures_reported_in_point_order(n, bad_cell):
    """The first failing point in point order is reported, also in a later SIMD batch (125 cells: 15 x 8 + 5)."""
    X, cells = box(n, 0.01)
    x = X.copy()
    x[cells[bad_cell, 6]] = x[cells[bad_cell, 0]] - 0.002     # invert the cell (and neighbours through node 6)
    _, _, out, _, _ = run(x, np.zeros_like(x), cells, np.zeros((cells.shape[0], 6)), 1e-7, 0.1)
    assert out[6] in (hex_fe.FAIL_VOLUME, hex_fe.FAIL_CORNER)
    bad = [p for p in range(cells.shape[0]) if hex_ops.min_corner_jacobian(x[cells[p]]) <= 0]
    assert out[5] == bad[0]


def _walsh(xe):
    """A_k = sum_I Lambda_k(I) x_I of an (8, 3) cell (FB order)."""
    xi, eta, zeta = CORNERS.T
    lam = np.array([np.ones(8), xi, eta, zeta, eta * zeta, zeta * xi, xi * eta, xi * eta * zeta])
    return [tuple(a) for a in lam @ xe]


def _min_jacobian_sampled(xe, n=9):
    """Smallest det(dx/dxi) over an n^3 grid of the reference cube (corners included)."""
    xi, eta, zeta = CORNERS.T
    s = np.linspace(-1, 1, n)
    jmin = np.inf
    for a in s:
        for b in s:
            for c in s:
                dN = np.stack([xi * (1 + eta * b) * (1 + zeta * c), eta * (1 + xi * a) * (1 + zeta * c),
                               zeta * (1 + xi * a) * (1 + eta * b)]) / 8.0
                jmin = min(jmin, np.linalg.det(dN @ xe))
    return jmin


def test_jacobian_bound_never_certifies_an_inverted_cell():
    """The cheap Walsh-space test skips the corner loop only when it proves J > 0 in the whole cell."""
    rng = np.random.default_rng(7)
    certified = {}
    inverted = 0
    for distortion in (0.05, 0.2, 0.4, 0.6, 0.9):
        certified[distortion] = 0
        for _ in range(150):
            xe = random_cell(rng, distortion)
            if rng.uniform() < 0.3:
                xe = xe[[4, 5, 6, 7, 0, 1, 2, 3]]          # mirrored: a negative-volume cell
            surely = hex_ops.jacobian_surely_positive_t(*_walsh(xe)[1:])
            corner = hex_ops.min_corner_jacobian(xe)
            if surely:
                certified[distortion] += 1
                assert corner > 0.0 and _min_jacobian_sampled(xe, 5) > 0.0
            inverted += corner <= 0.0
    # sharp enough to take the fast path on every non-mirrored near-regular cell (corner noise up to
    # 20% of the cell size, stretched 4:1 and rotated), and the sample did contain inverted cells
    print("certified per distortion:", certified, "inverted:", inverted)
    assert certified[0.05] > 90 and certified[0.2] > 90 and inverted > 200


@pytest.mark.parametrize("taper", [0.0, 0.2, 0.4])
def test_jacobian_bound_certifies_regular_and_tapered_cells(taper):
    xe = 0.5 * CORNERS + 0.5
    xe[:, 0] *= 1.0 - taper * (xe[:, 1] > 0.5)     # top (y = 1) edge shorter by `taper`
    assert hex_ops.jacobian_surely_positive_t(*_walsh(xe)[1:])
    assert not hex_ops.jacobian_surely_positive_t(*_walsh(xe[[4, 5, 6, 7, 0, 1, 2, 3]])[1:])


def test_cube_root_within_three_ulp():
    """fecrk.elements.hex_ops.cbrt_s (the vectorisable cube root of the SIMD kernels) against numpy's cbrt.

    3 ulp, not 2: on an AVX2/FMA host about 0.1% of the arguments land at 3 ulp (0.1% of 200,000 in
    [0.5, 8]); numba compiles for the host, so the last bit depends on the processor."""
    rng = np.random.default_rng(11)
    x = np.concatenate([10.0 ** rng.uniform(-300, 300, 20000), 10.0 ** rng.uniform(-15, 0, 20000),
                        [1.0, 8.0, 27.0, 0.001, 1e-300, 1e300]])
    y = np.array([hex_ops.cbrt_s(v) for v in x])
    ref = np.cbrt(x)
    assert np.max(np.abs(y - ref) / np.spacing(ref)) <= 3.0
    assert hex_ops.cbrt_s(8.0) == 2.0 and hex_ops.cbrt_s(27.0) == 3.0


def test_elastic_fast_path_equals_material_dispatch():
    """An all-elastic SIMD batch takes the vectorised Hooke path; with one KCC point in the batch every
    point goes through the scalar material dispatch. The elastic points must not see the difference."""
    from fecrk.materials.kcc import KCCConcrete
    rng = np.random.default_rng(5)
    X, cells = box(5, 0.01)
    x = X + 0.0008 * rng.standard_normal(X.shape)
    v = rng.standard_normal(X.shape)
    nc = cells.shape[0]
    kcc = KCCConcrete.from_fc(40e6)
    hist0 = kcc.initial_history()
    params = np.zeros((2, max(2, kcc.params.size)))
    params[0, :2] = (LAM, MU)
    params[1, :kcc.params.size] = kcc.params
    results = []
    for part_of_10 in (0, 1):
        part = np.zeros(nc, dtype=np.int64)
        part[10] = part_of_10
        st = (1e5 * np.ones((nc, 6)), np.tile(hist0, (nc, 1)), np.full(nc, LAM + 2 * MU), np.zeros(nc),
              np.zeros(nc), np.zeros((nc, 13)))
        mats = (part, np.array([0, 1], dtype=np.int64), params, np.array([RHO, RHO]))
        f = np.zeros_like(x)
        out = hex_fe.fe_forces_serial(np.arange(nc, dtype=np.int64), (cells, x, v), st, mats,
                                      (1e-7, 0.1, 1.5, 0.06, True), f)
        assert out[6] == hex_fe.FAIL_NONE
        results.append(st)
    elastic = np.arange(nc) != 10
    assert np.array_equal(results[0][0][elastic], results[1][0][elastic])     # stress, bit for bit
    assert np.array_equal(results[0][2][elastic], results[1][2][elastic])     # wave modulus
    assert not np.array_equal(results[0][0][10], results[1][0][10])          # point 10 did change model


def test_walsh_inverse_is_the_transpose_of_the_forward_transform():
    """f . A(x) = (inverse F) . x for any nodal x and transform-space F: the force transform is exact."""
    rng = np.random.default_rng(2)
    x = rng.standard_normal(8)
    F = rng.standard_normal(8)
    A = np.array(hex_ops.walsh_forward_s(*x))
    f = np.array(hex_ops.walsh_inverse_s(*F))
    assert abs(F @ A - f @ x) < 1e-12 * np.abs(F).sum() * np.abs(x).sum()
    # and the inverse of the forward transform is 8 x identity (Lambda_k orthogonal with norm 8)
    assert np.allclose(np.array(hex_ops.walsh_inverse_s(*A)), 8.0 * x, rtol=0, atol=1e-12)
