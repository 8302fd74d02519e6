"""Geometry kernels of the 1-point (uniform-gradient) trilinear hexahedron.

Node order inside a cell is the Flanagan-Belytschko / LS-DYNA order (bottom face 1-2-3-4
counter-clockwise seen from +z, then the top face 5-8 above it), zero-based here:
``(-,-,-) (+,-,-) (+,+,-) (-,+,-) (-,-,+) (+,-,+) (+,+,+) (-,+,+)``.
:mod:`fecrk.mesh` converts DOLFINx's tensor-product order to this one.

Reference: D. P. Flanagan and T. Belytschko, "A uniform strain hexahedron and quadrilateral with
orthogonal hourglass control", IJNME 17 (1981) 679-706, eqs. (16), (79) and (35)-(37).
"""
from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir as llvm_ir
from numba import types
from numba.extending import intrinsic

#: Node permutations of FB (1981) Table I: row I lists the nodes that play the roles of 1..8 for node I
FB_PERM = np.array([
    [0, 1, 2, 3, 4, 5, 6, 7],
    [1, 2, 3, 0, 5, 6, 7, 4],
    [2, 3, 0, 1, 6, 7, 4, 5],
    [3, 0, 1, 2, 7, 4, 5, 6],
    [4, 7, 6, 5, 0, 3, 2, 1],
    [5, 4, 7, 6, 1, 0, 3, 2],
    [6, 5, 4, 7, 2, 1, 0, 3],
    [7, 6, 5, 4, 3, 2, 1, 0]], dtype=np.int64)

#: Hourglass base vectors (eta*zeta, zeta*xi, xi*eta, xi*eta*zeta at the nodes), FB (1981) eq. (35)
HOURGLASS_BASE = np.array([
    [1.0, 1.0, -1.0, -1.0, -1.0, -1.0, 1.0, 1.0],
    [1.0, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0],
    [1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0],
    [-1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0]])

#: The six faces as node quadruples (outward normal by the right-hand rule)
HEX_FACES = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]],
                     dtype=np.int64)


@numba.njit(cache=True)
def _fb_term(a, b, p):
    """FB eq. (79) for one node: the bracket with coordinate arrays a (as y) and b (as z)."""
    a2, a3, a4, a5, a6, a8 = a[p[1]], a[p[2]], a[p[3]], a[p[4]], a[p[5]], a[p[7]]
    b2, b3, b4, b5, b6, b8 = b[p[1]], b[p[2]], b[p[3]], b[p[4]], b[p[5]], b[p[7]]
    return (a2 * ((b6 - b3) - (b4 - b5)) + a3 * (b2 - b4) + a4 * ((b3 - b8) - (b5 - b2))
            + a5 * ((b8 - b6) - (b2 - b4)) + a6 * (b5 - b2) + a8 * (b4 - b5)) / 12.0


@numba.njit(cache=True)
def volume_gradients(xe, b):
    """Uniform-gradient vectors ``b[I, i] = dV/dx_iI`` of a hexahedron and its exact volume.

    Args:
        xe: (8, 3) node coordinates (m), FB node order.
        b: (8, 3) output, dV/dx (m^2). The strain-rate operator is ``b / V``.

    Returns:
        The exact volume of the trilinear hexahedron (m^3), ``sum_I x_I b_Ix``.
    """
    xs = xe[:, 0]
    ys = xe[:, 1]
    zs = xe[:, 2]
    for node in range(8):
        p = FB_PERM[node]
        b[node, 0] = _fb_term(ys, zs, p)
        b[node, 1] = _fb_term(zs, xs, p)
        b[node, 2] = _fb_term(xs, ys, p)
    vol = 0.0
    for node in range(8):
        vol += xe[node, 0] * b[node, 0]
    return vol


