"""The FE force kernel fecrk.elements.hex_fe: its SIMD batches against plain numpy references, the loop
variants (serial scatter, point blocks, threaded), failure codes.

Operators of fecrk.elements.hex_ops are tested in tests/test_hex_ops.py; the shared meshes and
references are in tests/kernel_reference.py.

Run: .venv/bin/python -m pytest -q tests/test_hex_fe.py
"""
import numpy as np
import pytest

from fecrk.elements import hex_fe
from fecrk.elements import hex_ops
from kernel_reference import LAM, MU, RHO, box, random_cell, reference_point, rel, run, voigt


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


def test_patch_linear_velocity():
    """v = A x + c (linear in the mid-step geometry): the kernel's stress increment of zero initial stress is
    Hooke of sym(A) dt, no hourglass power. (That the FB velocity gradient is A is tested with the operators:
    test_hex_ops.test_velocity_gradient_of_linear_velocity_is_exact.)"""
    rng = np.random.default_rng(5)
    X, cells = box(4, 0.01)
    x_mid = X + 0.001 * rng.uniform(-1, 1, X.shape)
    A = rng.standard_normal((3, 3))
    c = rng.standard_normal(3)
    v = x_mid @ A.T + c
    dt = 1e-6
    x_end = x_mid + 0.5 * dt * v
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
