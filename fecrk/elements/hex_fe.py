"""Internal-force assembly of the FE points: one Gauss point per cell, calling the material update.

Per point and step: mid-step velocity gradient, Hughes-Winget rotation of the stress (objective
Jaumann rate integrated with an exactly orthogonal rotation), material update, bulk viscosity, then
``f_int = B^T (sigma - q I) V`` at the end-of-step geometry plus Flanagan-Belytschko viscous hourglass
forces, the point's stable time step and the energy increments.

The loop runs in SIMD batches of :data:`BATCH` cells (see the comment above it): the arithmetic of
the operators of :mod:`fecrk.elements.hex_ops`, written out so that LLVM vectorises it across cells, between
scalar gathers, material calls and scatters. Results equal one point at a time, bit for bit.

Kernels take flat arrays grouped in tuples (DOLFINx custom-assembler style):
``geometry = (cells, x, v)``, ``state = (stress, history, wave_modulus, volume, volume0, memory)``,
``materials = (point_part, kinds, params, density)``,
``controls = (dt, hourglass_coefficient, bulk_quadratic, bulk_linear, check_corners)``.
"""
from __future__ import annotations

import numba
import numpy as np

from fecrk.elements.hex_ops import (cbrt_s, inverse_butterfly_t, jacobian_surely_positive_i, max_face_area_i,
                                    min_corner_jacobian_t, velocity_gradient_i, volume_derivatives_i, walsh_forward_t)
from fecrk.contributors import NO_LIMIT, ForceContributor
from fecrk.exact_sum import deposit
from fecrk.jit import StepKernel, simd_batch
from fecrk.materials.base import KIND_ELASTIC, KIND_KCC
from fecrk.materials.elastic import P_LAMBDA, P_MU
from fecrk.materials.dispatch import material_update
from fecrk.materials.kcc_batch import KB_E, KB_KFAIL, KB_LEN, KB_MOD, KB_S, KCC_ROWS
from fecrk.materials.kcc_batch import LANES as KCC_LANES
from fecrk.materials.kcc_batch import batch_ready as kcc_batch_ready
from fecrk.materials.kcc_batch import kcc_batch_update
from fecrk.state import PointState

FAIL_NONE = 0
FAIL_VOLUME = 1      # non-positive 1-point volume
FAIL_CORNER = 2      # a corner Jacobian turned non-positive (inverted cell)
FAIL_MATERIAL = 3    # material update returned a non-finite stress or modulus
FAIL_MESSAGES = {FAIL_VOLUME: "non-positive cell volume (element inverted)",
                 FAIL_CORNER: "non-positive corner Jacobian (element inverted at a corner)",
                 FAIL_MATERIAL: "material update gave a non-finite stress or modulus"}


@numba.njit(cache=True)
def rotate_stress(s, w23, w31, w12):
    """Rotate Voigt stress ``s`` in place by Q = (I - A)^-1 (I + A), A = skew(W dt)/2.

    ``(w23, w31, w12)`` is the axial vector of the spin increment ``W dt``. Q is the Cayley
    transform of A, orthogonal to round-off, so invariants are preserved exactly.
    """
    r = rotate_stress_t(s[0], s[1], s[2], s[3], s[4], s[5], w23, w31, w12)
    for i in range(6):
        s[i] = r[i]


@numba.njit(cache=True)
def point_time_step(vol, area, modulus, rho, tr_d, bulk_quadratic, bulk_linear):
    """Stable time step of a hexahedral point: L / (Q + sqrt(Q^2 + c^2)), L = V / A_max (s)."""
    length = vol / area
    c = np.sqrt(max(modulus, 0.0) / rho)
    qb = 0.0
    if tr_d < 0.0:
        qb = bulk_linear * c + bulk_quadratic * length * abs(tr_d)
    return length / (qb + np.sqrt(qb * qb + c * c))


# ---- The FE point loop in SIMD batches -----------------------------------------------------------
#
# Cells are processed BATCH at a time in a structure-of-arrays scratch ``w`` (one row of BATCH doubles
# per quantity, row r of cell c at w[r * BATCH + c]). Gathers, the material call and the scatter are
# scalar loops; the two arithmetic phases (kinematics, forces) are loops over the batch that LLVM
# vectorises (4 cells per AVX2 instruction). Four rules keep them vectorisable: each is its own function
# with a run-time trip count, it touches no array but ``w`` (one base pointer and compile-time row
# offsets, so LLVM needs no aliasing checks), it calls only helpers small enough for LLVM to inline (a
# call that returns a tuple stops the vectoriser), and it is compiled by :func:`fecrk.jit.simd_batch`
# (no NRT reference counts: numba >= 0.57 leaves their calls in the loop until after the vectoriser).
# The arithmetic is the scalar kernel's, operation for operation, so results are bit-for-bit those of
# one point at a time.

# The batch layout below (BATCH, the ROW_* offsets, SCRATCH_SIZE) and the lane helpers are public: the
# RK/coupled family (fecrk.elements.hex_rk) runs its 8-node rows and its hourglass forces through the
# same scratch and the same SIMD phases.

#: Cells per batch (two AVX2 vectors). Smaller batches keep the scratch (7.4 KB of FE rows, 9.5 KB with the
#: K&C region of the material phase) and the batch's nodes in
#: L1 between the phases: per cell 142 / 138 / 133 / 124 ns at 64 / 32 / 16 / 8 (one process, alternating;
#: results are the same bit for bit at any size)
BATCH = 8
assert KCC_LANES == BATCH, "the K&C batch region (fecrk.materials.kcc_batch.LANES) needs the FE batch size"
ROW_X = 0          # 24 rows: x of node I, component i at ROW_X + 3 I + i (end of step)
ROW_V = 24         # 24 rows: v^{n+1/2}
ROW_S = 48         # 6 rows: stress (rotated, then updated by the material)
ROW_SR = 54        # 6 rows: rotated stress before the material update
ROW_E = 60         # 6 rows: strain increment D dt (as the material left it)
ROW_VMID = 66      # mid-step volume
ROW_LEN = 67       # mid-step element length V_mid^(1/3)
ROW_RHO = 68       # reference density
ROW_VOL0 = 69      # reference volume (0 before the first call)
ROW_MOD = 70       # P-wave modulus
ROW_LAM = 71       # Lame lambda of elastic points (fast path)
ROW_MU = 72        # shear modulus of elastic points (fast path)
ROW_MEM = 73       # 13 rows: previous hourglass generalised forces (12) and bulk pressure (1)
ROW_F = 86         # 24 rows: nodal force of node I, component i at ROW_F + 3 I + i
ROW_VOL = 110      # end-of-step volume
ROW_DT = 111       # stable time step of the point
ROW_DINT = 112     # internal work increment
ROW_POW = 113      # mean hourglass power
ROW_DBV = 114      # bulk-viscosity work increment
ROW_CERT = 115     # 1 when the Jacobian bound proves the cell uninverted
ROW_KFAIL = 116    # 1 when the mid-step volume is not positive
ROW_DTHG = 117     # the viscous hourglass limit of the stable step alone
ROW_KCC = 118      # KCC_ROWS rows: the K&C batch's region (fecrk.materials.kcc_batch), used by the material phase only
NUM_ROWS = ROW_KCC + KCC_ROWS
MATERIAL_BUFFER = NUM_ROWS * BATCH    # then 6 + 6 doubles: stress and strain increment handed to a material update
#: Length of the scratch array one kernel call needs (float64)
SCRATCH_SIZE = MATERIAL_BUFFER + 12


# Unsigned indices: numba's negative-index wrap-around on signed ones hides the access pattern from
# LLVM ("cannot identify array bounds") and the loop stays scalar.
@numba.njit(cache=True)
def lane_get(w, row, c):
    return w[numba.uint64(row * BATCH + c)]