@numba.njit(cache=True)
def max_face_area(xe):
    """Largest face area (m^2), half the norm of the cross product of the face diagonals."""
    amax = 0.0
    for f in range(6):
        n0, n1, n2, n3 = HEX_FACES[f, 0], HEX_FACES[f, 1], HEX_FACES[f, 2], HEX_FACES[f, 3]
        d1x = xe[n2, 0] - xe[n0, 0]
        d1y = xe[n2, 1] - xe[n0, 1]
        d1z = xe[n2, 2] - xe[n0, 2]
        d2x = xe[n3, 0] - xe[n1, 0]
        d2y = xe[n3, 1] - xe[n1, 1]
        d2z = xe[n3, 2] - xe[n1, 2]
        cx = d1y * d2z - d1z * d2y
        cy = d1z * d2x - d1x * d2z
        cz = d1x * d2y - d1y * d2x
        a = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
        if a > amax:
            amax = a
    return amax


@numba.njit(cache=True)
def min_corner_jacobian(xe):
    """Smallest corner Jacobian determinant (m^3, up to a factor 1/8): negative means an inverted cell.

    At corner I the three edges to its neighbours span a tetrahedron; its triple product is the
    trilinear map's Jacobian there. The 1-point volume can stay positive while a corner inverts.
    """
    jmin = np.inf
    for node in range(8):
        # Neighbours along +xi, +eta, +zeta in the right-handed sense for this corner
        if node < 4:
            a, c, e = (node + 1) % 4, (node + 3) % 4, node + 4
        else:
            a, c, e = 4 + (node - 4 + 3) % 4, 4 + (node - 4 + 1) % 4, node - 4
        ux, uy, uz = xe[a, 0] - xe[node, 0], xe[a, 1] - xe[node, 1], xe[a, 2] - xe[node, 2]
        vx, vy, vz = xe[c, 0] - xe[node, 0], xe[c, 1] - xe[node, 1], xe[c, 2] - xe[node, 2]
        wx, wy, wz = xe[e, 0] - xe[node, 0], xe[e, 1] - xe[node, 1], xe[e, 2] - xe[node, 2]
        det = ux * (vy * wz - vz * wy) - uy * (vx * wz - vz * wx) + uz * (vx * wy - vy * wx)
        if det < jmin:
            jmin = det
    return jmin


@numba.njit(cache=True)
def hourglass_shape_vectors(xe, b, vol, gamma):
    """FB orthogonal hourglass vectors ``gamma_a = Gamma_a - (Gamma_a . x_i) b_i / V`` (eq. 37).

    They are orthogonal to every linear velocity field on the current cell, so they see only the
    hourglass modes. ``gamma`` is a (4, 8) output.
    """
    inv_vol = 1.0 / vol
    for a in range(4):
        gx = 0.0
        gy = 0.0
        gz = 0.0
        for node in range(8):
            g = HOURGLASS_BASE[a, node]
            gx += g * xe[node, 0]
            gy += g * xe[node, 1]
            gz += g * xe[node, 2]
        for node in range(8):
            gamma[a, node] = HOURGLASS_BASE[a, node] - inv_vol * (
                gx * b[node, 0] + gy * b[node, 1] + gz * b[node, 2])


# ---- Fast path: the same operators through the Walsh (Hadamard) transform of the node values ----------
#
# With the FB node signs (xi_I, eta_I, zeta_I), the trilinear map is x = sum_k A_k Lambda_k / 8 with
# Lambda = (1, xi, eta, zeta, eta zeta, zeta xi, xi eta, xi eta zeta) and A_k = sum_I Lambda_k(I) x_I.
# The exact volume is (checked symbolically)
#   V = [A1, A2, A3] / 64 + (-[A1, A5, A6] + [A2, A4, A6] - [A3, A4, A5]) / 192,
# so b_I = dV/dx_I = sum_k Lambda_k(I) G_k with G_k = dV/dA_k, and every nodal sum becomes a sum over
# k: grad v = sum_k Bv_k (x) G_k / V, hourglass velocities q_a = Bv_{a+3} - (grad v) A_{a+3}, and nodal
# forces are the inverse transform of F_k. Two butterflies replace the FB permutation tables.


