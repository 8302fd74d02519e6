"""Internal-force kernel of RK and coupled FE/RK Gauss points (paper Sections 2.3 and 2.5).

A point ``p`` is a cell; its single Gauss point is the cell centroid in the reference configuration
and its weight the exact reference volume of the cell, ``V0``. Its shape functions are one row of a
CSR table ``tables = (offsets, nodes, psi, dpsi_dX, volume0)`` built once in the reference
configuration (:func:`build_point_tables`): pure RK rows (R = 1, Eq. 13/18), pure FE rows (R = 0,
:func:`fe_row`) or blended rows ``Psi = (1 - R) N + R Psi^RK`` (Eqs. 1, 17; :func:`blend_rows`).
``volume0`` is indexed by row.

Per point and step (:func:`rk_point`; the textbook forms, computed as in "The point kernel" below):

1. mid-step kinematics: ``x_mid = x - dt/2 v``, ``F_mid = sum_I x_mid_I (x) dPsi_I/dX`` (Eq. 19),
   ``dPsi_I/dx = dPsi_I/dX . F_mid^-1`` (closed-form 3x3 inverse), ``L = sum_I v_I (x) dPsi_I/dx``;
   then the FE points' objective (Hughes-Winget) update, material call and bulk viscosity
   (:func:`fecrk.elements.hex_fe.strain_and_rotation`, :func:`fecrk.elements.hex_fe.work_and_bulk_viscosity`)
   with ``grad_v = L`` and ``vol_mid = J_mid V0``;
2. end-of-step ``F``, ``J``, ``dPsi/dx``; ``f_I = (sigma - q I) . dPsi_I/dx  J V0`` (Eq. 22 by one-point
   Gauss quadrature of the reference cell, ``dOmega = J dOmega_0``), scattered into ``force``;
3. Flanagan-Belytschko viscous hourglass forces on the cell's 8 vertices with the cell's *exact*
   current volume (Section 2.5, "viscous type with exact volume"), as for FE cells;
4. the point's stable time step (see "Time step" below; the loop takes the exact
   eigenvalue only at points that a cheap bound cannot rule out of setting the minimum);
5. failure codes: ``J_mid <= 0`` or ``J <= 0`` -> :data:`FAIL_RK_JACOBIAN`, non-finite material
   response -> ``FAIL_MATERIAL``.

Why linear fields are exact: with ``sum_I dPsi_I/dX = 0`` and ``sum_I X_I (x) dPsi_I/dX = I`` (linear
reproduction, true of FE, RK and any blend with one R per point), a velocity ``v = A x_mid + c`` gives
``L = A F_mid F_mid^-1 = A`` for *any* current configuration, and a constant stress gives nodal
forces with ``sum_I f_I = 0`` and ``sum_I f_I (x) x_I = sigma J V0``.

Equivalence with FE: on a regular grid at ``s <= 1.5`` a centroid's row is the trilinear one
(``Psi = 1/8``, ``dPsi/dX = b/V``), and under any affine motion of the cell ``F`` is exact, so
``J V0`` is the exact volume and ``dPsi/dx = b(x)/V(x)``: forces, strain increments, stresses and
energies equal :func:`fecrk.elements.hex_fe.fe_point`'s to round-off, and so does the time step while the cell
is a box (a sheared parallelepiped gets a 3% shorter RK step in the tests, see the time-step note).
For non-affine motion they differ by design: the
RK point uses the centroid gradient of the reference map pushed forward by ``F``, the FE point the
cell-averaged (Flanagan-Belytschko) gradient of the current cell.

Choices the paper leaves open (the "why"s):

* **Time step.** The point's length is ``L_p = 2 / sqrt(n_eff lambda_max(G))``,
  from its current derivatives ``g_I = dPsi_I/dx`` at the end of the step: ``G = sum_I g_I g_I^T``
  and the participation number ``n_eff = (sum_I |g_I|)^2 / sum_I |g_I|^2`` (how many nodes share
  the gradient). ``n_eff lambda_max(G)`` estimates ``max_n (sum_I |g_I . n|)^2``, the squared
  l1-norm that bounds the highest mode by Gershgorin's theorem; in 1D on a uniform grid it equals
  it. For the 8-node trilinear row of a box cell all ``|g_I|`` are equal, ``n_eff = 8`` and
  ``G = diag(1/(2 h_j^2))``, so ``L_p = min_j h_j = V / A_max``: FE's length, and the RK point at
  s = 1.01 on a regular grid gets FE's step. The estimate is rotation invariant, shortens for
  badly conditioned rows (large gradients) and under compression (through ``F``), and ignores the
  shape of the integration cell, which an RK point is meant to outlive. Measured against the
  largest eigenvalue of the assembled 3D system (FE lumped mass, as the solver uses; regular,
  anisotropic and distorted grids, s = 1.01 ... 3.0; ``tests/test_hex_rk.py`` keeps a small
  version), the true stable step is 0.98-1.39 times ``min_p L_p / c_p`` (FE's ``V/A_max`` gives
  0.97-0.99 on the same regular grids). Simpler rules fail: ``sqrt(1/2 / lambda_max(G))`` (n_eff
  fixed at 8) over-predicts by up to 30% at s = 2.5-3; FE's ``V/A_max / s`` is 1.6-4x too small,
  since wider supports *soften* the highest mode (a 1D bar's stable step grows to 1.05, 1.37 h/c at
  s = 1.6, 2.0), they do not stiffen it.
* **Hourglass control on an inverted cell.** An RK point survives its integration cell's
  inversion (that is the point of converting), but FB's hourglass vectors need a positive cell
  volume. When the exact cell volume is not positive the point gets no hourglass force for that
  step (and no failure); ``check_corners`` is not applied to RK/coupled points for the same reason.
* **No allocation per point, no per-row storage.** Two passes over the row with scalar
  accumulators; the scratch tuple (:func:`make_rk_scratch`) only returns the last point's
  ``grad_v`` and ``deps`` to single-point callers.

Kernels take the tuples of :mod:`fecrk.elements.hex_fe`: ``geometry = (cells, x, v)``,
``state = (stress, history, wave_modulus, volume, volume0, memory)`` (see :mod:`fecrk.elements.hex_fe`),
``materials = (point_part, kinds, params, density)``,
``controls = (dt, hourglass_coefficient, bulk_quadratic, bulk_linear, check_corners)``.
"""
from __future__ import annotations

import types

import numba
import numpy as np

from fecrk.elements.hex_ops import cbrt_s, det_inv_t, mat_mul_t, piola_t, volume_gradients
from fecrk.elements.hex_fe import FAIL_CORNER, FAIL_MATERIAL, FAIL_MESSAGES, FAIL_NONE, FAIL_VOLUME  # noqa: F401
from fecrk.elements.hex_fe import (BATCH, ROW_DBV, ROW_DINT, ROW_E, ROW_F, ROW_KFAIL, ROW_LAM, ROW_MEM, ROW_MOD,
                                   ROW_MU, ROW_RHO, ROW_S, ROW_V, ROW_VOL, ROW_VOL0, ROW_X, SCRATCH_SIZE)
from fecrk.elements.hex_fe import (bulk_pressure, elastic_batch, hourglass_batch, hourglass_cell_volume,
                                   hourglass_forces_batch, hourglass_scatter, lane_get, lane_load3, lane_set,
                                   lane_store3, materials_batch, point_time_step, rotate_stress_t,
                                   strain_and_rotation, stress_work_density, unstrained_rows,
                                   work_and_bulk_viscosity)