@numba.njit(cache=True)
def lane_set(w, row, c, value):
    w[numba.uint64(row * BATCH + c)] = value


@numba.njit(cache=True)
def lane_load3(w, row, c):
    i = numba.uint64(row * BATCH + c)
    return (w[i], w[i + numba.uint64(BATCH)], w[i + numba.uint64(2 * BATCH)])


@numba.njit(cache=True)
def lane_store3(w, row, c, a, b, d):
    i = numba.uint64(row * BATCH + c)
    w[i] = a
    w[i + numba.uint64(BATCH)] = b
    w[i + numba.uint64(2 * BATCH)] = d


@numba.njit(cache=True)
def _mid_t(a, h, b):
    """a - h b of 3-tuples (the mid-step geometry A - dt/2 Bv)."""
    return (a[0] - h * b[0], a[1] - h * b[1], a[2] - h * b[2])


@numba.njit(cache=True)
def _gather_nodes(points, k0, nb, cells, x, v, w):
    """Scalar gather of the x and v of the cells of points[k0:k0+nb] into rows ROW_X and ROW_V."""
    step = numba.uint64(BATCH)
    for c in range(nb):
        p = numba.uint64(points[k0 + c])
        row = numba.uint64(ROW_X * BATCH + c)
        for node in range(8):
            n = numba.uint64(cells[p, numba.uint64(node)])
            w[row] = x[n, numba.uint64(0)]
            w[row + step] = x[n, numba.uint64(1)]
            w[row + numba.uint64(2 * BATCH)] = x[n, numba.uint64(2)]
            w[row + numba.uint64((ROW_V - ROW_X) * BATCH)] = v[n, numba.uint64(0)]
            w[row + numba.uint64((ROW_V - ROW_X + 1) * BATCH)] = v[n, numba.uint64(1)]
            w[row + numba.uint64((ROW_V - ROW_X + 2) * BATCH)] = v[n, numba.uint64(2)]
            row += numba.uint64(3 * BATCH)


@numba.njit(cache=True)
def _gather(points, k0, nb, cells, x, v, stress, wave_modulus, volume0, memory, point_part, kinds, params,
            density, w):
    """Scalar gather of batch points[k0:k0+nb] into ``w``; True when every point is linear elastic."""
    all_elastic = True
    _gather_nodes(points, k0, nb, cells, x, v, w)
    for c in range(nb):
        p = numba.uint64(points[k0 + c])
        for i in range(6):
            lane_set(w, ROW_S + i, c, stress[p, numba.uint64(i)])
        for i in range(13):
            lane_set(w, ROW_MEM + i, c, memory[p, numba.uint64(i)])
        part = point_part[p]
        w[ROW_RHO * BATCH + c] = density[part]
        w[ROW_VOL0 * BATCH + c] = volume0[p]
        w[ROW_MOD * BATCH + c] = wave_modulus[p]
        w[ROW_KFAIL * BATCH + c] = 0.0
        if kinds[part] == KIND_ELASTIC:
            w[ROW_LAM * BATCH + c] = params[part, P_LAMBDA]
            w[ROW_MU * BATCH + c] = params[part, P_MU]
        else:
            all_elastic = False
    return all_elastic


@numba.njit(cache=True, inline="always")
def _walsh_rows(w, c, row):
    """Walsh transform of the 8 nodal 3-vectors of lane ``c`` in rows ``row .. row + 23`` (positions or velocities)."""
    return walsh_forward_t(lane_load3(w, row, c), lane_load3(w, row + 3, c), lane_load3(w, row + 6, c),
                           lane_load3(w, row + 9, c), lane_load3(w, row + 12, c), lane_load3(w, row + 15, c),
                           lane_load3(w, row + 18, c), lane_load3(w, row + 21, c))


@numba.njit(cache=True, inline="always")
def stress_work_density(r, s, e):
    """Trapezoidal stress work per unit volume (J/m^3), ``(r + s) / 2 : e``, of the stresses before (``r``)
    and after (``s``) the material update and the strain increment ``e`` (Voigt 6-tuples, engineering
    shear counted twice)."""
    r0, r1, r2, r3, r4, r5 = r
    s0, s1, s2, s3, s4, s5 = s
    e0, e1, e2, e3, e4, e5 = e
    return 0.5 * ((r0 + s0) * e0 + (r1 + s1) * e1 + (r2 + s2) * e2
                  + 2.0 * ((r3 + s3) * e3 + (r4 + s4) * e4 + (r5 + s5) * e5))


@numba.njit(cache=True, inline="always")
def bulk_pressure(rho_mid, elem_length, wave_speed, tr_d, bulk_quadratic, bulk_linear):
    """Artificial bulk-viscosity pressure (Pa) of a compressing point (``tr_d < 0``; LS-DYNA's form):
    ``rho l (C0 l tr_d^2 - C1 c tr_d)``; the caller uses it only when ``tr_d < 0``."""
    return rho_mid * elem_length * (bulk_quadratic * elem_length * tr_d * tr_d - bulk_linear * wave_speed * tr_d)


@numba.njit(cache=True, inline="always")
def work_and_bulk_viscosity(w, c, dt, bulk_quadratic, bulk_linear):
    """Internal-work and bulk-viscosity increments of lane ``c`` over the step (from rows ROW_S, ROW_SR, ROW_E,
    ROW_VMID, ROW_LEN, ROW_RHO, ROW_VOL0, ROW_MOD); keeps the new bulk pressure in row ROW_MEM + 12.

    Returns (q (Pa), tr_d (1/s), work increment (J), bulk-viscosity work increment (J)). The first call
    (dt = 0) runs on neutral rows (:func:`unstrained_rows`): tr_d = 0 and q keeps its old value, so that
    no tuple has to cross a branch (a phi of tuples stops the vectoriser). Inlined into SIMD loops.
    """
    strained = dt > 0.0
    dt_divisor = dt if strained else 1.0
    rho = lane_get(w, ROW_RHO, c)
    v0 = lane_get(w, ROW_VOL0, c)
    modulus = lane_get(w, ROW_MOD, c)
    s0, s1, s2 = lane_load3(w, ROW_S, c)
    s3, s4, s5 = lane_load3(w, ROW_S + 3, c)
    r0, r1, r2 = lane_load3(w, ROW_SR, c)
    r3, r4, r5 = lane_load3(w, ROW_SR + 3, c)
    e0, e1, e2 = lane_load3(w, ROW_E, c)
    e3, e4, e5 = lane_load3(w, ROW_E + 3, c)
    vol_mid = lane_get(w, ROW_VMID, c)
    elem_length = lane_get(w, ROW_LEN, c)
    de = stress_work_density((r0, r1, r2, r3, r4, r5), (s0, s1, s2, s3, s4, s5), (e0, e1, e2, e3, e4, e5))
    tr_d = (e0 + e1 + e2) / dt_divisor
    rho_mid = rho * v0 / vol_mid if v0 > 0.0 else rho      # current density (v0 = 0 before the first call)
    cq = np.sqrt(modulus / rho)
    q_comp = bulk_pressure(rho_mid, elem_length, cq, tr_d, bulk_quadratic, bulk_linear)
    q = q_comp if tr_d < 0.0 else 0.0
    q_old = lane_get(w, ROW_MEM + 12, c)
    lane_set(w, ROW_MEM + 12, c, q if strained else q_old)
    return q, tr_d, de * vol_mid, -0.5 * (q_old + q) * tr_d * dt * vol_mid