@numba.njit(cache=True)
def walsh_forward_s(a0, a1, a2, a3, a4, a5, a6, a7):
    """A_k = sum_I Lambda_k(I) x_I for one component (three butterfly stages): returns (A0, ..., A7)."""
    d0 = a1 - a0
    s0 = a1 + a0
    d1 = a2 - a3
    s1 = a2 + a3
    d2 = a5 - a4
    s2 = a5 + a4
    d3 = a6 - a7
    s3 = a6 + a7
    ss0 = s0 + s1
    sd0 = s1 - s0
    ss1 = s2 + s3
    sd1 = s3 - s2
    ds0 = d0 + d1
    dd0 = d1 - d0
    ds1 = d2 + d3
    dd1 = d3 - d2
    return (ss0 + ss1, ds0 + ds1, sd0 + sd1, ss1 - ss0, sd1 - sd0, ds1 - ds0, dd0 + dd1, dd1 - dd0)


@numba.njit(cache=True)
def walsh_forward_t(x0, x1, x2, x3, x4, x5, x6, x7):
    """The Walsh transform of eight 3-tuples (node values): returns the eight A_k as 3-tuples."""
    a = walsh_forward_s(x0[0], x1[0], x2[0], x3[0], x4[0], x5[0], x6[0], x7[0])
    b = walsh_forward_s(x0[1], x1[1], x2[1], x3[1], x4[1], x5[1], x6[1], x7[1])
    c = walsh_forward_s(x0[2], x1[2], x2[2], x3[2], x4[2], x5[2], x6[2], x7[2])
    return ((a[0], b[0], c[0]), (a[1], b[1], c[1]), (a[2], b[2], c[2]), (a[3], b[3], c[3]),
            (a[4], b[4], c[4]), (a[5], b[5], c[5]), (a[6], b[6], c[6]), (a[7], b[7], c[7]))


@numba.njit(cache=True)
def inverse_butterfly_t(c0, ce, cx, cxe):
    """Last two stages of the inverse transform: four nodal values from four partial sums."""
    return ((c0 - ce) - (cx - cxe), (c0 - ce) + (cx - cxe), (c0 + ce) + (cx + cxe), (c0 + ce) - (cx + cxe))


@numba.njit(cache=True)
def walsh_inverse_s(f0, f1, f2, f3, f4, f5, f6, f7):
    """f_I = sum_k Lambda_k(I) F_k for one component (the transpose butterfly): the eight nodal values."""
    b0, b1, b2, b3 = inverse_butterfly_t(f0 - f3, f2 - f4, f1 - f5, f6 - f7)
    t4, t5, t6, t7 = inverse_butterfly_t(f0 + f3, f2 + f4, f1 + f5, f6 + f7)
    return (b0, b1, b2, b3, t4, t5, t6, t7)


@numba.njit(cache=True)
def cross_t(u, v):
    """u x v of 3-tuples."""
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


@numba.njit(cache=True)
def _comb_t(a, u, b, v):
    """a u + b v of 3-tuples (as G accumulates in :func:`volume_derivatives_t`)."""
    return (a * u[0] + b * v[0], a * u[1] + b * v[1], a * u[2] + b * v[2])