from fecrk.exact_sum import deposit
from fecrk.jit import simd_batch
from fecrk.materials.base import KIND_ELASTIC
from fecrk.materials.elastic import P_LAMBDA, P_MU
from fecrk.materials.dispatch import material_update

# Rows of the RK work array past the FE batch scratch (rows of BATCH doubles, as in fecrk.elements.hex_fe); the
# 8-node batch path also uses the FE rows ROW_X, ROW_V (row entries' x and v), ROW_S ... ROW_F, ROW_VOL, ROW_KFAIL
ROW_RK0 = -(-SCRATCH_SIZE // BATCH)
ROW_DPSI = ROW_RK0           # 24 rows: dPsi/dX of row entry m, component i at ROW_DPSI + 3 m + i
ROW_FEND = ROW_DPSI + 24       # 9 rows: end-of-step F (row major)
ROW_LMID = ROW_FEND + 9       # 9 rows: mid-step velocity gradient L (row major)
ROW_JAC = ROW_LMID + 9      # end-of-step det F
ROW_STEP_SUMS = ROW_JAC + 1       # 9 rows: time-step sums g00 g11 g22 g01 g12 g02, l1, tr_d, and the cell's V0
#: Scratch of one RK loop call (float64)
RK_WORK_SIZE = (ROW_STEP_SUMS + 9) * BATCH
#: Row length of the SIMD batch path (the trilinear-like rows of s <= 1.5 on regular grids)
ROW8 = 8

FAIL_RK_JACOBIAN = 4  # det F <= 0 at an RK / coupled point (mid-step or end of step)

# Relative margin of the "cannot set the step" test in _rk_range, far above its round-off (1e-15)
STEP_SLACK = 1e-10

#: FE messages plus the RK one (``fecrk.elements.hex_fe.FAIL_MESSAGES`` is left untouched).
FAIL_MESSAGES_RK = dict(FAIL_MESSAGES)
FAIL_MESSAGES_RK[FAIL_RK_JACOBIAN] = ("non-positive RK deformation-gradient determinant det F "
                                      "(the point's neighbourhood is inverted)")

# ---------------------------------------------------------------------------------------------------
# Small dense helpers
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True, inline="always")
def sym3_max_eigenvalue(a00, a11, a22, a01, a12, a02):
    """Largest eigenvalue of a symmetric 3x3 matrix (closed form, trigonometric; Smith 1961)."""
    p1 = a01 * a01 + a12 * a12 + a02 * a02
    q = (a00 + a11 + a22) / 3.0
    if p1 == 0.0:
        return max(a00, max(a11, a22))
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    detb = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
            + a02 * (a01 * a12 - b11 * a02))
    r = detb / (2.0 * p * p * p)
    if r <= -1.0:
        phi = np.pi / 3.0
    elif r >= 1.0:
        phi = 0.0
    else:
        phi = np.arccos(r) / 3.0
    return q + 2.0 * p * np.cos(phi)


# cos(arccos(r) / 3) = cos(2 arccos(u) / 3) with u = sqrt((1 + r) / 2) is smooth in u on [0, 1] (in r it
# has a square-root singularity at r = -1): its degree-8 Chebyshev fit, a polynomial in t = 2u - 1, is
# within 3.3e-9 of it (checked on 2e6 points), and the trigonometric form as computed is within about
# 1.3e-8 of the true value (arccos near -1). COS_THIRD_SLACK covers both three times over.
COS_THIRD_POLY = (0.7660444427225115, 0.24740904192312355, -0.015509168815887837, 0.002466673998472584,
                  -0.0005042794394212828, 0.00011529349980156711, -2.849672871075621e-05,
                  8.987735540301629e-06, -2.497324756974722e-06)
COS_THIRD_SLACK = 1e-7


@numba.njit(cache=True, inline="always")
def stretch2_above(f00, f01, f02, f10, f11, f12, f20, f21, f22, floor2):
    """The largest eigenvalue of C = F^T F (the squared largest principal stretch) when trace(C) exceeds
    ``floor2`` (it cannot otherwise exceed it: lambda_max(C) <= trace(C)); 1 when it cannot."""
    c00 = f00 * f00 + f10 * f10 + f20 * f20
    c11 = f01 * f01 + f11 * f11 + f21 * f21
    c22 = f02 * f02 + f12 * f12 + f22 * f22
    if c00 + c11 + c22 <= floor2:
        return 1.0
    return sym3_max_eigenvalue(c00, c11, c22, f00 * f01 + f10 * f11 + f20 * f21, f01 * f02 + f11 * f12 + f21 * f22,
                               f00 * f02 + f10 * f12 + f20 * f22)


@numba.njit(cache=True, inline="always")
def sym3_max_eigenvalue_upper(a00, a11, a22, a01, a12, a02):
    """An upper bound on :func:`sym3_max_eigenvalue` as computed, above it by at most about 2.3e-7 p
    (``p = sqrt(tr((A - qI)^2) / 6)``, the eigenvalues' spread; tests/test_hex_rk.py checks both).

    The same closed form with cos(arccos(r) / 3) replaced by a polynomial plus its error bound: no
    arccos, no cos. Equal to it (the largest diagonal entry) for a diagonal matrix.
    """
    p1 = a01 * a01 + a12 * a12 + a02 * a02
    if p1 == 0.0:
        return max(a00, max(a11, a22))
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    p = np.sqrt(p2 * (1.0 / 6.0))
    detb = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
            + a02 * (a01 * a12 - b11 * a02))
    r = min(max(detb / (2.0 * p * p * p), -1.0), 1.0)
    t = 2.0 * np.sqrt(0.5 + 0.5 * r) - 1.0
    c = COS_THIRD_POLY
    # Estrin's scheme: a shorter dependency chain than Horner's
    t2 = t * t
    t4 = t2 * t2
    cos_third = ((c[0] + t * c[1]) + t2 * (c[2] + t * c[3])) + t4 * (((c[4] + t * c[5]) + t2 * (c[6] + t * c[7]))
                                                                  + t4 * c[8])
    return q + 2.0 * p * (cos_third + COS_THIRD_SLACK)


@numba.njit(cache=True, inline="always")
def step_exceeds(length, c, tr_d, bulk_quadratic, bulk_linear, dt_ref):
    """True when ``point_time_step(length, 1, c^2 rho, rho, tr_d, ...) >= dt_ref`` (no sqrt, no division).

    The step ``L / (Q + sqrt(Q^2 + c^2))`` with ``Q = bulk_linear c + bulk_quadratic L |tr_d|`` (Q = 0
    unless compressing) is at least ``D`` exactly when ``L - D Q >= 0`` and
    ``(L - D Q)^2 >= D^2 (Q^2 + c^2)``.
    """
    qb = 0.0
    if tr_d < 0.0:
        qb = bulk_linear * c + bulk_quadratic * length * abs(tr_d)
    room = length - dt_ref * qb
    return room >= 0.0 and room * room >= dt_ref * dt_ref * (qb * qb + c * c)