@numba.njit(cache=True, inline="always")
def strain_and_rotation(w, c, L, dt, vol_mid):
    """From the mid-step velocity gradient ``L`` (row-major 9-tuple, 1/s) of lane ``c``: the strain
    increment D dt into rows ROW_E, the Hughes-Winget rotation of the stress in rows ROW_S (also kept in ROW_SR),
    the mid-step volume and length, and the failure flag of a non-positive volume. Inlined into SIMD loops."""
    L00, L01, L02, L10, L11, L12, L20, L21, L22 = L
    lane_store3(w, ROW_E, c, L00 * dt, L11 * dt, L22 * dt)
    lane_store3(w, ROW_E + 3, c, 0.5 * (L01 + L10) * dt, 0.5 * (L12 + L21) * dt, 0.5 * (L20 + L02) * dt)
    s00, s11, s22 = lane_load3(w, ROW_S, c)
    s01, s12, s20 = lane_load3(w, ROW_S + 3, c)
    r = rotate_stress_t(s00, s11, s22, s01, s12, s20, 0.5 * (L21 - L12) * dt, 0.5 * (L02 - L20) * dt,
                        0.5 * (L10 - L01) * dt)
    lane_store3(w, ROW_S, c, r[0], r[1], r[2])
    lane_store3(w, ROW_S + 3, c, r[3], r[4], r[5])
    lane_store3(w, ROW_SR, c, r[0], r[1], r[2])
    lane_store3(w, ROW_SR + 3, c, r[3], r[4], r[5])
    lane_set(w, ROW_VMID, c, vol_mid)
    lane_set(w, ROW_LEN, c, cbrt_s(vol_mid))
    lane_set(w, ROW_KFAIL, c, 0.0 if vol_mid > 0.0 else 1.0)


@simd_batch
def _kinematics(w, nb, dt):
    """SIMD: mid-step volume and velocity gradient, strain increment, Hughes-Winget rotation of the stress."""
    hdt = 0.5 * dt
    for c in range(nb):
        A0, A1, A2, A3, A4, A5, A6, A7 = _walsh_rows(w, c, ROW_X)
        B0, B1, B2, B3, B4, B5, B6, B7 = _walsh_rows(w, c, ROW_V)
        M1 = _mid_t(A1, hdt, B1)
        M2 = _mid_t(A2, hdt, B2)
        M3 = _mid_t(A3, hdt, B3)
        M4 = _mid_t(A4, hdt, B4)
        M5 = _mid_t(A5, hdt, B5)
        M6 = _mid_t(A6, hdt, B6)
        G1, G2, G3, G4, G5, G6, vol_mid = volume_derivatives_i(M1, M2, M3, M4, M5, M6)
        (L00, L01, L02), (L10, L11, L12), (L20, L21, L22) = velocity_gradient_i(B1, B2, B3, B4, B5, B6,
                                                                               G1, G2, G3, G4, G5, G6, vol_mid)
        strain_and_rotation(w, c, (L00, L01, L02, L10, L11, L12, L20, L21, L22), dt, vol_mid)


@numba.njit(cache=True)
def unstrained_rows(w, nb):
    """Neutral kinematics rows for the first call (dt = 0): no strain, unit mid-step volume and length."""
    for c in range(nb):
        for i in range(6):
            lane_set(w, ROW_E + i, c, 0.0)
            lane_set(w, ROW_SR + i, c, lane_get(w, ROW_S + i, c))
        lane_set(w, ROW_VMID, c, 1.0)
        lane_set(w, ROW_LEN, c, 1.0)


@simd_batch
def elastic_batch(w, nb):
    """SIMD Hooke increment of :func:`fecrk.materials.elastic.elastic_update` for an all-elastic batch."""
    for c in range(nb):
        lam = lane_get(w, ROW_LAM, c)
        mu = lane_get(w, ROW_MU, c)
        e0, e1, e2 = lane_load3(w, ROW_E, c)
        e3, e4, e5 = lane_load3(w, ROW_E + 3, c)
        tr = e0 + e1 + e2
        s0, s1, s2 = lane_load3(w, ROW_S, c)
        s3, s4, s5 = lane_load3(w, ROW_S + 3, c)
        lane_store3(w, ROW_S, c, s0 + (lam * tr + 2.0 * mu * e0), s1 + (lam * tr + 2.0 * mu * e1),
             s2 + (lam * tr + 2.0 * mu * e2))
        lane_store3(w, ROW_S + 3, c, s3 + 2.0 * mu * e3, s4 + 2.0 * mu * e4, s5 + 2.0 * mu * e5)
        lane_set(w, ROW_MOD, c, lam + 2.0 * mu)


@simd_batch
def _kcc_rows_in(w, nb):
    """SIMD: the rows the K&C batch reads, copied into its region (stress, strain increment, length, flags)."""
    for c in range(nb):
        for i in range(6):
            lane_set(w, ROW_KCC + KB_S + i, c, lane_get(w, ROW_S + i, c))
            lane_set(w, ROW_KCC + KB_E + i, c, lane_get(w, ROW_E + i, c))
        lane_set(w, ROW_KCC + KB_LEN, c, lane_get(w, ROW_LEN, c))
        lane_set(w, ROW_KCC + KB_KFAIL, c, lane_get(w, ROW_KFAIL, c))
        lane_set(w, ROW_KCC + KB_MOD, c, lane_get(w, ROW_MOD, c))


@simd_batch
def _kcc_rows_out(w, nb):
    """SIMD: the K&C batch's stress and modulus back into the FE rows."""
    for c in range(nb):
        for i in range(6):
            lane_set(w, ROW_S + i, c, lane_get(w, ROW_KCC + KB_S + i, c))
        lane_set(w, ROW_MOD, c, lane_get(w, ROW_KCC + KB_MOD, c))


@numba.njit(cache=True)
def materials_batch(points, k0, nb, point_part, kinds, params, history, dt, w, sbuf, dbuf):
    """Material calls of a batch: a batch of one K&C part (rate effects off) through the K&C batch update
    (elastic screen in SIMD lanes, fecrk.materials.kcc_batch), any other point by point through the
    dispatch (any model); skips failed points."""
    if kcc_batch_ready(points, k0, nb, point_part, kinds, params, KIND_KCC):
        _kcc_rows_in(w, nb)
        kcc_batch_update(w[ROW_KCC * BATCH:(ROW_KCC + KCC_ROWS) * BATCH], nb, params[point_part[points[k0]]],
                         history, points, k0, dt, sbuf, dbuf)
        _kcc_rows_out(w, nb)
        return
    for c in range(nb):
        if w[ROW_KFAIL * BATCH + c] != 0.0:
            continue
        p = points[k0 + c]
        part = point_part[p]
        for i in range(6):
            sbuf[i] = w[(ROW_S + i) * BATCH + c]
            dbuf[i] = w[(ROW_E + i) * BATCH + c]
        modulus = material_update(kinds[part], params[part], sbuf, history[p], dbuf, dt, w[ROW_LEN * BATCH + c])
        for i in range(6):
            w[(ROW_S + i) * BATCH + c] = sbuf[i]
            w[(ROW_E + i) * BATCH + c] = dbuf[i]
        w[ROW_MOD * BATCH + c] = modulus