@numba.njit(cache=True)
def _dot_t(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@numba.njit(cache=True, error_model="numpy")
def volume_derivatives_t(A1, A2, A3, A4, A5, A6):
    """G_k = dV/dA_k and the exact volume from transforms A1..A6: returns (G1, ..., G6, V) (G0 = G7 = 0)."""
    c1 = 1.0 / 64.0
    c2 = 1.0 / 192.0
    G1 = _comb_t(c1, cross_t(A2, A3), -c2, cross_t(A5, A6))
    G2 = _comb_t(c1, cross_t(A3, A1), c2, cross_t(A4, A6))
    G3 = _comb_t(c1, cross_t(A1, A2), -c2, cross_t(A4, A5))
    G4 = _comb_t(c2, cross_t(A6, A2), -c2, cross_t(A5, A3))
    G5 = _comb_t(c2, cross_t(A1, A6), c2, cross_t(A4, A3))
    G6 = _comb_t(c2, cross_t(A5, A1), c2, cross_t(A2, A4))
    vol = (((((A1[0] * G1[0] + A1[1] * G1[1] + A1[2] * G1[2]) + (A2[0] * G2[0] + A2[1] * G2[1] + A2[2] * G2[2]))
            + (A3[0] * G3[0] + A3[1] * G3[1] + A3[2] * G3[2])) + (A4[0] * G4[0] + A4[1] * G4[1] + A4[2] * G4[2]))
           + (A5[0] * G5[0] + A5[1] * G5[1] + A5[2] * G5[2])) + (A6[0] * G6[0] + A6[1] * G6[1] + A6[2] * G6[2])
    return G1, G2, G3, G4, G5, G6, vol / 3.0


@numba.njit(cache=True, error_model="numpy")
def _grad_row(b1, b2, b3, b4, b5, b6, G1, G2, G3, G4, G5, G6, j, inv):
    return ((((((b1 * G1[j] + b2 * G2[j]) + b3 * G3[j]) + b4 * G4[j]) + b5 * G5[j]) + b6 * G6[j])) * inv


@numba.njit(cache=True, error_model="numpy")
def velocity_gradient_t(B1, B2, B3, B4, B5, B6, G1, G2, G3, G4, G5, G6, vol):
    """Scalar velocity gradient: ((L00, L01, L02), (L10, ...), (L20, ...)), L_ij = sum_k B_ki G_kj / V."""
    inv = 1.0 / vol
    r0 = (_grad_row(B1[0], B2[0], B3[0], B4[0], B5[0], B6[0], G1, G2, G3, G4, G5, G6, 0, inv),
          _grad_row(B1[0], B2[0], B3[0], B4[0], B5[0], B6[0], G1, G2, G3, G4, G5, G6, 1, inv),
          _grad_row(B1[0], B2[0], B3[0], B4[0], B5[0], B6[0], G1, G2, G3, G4, G5, G6, 2, inv))
    r1 = (_grad_row(B1[1], B2[1], B3[1], B4[1], B5[1], B6[1], G1, G2, G3, G4, G5, G6, 0, inv),
          _grad_row(B1[1], B2[1], B3[1], B4[1], B5[1], B6[1], G1, G2, G3, G4, G5, G6, 1, inv),
          _grad_row(B1[1], B2[1], B3[1], B4[1], B5[1], B6[1], G1, G2, G3, G4, G5, G6, 2, inv))
    r2 = (_grad_row(B1[2], B2[2], B3[2], B4[2], B5[2], B6[2], G1, G2, G3, G4, G5, G6, 0, inv),
          _grad_row(B1[2], B2[2], B3[2], B4[2], B5[2], B6[2], G1, G2, G3, G4, G5, G6, 1, inv),
          _grad_row(B1[2], B2[2], B3[2], B4[2], B5[2], B6[2], G1, G2, G3, G4, G5, G6, 2, inv))
    return r0, r1, r2


# The same two operators inlined by numba at every call site, for the SIMD batch loops of fecrk.elements.hex_fe:
# LLVM does not inline the plain versions there, and a call that returns a tuple stops its vectoriser
volume_derivatives_i = numba.njit(cache=True, error_model="numpy", inline="always")(volume_derivatives_t.py_func)
velocity_gradient_i = numba.njit(cache=True, error_model="numpy", inline="always")(velocity_gradient_t.py_func)


@numba.njit(cache=True)
def _face_area2(p, q, r, s, sign):
    u = (p[0] + sign * q[0], p[1] + sign * q[1], p[2] + sign * q[2])
    w = (r[0] + sign * s[0], r[1] + sign * s[1], r[2] + sign * s[2])
    c = cross_t(u, w)
    return c[0] * c[0] + c[1] * c[1] + c[2] * c[2]


@numba.njit(cache=True)
def fmax_s(a, b):
    """max(a, b) as a select (vectorises; the larger of two non-NaN numbers, as max)."""
    return a if a > b else b


@numba.njit(cache=True, error_model="numpy")
def max_face_area_t(A1, A2, A3, A4, A5, A6):
    """Largest face area (m^2) from the transforms: face xi = +-1 has area vector
    (A2 +- A6) x (A3 +- A5) / 16, and cyclically (exact projected area of the bilinear face)."""
    a = fmax_s(_face_area2(A2, A6, A3, A5, -1.0), _face_area2(A2, A6, A3, A5, 1.0))
    a = fmax_s(a, fmax_s(_face_area2(A3, A4, A1, A6, -1.0), _face_area2(A3, A4, A1, A6, 1.0)))
    a = fmax_s(a, fmax_s(_face_area2(A1, A5, A2, A4, -1.0), _face_area2(A1, A5, A2, A4, 1.0)))
    return np.sqrt(a) / 16.0


@numba.njit(cache=True)
def _corner_det(o, a, c, e):
    u = (a[0] - o[0], a[1] - o[1], a[2] - o[2])
    v = (c[0] - o[0], c[1] - o[1], c[2] - o[2])
    w = (e[0] - o[0], e[1] - o[1], e[2] - o[2])
    return u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0]) + u[2] * (v[0] * w[1] - v[1] * w[0])