# ---------------------------------------------------------------------------------------------------
# The point kernel
# ---------------------------------------------------------------------------------------------------
#
# The hot loop (:func:`_rk_range`) is straight-line scalar code: every helper it calls takes and
# returns floats or tuples of floats (LLVM inlines them, no array reference counting), apart from
# the material call, which the FE loop makes the same way. Per point it makes two passes over the
# row, whatever its length:
#
# * pass 1 gathers x_I and v_I once: ``F = sum x_I (x) dPsi_I/dX`` (end of step) and
#   ``S = sum v_I (x) dPsi_I/dX``; then ``F_mid = F - dt/2 S`` (x_mid = x - dt/2 v is linear in the
#   nodes) and ``L = sum v_I (x) dPsi_I/dx_mid = S F_mid^-1``: no derivative is mapped at mid-step;
# * pass 2 scatters ``f_I = P . dPsi_I/dX`` with the first Piola-Kirchhoff stress times the weight,
#   ``P = J V0 (sigma - qI) F^-T`` (one 3x3 product per point instead of mapping every derivative for
#   the force), and maps ``g_I = dPsi_I/dX . F^-1`` only for the time-step sums (module doc, "Time step").
#
# The hourglass force is the Walsh-transform form of FB's (see :mod:`fecrk.elements.hex_ops`): transforms A, Bv of
# the cell's vertex positions and velocities, exact volume and G_k = dV/dA_k, the cell's own uniform
# velocity gradient L_c = sum_k Bv_k (x) G_k / V, hourglass velocities q_k = Bv_k - L_c A_k (k = 4..7)
# and nodal forces by the inverse transform of F_k = M G_k (+ a_h q_k for k >= 4),
# M = -(a_h / V) sum_k q_k (x) A_k. All of these are algebraic identities of the textbook forms:
# results agree with them to round-off (tests/test_hex_rk.py has a plain numpy reference).
# The loop takes BATCH points at a time: rows, stress and Piola forces point by point, then the
# hourglass forces of the batch's cells in the FE kernel's SIMD force phase with zero stress
# (:func:`fecrk.elements.hex_fe.hourglass_batch`), then the time step, in point order as before.


# ---- Row sums of the point-by-point loop -----------------------------------------------------------
#
# Each is one Python function compiled twice: in the row's order (rows of up to LONG_ROW entries, so that
# they equal the SIMD batch path bit for bit), and with reassociation allowed (``fastmath`` reassoc,
# contract) for longer rows, where LLVM then vectorises the sums over the row's entries (4 at a time,
# the node coordinates gathered): the wide supports' rows of 27-125 entries. The long variant differs
# from the ordered one by round-off only.

#: Rows longer than this take the vectorised (reassociated) row sums
LONG_ROW = ROW8
_FAST_SUMS = {"reassoc", "nsz", "contract"}


def _row_deformation_py(nodes, dpsi_dX, x, v, k0, k1):
    """F = sum_m x_m (x) dPsi_m/dX and S = sum_m v_m (x) dPsi_m/dX over entries k0..k1 (9-tuples)."""
    f00 = f01 = f02 = f10 = f11 = f12 = f20 = f21 = f22 = 0.0
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
    for m in range(numba.uint64(k0), numba.uint64(k1)):
        I = numba.uint64(nodes[m])
        d0 = dpsi_dX[m, numba.uint64(0)]
        d1 = dpsi_dX[m, numba.uint64(1)]
        d2 = dpsi_dX[m, numba.uint64(2)]
        xi = x[I, numba.uint64(0)]
        f00 += xi * d0
        f01 += xi * d1
        f02 += xi * d2
        xi = x[I, numba.uint64(1)]
        f10 += xi * d0
        f11 += xi * d1
        f12 += xi * d2
        xi = x[I, numba.uint64(2)]
        f20 += xi * d0
        f21 += xi * d1
        f22 += xi * d2
        vi = v[I, numba.uint64(0)]
        s00 += vi * d0
        s01 += vi * d1
        s02 += vi * d2
        vi = v[I, numba.uint64(1)]
        s10 += vi * d0
        s11 += vi * d1
        s12 += vi * d2
        vi = v[I, numba.uint64(2)]
        s20 += vi * d0
        s21 += vi * d1
        s22 += vi * d2
    return (f00, f01, f02, f10, f11, f12, f20, f21, f22), (s00, s01, s02, s10, s11, s12, s20, s21, s22)


def _row_step_sums_py(dpsi_dX, k0, k1, Finv):
    """Time-step sums of g_m = dPsi_m/dX . F^-1 over entries k0..k1: (g00, g11, g22, g01, g12, g02, l1)."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = Finv
    g00 = g11 = g22 = g01 = g12 = g02 = 0.0
    l1 = 0.0
    for m in range(numba.uint64(k0), numba.uint64(k1)):
        d0 = dpsi_dX[m, numba.uint64(0)]
        d1 = dpsi_dX[m, numba.uint64(1)]
        d2 = dpsi_dX[m, numba.uint64(2)]
        u0 = d0 * a00 + d1 * a10 + d2 * a20
        u1 = d0 * a01 + d1 * a11 + d2 * a21
        u2 = d0 * a02 + d1 * a12 + d2 * a22
        g00 += u0 * u0
        g11 += u1 * u1
        g22 += u2 * u2
        g01 += u0 * u1
        g12 += u1 * u2
        g02 += u0 * u2
        l1 += np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    return g00, g11, g22, g01, g12, g02, l1


def _ordered_and_long(py_func):
    """The two compilations of ``py_func``. The long one compiles a copy under its own name: numba's cache
    files are named by the function, not by its flags, so one name would load the other's code."""
    copy = types.FunctionType(py_func.__code__, py_func.__globals__, py_func.__name__ + "_long",
                              py_func.__defaults__, py_func.__closure__)
    copy.__qualname__ = py_func.__qualname__ + "_long"
    return numba.njit(cache=True)(py_func), numba.njit(cache=True, fastmath=_FAST_SUMS)(copy)


_row_deformation, _row_deformation_long = _ordered_and_long(_row_deformation_py)
_row_step_sums, _row_step_sums_long = _ordered_and_long(_row_step_sums_py)


# ---- 8-node rows in SIMD batches ----------------------------------------------------------------
#
# A batch whose rows all have 8 entries (every RK and coupled point on a regular grid at s <= 1.5,
# the common case of the coupled method) runs as the FE cells do: a scalar gather of the row nodes,
# the arithmetic in two loops LLVM vectorises across points (the rules of fecrk.elements.hex_fe), scalar
# material calls and scatters. Operation for operation it is the scalar loop's arithmetic, so results
# are the same bit for bit (tests/test_hex_rk.py compares the two paths).

@numba.njit(cache=True)
def _rows8_batch(offsets, rows, jb, nb):
    """True when every row of the batch ``rows[jb:jb+nb]`` has :data:`ROW8` entries."""
    for lane in range(nb):
        k = rows[jb + lane]
        if offsets[k + 1] - offsets[k] != ROW8:
            return False
    return True


@numba.njit(cache=True)
def _rows_are_cells(points, rows, jb, nb, offsets, nodes, cells):
    """True when every row of the batch lists its cell's vertices in the cell's order."""
    for lane in range(nb):
        p = points[jb + lane]
        k0 = offsets[rows[jb + lane]]
        for m in range(ROW8):
            if nodes[k0 + m] != cells[p, m]:
                return False
    return True


@numba.njit(cache=True)
def _rows8_gather(points, rows, jb, nb, offsets, nodes, dpsi_dX, volume0, x, v, stress, wave_modulus, memory,
                  point_part, kinds, params, density, w):
    """Scalar gather of an 8-node batch into ``w``; True when every point is linear elastic."""
    all_elastic = True
    for c in range(nb):
        p = points[jb + c]
        k = rows[jb + c]
        k0 = offsets[k]
        for m in range(ROW8):
            node = nodes[k0 + m]
            for i in range(3):
                lane_set(w, ROW_X + 3 * m + i, c, x[node, i])
                lane_set(w, ROW_V + 3 * m + i, c, v[node, i])
                lane_set(w, ROW_DPSI + 3 * m + i, c, dpsi_dX[k0 + m, i])
        for i in range(6):
            lane_set(w, ROW_S + i, c, stress[p, i])
        lane_set(w, ROW_MEM + 12, c, memory[p, 12])
        part = point_part[p]
        lane_set(w, ROW_RHO, c, density[part])
        lane_set(w, ROW_VOL0, c, volume0[k])
        lane_set(w, ROW_STEP_SUMS + 8, c, volume0[k])
        lane_set(w, ROW_MOD, c, wave_modulus[p])
        lane_set(w, ROW_KFAIL, c, 0.0)
        if kinds[part] == KIND_ELASTIC:
            lane_set(w, ROW_LAM, c, params[part, P_LAMBDA])
            lane_set(w, ROW_MU, c, params[part, P_MU])
        else:
            all_elastic = False
    return all_elastic


