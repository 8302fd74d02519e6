"""Operators of fecrk.elements.hex_ops (FB B vectors, Walsh transforms, velocity gradient, Jacobian bound,
cube root) against plain numpy. The FE force kernel built on them is tested in tests/test_hex_fe.py.

Run: .venv/bin/python -m pytest -q tests/test_hex_ops.py
"""
import numpy as np
import pytest

from fecrk.elements import hex_ops
from kernel_reference import CORNERS, box, random_cell, rel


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


def test_velocity_gradient_of_linear_velocity_is_exact():
    """v = A x + c (linear in the mid-step geometry): the FB velocity gradient is A in every cell.

    The kernel half of this patch test (stress and hourglass power) is test_hex_fe.test_patch_linear_velocity."""
    rng = np.random.default_rng(5)
    X, cells = box(4, 0.01)
    x_mid = X + 0.001 * rng.uniform(-1, 1, X.shape)
    A = rng.standard_normal((3, 3))
    c = rng.standard_normal(3)
    v = x_mid @ A.T + c
    for p in range(cells.shape[0]):
        xe, ve = x_mid[cells[p]], v[cells[p]]
        Ax = hex_ops.walsh_forward_t(*[tuple(r) for r in xe])
        Bv = hex_ops.walsh_forward_t(*[tuple(r) for r in ve])
        G = hex_ops.volume_derivatives_t(*Ax[1:7])
        L = np.array(hex_ops.velocity_gradient_t(*Bv[1:7], *G[:6], G[6]))
        assert rel(L, A) < 1e-12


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


def test_det_inv_mat_mul_and_piola_match_numpy():
    """The 3x3 operators of the RK kernels (hex_ops.det_inv_t, mat_mul_t, piola_t) against numpy."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        F = np.eye(3) + 0.4 * rng.standard_normal((3, 3))
        F *= np.sign(np.linalg.det(F))
        det, Finv = hex_ops.det_inv_t(*F.ravel())
        assert det == pytest.approx(np.linalg.det(F), rel=1e-13)
        inv = np.linalg.inv(F)
        np.testing.assert_allclose(np.reshape(Finv, (3, 3)), inv, rtol=0, atol=1e-13 * np.abs(inv).max())
        S = rng.standard_normal((3, 3))
        np.testing.assert_allclose(np.reshape(hex_ops.mat_mul_t(tuple(S.ravel()), Finv), (3, 3)), S @ inv,
                                   rtol=0, atol=1e-13 * np.abs(S @ inv).max())
        T = rng.standard_normal((3, 3))
        T = T + T.T
        P = hex_ops.piola_t(T[0, 0], T[1, 1], T[2, 2], T[0, 1], T[1, 2], T[2, 0], Finv)
        np.testing.assert_allclose(np.reshape(P, (3, 3)), T @ inv.T, rtol=0, atol=1e-13 * np.abs(T @ inv.T).max())
    det, Finv = hex_ops.det_inv_t(*(-np.eye(3)).ravel())
    assert det == -1.0 and all(a == 0.0 for a in Finv)      # inverted: zeros, the caller flags the point