@numba.njit(cache=True, error_model="numpy")
def jacobian_surely_positive_t(A1, A2, A3, A4, A5, A6, A7):
    """Cheap sufficient test that the trilinear Jacobian is positive everywhere in the cell.

    With the transforms A_k, dx/dxi = (A1 + zeta A5 + eta A6 + eta zeta A7) / 8, dx/deta =
    (A2 + zeta A4 + xi A6 + xi zeta A7) / 8, dx/dzeta = (A3 + eta A4 + xi A5 + xi eta A7) / 8, so
    J = J0 + E with J0 = [A1 A2 A3] / 8. det J keeps the sign of det J0 > 0 while ||J0^-1 E||_F < 1.
    J0^-1 E has entries r_i . e_j / T (r_i the rows A2 x A3, A3 x A1, A1 x A2 of adj, T = [A1, A2, A3],
    e_j the distortion columns), bounded over the cell by sums of |r_i . A_k|: an affine-invariant
    test (elongated or sheared cells pass as easily as cubes). True proves every corner Jacobian
    positive (about 120 flops against 200 for the eight corners); False proves nothing, and the
    caller runs :func:`min_corner_jacobian_t`.
    """
    r1 = cross_t(A2, A3)
    bound = (distortion_row_t(r1, A4, A5, A6, A7) + distortion_row_t(cross_t(A3, A1), A4, A5, A6, A7)
             + distortion_row_t(cross_t(A1, A2), A4, A5, A6, A7))
    triple = _dot_t(A1, r1)
    return triple > 0.0 and bound < triple * triple


@numba.njit(cache=True)
def distortion_row_t(r, A4, A5, A6, A7):
    """Squared bounds of one row r . e_j of (T J0^-1 E) over the cell (see :func:`jacobian_surely_positive_t`)."""
    b4 = abs(_dot_t(r, A4))
    b5 = abs(_dot_t(r, A5))
    b6 = abs(_dot_t(r, A6))
    b7 = abs(_dot_t(r, A7))
    m1 = b5 + b6 + b7
    m2 = b4 + b6 + b7
    m3 = b4 + b5 + b7
    return m1 * m1 + m2 * m2 + m3 * m3


# The variants the SIMD batch loops call (numba-inlined, see volume_derivatives_i)
max_face_area_i = numba.njit(cache=True, error_model="numpy", inline="always")(max_face_area_t.py_func)
jacobian_surely_positive_i = numba.njit(cache=True, error_model="numpy", inline="always")(
    jacobian_surely_positive_t.py_func)


@numba.njit(cache=True, inline="always", error_model="numpy")
def det_inv_t(f00, f01, f02, f10, f11, f12, f20, f21, f22):
    """det F and the adjugate inverse F^-1 (row-major 9-tuple; zeros when det F <= 0, which callers
    flag). Branch free, so that it vectorises in the SIMD batches; numba-inlined everywhere."""
    c00 = f11 * f22 - f12 * f21
    c01 = f12 * f20 - f10 * f22
    c02 = f10 * f21 - f11 * f20
    det = f00 * c00 + f01 * c01 + f02 * c02
    r = 1.0 / det if det > 0.0 else 0.0
    return (det, (c00 * r, (f02 * f21 - f01 * f22) * r, (f01 * f12 - f02 * f11) * r,
                  c01 * r, (f00 * f22 - f02 * f20) * r, (f02 * f10 - f00 * f12) * r,
                  c02 * r, (f01 * f20 - f00 * f21) * r, (f00 * f11 - f01 * f10) * r))