@simd_batch
def _forces_batch(w, nb, dt, hourglass, bulk_quadratic, bulk_linear):
    """SIMD: work increments and bulk viscosity, end-of-step geometry, FB hourglass forces, nodal forces,
    the Jacobian bound and the point's stable time step."""
    for c in range(nb):
        A0, A1, A2, A3, A4, A5, A6, A7 = _walsh_rows(w, c, ROW_X)
        B0, B1, B2, B3, B4, B5, B6, B7 = _walsh_rows(w, c, ROW_V)
        rho = lane_get(w, ROW_RHO, c)
        v0 = lane_get(w, ROW_VOL0, c)
        modulus = lane_get(w, ROW_MOD, c)
        s0, s1, s2 = lane_load3(w, ROW_S, c)
        s3, s4, s5 = lane_load3(w, ROW_S + 3, c)
        # work and bulk viscosity of the step (all zero on the first call, dt = 0: see unstrained_rows)
        q, tr_d, d_int, d_bv = work_and_bulk_viscosity(w, c, dt, bulk_quadratic, bulk_linear)
        # end-of-step dV/dA and the exact volume
        G1, G2, G3, G4, G5, G6, vol = volume_derivatives_i(A1, A2, A3, A4, A5, A6)
        lane_set(w, ROW_CERT, c, 1.0 if jacobian_surely_positive_i(A1, A2, A3, A4, A5, A6, A7) else 0.0)
        c_wave = np.sqrt(modulus / rho)
        # F_k = M G_k (+ a_h q_k for k >= 4), M = sigma - qI - h sum q_k (x) A_k
        m00 = s0 - q
        m11 = s1 - q
        m22 = s2 - q
        m01 = s3
        m10 = m01
        m12 = s4
        m21 = m12
        m02 = s5
        m20 = m02
        power, dt_hg = _hourglass_nodal(w, c, (A1, A2, A3, A4, A5, A6, A7), (B1, B2, B3, B4, B5, B6, B7),
                                        (G1, G2, G3, G4, G5, G6), vol, rho, v0, c_wave, hourglass, dt,
                                        (m00, m01, m02, m10, m11, m12, m20, m21, m22))
        # stable step: L = V / A_max
        length = vol / max_face_area_i(A1, A2, A3, A4, A5, A6)
        c_dt = c_wave if modulus >= 0.0 else 0.0
        qb = bulk_linear * c_dt + bulk_quadratic * length * abs(tr_d) if tr_d < 0.0 else 0.0
        dt_p = length / (qb + np.sqrt(qb * qb + c_dt * c_dt))
        lane_set(w, ROW_DT, c, dt_p if dt_p < dt_hg else dt_hg)
        lane_set(w, ROW_DTHG, c, dt_hg)
        lane_set(w, ROW_VOL, c, vol)
        lane_set(w, ROW_DINT, c, d_int)
        lane_set(w, ROW_POW, c, power)
        lane_set(w, ROW_DBV, c, d_bv)