@numba.njit(cache=True, inline="always")
def _pass1_entry(w, c, m, f, s):
    """Row entry m of pass 1: F += x_m (x) dPsi_m/dX, S += v_m (x) dPsi_m/dX (9-tuples, row major).

    Inlined by numba (``inline="always"``), so the batch loop stays one straight-line body for LLVM."""
    d0, d1, d2 = lane_load3(w, ROW_DPSI + 3 * m, c)
    x0, x1, x2 = lane_load3(w, ROW_X + 3 * m, c)
    v0, v1, v2 = lane_load3(w, ROW_V + 3 * m, c)
    return ((f[0] + x0 * d0, f[1] + x0 * d1, f[2] + x0 * d2, f[3] + x1 * d0, f[4] + x1 * d1, f[5] + x1 * d2,
             f[6] + x2 * d0, f[7] + x2 * d1, f[8] + x2 * d2),
            (s[0] + v0 * d0, s[1] + v0 * d1, s[2] + v0 * d2, s[3] + v1 * d0, s[4] + v1 * d1, s[5] + v1 * d2,
             s[6] + v2 * d0, s[7] + v2 * d1, s[8] + v2 * d2))


@numba.njit(cache=True, inline="always")
def _pass2_entry(w, c, m, P, a, g):
    """Row entry m of pass 2: its force P dPsi_m/dX into rows ROW_F, and u = dPsi_m/dX . F^-1 added to the
    time-step sums ``g = (g00, g11, g22, g01, g12, g02, l1)``."""
    d0, d1, d2 = lane_load3(w, ROW_DPSI + 3 * m, c)
    lane_store3(w, ROW_F + 3 * m, c, P[0] * d0 + P[1] * d1 + P[2] * d2, P[3] * d0 + P[4] * d1 + P[5] * d2,
         P[6] * d0 + P[7] * d1 + P[8] * d2)
    u0 = d0 * a[0] + d1 * a[3] + d2 * a[6]
    u1 = d0 * a[1] + d1 * a[4] + d2 * a[7]
    u2 = d0 * a[2] + d1 * a[5] + d2 * a[8]
    return (g[0] + u0 * u0, g[1] + u1 * u1, g[2] + u2 * u2, g[3] + u0 * u1, g[4] + u1 * u2, g[5] + u0 * u2,
            g[6] + np.sqrt(u0 * u0 + u1 * u1 + u2 * u2))