@numba.njit(cache=True, inline="always")
def mat_mul_t(s, a):
    """S A of two row-major 3x3 9-tuples (the velocity gradient L = S F_mid^-1 of an RK point)."""
    s00, s01, s02, s10, s11, s12, s20, s21, s22 = s
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    return (s00 * a00 + s01 * a10 + s02 * a20, s00 * a01 + s01 * a11 + s02 * a21, s00 * a02 + s01 * a12 + s02 * a22,
            s10 * a00 + s11 * a10 + s12 * a20, s10 * a01 + s11 * a11 + s12 * a21, s10 * a02 + s11 * a12 + s12 * a22,
            s20 * a00 + s21 * a10 + s22 * a20, s20 * a01 + s21 * a11 + s22 * a21, s20 * a02 + s21 * a12 + s22 * a22)


@numba.njit(cache=True, inline="always")
def piola_t(sxx, syy, szz, sxy, syz, szx, a):
    """``P = T F^-T`` (row-major 9-tuple) of a symmetric T (Voigt, already times J V0) and F^-1 = ``a``:
    the first Piola-Kirchhoff stress times the reference volume, so that ``f_I = P dPsi_I/dX``."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    return (sxx * a00 + sxy * a01 + szx * a02, sxx * a10 + sxy * a11 + szx * a12, sxx * a20 + sxy * a21 + szx * a22,
            sxy * a00 + syy * a01 + syz * a02, sxy * a10 + syy * a11 + syz * a12, sxy * a20 + syy * a21 + syz * a22,
            szx * a00 + syz * a01 + szz * a02, szx * a10 + syz * a11 + szz * a12, szx * a20 + syz * a21 + szz * a22)


@numba.njit(cache=True)
def min_corner_jacobian_t(x0, x1, x2, x3, x4, x5, x6, x7):
    """Scalar :func:`min_corner_jacobian` of eight 3-tuples."""
    j = min(_corner_det(x0, x1, x3, x4), _corner_det(x1, x2, x0, x5))
    j = min(j, min(_corner_det(x2, x3, x1, x6), _corner_det(x3, x0, x2, x7)))
    j = min(j, min(_corner_det(x4, x7, x5, x0), _corner_det(x5, x4, x6, x1)))
    j = min(j, min(_corner_det(x6, x5, x7, x2), _corner_det(x7, x6, x4, x3)))
    return j


# ---- Cube root for SIMD loops ------------------------------------------------------------------------


@intrinsic
def _float_bits(typingctx, x):
    """The IEEE-754 bits of a float64 as an int64 (an LLVM bitcast, no conversion)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, i):
    """The float64 whose IEEE-754 bits are the int64 ``i``."""
    if i != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.DoubleType())
    return types.float64(types.int64), codegen


#: bias - bits(x) / 3 is within 3.5% of bits(x^(-1/3)) (exponent / -3, tuned for the mantissa)
_RCBRT_BIAS = float(0x553EF0FF289DD796)
_THIRD = 1.0 / 3.0


@numba.njit(cache=True, error_model="numpy")
def cbrt_s(x):
    """Cube root of ``x`` in (1e-300, 1e300), within 3 ulp, in branch-free arithmetic LLVM vectorises.

    Inside a SIMD loop ``x ** (1/3)`` is four scalar libm calls (about 10 ns per point). Here: a guess
    of x^(-1/3) from the float's bits, three division-free Newton steps r += r (1 - x r^3) / 3, then
    y = x r^2 and one Halley step y -= y (y^3 - x) / (2 y^3 + x) to round it (one division in all).
    ``pow(x, 1/3)`` itself is within 2 ulp of the cube root for cell volumes and 100 ulp at the
    extremes, as 1/3 is rounded. Non-positive ``x`` gives a meaningless value, not an exception:
    callers flag those cells.
    """
    r = _bits_float(numba.int64(_RCBRT_BIAS - numba.float64(_float_bits(x)) * _THIRD))
    r = r + r * ((1.0 - x * (r * r * r)) * _THIRD)
    r = r + r * ((1.0 - x * (r * r * r)) * _THIRD)
    r = r + r * ((1.0 - x * (r * r * r)) * _THIRD)
    y = x * r * r
    y3 = y * y * y
    return y - y * ((y3 - x) / (2.0 * y3 + x))
