"""Shared helpers of the hexahedron tests: meshes, plain numpy references, and the two-back-end fixture.

``fe_backend`` runs a test once over fecrk's SIMD kernel (:mod:`fecrk.elements.hex_fe`) and once over a
plain numpy reference of the same FE point step (FB B vectors from :func:`fecrk.elements.hex_ops.
volume_gradients`, Hughes-Winget rotation, Hooke, ``f = B^T sigma``), as dolfinx_mpc runs each test
over its two assembly back-ends: an expectation a test states must hold for both. A test module uses it
by importing it (``from kernel_reference import fe_backend  # noqa: F401``).
"""
import numpy as np
import pytest

from fecrk.elements import hex_fe
from fecrk.elements import hex_ops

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


def run(x, v, cells, stress, dt, hg, lam=LAM, mu=MU, check_corners=True, parallel=False, bulk_quadratic=1.5,
        bulk_linear=0.06):
    """One kernel call (all points elastic); returns (force, stress, out tuple, wave modulus, volume)."""
    n_pts = cells.shape[0]
    # volume0 = 0: reference density (the kernel's state before the first call); memory starts at 0
    st = (stress.copy(), np.zeros((n_pts, 1)), np.full(n_pts, lam + 2 * mu), np.zeros(n_pts), np.zeros(n_pts),
          np.zeros((n_pts, 13)))
    mats = (np.zeros(n_pts, dtype=np.int64), np.zeros(1, dtype=np.int64), np.array([[lam, mu]]), np.array([RHO]))
    ctrl = (dt, hg, bulk_quadratic, bulk_linear, check_corners)
    pts = np.arange(n_pts, dtype=np.int64)
    f = np.zeros_like(x)
    if parallel:
        off, ent = hex_fe.node_point_csr(cells, pts, x.shape[0])
        out = hex_fe.fe_forces_parallel(pts, (cells, x, v), st, mats, ctrl, f, np.zeros((n_pts, 8, 3)), off, ent, 3,
                                        np.empty((3, hex_fe.SCRATCH_SIZE)), np.empty((3, 7)))
    else:
        out = hex_fe.fe_forces(pts, (cells, x, v), st, mats, ctrl, f, np.empty(hex_fe.SCRATCH_SIZE))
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


# ---- Two back-ends of the elastic FE internal force ---------------------------------------------------
# Both take (x, v, cells, stress0, dt) of linear-elastic points (LAM, MU, RHO) and return the assembled
# nodal internal force (n, 3) and the new stress (n_cells, 6). Hourglass control and bulk viscosity are
# off, so f = sum over cells of B^T sigma at the end-of-step geometry.

def kernel_fe_forces(x, v, cells, stress0, dt):
    """fecrk's SIMD kernel (fe_forces, scattering)."""
    f, s, out, _, _ = run(x, v, cells, stress0, dt, 0.0, bulk_quadratic=0.0, bulk_linear=0.0)
    assert out[6] == hex_fe.FAIL_NONE
    return f, s


def numpy_fe_forces(x, v, cells, stress0, dt):
    """Cell by cell with :func:`reference_point` (B from hex_ops.volume_gradients, f = B^T sigma), np.add.at."""
    f = np.zeros_like(x)
    s = np.empty_like(stress0)
    for p in range(cells.shape[0]):
        fp, s[p], *_ = reference_point(x[cells[p]], v[cells[p]], stress0[p], dt, 0.0, bq=0.0, bl=0.0)
        np.add.at(f, cells[p], fp)
    return f, s


FE_BACKENDS = {"kernel": kernel_fe_forces, "numpy": numpy_fe_forces}


@pytest.fixture(params=sorted(FE_BACKENDS))
def fe_backend(request):
    """Each test that takes this fixture runs twice: over fecrk's kernel and over the numpy reference."""
    return FE_BACKENDS[request.param]