@simd_batch
def _rows8_kinematics(w, nb, dt):
    """SIMD: end-of-step F and S = sum v (x) dPsi/dX, F_mid = F - dt/2 S, L = S F_mid^-1, strain increment,
    Hughes-Winget rotation, mid-step volume J_mid V0 and length (pass 1 of the scalar loop)."""
    half = 0.5 * dt
    for c in range(nb):
        # the 8 entries written out (an inner loop would stop the vectoriser); the sums run in the scalar
        # loop's order, so the results are its own
        acc = _pass1_entry(w, c, 0, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                           (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        acc = _pass1_entry(w, c, 1, acc[0], acc[1])
        acc = _pass1_entry(w, c, 2, acc[0], acc[1])
        acc = _pass1_entry(w, c, 3, acc[0], acc[1])
        acc = _pass1_entry(w, c, 4, acc[0], acc[1])
        acc = _pass1_entry(w, c, 5, acc[0], acc[1])
        acc = _pass1_entry(w, c, 6, acc[0], acc[1])
        acc = _pass1_entry(w, c, 7, acc[0], acc[1])
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = acc[0]
        s00, s01, s02, s10, s11, s12, s20, s21, s22 = acc[1]
        lane_store3(w, ROW_FEND, c, f00, f01, f02)
        lane_store3(w, ROW_FEND + 3, c, f10, f11, f12)
        lane_store3(w, ROW_FEND + 6, c, f20, f21, f22)
        # F_mid^-1 by the adjugate (branch free: zeros when J_mid <= 0, a flagged point), L = S F_mid^-1
        j_mid, a = det_inv_t(f00 - half * s00, f01 - half * s01, f02 - half * s02,
                             f10 - half * s10, f11 - half * s11, f12 - half * s12,
                             f20 - half * s20, f21 - half * s21, f22 - half * s22)
        L00, L01, L02, L10, L11, L12, L20, L21, L22 = mat_mul_t(acc[1], a)
        lane_store3(w, ROW_LMID, c, L00, L01, L02)
        lane_store3(w, ROW_LMID + 3, c, L10, L11, L12)
        lane_store3(w, ROW_LMID + 6, c, L20, L21, L22)
        # J_mid > 0 exactly when J_mid V0 > 0 (V0 > 0): the same failure flag as the loop's
        strain_and_rotation(w, c, (L00, L01, L02, L10, L11, L12, L20, L21, L22), dt, j_mid * lane_get(w, ROW_VOL0, c))


@simd_batch
def _rows8_forces(w, nb, dt, bulk_quadratic, bulk_linear):
    """SIMD: work and bulk viscosity, end-of-step J and F^-1, P = J V0 (sigma - qI) F^-T, the row forces
    P dPsi/dX into rows ROW_F and the time-step sums of g = dPsi/dX . F^-1 (pass 2 of the scalar loop)."""
    for c in range(nb):
        v0 = lane_get(w, ROW_VOL0, c)
        s0, s1, s2 = lane_load3(w, ROW_S, c)
        s3, s4, s5 = lane_load3(w, ROW_S + 3, c)
        q, tr_d, d_int, d_bv = work_and_bulk_viscosity(w, c, dt, bulk_quadratic, bulk_linear)
        lane_set(w, ROW_DINT, c, d_int)
        lane_set(w, ROW_DBV, c, d_bv)
        # end of step: J and F^-1 (branch free, as above), P = J V0 (sigma - qI) F^-T
        f00, f01, f02 = lane_load3(w, ROW_FEND, c)
        f10, f11, f12 = lane_load3(w, ROW_FEND + 3, c)
        f20, f21, f22 = lane_load3(w, ROW_FEND + 6, c)
        jac, a = det_inv_t(f00, f01, f02, f10, f11, f12, f20, f21, f22)
        vol = jac * v0
        lane_set(w, ROW_JAC, c, jac)
        lane_set(w, ROW_VOL, c, vol)
        P = piola_t((s0 - q) * vol, (s1 - q) * vol, (s2 - q) * vol, s3 * vol, s4 * vol, s5 * vol, a)
        g = _pass2_entry(w, c, 0, P, a, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        g = _pass2_entry(w, c, 1, P, a, g)
        g = _pass2_entry(w, c, 2, P, a, g)
        g = _pass2_entry(w, c, 3, P, a, g)
        g = _pass2_entry(w, c, 4, P, a, g)
        g = _pass2_entry(w, c, 5, P, a, g)
        g = _pass2_entry(w, c, 6, P, a, g)
        g = _pass2_entry(w, c, 7, P, a, g)
        g00, g11, g22, g01, g12, g02, l1 = g
        lane_store3(w, ROW_STEP_SUMS, c, g00, g11, g22)
        lane_store3(w, ROW_STEP_SUMS + 3, c, g01, g12, g02)
        lane_set(w, ROW_STEP_SUMS + 6, c, l1)
        lane_set(w, ROW_STEP_SUMS + 7, c, tr_d)


@numba.njit(cache=True, error_model="numpy")
def _rk_range(points, rows, start, stop, geometry, tables, state, materials, controls, force, scratch, simd_rows,
              spend_flags, spend_limits):
    """The RK / coupled point loop over ``points[start:stop]`` (rows ``rows[start:stop]``), in batches of
    :data:`fecrk.elements.hex_fe.BATCH` points whose hourglass forces go through the FE kernel's SIMD phase.

    ``scratch = (grad_v (3, 3), deps (6,), work (RK_WORK_SIZE,))``. With ``simd_rows`` a batch whose rows all have
    :data:`ROW8` entries runs in SIMD (the same results bit for bit); otherwise point by point.

    Adds each point's internal and hourglass forces into ``force``; leaves the last point's mid-step
    velocity gradient in ``grad_v`` and strain increment in ``deps``. Returns (e_int, e_hourglass,
    e_bulk, dt_min, dt_point, fail_point, fail_code, n_spent, min det F, max stretch); on a failure the sums
    cover the points before it.

    ``spend_flags`` (n_points,) or empty: when given, a point is *spent* instead of failing the loop when its
    det F is not positive (mid-step or end of step), and also when its end-of-step det F is below
    ``spend_limits[0]`` or its largest principal stretch above ``spend_limits[1]``: ``spend_flags[p] = 1``;
    it adds no force and no step limit from this call on (the caller drops it), but the work of the step
    it just completed is booked (unless the mid-step det F already failed). The last two returns are the
    smallest end-of-step det F and the largest principal stretch of the points that stayed (stretch: exact
    only where it can exceed the largest so far or the limit; 1 otherwise).
    """
    cells, x, v = geometry
    offsets, nodes, _psi, dpsi_dX, volume0 = tables         # volume0 per row; RK points keep no corner check
    stress, history, wave_modulus, volume, _point_volume0, memory = state
    point_part, kinds, params, density = materials
    dt, hourglass, bulk_quadratic, bulk_linear, _check_corners = controls
    grad_v, deps, work = scratch
    half = 0.5 * dt
    e_int = 0.0
    e_hg = 0.0
    e_bv = 0.0
    dt_min = np.inf
    dt_point = -1
    spending = spend_flags.shape[0] > 0
    n_spent = 0
    min_jacobian, max_stretch = spend_limits
    limit2 = max_stretch * max_stretch
    j_seen = np.inf
    s2_seen = 1.0
    w = work
    g_rows = work[ROW_STEP_SUMS * BATCH:]          # per lane: g00 g11 g22 g01 g12 g02 l1 tr_d and the cell's V0
    sbuf = work[SCRATCH_SIZE - 12:SCRATCH_SIZE - 6]     # the FE scratch's material buffers
    dbuf = work[SCRATCH_SIZE - 6:SCRATCH_SIZE]
    for jb in range(start, stop, BATCH):
        nb = min(BATCH, stop - jb)
        n_ok = nb
        fail_point = -1
        fail_code = FAIL_NONE
        row8 = simd_rows and _rows8_batch(offsets, rows, jb, nb)
        if row8:
            # ---- 8-node rows: SIMD kinematics and forces around scalar material calls
            all_elastic = _rows8_gather(points, rows, jb, nb, offsets, nodes, dpsi_dX, volume0, x, v, stress,
                                        wave_modulus, memory, point_part, kinds, params, density, w)
            _rows8_kinematics(w, nb, dt)
            if dt > 0.0:
                if all_elastic:
                    elastic_batch(w, nb)
                else:
                    materials_batch(points, jb, nb, point_part, kinds, params, history, dt, w, sbuf, dbuf)
            else:
                unstrained_rows(w, nb)
            _rows8_forces(w, nb, dt, bulk_quadratic, bulk_linear)
            for lane in range(nb):
                j = jb + lane
                p = points[j]
                if lane_get(w, ROW_KFAIL, lane) != 0.0:
                    if spending:
                        spend_flags[p] = 1.0
                        n_spent += 1
                        continue
                    fail_point, fail_code, n_ok = p, FAIL_RK_JACOBIAN, lane
                    break
                if dt > 0.0:
                    for i in range(3):
                        for jj in range(3):
                            grad_v[i, jj] = lane_get(w, ROW_LMID + 3 * i + jj, lane)
                    for i in range(6):
                        deps[i] = lane_get(w, ROW_E + i, lane)
                    modulus = lane_get(w, ROW_MOD, lane)
                    if not (np.isfinite(modulus) and modulus > 0.0
                            and np.isfinite(lane_get(w, ROW_S, lane) + lane_get(w, ROW_S + 1, lane))):
                        fail_point, fail_code, n_ok = p, FAIL_MATERIAL, lane
                        break
                jac = lane_get(w, ROW_JAC, lane)
                if spending:
                    s2 = 1.0
                    if jac > 0.0:
                        s2 = stretch2_above(lane_get(w, ROW_FEND, lane), lane_get(w, ROW_FEND + 1, lane),
                                            lane_get(w, ROW_FEND + 2, lane), lane_get(w, ROW_FEND + 3, lane),
                                            lane_get(w, ROW_FEND + 4, lane), lane_get(w, ROW_FEND + 5, lane),
                                            lane_get(w, ROW_FEND + 6, lane), lane_get(w, ROW_FEND + 7, lane),
                                            lane_get(w, ROW_FEND + 8, lane), min(limit2, s2_seen))
                    if not (jac >= min_jacobian and jac > 0.0) or s2 > limit2:
                        spend_flags[p] = 1.0          # degenerate: spent; the step's work still counts
                        n_spent += 1
                        e_int += lane_get(w, ROW_DINT, lane)
                        e_bv += lane_get(w, ROW_DBV, lane)
                        if jac > 0.0:
                            # the stress is released over the next step (trapezoid): half its last force acts
                            k0 = offsets[rows[j]]
                            for m in range(ROW8):
                                node = nodes[k0 + m]
                                deposit(force, node, 0, 0.5 * lane_get(w, ROW_F + 3 * m, lane), 3)
                                deposit(force, node, 1, 0.5 * lane_get(w, ROW_F + 3 * m + 1, lane), 3)
                                deposit(force, node, 2, 0.5 * lane_get(w, ROW_F + 3 * m + 2, lane), 3)
                        continue
                    j_seen = min(j_seen, jac)
                    s2_seen = max(s2_seen, s2)
                if not jac > 0.0:
                    fail_point, fail_code, n_ok = p, FAIL_RK_JACOBIAN, lane
                    break
                for i in range(6):
                    stress[p, i] = lane_get(w, ROW_S + i, lane)
                wave_modulus[p] = lane_get(w, ROW_MOD, lane)
                memory[p, 12] = lane_get(w, ROW_MEM + 12, lane)
                volume[p] = lane_get(w, ROW_VOL, lane)
                k0 = offsets[rows[j]]
                for m in range(ROW8):
                    node = nodes[k0 + m]
                    deposit(force, node, 0, lane_get(w, ROW_F + 3 * m, lane), 3)
                    deposit(force, node, 1, lane_get(w, ROW_F + 3 * m + 1, lane), 3)
                    deposit(force, node, 2, lane_get(w, ROW_F + 3 * m + 2, lane), 3)
                e_int += lane_get(w, ROW_DINT, lane)
                e_bv += lane_get(w, ROW_DBV, lane)
        else:
            # ---- otherwise per point: rows, stress update, Piola forces (scalar: rows differ in length)
            for lane in range(nb):
                j = jb + lane
                p = points[j]
                k = rows[j]
                k0 = offsets[k]
                k1 = offsets[k + 1]
                v0 = volume0[k]
                part = point_part[p]
                rho = density[part]
                # ---- pass 1: F (end of step) and S = sum v (x) dPsi/dX, one gather of x and v
                if k1 - k0 > LONG_ROW:
                    F, S = _row_deformation_long(nodes, dpsi_dX, x, v, k0, k1)
                else:
                    F, S = _row_deformation(nodes, dpsi_dX, x, v, k0, k1)
                f00, f01, f02, f10, f11, f12, f20, f21, f22 = F
                s00, s01, s02, s10, s11, s12, s20, s21, s22 = S
                d_int = 0.0
                d_bv = 0.0
                q = 0.0
                tr_d = 0.0
                if dt > 0.0:
                    # ---- mid-step: F_mid = F - dt/2 S, L = S F_mid^-1, objective stress update
                    j_mid, a = det_inv_t(f00 - half * s00, f01 - half * s01, f02 - half * s02,
                                         f10 - half * s10, f11 - half * s11, f12 - half * s12,
                                         f20 - half * s20, f21 - half * s21, f22 - half * s22)
                    if not j_mid > 0.0:
                        if spending:
                            spend_flags[p] = 1.0
                            n_spent += 1
                            continue
                        fail_point, fail_code, n_ok = p, FAIL_RK_JACOBIAN, lane
                        break
                    L00, L01, L02, L10, L11, L12, L20, L21, L22 = mat_mul_t(S, a)
                    grad_v[0, 0] = L00
                    grad_v[0, 1] = L01
                    grad_v[0, 2] = L02
                    grad_v[1, 0] = L10
                    grad_v[1, 1] = L11
                    grad_v[1, 2] = L12
                    grad_v[2, 0] = L20
                    grad_v[2, 1] = L21
                    grad_v[2, 2] = L22
                    vol_mid = j_mid * v0
                    # the FE loop's rotation, material call and bulk viscosity, unrolled as there
                    deps[0] = L00 * dt
                    deps[1] = L11 * dt
                    deps[2] = L22 * dt
                    deps[3] = 0.5 * (L01 + L10) * dt
                    deps[4] = 0.5 * (L12 + L21) * dt
                    deps[5] = 0.5 * (L20 + L02) * dt
                    r0, r1, r2, r3, r4, r5 = rotate_stress_t(stress[p, 0], stress[p, 1], stress[p, 2], stress[p, 3],
                                                             stress[p, 4], stress[p, 5], 0.5 * (L21 - L12) * dt,
                                                             0.5 * (L02 - L20) * dt, 0.5 * (L10 - L01) * dt)
                    stress[p, 0] = r0
                    stress[p, 1] = r1
                    stress[p, 2] = r2
                    stress[p, 3] = r3
                    stress[p, 4] = r4
                    stress[p, 5] = r5
                    elem_length = cbrt_s(vol_mid)
                    modulus = material_update(kinds[part], params[part], stress[p], history[p], deps, dt, elem_length)
                    wave_modulus[p] = modulus
                    e0 = deps[0]
                    e1 = deps[1]
                    e2 = deps[2]
                    t0 = stress[p, 0]
                    t1 = stress[p, 1]
                    de = stress_work_density((r0, r1, r2, r3, r4, r5), (t0, t1, stress[p, 2], stress[p, 3],
                                                                        stress[p, 4], stress[p, 5]),
                                             (e0, e1, e2, deps[3], deps[4], deps[5]))
                    tr_d = (e0 + e1 + e2) / dt
                    if not (np.isfinite(modulus) and modulus > 0.0 and np.isfinite(t0 + t1)):
                        fail_point, fail_code, n_ok = p, FAIL_MATERIAL, lane
                        break
                    if tr_d < 0.0:
                        c = np.sqrt(modulus / rho)
                        rho_mid = rho * v0 / vol_mid                     # current density
                        q = bulk_pressure(rho_mid, elem_length, c, tr_d, bulk_quadratic, bulk_linear)
                    d_int = de * vol_mid
                    d_bv = -0.5 * (memory[p, 12] + q) * tr_d * dt * vol_mid     # trapezoidal, as the FE loop
                    memory[p, 12] = q
                # ---- end of step: J, F^-1 and P = J V0 (sigma - qI) F^-T
                jac, Finv = det_inv_t(f00, f01, f02, f10, f11, f12, f20, f21, f22)
                if spending:
                    s2 = 1.0
                    if jac > 0.0:
                        s2 = stretch2_above(f00, f01, f02, f10, f11, f12, f20, f21, f22, min(limit2, s2_seen))
                    release = 1.0
                    if not (jac >= min_jacobian and jac > 0.0) or s2 > limit2:
                        spend_flags[p] = 1.0          # degenerate: spent; the step's work still counts
                        n_spent += 1
                        if not jac > 0.0:
                            e_int += d_int
                            e_bv += d_bv
                            continue
                        release = 0.5                 # the stress is released over the next step: half its force
                    else:
                        j_seen = min(j_seen, jac)
                        s2_seen = max(s2_seen, s2)
                else:
                    release = 1.0
                if not jac > 0.0:
                    fail_point, fail_code, n_ok = p, FAIL_RK_JACOBIAN, lane
                    break
                vol = jac * v0
                volume[p] = vol
                P00, P01, P02, P10, P11, P12, P20, P21, P22 = piola_t(
                    release * (stress[p, 0] - q) * vol, release * (stress[p, 1] - q) * vol,
                    release * (stress[p, 2] - q) * vol, release * stress[p, 3] * vol, release * stress[p, 4] * vol,
                    release * stress[p, 5] * vol, Finv)
                # ---- pass 2: scatter f_I = P dPsi_I/dX; time-step sums of g_I = dPsi_I/dX . F^-1
                for m in range(k0, k1):
                    I = nodes[m]
                    d0 = dpsi_dX[m, 0]
                    d1 = dpsi_dX[m, 1]
                    d2 = dpsi_dX[m, 2]
                    deposit(force, I, 0, P00 * d0 + P01 * d1 + P02 * d2, 3)
                    deposit(force, I, 1, P10 * d0 + P11 * d1 + P12 * d2, 3)
                    deposit(force, I, 2, P20 * d0 + P21 * d1 + P22 * d2, 3)
                if k1 - k0 > LONG_ROW:
                    g00, g11, g22, g01, g12, g02, l1 = _row_step_sums_long(dpsi_dX, k0, k1, Finv)
                else:
                    g00, g11, g22, g01, g12, g02, l1 = _row_step_sums(dpsi_dX, k0, k1, Finv)
                g_rows[0 * BATCH + lane] = g00
                g_rows[1 * BATCH + lane] = g11
                g_rows[2 * BATCH + lane] = g22
                g_rows[3 * BATCH + lane] = g01
                g_rows[4 * BATCH + lane] = g12
                g_rows[5 * BATCH + lane] = g02
                g_rows[6 * BATCH + lane] = l1
                g_rows[7 * BATCH + lane] = tr_d
                g_rows[8 * BATCH + lane] = v0
                e_int += d_int
                e_bv += d_bv
        # ---- viscous hourglass control on the cells' vertices, exact cell volume: the FE kernel's SIMD
        # force phase with zero stress (the same Walsh-form arithmetic, see fecrk.elements.hex_fe.hourglass_batch)
        if hourglass != 0.0 and n_ok > 0:
            if row8 and _rows_are_cells(points, rows, jb, n_ok, offsets, nodes, cells):
                # rows ROW_X, ROW_V already hold the cells' vertices (rows in cell order, see _cell_order)
                for lane in range(n_ok):
                    p = points[jb + lane]
                    for i in range(12):
                        lane_set(w, ROW_MEM + i, lane, memory[p, i])
                hourglass_forces_batch(w, n_ok, hourglass, dt)
            else:
                hourglass_batch(points, jb, n_ok, cells, x, v, wave_modulus, g_rows[8 * BATCH:9 * BATCH], memory,
                                point_part, density, hourglass, dt, w)
        for lane in range(n_ok):
            p = points[jb + lane]
            if spending and spend_flags[p] != 0.0:
                continue                    # spent in this call: no hourglass force, no step limit
            rho = density[point_part[p]]
            modulus = wave_modulus[p]
            c = np.sqrt(modulus / rho)
            power = 0.0
            dt_hg = np.inf
            if hourglass != 0.0 and hourglass_cell_volume(w, lane) > 0.0:
                power, dt_hg = hourglass_scatter(w, lane, cells, p, force, memory)
            e_hg += power * dt
            g00 = g_rows[0 * BATCH + lane]
            g11 = g_rows[1 * BATCH + lane]
            g22 = g_rows[2 * BATCH + lane]
            g01 = g_rows[3 * BATCH + lane]
            g12 = g_rows[4 * BATCH + lane]
            g02 = g_rows[5 * BATCH + lane]
            l1 = g_rows[6 * BATCH + lane]
            tr_d = g_rows[7 * BATCH + lane]
            # ---- stable time step (L_p of the end-of-step derivatives, module doc). Only the smallest step counts:
            # the exact eigenvalue (arccos and cos) is taken only where a lower bound on the point's step
            # (from an upper bound on lambda_max) does not rule it out, so dt_min and dt_point are exactly
            # those of computing it at every point
            trace = g00 + g11 + g22
            dt_ref = dt_min * (1.0 + STEP_SLACK)
            if not (dt_hg >= dt_ref and step_exceeds(
                    np.sqrt(4.0 * trace / (sym3_max_eigenvalue_upper(g00, g11, g22, g01, g12, g02) * (l1 * l1))), c,
                    tr_d, bulk_quadratic, bulk_linear, dt_ref)):
                lam = sym3_max_eigenvalue(g00, g11, g22, g01, g12, g02)
                length = 2.0 * np.sqrt(trace / lam) / l1
                dt_p = min(point_time_step(length, 1.0, modulus, rho, tr_d, bulk_quadratic, bulk_linear), dt_hg)
                if dt_p < dt_min:
                    dt_min = dt_p
                    dt_point = p
        if fail_code != FAIL_NONE:
            return e_int, e_hg, e_bv, dt_min, dt_point, fail_point, fail_code, n_spent, j_seen, np.sqrt(s2_seen)
    return e_int, e_hg, e_bv, dt_min, dt_point, -1, FAIL_NONE, n_spent, j_seen, np.sqrt(s2_seen)


@numba.njit(cache=True)
def make_rk_scratch():
    """Scratch of the RK loop, ``(grad_v (3, 3), deps (6,), work (RK_WORK_SIZE,))``, allocated once per
    loop, never per point: after a call ``grad_v`` holds the last point's mid-step velocity gradient
    and ``deps`` its strain increment (the kernel needs no per-row storage)."""
    return (np.zeros((3, 3)), np.zeros(6), np.empty(RK_WORK_SIZE))


@numba.njit(cache=True)
def rk_point(p, k, geometry, tables, state, materials, controls, scratch, force, simd_rows=True):
    """All work of one RK / coupled Gauss point ``p`` (a cell) with shape-function row ``k``.

    Adds the point's internal and hourglass nodal forces into ``force`` (n_nodes, 3) (only when it
    does not fail). Returns (internal energy increment, hourglass energy increment,
    bulk-viscosity energy increment (J), stable time step (s), failure code), like
    :func:`fecrk.elements.hex_fe.fe_point`. The same code as :func:`rk_forces`.
    """
    index = np.array([p, k], dtype=np.int64)
    out = _rk_range(index[0:1], index[1:2], 0, 1, geometry, tables, state, materials, controls, force, scratch,
                    simd_rows, np.zeros(0), (0.0, np.inf))
    if out[6] != FAIL_NONE:
        return 0.0, 0.0, 0.0, 0.0, out[6]
    return out[0], out[1], out[2], out[3], FAIL_NONE


@numba.njit(cache=True)
def rk_forces(points, rows, geometry, tables, state, materials, controls, force, scratch, simd_rows=True):
    """The RK / coupled loop over ``points`` (``rows[k]`` = CSR row of ``points[k]``); the production path.

    Bundles as :func:`fecrk.elements.hex_fe.fe_forces`, plus ``tables = (offsets, nodes, psi, dpsi_dX,
    volume0)`` (the CSR rows and their reference volumes) and ``scratch`` from :func:`make_rk_scratch`.
    Adds into ``force`` (the FE loop adds into the same array). Returns (e_int, e_hourglass, e_bulk (J),
    dt_min (s), dt_point, fail_point, fail_code); fail_point is -1 when nothing failed.
    """
    out = _rk_range(points, rows, 0, points.shape[0], geometry, tables, state, materials, controls, force, scratch,
                    simd_rows, np.zeros(0), (0.0, np.inf))
    return out[0], out[1], out[2], out[3], out[4], out[5], out[6]


@numba.njit(cache=True)
def rk_forces_spending(points, rows, geometry, tables, state, materials, controls, force, scratch, simd_rows,
                       spend_flags, spend_limits):
    """:func:`rk_forces` where degenerate points are spent instead of failing the loop (``spend_flags[p]``
    set to 1; ``spend_limits`` = (smallest det F, largest principal stretch), see :func:`_rk_range`). Returns
    the seven values of :func:`rk_forces`, the number of points spent in this call, the smallest det F and
    the largest principal stretch of the points that stayed."""
    return _rk_range(points, rows, 0, points.shape[0], geometry, tables, state, materials, controls, force, scratch,
                     simd_rows, spend_flags, spend_limits)


# ---------------------------------------------------------------------------------------------------
# Rows: FE, blended, tables
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _fe_row_into(X_cell, dN, b):
    vol = volume_gradients(X_cell, b)
    for node in range(8):
        for i in range(3):
            dN[node, i] = b[node, i] / vol
    return vol


def fe_row(X_cell):
    """FE row of a cell centroid in the reference configuration (FB uniform gradient).

    Args:
        X_cell: (8, 3) reference vertex coordinates (m), FB node order.

    Returns:
        (N (8,) = 1/8, dN/dX (8, 3) = b(X)/V(X) (1/m), V(X) (m^3)).
    """
    X_cell = np.ascontiguousarray(X_cell, dtype=np.float64)
    dN = np.empty((8, 3))
    vol = _fe_row_into(X_cell, dN, np.empty((8, 3)))
    if not vol > 0.0:
        raise ValueError(f"reference cell has non-positive volume {vol!r} (inverted or wrong node order)")
    return np.full(8, 0.125), dN, vol


@numba.njit(cache=True)
def _blend_into(fe_nodes, fe_N, fe_dN, rk_nodes, rk_psi, rk_dpsi, R, out_nodes, out_psi, out_dpsi):
    """Union row ``(1 - R) FE + R RK`` written into the out arrays (FE values ``fe_N``, derivatives ``fe_dN``);
    returns its length."""
    n = 0
    if R > 0.0:
        for m in range(rk_nodes.shape[0]):
            out_nodes[n] = rk_nodes[m]
            out_psi[n] = R * rk_psi[m]
            for j in range(3):
                out_dpsi[n, j] = R * rk_dpsi[m, j]
            n += 1
    if R < 1.0:
        w = 1.0 - R
        for a in range(8):
            found = -1
            if R > 0.0:
                for m in range(rk_nodes.shape[0]):
                    if rk_nodes[m] == fe_nodes[a]:
                        found = m
                        break
            if found < 0:
                out_nodes[n] = fe_nodes[a]
                out_psi[n] = w * fe_N[a]
                for j in range(3):
                    out_dpsi[n, j] = w * fe_dN[a, j]
                n += 1
            else:
                out_psi[found] += w * fe_N[a]
                for j in range(3):
                    out_dpsi[found, j] += w * fe_dN[a, j]
    return n


def blend_rows(fe_nodes, fe_dN, rk_nodes, rk_psi, rk_dpsi, R):
    """Coupled row ``Psi = (1 - R) N + R Psi^RK`` (Eqs. 1, 17) over the union of the node sets.

    R = 0 gives exactly the FE row and R = 1 exactly the RK row (no zero-weight entries). Because R
    is one number per point, partition of unity and linear reproduction (values and derivatives)
    hold for any R.

    Returns:
        (nodes int64 (n,), psi (n,), dpsi (n, 3)).
    """
    if not (np.isfinite(R) and 0.0 <= R <= 1.0):
        raise ValueError(f"R = {R!r} must be in [0, 1]")
    fe_nodes = np.asarray(fe_nodes, dtype=np.int64)
    rk_nodes = np.asarray(rk_nodes, dtype=np.int64)
    size = len(rk_nodes) + 8
    nodes = np.empty(size, dtype=np.int64)
    psi = np.empty(size)
    dpsi = np.empty((size, 3))
    n = _blend_into(fe_nodes, np.full(8, 0.125), np.ascontiguousarray(fe_dN, dtype=np.float64), rk_nodes,
                    np.ascontiguousarray(rk_psi, dtype=np.float64),
                    np.ascontiguousarray(rk_dpsi, dtype=np.float64), float(R), nodes, psi, dpsi)
    return nodes[:n], psi[:n], dpsi[:n]


@numba.njit(cache=True)
def _build_tables(cells, X, points, R, rk_offsets, rk_nodes, rk_psi, rk_dpsi,
                  offsets, nodes, psi, dpsi, volume0):
    xe = np.empty((8, 3))
    dN = np.empty((8, 3))
    b = np.empty((8, 3))
    fe_nodes = np.empty(8, dtype=np.int64)
    centroid_N = np.full(8, 0.125)
    for k in range(points.shape[0]):
        p = points[k]
        for a in range(8):
            fe_nodes[a] = cells[p, a]
            for i in range(3):
                xe[a, i] = X[cells[p, a], i]
        vol = _fe_row_into(xe, dN, b)
        volume0[k] = vol
        r0 = rk_offsets[k]
        r1 = rk_offsets[k + 1]
        o = offsets[k]
        n = _blend_into(fe_nodes, centroid_N, dN, rk_nodes[r0:r1], rk_psi[r0:r1], rk_dpsi[r0:r1], R[k],
                        nodes[o:], psi[o:], dpsi[o:])
        if n == ROW8:
            _cell_order(fe_nodes, nodes[o:o + n], psi[o:o + n], dpsi[o:o + n])
        offsets[k + 1] = o + n


@numba.njit(cache=True)
def _cell_order(cell_nodes, nodes, psi, dpsi):
    """Reorder an 8-entry row whose nodes are its cell's vertices into the cell's vertex order (in place),
    so that the SIMD batch path gathers them once for the row and the hourglass forces; other rows stay."""
    order = np.empty(ROW8, dtype=np.int64)
    for a in range(ROW8):
        order[a] = -1
        for m in range(ROW8):
            if nodes[m] == cell_nodes[a]:
                order[a] = m
        if order[a] < 0:
            return
    p_old = psi.copy()
    d_old = dpsi.copy()
    for a in range(ROW8):
        nodes[a] = cell_nodes[a]
        psi[a] = p_old[order[a]]
        for i in range(3):
            dpsi[a, i] = d_old[order[a], i]


def cell_centroids(cells, X):
    """Reference centroids (mean of the 8 vertices = trilinear map of the cell centre), (C, 3)."""
    return np.asarray(X, dtype=np.float64)[np.asarray(cells)].mean(axis=1)


def build_point_tables(cells, X, points, R, rk_tables_for_points):
    """CSR tables ``(offsets, nodes, psi, dpsi_dX, volume0)`` for RK / coupled ``points``.

    Args:
        cells: (num_cells, 8) FB-ordered cell -> node table.
        X: (N, 3) reference node coordinates (m).
        points: (P,) cell ids; row k of the result belongs to ``points[k]``.
        R: (P,) coupling value per point in [0, 1] (1: pure RK row, 0: pure FE row).
        rk_tables_for_points: :class:`fecrk.meshfree.rk.RKTables` (or an (offsets, nodes, psi, dpsi_dX)
            tuple) at the centroids of ``points`` (:func:`cell_centroids`), in the same order.

    Returns:
        (offsets int64 (P+1,), nodes int64, psi, dpsi_dX (nnz, 3), volume0 (P,) exact reference
        cell volumes (m^3)).
    """
    cells = np.ascontiguousarray(cells)
    X = np.ascontiguousarray(X, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.int64)
    R = np.ascontiguousarray(np.broadcast_to(np.asarray(R, dtype=np.float64), points.shape))
    if not np.all(np.isfinite(R) & (R >= 0.0) & (R <= 1.0)):
        bad = int(np.flatnonzero(~(np.isfinite(R) & (R >= 0.0) & (R <= 1.0)))[0])
        raise ValueError(f"R must be in [0, 1]; point {points[bad]} has R = {R[bad]!r}")
    t = rk_tables_for_points
    if hasattr(t, "offsets"):
        rk_off, rk_nodes, rk_psi, rk_dpsi = t.offsets, t.nodes, t.psi, t.dpsi_dX
    else:
        rk_off, rk_nodes, rk_psi, rk_dpsi = t[:4]
    rk_off = np.ascontiguousarray(rk_off, dtype=np.int64)
    if len(rk_off) != len(points) + 1:
        raise ValueError(f"rk tables have {len(rk_off) - 1} rows for {len(points)} points")
    size = int(rk_off[-1]) + 8 * len(points)
    offsets = np.zeros(len(points) + 1, dtype=np.int64)
    nodes = np.empty(size, dtype=np.int64)
    psi = np.empty(size)
    dpsi = np.empty((size, 3))
    volume0 = np.empty(len(points))
    _build_tables(cells, X, points, R, rk_off, np.ascontiguousarray(rk_nodes, dtype=np.int64),
                  np.ascontiguousarray(rk_psi, dtype=np.float64),
                  np.ascontiguousarray(rk_dpsi, dtype=np.float64), offsets, nodes, psi, dpsi, volume0)
    if not np.all(volume0 > 0.0):
        bad = int(np.flatnonzero(~(volume0 > 0.0))[0])
        raise ValueError(f"cell {points[bad]} has non-positive reference volume {volume0[bad]!r}")
    nnz = int(offsets[-1])
    return offsets, nodes[:nnz].copy(), psi[:nnz].copy(), dpsi[:nnz].copy(), volume0