@simd_batch
def hourglass_forces_batch(w, nb, hourglass, dt):
    """SIMD: the FB viscous hourglass forces alone of the cells in rows ROW_X, ROW_V (an RK point's cell: its
    stress acts through the RK row). Rows ROW_F get the nodal forces, ROW_MEM the new generalised forces, ROW_VOL
    the cell volume, ROW_POW the mean power and ROW_DTHG the viscous step limit. The arithmetic of
    :func:`_forces_batch` with zero stress, so the same results bit for bit."""
    for c in range(nb):
        A0, A1, A2, A3, A4, A5, A6, A7 = _walsh_rows(w, c, ROW_X)
        B0, B1, B2, B3, B4, B5, B6, B7 = _walsh_rows(w, c, ROW_V)
        G1, G2, G3, G4, G5, G6, vol = volume_derivatives_i(A1, A2, A3, A4, A5, A6)
        rho = lane_get(w, ROW_RHO, c)
        c_wave = np.sqrt(lane_get(w, ROW_MOD, c) / rho)
        power, dt_hg = _hourglass_nodal(w, c, (A1, A2, A3, A4, A5, A6, A7), (B1, B2, B3, B4, B5, B6, B7),
                                        (G1, G2, G3, G4, G5, G6), vol, rho, lane_get(w, ROW_VOL0, c), c_wave,
                                        hourglass, dt,
                                        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        lane_set(w, ROW_VOL, c, vol)
        lane_set(w, ROW_POW, c, power)
        lane_set(w, ROW_DTHG, c, dt_hg)


@numba.njit(cache=True, inline="always")
def _hourglass_nodal(w, c, A, B, G, vol, rho, v0, c_wave, hourglass, dt, M):
    """FB hourglass forces of cell lane ``c`` and its nodal forces, the inverse transform of
    F_k = M G_k (+ H_k for k >= 4) with M = (the given M) - (1 / V) sum_k H_k (x) A_k, into rows ROW_F.

    ``hourglass`` is the signed kernel coefficient of :func:`hourglass_kernel_coefficient`: >= 0 the
    viscous form ``H_k = a_h q_k``, ``a_h = qh rho c V^(2/3) / 4``; < 0 the stiffness form with qh = |hourglass|,
    ``H_k += kappa q_k dt`` (the previous H_k turned with the cell's spin), ``kappa = qh rho c^2 V^(1/3) / 4``.
    The given M is sigma - qI for an FE point and zero for an RK point's cell (hourglass alone). Keeps
    the new generalised forces in rows ROW_MEM; returns (mean hourglass power (W), hourglass dt limit (s)).
    ``A`` = (A1..A7), ``B`` = (B1..B7) are the Walsh transforms of the positions and velocities, ``G`` =
    (G1..G6) = dV/dA_k, ``M`` a row-major 9-tuple. Inlined by numba into the SIMD batch loops (a plain
    call would stop the vectoriser; more than 30 arguments would stop numba's inliner).
    """
    A1, A2, A3, A4, A5, A6, A7 = A
    B1, B2, B3, B4, B5, B6, B7 = B
    G1, G2, G3, G4, G5, G6 = G
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = M
    # hourglass (a_h = 0 switches it off): rates q_k = Bv_k - (grad v) A_k at the end-of-step geometry
    L0, L1, L2 = velocity_gradient_i(B1, B2, B3, B4, B5, B6, G1, G2, G3, G4, G5, G6, vol)
    rho_cur = rho * v0 / vol if v0 > 0.0 else rho
    vol_length = cbrt_s(vol)
    q4 = _hourglass_rate(A4, B4, L0, L1, L2)
    q5 = _hourglass_rate(A5, B5, L0, L1, L2)
    q6 = _hourglass_rate(A6, B6, L0, L1, L2)
    q7 = _hourglass_rate(A7, B7, L0, L1, L2)
    if hourglass >= 0.0:
        # viscous (the paper's): the generalised forces are a_h q_k; M's correction h q_k (x) A_k, h = a_h / V
        a_h = 0.25 * hourglass * rho_cur * c_wave * (vol_length * vol_length)
        h = a_h / vol
        H4 = (a_h * q4[0], a_h * q4[1], a_h * q4[2])
        H5 = (a_h * q5[0], a_h * q5[1], a_h * q5[2])
        H6 = (a_h * q6[0], a_h * q6[1], a_h * q6[2])
        H7 = (a_h * q7[0], a_h * q7[1], a_h * q7[2])
        r4, r5, r6, r7 = q4, q5, q6, q7
        dt_hg = rho_cur * vol / (32.0 * a_h) if a_h > 0.0 else np.inf
    else:
        # stiffness: the generalised forces integrate kappa q_k, turned with the spin W = skew(grad v);
        # the mode's mass rho V / 64 (the viscous limit's) gives the limit 2 sqrt(m / kappa)
        kappa = -0.25 * hourglass * rho_cur * (c_wave * c_wave) * vol_length
        kdt = kappa * dt
        w01 = 0.5 * (L0[1] - L1[0]) * dt
        w02 = 0.5 * (L0[2] - L2[0]) * dt
        w12 = 0.5 * (L1[2] - L2[1]) * dt
        H4 = _stiffness_update(w, c, 0, q4, kdt, w01, w02, w12)
        H5 = _stiffness_update(w, c, 3, q5, kdt, w01, w02, w12)
        H6 = _stiffness_update(w, c, 6, q6, kdt, w01, w02, w12)
        H7 = _stiffness_update(w, c, 9, q7, kdt, w01, w02, w12)
        h = 1.0 / vol
        r4, r5, r6, r7 = H4, H5, H6, H7
        dt_hg = 0.25 * np.sqrt(rho_cur * vol / kappa) if kappa > 0.0 else np.inf
    power = _trapezoid_rows(w, c, 0, H4, q4, 0.0)
    power = _trapezoid_rows(w, c, 3, H5, q5, power)
    power = _trapezoid_rows(w, c, 6, H6, q6, power)
    power = _trapezoid_rows(w, c, 9, H7, q7, power)
    # M -= h r_k (x) A_k (one row at a time: a 9-tuple helper would not be inlined)
    m00, m01, m02 = _m_row(m00, m01, m02, h, r4[0], A4)
    m10, m11, m12 = _m_row(m10, m11, m12, h, r4[1], A4)
    m20, m21, m22 = _m_row(m20, m21, m22, h, r4[2], A4)
    m00, m01, m02 = _m_row(m00, m01, m02, h, r5[0], A5)
    m10, m11, m12 = _m_row(m10, m11, m12, h, r5[1], A5)
    m20, m21, m22 = _m_row(m20, m21, m22, h, r5[2], A5)
    m00, m01, m02 = _m_row(m00, m01, m02, h, r6[0], A6)
    m10, m11, m12 = _m_row(m10, m11, m12, h, r6[1], A6)
    m20, m21, m22 = _m_row(m20, m21, m22, h, r6[2], A6)
    m00, m01, m02 = _m_row(m00, m01, m02, h, r7[0], A7)
    m10, m11, m12 = _m_row(m10, m11, m12, h, r7[1], A7)
    m20, m21, m22 = _m_row(m20, m21, m22, h, r7[2], A7)
    _nodal_rows(w, c, _dot3(m00, m01, m02, G1), _dot3(m00, m01, m02, G2), _dot3(m00, m01, m02, G3),
                H4[0] + _dot3(m00, m01, m02, G4), H5[0] + _dot3(m00, m01, m02, G5),
                H6[0] + _dot3(m00, m01, m02, G6), H7[0], 0)
    _nodal_rows(w, c, _dot3(m10, m11, m12, G1), _dot3(m10, m11, m12, G2), _dot3(m10, m11, m12, G3),
                H4[1] + _dot3(m10, m11, m12, G4), H5[1] + _dot3(m10, m11, m12, G5),
                H6[1] + _dot3(m10, m11, m12, G6), H7[1], 1)
    _nodal_rows(w, c, _dot3(m20, m21, m22, G1), _dot3(m20, m21, m22, G2), _dot3(m20, m21, m22, G3),
                H4[2] + _dot3(m20, m21, m22, G4), H5[2] + _dot3(m20, m21, m22, G5),
                H6[2] + _dot3(m20, m21, m22, G6), H7[2], 2)
    return power, dt_hg


def hourglass_kernel_coefficient(coefficient: float, form: str = "viscous") -> float:
    """The signed coefficient the kernels take: qh for the viscous form, -qh for the stiffness form."""
    if form not in ("viscous", "stiffness"):
        raise ValueError(f"hourglass_form = {form!r} is outside the allowed range {{viscous, stiffness}}")
    return float(coefficient) if form == "viscous" else -float(coefficient)


@numba.njit(cache=True)
def _nodal_rows(w, c, f1, f2, f3, f4, f5, f6, f7, comp):
    """Component ``comp`` of the eight nodal forces, the inverse transform of (0, F_1..F_7), into rows ROW_F."""
    b0, b1, b2, b3 = inverse_butterfly_t(0.0 - f3, f2 - f4, f1 - f5, f6 - f7)
    lane_set(w, ROW_F + comp, c, b0)
    lane_set(w, ROW_F + 3 + comp, c, b1)
    lane_set(w, ROW_F + 6 + comp, c, b2)
    lane_set(w, ROW_F + 9 + comp, c, b3)
    t4, t5, t6, t7 = inverse_butterfly_t(0.0 + f3, f2 + f4, f1 + f5, f6 + f7)
    lane_set(w, ROW_F + 12 + comp, c, t4)
    lane_set(w, ROW_F + 15 + comp, c, t5)
    lane_set(w, ROW_F + 18 + comp, c, t6)
    lane_set(w, ROW_F + 21 + comp, c, t7)


@numba.njit(cache=True)
def _m_row(m0, m1, m2, h, qi, Ak):
    """Row i of M -= h q_k (x) A_k."""
    return (m0 - h * qi * Ak[0], m1 - h * qi * Ak[1], m2 - h * qi * Ak[2])


@numba.njit(cache=True)
def _dot3(a, b, d, G):
    return a * G[0] + b * G[1] + d * G[2]


@numba.njit(cache=True)
def _trapezoid_rows(w, c, j, Hk, qk, power):
    """Mean hourglass power of mode rows ROW_MEM + j..j+2, ``(H^old + H^new) . q / 2`` added to ``power`` (W);
    stores H^new. H^old acted during the step just taken with the velocities q now measured, so the pair
    is the trapezoidal work of the hourglass forces (exact in the central-difference energy balance)."""
    r0 = numba.uint64((ROW_MEM + j) * BATCH + c)
    r1 = r0 + numba.uint64(BATCH)
    r2 = r1 + numba.uint64(BATCH)
    power += 0.5 * (w[r0] + Hk[0]) * qk[0]
    power += 0.5 * (w[r1] + Hk[1]) * qk[1]
    power += 0.5 * (w[r2] + Hk[2]) * qk[2]
    w[r0] = Hk[0]
    w[r1] = Hk[1]
    w[r2] = Hk[2]
    return power


@numba.njit(cache=True)
def _stiffness_update(w, c, j, qk, kdt, w01, w02, w12):
    """Stiffness-form generalised force of mode rows ROW_MEM + j..j+2: the previous one turned by the spin
    increment (first order, skew entries w01 w02 w12 of W dt), plus kappa dt q_k."""
    r0 = numba.uint64((ROW_MEM + j) * BATCH + c)
    h0 = w[r0]
    h1 = w[r0 + numba.uint64(BATCH)]
    h2 = w[r0 + numba.uint64(2 * BATCH)]
    return (h0 + w01 * h1 + w02 * h2 + kdt * qk[0],
            h1 - w01 * h0 + w12 * h2 + kdt * qk[1],
            h2 - w02 * h0 - w12 * h1 + kdt * qk[2])


@numba.njit(cache=True)
def _corner_jacobian(x, cells, p):
    """:func:`fecrk.elements.hex_ops.min_corner_jacobian_t` of cell ``p`` read from the node array."""
    n0, n1, n2, n3 = cells[p, 0], cells[p, 1], cells[p, 2], cells[p, 3]
    n4, n5, n6, n7 = cells[p, 4], cells[p, 5], cells[p, 6], cells[p, 7]
    return min_corner_jacobian_t((x[n0, 0], x[n0, 1], x[n0, 2]), (x[n1, 0], x[n1, 1], x[n1, 2]),
                                 (x[n2, 0], x[n2, 1], x[n2, 2]), (x[n3, 0], x[n3, 1], x[n3, 2]),
                                 (x[n4, 0], x[n4, 1], x[n4, 2]), (x[n5, 0], x[n5, 1], x[n5, 2]),
                                 (x[n6, 0], x[n6, 1], x[n6, 2]), (x[n7, 0], x[n7, 1], x[n7, 2]))


@numba.njit(cache=True)
def _fe_range(points, start, stop, geometry, state, materials, controls, fout, scatter, w):
    """The FE point loop over ``points[start:stop]`` in SIMD batches of :data:`BATCH` cells.

    Per point: the mid-step velocity gradient, Hughes-Winget rotation, material update, bulk
    viscosity, then ``f_int = B^T (sigma - q I) V`` at the end-of-step geometry plus FB viscous
    hourglass forces, the stable time step and the energy increments (the arithmetic of
    :func:`fecrk.elements.hex_ops.volume_derivatives_t` and friends, operation for operation). ``w`` is scratch
    of :data:`SCRATCH_SIZE` float64. Nodal forces are added into ``fout[cells[p, I]]`` when
    ``scatter``, else written to ``fout[8 k + I]`` for the k-th point of ``points``.

    Densities are current (rho0 V0 / V; the reference density while ``volume0[p]`` is 0, i.e. before
    the first call). ``memory[p]`` keeps the hourglass generalised forces H_k = a_h q_k (12 values)
    and the bulk-viscosity pressure (1 value) of the previous call, so that their dissipation is
    accounted as ``(f^n + f^{n+1}) / 2 . dx``, the trapezoidal work that central differences conserve.
    Failures are reported for the first failing point in the order of ``points``; points before it
    are fully updated. Returns (e_int, e_hourglass, e_bulk, dt_min, dt_point, fail_point, fail_code).
    """
    cells, x, v = geometry
    stress, history, wave_modulus, volume, volume0, memory = state
    point_part, kinds, params, density = materials
    dt, hourglass, bulk_quadratic, bulk_linear, check_corners = controls
    sbuf = w[MATERIAL_BUFFER:MATERIAL_BUFFER + 6]           # views: the loop allocates nothing
    dbuf = w[MATERIAL_BUFFER + 6:MATERIAL_BUFFER + 12]
    e_int = 0.0
    e_hg = 0.0
    e_bv = 0.0
    dt_min = np.inf
    dt_point = -1
    for k0 in range(start, stop, BATCH):
        nb = min(BATCH, stop - k0)
        all_elastic = _gather(points, k0, nb, cells, x, v, stress, wave_modulus, volume0, memory, point_part,
                              kinds, params, density, w)
        if dt > 0.0:
            _kinematics(w, nb, dt)
            if all_elastic:
                elastic_batch(w, nb)
            else:
                materials_batch(points, k0, nb, point_part, kinds, params, history, dt, w, sbuf, dbuf)
        else:
            unstrained_rows(w, nb)
        _forces_batch(w, nb, dt, hourglass, bulk_quadratic, bulk_linear)
        for c in range(nb):
            k = k0 + c
            p = points[k]
            if w[ROW_KFAIL * BATCH + c] != 0.0:
                return e_int, e_hg, e_bv, dt_min, dt_point, p, FAIL_VOLUME
            if dt > 0.0:
                modulus = w[ROW_MOD * BATCH + c]
                if not (np.isfinite(modulus) and modulus > 0.0
                        and np.isfinite(w[ROW_S * BATCH + c] + w[(ROW_S + 1) * BATCH + c])):
                    return e_int, e_hg, e_bv, dt_min, dt_point, p, FAIL_MATERIAL
            if not w[ROW_VOL * BATCH + c] > 0.0:
                return e_int, e_hg, e_bv, dt_min, dt_point, p, FAIL_VOLUME
            if check_corners and w[ROW_CERT * BATCH + c] == 0.0 and _corner_jacobian(x, cells, p) <= 0.0:
                return e_int, e_hg, e_bv, dt_min, dt_point, p, FAIL_CORNER
            pu = numba.uint64(p)
            for i in range(6):
                stress[pu, numba.uint64(i)] = lane_get(w, ROW_S + i, c)
            for i in range(13):
                memory[pu, numba.uint64(i)] = lane_get(w, ROW_MEM + i, c)
            wave_modulus[pu] = lane_get(w, ROW_MOD, c)
            volume[pu] = lane_get(w, ROW_VOL, c)
            row = numba.uint64(ROW_F * BATCH + c)
            step = numba.uint64(BATCH)
            step2 = numba.uint64(2 * BATCH)
            step3 = numba.uint64(3 * BATCH)
            if scatter:
                for node in range(8):
                    n = numba.uint64(cells[pu, numba.uint64(node)])
                    deposit(fout, n, numba.uint64(0), w[row], 3)
                    deposit(fout, n, numba.uint64(1), w[row + step], 3)
                    deposit(fout, n, numba.uint64(2), w[row + step2], 3)
                    row += step3
            else:
                r = numba.uint64(8 * k)
                for node in range(8):
                    fout[r, numba.uint64(0)] = w[row]
                    fout[r, numba.uint64(1)] = w[row + step]
                    fout[r, numba.uint64(2)] = w[row + step2]
                    row += step3
                    r += numba.uint64(1)
            e_int += w[ROW_DINT * BATCH + c]
            e_hg += w[ROW_POW * BATCH + c] * dt
            e_bv += w[ROW_DBV * BATCH + c]
            dt_p = w[ROW_DT * BATCH + c]
            if dt_p < dt_min:
                dt_min = dt_p
                dt_point = p
    return e_int, e_hg, e_bv, dt_min, dt_point, -1, FAIL_NONE


@numba.njit(cache=True)
def hourglass_batch(points, k0, nb, cells, x, v, wave_modulus, cell_volume0, memory, point_part, density,
                    hourglass, dt, w):
    """FB viscous hourglass forces of the cells of ``points[k0:k0+nb]`` alone, in SIMD.

    For RK / coupled points (their stress acts through the RK rows, not the cell): a gather, then
    :func:`hourglass_forces_batch`, the hourglass part of :func:`_forces_batch`. ``cell_volume0`` (nb,)
    are the cells' reference volumes. Results stay in ``w``: nodal forces
    in rows ROW_F, the mean power in ROW_POW, the cell volume in ROW_VOL, the viscous step limit in ROW_DTHG and
    the new generalised forces in ROW_MEM (not written back here).
    """
    _gather_nodes(points, k0, nb, cells, x, v, w)
    for c in range(nb):
        p = points[k0 + c]
        for i in range(12):
            lane_set(w, ROW_MEM + i, c, memory[p, i])
        lane_set(w, ROW_RHO, c, density[point_part[p]])
        lane_set(w, ROW_VOL0, c, cell_volume0[c])
        lane_set(w, ROW_MOD, c, wave_modulus[p])
    hourglass_forces_batch(w, nb, hourglass, dt)


@numba.njit(cache=True)
def hourglass_cell_volume(w, lane):
    """The cell volume :func:`hourglass_batch` found for ``lane`` (m^3); not positive: no hourglass force."""
    return lane_get(w, ROW_VOL, lane)


@numba.njit(cache=True)
def hourglass_scatter(w, lane, cells, p, force, memory):
    """Add lane's hourglass forces of :func:`hourglass_batch` to the nodes of cell ``p`` and keep its new
    generalised forces in ``memory[p, :12]``; returns (mean hourglass power (W), viscous dt limit (s))."""
    row = numba.uint64(ROW_F * BATCH + lane)
    step = numba.uint64(BATCH)
    for node in range(8):
        n = cells[p, node]
        deposit(force, n, 0, w[row], 3)
        deposit(force, n, 1, w[row + step], 3)
        deposit(force, n, 2, w[row + numba.uint64(2 * BATCH)], 3)
        row += numba.uint64(3 * BATCH)
    for i in range(12):
        memory[p, i] = lane_get(w, ROW_MEM + i, lane)
    return lane_get(w, ROW_POW, lane), lane_get(w, ROW_DTHG, lane)


@numba.njit(cache=True)
def _hourglass_rate(Ak, Bk, L0, L1, L2):
    """Hourglass velocity q_k = Bv_k - (grad v) A_k of mode k (a 3-tuple)."""
    return (Bk[0] - (L0[0] * Ak[0] + L0[1] * Ak[1] + L0[2] * Ak[2]),
            Bk[1] - (L1[0] * Ak[0] + L1[1] * Ak[1] + L1[2] * Ak[2]),
            Bk[2] - (L2[0] * Ak[0] + L2[1] * Ak[1] + L2[2] * Ak[2]))


@numba.njit(cache=True, inline="always", error_model="numpy")
def _cayley_t(w23, w31, w12):
    """Q = (I - A)^-1 (I + A), A = skew(W dt)/2, as a 9-tuple (row major), from the spin increment."""
    ax = 0.5 * w23
    ay = 0.5 * w31
    az = 0.5 * w12
    k = 2.0 / (1.0 + ax * ax + ay * ay + az * az)
    return (1.0 + k * (-(ay * ay + az * az)), k * (-az + ax * ay), k * (ay + ax * az),
            k * (az + ax * ay), 1.0 + k * (-(ax * ax + az * az)), k * (-ax + ay * az),
            k * (-ay + ax * az), k * (ax + ay * az), 1.0 + k * (-(ax * ax + ay * ay)))


@numba.njit(cache=True, inline="always")
def _q_times_s_t(q, s00, s11, s22, s01, s12, s20):
    """T = Q S for a symmetric S given in Voigt order (9-tuple, row major)."""
    return (q[0] * s00 + q[1] * s01 + q[2] * s20, q[0] * s01 + q[1] * s11 + q[2] * s12,
            q[0] * s20 + q[1] * s12 + q[2] * s22,
            q[3] * s00 + q[4] * s01 + q[5] * s20, q[3] * s01 + q[4] * s11 + q[5] * s12,
            q[3] * s20 + q[4] * s12 + q[5] * s22,
            q[6] * s00 + q[7] * s01 + q[8] * s20, q[6] * s01 + q[7] * s11 + q[8] * s12,
            q[6] * s20 + q[7] * s12 + q[8] * s22)


@numba.njit(cache=True, inline="always")
def _t_times_qt_t(t, q):
    """The Voigt components of T Q^T (symmetric when T = Q S)."""
    return (t[0] * q[0] + t[1] * q[1] + t[2] * q[2],
            t[3] * q[3] + t[4] * q[4] + t[5] * q[5],
            t[6] * q[6] + t[7] * q[7] + t[8] * q[8],
            t[0] * q[3] + t[1] * q[4] + t[2] * q[5],
            t[3] * q[6] + t[4] * q[7] + t[5] * q[8],
            t[6] * q[0] + t[7] * q[1] + t[8] * q[2])


@numba.njit(cache=True, inline="always")
def rotate_stress_t(s00, s11, s22, s01, s12, s20, w23, w31, w12):
    """Scalar :func:`rotate_stress`: returns the rotated Voigt stress as a 6-tuple (Q S Q^T with the
    Cayley Q of the spin increment). numba-inlined, so that the RK loop pays no call."""
    q = _cayley_t(w23, w31, w12)
    return _t_times_qt_t(_q_times_s_t(q, s00, s11, s22, s01, s12, s20), q)


@numba.njit(cache=True)
def fe_point(p, geometry, state, materials, controls, fl):
    """One FE Gauss point (cell ``p``) through the production loop; its nodal forces go to ``fl`` (8, 3).

    For tests and single-point studies. Returns (e_int, e_hourglass, e_bulk, dt_p, fail_code).
    """
    out = fe_forces_blocks(np.array([p], dtype=np.int64), geometry, state, materials, controls, fl)
    return out[0], out[1], out[2], out[3], out[6]


@numba.njit(cache=True)
def fe_forces_blocks(points, geometry, state, materials, controls, blocks):
    """FE loop writing the k-th point's nodal forces to ``blocks[8 k: 8 k + 8]`` (no scatter)."""
    return _fe_range(points, 0, points.shape[0], geometry, state, materials, controls, blocks.reshape(-1, 3), False,
                     np.empty(SCRATCH_SIZE))


@numba.njit(cache=True)
def fe_forces(points, geometry, state, materials, controls, force, scratch):
    """The FE loop over ``points``, scattering nodal forces into ``force`` (n, 3) (N); the production path.

    Bundles: ``geometry = (cells, x, v)``, ``state = (stress, history, wave_modulus, volume, volume0,
    memory)``, ``materials = (point_part, kinds, params, density)``, ``controls = (dt (s), hourglass
    (qh), bulk_quadratic, bulk_linear, check_corners)``; ``scratch`` is caller-owned (:data:`SCRATCH_SIZE`
    float64), so a step allocates nothing. The caller zeroes ``force``. Returns (e_int, e_hg, e_bv (J),
    dt_min (s), dt_point, fail_point, fail_code); fail_point is -1 when nothing failed.
    """
    return _fe_range(points, 0, points.shape[0], geometry, state, materials, controls, force, True, scratch)


@numba.njit(cache=True, parallel=True)
def fe_forces_parallel(points, geometry, state, materials, controls, force, blocks, node_offsets,
                       node_entries, num_chunks, scratch, chunk_out):
    """Threaded FE loop: per-point force blocks, then a race-free gather by node.

    ``blocks`` is (num_cells, 8, 3) scratch; ``node_offsets``/``node_entries`` is the node ->
    (cell * 8 + local node) CSR of the points in ``points``; ``scratch`` is (num_chunks,
    :data:`SCRATCH_SIZE`) and ``chunk_out`` (num_chunks, 7), both reused between calls so that a step
    allocates nothing. The forces are added to ``force`` (the solver zeroes it before the first contributor).
    """
    n_pts = points.shape[0]
    flat = blocks.reshape(-1, 3)
    for chunk in numba.prange(num_chunks):
        start = chunk * n_pts // num_chunks
        stop = (chunk + 1) * n_pts // num_chunks
        out = _fe_range(points, start, stop, geometry, state, materials, controls, flat, False, scratch[chunk])
        chunk_out[chunk, 0] = out[0]
        chunk_out[chunk, 1] = out[1]
        chunk_out[chunk, 2] = out[2]
        chunk_out[chunk, 3] = out[3]
        chunk_out[chunk, 4] = out[4]
        chunk_out[chunk, 5] = out[5]
        chunk_out[chunk, 6] = out[6]
    exact = force.shape[1] != 3
    for n in numba.prange(force.shape[0]):
        if exact:                 # into the bins (fecrk.exact_sum), on top of what earlier contributors added
            for e in range(node_offsets[n], node_offsets[n + 1]):
                j = node_entries[e]
                for d in range(3):
                    deposit(force, n, d, flat[j, d], 3)
            continue
        fx = 0.0
        fy = 0.0
        fz = 0.0
        for e in range(node_offsets[n], node_offsets[n + 1]):
            j = node_entries[e]
            fx += flat[j, 0]
            fy += flat[j, 1]
            fz += flat[j, 2]
        # added, not stored: contact (asked first) has already put its forces here
        force[n, 0] += fx
        force[n, 1] += fy
        force[n, 2] += fz
    e_int = 0.0
    e_hg = 0.0
    e_bv = 0.0
    best = 0
    for chunk in range(num_chunks):
        e_int += chunk_out[chunk, 0]
        e_hg += chunk_out[chunk, 1]
        e_bv += chunk_out[chunk, 2]
        if chunk_out[chunk, 6] != FAIL_NONE:
            return e_int, e_hg, e_bv, chunk_out[chunk, 3], int(chunk_out[chunk, 4]), int(chunk_out[chunk, 5]), \
                int(chunk_out[chunk, 6])
        if chunk_out[chunk, 3] < chunk_out[best, 3]:
            best = chunk
    return e_int, e_hg, e_bv, chunk_out[best, 3], int(chunk_out[best, 4]), -1, FAIL_NONE


def node_point_csr(cells: np.ndarray, points: np.ndarray, num_nodes: int):
    """Node -> (k * 8 + local node) CSR over the k-th of ``points``, for the race-free parallel gather."""
    local = cells[points]                                   # (n_pts, 8)
    entries = (np.arange(points.size)[:, None] * 8 + np.arange(8)[None, :]).ravel()
    nodes = local.ravel()
    order = np.argsort(nodes, kind="stable")
    counts = np.bincount(nodes, minlength=num_nodes)
    offsets = np.zeros(num_nodes + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets, entries[order].astype(np.int64)


@numba.njit(cache=True)
def lumped_mass(cells, volume, point_part, density, mass):
    """Add rho V / 8 of every point to its eight nodes (kg; ``mass`` an accumulator of one component,
    :mod:`fecrk.exact_sum`)."""
    for p in range(cells.shape[0]):
        share = density[point_part[p]] * volume[p] / 8.0
        for node in range(8):
            deposit(mass, cells[p, node], 0, share, 1)


class HexFE(ForceContributor):
    """The FE family: one-point hexahedra of the model's parts, through the SIMD batch kernel.

    It owns the parts' Gauss-point store (:class:`fecrk.state.PointState`, shared with the RK/coupled
    family, which takes points out of :attr:`PointState.fe_points` when they convert) and lumps the
    mass of every hexahedron, FE or RK: a point that converts keeps its nodes' mass.
    """

    name = "hex-fe"
    side = "internal"
    energy_terms = (("internal", "stored"), ("hourglass", "dissipated"), ("bulk_viscosity", "dissipated"))

    def __init__(self, model, options):
        self.mesh = model.mesh
        self.state = PointState(self.mesh.num_cells, model.parts)
        self.hourglass = hourglass_kernel_coefficient(options.hourglass, options.hourglass_form)
        self.bulk_quadratic = float(options.bulk_quadratic)
        self.bulk_linear = float(options.bulk_linear)
        self.check_corners = bool(options.check_corners)
        self.threads = int(options.threads)
        self._scratch = np.empty(SCRATCH_SIZE)
        self._kernel = StepKernel(fe_forces)
        self._csr_points = None           # the points the threaded gather was built for
        # selectively integrated cells: set by fecrk.elements.hex_sri.attach (use_selective)
        self.selective = None
        self._split_of = None             # the FE points the one-point / selective split was made for

    def use_selective(self, cells, kernel, scratch_size: int, shape_derivatives):
        """Integrate ``cells`` (their Gauss points in ``state.gauss``, :class:`fecrk.state.GaussState`) with
        ``kernel`` (:func:`fecrk.elements.hex_sri.selective_forces`) instead of the one-point batch. They stay
        FE points: they convert and erode as one point (the cell means)."""
        self.selective = np.zeros(self.mesh.num_cells, dtype=bool)
        self.selective[cells] = True
        self._sri_kernel = StepKernel(kernel)
        self._sri_scratch = np.empty(scratch_size)
        self._sri_shape = shape_derivatives

    def setup(self, nodes, ledger):
        super().setup(nodes, ledger)
        self._k_int, self._k_hg, self._k_bv = (self.energy_index[n] for n in ("internal", "hourglass",
                                                                              "bulk_viscosity"))

    def start(self):
        # volume0 = 0 marks "reference density" for the dt = 0 evaluation that measures the volumes
        self.state.volume0[:] = 0.0

    def add_mass(self, mass_local):
        s = self.state
        s.volume0[:] = s.volume
        lumped_mass(self.mesh.cells, s.volume, s.part, s.density, mass_local)

    def forces(self, dt):
        s = self.state
        nodes = self.nodes
        points = s.fe_points
        selective = None
        if self.selective is not None:
            points, selective = self._split(points)
        result = NO_LIMIT
        step = self.ledger.step
        if points.shape[0]:
            # (no FE point: method rk, or all converted: no forces, and no kernel to compile for them)
            if self.threads > 1:
                out = self._forces_threaded(points, dt)
            else:
                out = self._kernel(points, (self.mesh.cells, nodes.x, nodes.v), s.kernel_tuple(), s.materials(),
                                   (float(dt), self.hourglass, self.bulk_quadratic, self.bulk_linear,
                                    self.check_corners), nodes.f_int, self._scratch)
            step[self._k_int] += out[0]
            step[self._k_hg] += out[1]
            step[self._k_bv] += out[2]
            result = (out[3], out[4], out[6], out[5])
            if out[6] != 0:
                return result
        if selective is not None and selective.shape[0]:
            out = self._sri_kernel(selective, (self.mesh.cells, nodes.x, nodes.v), s.kernel_tuple(),
                                   s.gauss.kernel_arrays() + (self._sri_shape,), s.materials(),
                                   (float(dt), self.bulk_quadratic, self.bulk_linear), nodes.f_int,
                                   self._sri_scratch)
            step[self._k_int] += out[0]
            step[self._k_bv] += out[2]
            if out[6] != 0 or out[3] < result[0]:
                result = (out[3], out[4], out[6], out[5])
        return result

    def _split(self, points):
        """The FE points as (one-point, selective) index arrays, rebuilt when the FE points change."""
        if self._split_of is not points:
            mask = self.selective[points]
            self._split_pair = (points[~mask], points[mask])
            self._split_of = points
        return self._split_pair

    def _forces_threaded(self, points, dt):
        if self._csr_points is not points:
            numba.set_num_threads(self.threads)
            self._csr = node_point_csr(self.mesh.cells, points, self.mesh.num_nodes)
            self._blocks = np.zeros((self.mesh.num_cells, 8, 3))
            chunks = 4 * self.threads
            self._chunk_scratch = (np.empty((chunks, SCRATCH_SIZE)), np.empty((chunks, 7)))
            self._csr_points = points
        offsets, entries = self._csr
        scratch, chunk_out = self._chunk_scratch
        s, nodes = self.state, self.nodes
        controls = (float(dt), self.hourglass, self.bulk_quadratic, self.bulk_linear, self.check_corners)
        return fe_forces_parallel(points, (self.mesh.cells, nodes.x, nodes.v), s.kernel_tuple(), s.materials(),
                                  controls, nodes.f_int, self._blocks, offsets, entries, scratch.shape[0], scratch,
                                  chunk_out)

    def describe(self, place):
        c = self.nodes.x[self.mesh.cells[place]].mean(axis=0)
        return f"cell {int(self.mesh.global_cells[place])} at ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) m"

    def failure_message(self, code):
        return FAIL_MESSAGES.get(code, f"failure code {code}")

    def history_columns(self):
        comm, s = self.mesh.comm, self.state
        return [("rk_points", "-", lambda: comm.allreduce(int(np.count_nonzero(s.coupling > 0.0)))),
                ("points_converted", "-", lambda: comm.allreduce(int(np.count_nonzero(s.triggered > 0.0))))]

    def cell_fields(self):
        return self.state.cell_fields()

    def checkpoint(self):
        return dict(self.state.arrays()), {}

    def restore(self, arrays, meta):
        self.state.restore(arrays)

    def summary(self):
        comm, s = self.mesh.comm, self.state
        out = {"rk_points": comm.allreduce(int(np.count_nonzero(s.coupling > 0.0))),
               "points_converted": comm.allreduce(int(np.count_nonzero(s.triggered > 0.0)))}
        if self.selective is not None:
            out["selective_cells"] = comm.allreduce(int(np.count_nonzero(self.selective)))
        return out
