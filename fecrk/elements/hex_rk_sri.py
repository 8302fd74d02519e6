"""Selectively reduced integration of RK / coupled points (``rk_integration = selective``).

The one-point RK point (:mod:`fecrk.elements.hex_rk`) integrates its cell at the centroid: at s = 1.01 its row
is the trilinear one, and it has the one-point cell's twelve hourglass modes, which the viscous FB control
holds back by dissipating energy. Under a penetrator's nose that control ends up carrying the crushed
concrete's flow (docs/penetration.md, sessions 12-13). Here the RK point gets what
:mod:`fecrk.elements.hex_sri` gives an FE cell: eight rows per cell, one at each 2 x 2 x 2 Gauss point of
the cell's *reference* trilinear map, the deviatoric strain rate from each and the volumetric one from the
cell's mean dilatation,

    L_g = S_g F_mid,g^-1,   S_g = sum_I v_I (x) dPsi_I/dX (X_g),   F_g = sum_I x_I (x) dPsi_I/dX (X_g),
    tr D_bar = sum_g w_g J_mid,g tr L_g / sum_g w_g J_mid,g,      d eps_g = (dev D_g + tr(D_bar) / 3 I) dt,
    f_I = sum_g w_g J_g (dev sigma_g + p_bar I) F_g^-T dPsi_I/dX (X_g),
    p_bar = sum_g w_g J_g (tr(sigma_g) / 3 - q) / sum_g w_g J_g,

with ``w_g = det(dX/dxi)`` at the Gauss point (the reference Gauss weight, ``sum_g w_g = V0``), the
Hughes-Winget rotation of each point by its own spin, and **no hourglass control**. Rows are RK, FE (the
trilinear gradients at the reference Gauss point) or blended, ``Psi = (1 - R) N + R Psi^RK`` with the point's
one R, so a coupled point at R = 0 is exactly the FE selective cell written in total-Lagrangian form, and
linear fields are reproduced at every Gauss point for any R (patch test).

Why it has no spurious modes: the 24 x 24 stiffness of a cell's eight rows, sum_g w_g B_g^T C B_g with the
mean-dilatation split, is singular only on the six rigid modes (tests/test_hex_rk_sri.py, at s = 1.01 and 2,
regular and distorted): the eight points see the hourglass patterns that the centroid cannot.

What it costs: eight rows and eight material updates per point (scalar kernel), against one, and eight
rows of RK shape functions in the tables (8x the memory of the one-point rows). It is for converted regions
(the coupled method converts only where damage or crushing says so), not whole meshes.

Notes on choices the method leaves open:

* **Time step.** The RK point's length ``L = 2 sqrt(tr G / lambda_max(G)) / l1`` (:mod:`fecrk.elements.hex_rk`,
  "Time step") with the row sums ``G = sum_I g_I g_I^T`` and ``l1 = sum_I |g_I|`` averaged over the eight Gauss
  rows by current volume, the largest wave modulus of the eight points and the mean dilatation for the
  bulk-viscosity term. Against the assembled eigenvalue of a free block with the lumped mass
  (tests/test_hex_rk_sri.py; s = 1.01-2, regular and distorted) the true stable step is 1.18-1.46 times this
  estimate. Rejected: the smallest of the eight rows' own lengths (1.57-2.66 times too short: a Gauss row's
  gradients are lopsided, the cell's stiffness is their average) and the length of the cell-mean gradient
  (tight, but 4% too long on a regular grid: eight points are stiffer than one).
* **Output, trigger, spending.** The store's cell entry gets the points' means (stress, history by current
  volume; the largest modulus), as the FE selective cell does. A point is spent when any of its Gauss points
  has det F below ``spent_min_jacobian`` or a principal stretch above ``spent_max_stretch``.
* **Crack band.** The K&C element length is the cube root of the cell's mid-step volume at each of the eight
  points, as LS-DYNA's ELFORM 2 does (one length per element).

Kernels take the bundles of :mod:`fecrk.elements.hex_rk` plus ``gauss_state = (slot, stress (m, 8, 6),
history (m, 8, nh), modulus (m, 8))`` (:meth:`fecrk.state.GaussState.kernel_arrays`); the tables have rows
``8 k + g`` for the point in table position ``k`` (``rows[j]``) and Gauss point ``g``, and ``volume0`` is
``w_g`` per row.
"""
from __future__ import annotations

import numba
import numpy as np

from fecrk.elements.hex_fe import FAIL_MATERIAL, FAIL_NONE, bulk_pressure, point_time_step
from fecrk.elements.hex_ops import cbrt_s, det_inv_t, mat_mul_t, piola_t
from fecrk.elements.hex_rk import (FAIL_RK_JACOBIAN, LONG_ROW, _blend_into, _row_deformation,
                                   _row_deformation_long, _row_step_sums, _row_step_sums_long, stretch2_above,
                                   sym3_max_eigenvalue)
from fecrk.elements.hex_sri import NODE_XI, SHAPE_DERIVATIVES, mean_dilatation_update, write_cell_means
from fecrk.exact_sum import deposit

#: Trilinear shape functions at the 2 x 2 x 2 Gauss points, (8 points, 8 nodes)
GAUSS_VALUES = np.prod(1.0 + NODE_XI[None, :, :] * (NODE_XI[:, None, :] / np.sqrt(3.0)), axis=2) / 8.0

# scratch layout (float64)
_F = 0              # 8 x 9: end-of-step F of each Gauss row
_A = 72             # 8 x 9: mid-step L, then end-of-step F^-1
_WJ = 144           # 8: w_g det F (mid-step, then end of step)
_SBUF = 152         # 6: stress handed to the material
_DBUF = 158         # 6: strain increment handed to the material
#: Length of the scratch array of one kernel call (float64)
SCRATCH_SIZE = 164


def gauss_sites(cells, X, points):
    """Reference Gauss points of ``points`` (cells) and what their FE rows need.

    Returns:
        (positions (8P, 3) (m), weights w_g = det dX/dxi (8P,) (m^3), dN/dX (8P, 8, 3) (1/m)): row ``8 k + g``
        is Gauss point ``g`` (FB corner order scaled by 1/sqrt(3)) of cell ``points[k]``.
    """
    Xe = np.asarray(X, dtype=np.float64)[np.asarray(cells)[np.asarray(points, dtype=np.int64)]]   # (P, 8, 3)
    positions = np.einsum("gn,pni->pgi", GAUSS_VALUES, Xe).reshape(-1, 3)
    J = np.einsum("gnj,pni->pgij", SHAPE_DERIVATIVES, Xe)                   # J_ij = dX_i / dxi_j
    weights = np.linalg.det(J).reshape(-1)
    if not np.all(weights > 0.0):
        bad = int(np.flatnonzero(~(weights > 0.0))[0])
        raise ValueError(f"cell {int(np.asarray(points)[bad // 8])} has a non-positive reference Jacobian at "
                         f"Gauss point {bad % 8} ({weights[bad]!r} m^3): inverted or wrong node order")
    dN = np.einsum("gnj,pgji->pgni", SHAPE_DERIVATIVES, np.linalg.inv(J)).reshape(-1, 8, 3)
    return positions, weights, dN


@numba.njit(cache=True)
def _build_gauss_tables(cells, points, R, fe_dN, rk_offsets, rk_nodes, rk_psi, rk_dpsi, values, offsets, nodes,
                        psi, dpsi):
    fe_nodes = np.empty(8, dtype=np.int64)
    for k in range(points.shape[0]):
        for a in range(8):
            fe_nodes[a] = cells[points[k], a]
        for g in range(8):
            row = 8 * k + g
            r0 = rk_offsets[row]
            r1 = rk_offsets[row + 1]
            o = offsets[row]
            n = _blend_into(fe_nodes, values[g], fe_dN[row], rk_nodes[r0:r1], rk_psi[r0:r1], rk_dpsi[r0:r1], R[k],
                            nodes[o:], psi[o:], dpsi[o:])
            offsets[row + 1] = o + n


def build_gauss_tables(cells, X, points, R, rk_rows):
    """CSR tables ``(offsets, nodes, psi, dpsi_dX, volume0)`` with eight rows per point (row ``8 k + g``).

    Args:
        cells: (num_cells, 8) FB-ordered cell -> node table; X: (N, 3) reference node coordinates (m).
        points: (P,) cell ids; R: (P,) coupling value per point in [0, 1].
        rk_rows: (offsets, nodes, psi, dpsi_dX) of the pure RK rows at :func:`gauss_sites` of ``points``
            (8P rows, same order).

    Returns:
        The tables; ``volume0`` (8P,) holds the Gauss weights w_g (m^3).
    """
    points = np.ascontiguousarray(points, dtype=np.int64)
    R = np.ascontiguousarray(np.broadcast_to(np.asarray(R, dtype=np.float64), points.shape))
    if not np.all(np.isfinite(R) & (R >= 0.0) & (R <= 1.0)):
        bad = int(np.flatnonzero(~(np.isfinite(R) & (R >= 0.0) & (R <= 1.0)))[0])
        raise ValueError(f"R must be in [0, 1]; point {points[bad]} has R = {R[bad]!r}")
    _, weights, fe_dN = gauss_sites(cells, X, points)
    rk_off, rk_nodes, rk_psi, rk_dpsi = rk_rows[:4]
    rk_off = np.ascontiguousarray(rk_off, dtype=np.int64)
    if len(rk_off) != 8 * len(points) + 1:
        raise ValueError(f"rk rows have {len(rk_off) - 1} rows for {len(points)} points (8 each)")
    size = int(rk_off[-1]) + 64 * len(points)
    offsets = np.zeros(8 * len(points) + 1, dtype=np.int64)
    nodes = np.empty(size, dtype=np.int64)
    psi = np.empty(size)
    dpsi = np.empty((size, 3))
    _build_gauss_tables(np.ascontiguousarray(cells), points, R, np.ascontiguousarray(fe_dN), rk_off,
                        np.ascontiguousarray(rk_nodes, dtype=np.int64), np.ascontiguousarray(rk_psi, dtype=np.float64),
                        np.ascontiguousarray(rk_dpsi, dtype=np.float64), GAUSS_VALUES, offsets, nodes, psi, dpsi)
    nnz = int(offsets[-1])
    return offsets, nodes[:nnz].copy(), psi[:nnz].copy(), dpsi[:nnz].copy(), weights


@numba.njit(cache=True, error_model="numpy")
def rk_selective_forces(points, rows, geometry, tables, state, gauss_state, materials, controls, force, scratch,
                        spend_flags, spend_limits):
    """The selectively integrated RK / coupled loop over ``points`` (table positions ``rows``), adding nodal
    forces (N) into ``force``.

    Bundles and returns as :func:`fecrk.elements.hex_rk.rk_forces_spending` (``controls`` the same tuple; its
    hourglass coefficient and corner check are not used), plus ``gauss_state`` (module doc). Returns (e_int,
    e_hourglass = 0, e_bulk (J), dt_min (s), dt_point, fail_point, fail_code, n_spent, min det F, max stretch)
    over the Gauss points of the points that stayed.
    """
    cells, x, v = geometry
    offsets, nodes, _psi, dpsi_dX, weight0 = tables
    stress, history, wave_modulus, volume, _point_volume0, memory = state
    slot, g_stress, g_history, g_modulus = gauss_state
    point_part, kinds, params, density = materials
    dt = controls[0]
    bulk_quadratic = controls[2]
    bulk_linear = controls[3]
    Fb = scratch[_F:_F + 72].reshape(8, 9)
    Ab = scratch[_A:_A + 72].reshape(8, 9)
    wj = scratch[_WJ:_WJ + 8]
    sbuf = scratch[_SBUF:_SBUF + 6]
    dbuf = scratch[_DBUF:_DBUF + 6]
    half = 0.5 * dt
    e_int = 0.0
    e_bv = 0.0
    dt_min = np.inf
    dt_point = -1
    spending = spend_flags.shape[0] > 0
    n_spent = 0
    min_jacobian, max_stretch = spend_limits
    limit2 = max_stretch * max_stretch
    j_seen = np.inf
    s2_seen = 1.0
    for j in range(points.shape[0]):
        p = points[j]
        r = slot[p]
        base = 8 * rows[j]
        part = point_part[p]
        kind = kinds[part]
        prm = params[part]
        rho = density[part]
        # ---- pass 1: F (end of step) and, mid-step, L = S F_mid^-1 of every Gauss row
        inverted = False
        vol_mid = 0.0
        div = 0.0
        v0 = 0.0
        for g in range(8):
            k0 = offsets[base + g]
            k1 = offsets[base + g + 1]
            if k1 - k0 > LONG_ROW:
                F, S = _row_deformation_long(nodes, dpsi_dX, x, v, k0, k1)
            else:
                F, S = _row_deformation(nodes, dpsi_dX, x, v, k0, k1)
            for i in range(9):
                Fb[g, i] = F[i]
            v0 += weight0[base + g]
            if dt > 0.0:
                f00, f01, f02, f10, f11, f12, f20, f21, f22 = F
                s00, s01, s02, s10, s11, s12, s20, s21, s22 = S
                j_mid, a = det_inv_t(f00 - half * s00, f01 - half * s01, f02 - half * s02,
                                     f10 - half * s10, f11 - half * s11, f12 - half * s12,
                                     f20 - half * s20, f21 - half * s21, f22 - half * s22)
                if not j_mid > 0.0:
                    inverted = True
                    break
                L = mat_mul_t(S, a)
                for i in range(9):
                    Ab[g, i] = L[i]
                w = weight0[base + g] * j_mid
                wj[g] = w
                vol_mid += w
                div += w * (L[0] + L[4] + L[8])
        if inverted:
            if spending:
                spend_flags[p] = 1.0
                n_spent += 1
                continue
            return e_int, 0.0, e_bv, dt_min, dt_point, p, FAIL_RK_JACOBIAN, n_spent, j_seen, np.sqrt(s2_seen)
        d_int = 0.0
        d_bv = 0.0
        q = 0.0
        tr_bar = 0.0
        if dt > 0.0:
            # ---- eight material updates with the cell's mean dilatation
            tr_bar = div / vol_mid
            elem_length = cbrt_s(vol_mid)
            modulus_max = 0.0
            for g in range(8):
                modulus, work, ok = mean_dilatation_update(
                    kind, prm, g_stress, g_history, g_modulus, r, g,
                    (Ab[g, 0], Ab[g, 1], Ab[g, 2], Ab[g, 3], Ab[g, 4], Ab[g, 5], Ab[g, 6], Ab[g, 7], Ab[g, 8]), tr_bar, dt,
                    elem_length, sbuf, dbuf)
                if not ok:
                    return e_int, 0.0, e_bv, dt_min, dt_point, p, FAIL_MATERIAL, n_spent, j_seen, np.sqrt(s2_seen)
                d_int += wj[g] * work
                if modulus > modulus_max:
                    modulus_max = modulus
            wave_modulus[p] = modulus_max
            if tr_bar < 0.0:
                q = bulk_pressure(rho * v0 / vol_mid, elem_length, np.sqrt(modulus_max / rho), tr_bar,
                                  bulk_quadratic, bulk_linear)
            d_bv = -0.5 * (memory[p, 12] + q) * tr_bar * dt * vol_mid
            memory[p, 12] = q
        # ---- end of step: J_g and F_g^-1; the spent test on the worst Gauss point
        vol = 0.0
        p_sum = 0.0
        jmin = np.inf
        s2max = 1.0
        for g in range(8):
            f00, f01, f02, f10, f11, f12, f20, f21, f22 = (Fb[g, 0], Fb[g, 1], Fb[g, 2], Fb[g, 3], Fb[g, 4], Fb[g, 5],
                                                           Fb[g, 6], Fb[g, 7], Fb[g, 8])
            jac, a = det_inv_t(f00, f01, f02, f10, f11, f12, f20, f21, f22)
            if jac < jmin:
                jmin = jac
            if not jac > 0.0:
                break
            for i in range(9):
                Ab[g, i] = a[i]
            w = weight0[base + g] * jac
            wj[g] = w
            vol += w
            p_sum += w * ((g_stress[r, g, 0] + g_stress[r, g, 1] + g_stress[r, g, 2]) / 3.0 - q)
            if spending:
                s2 = stretch2_above(f00, f01, f02, f10, f11, f12, f20, f21, f22, min(limit2, s2_seen))
                if s2 > s2max:
                    s2max = s2
        release = 1.0
        if spending:
            if not (jmin >= min_jacobian and jmin > 0.0) or s2max > limit2:
                spend_flags[p] = 1.0          # degenerate: spent; the step's work still counts
                n_spent += 1
                e_int += d_int
                e_bv += d_bv
                if not jmin > 0.0:
                    continue
                release = 0.5                 # the stress is released over the next step: half its force
            else:
                j_seen = min(j_seen, jmin)
                s2_seen = max(s2_seen, s2max)
        if not jmin > 0.0:
            return e_int, 0.0, e_bv, dt_min, dt_point, p, FAIL_RK_JACOBIAN, n_spent, j_seen, np.sqrt(s2_seen)
        p_bar = p_sum / vol
        # ---- forces f_I = sum_g w_g J_g (dev sigma_g + p_bar I) F_g^-T dPsi_I/dX, and the rows' lengths
        a00 = a11 = a22 = a01 = a12 = a02 = l1_bar = 0.0
        for g in range(8):
            a = (Ab[g, 0], Ab[g, 1], Ab[g, 2], Ab[g, 3], Ab[g, 4], Ab[g, 5], Ab[g, 6], Ab[g, 7], Ab[g, 8])
            t0, t1, t2 = g_stress[r, g, 0], g_stress[r, g, 1], g_stress[r, g, 2]
            m = (t0 + t1 + t2) / 3.0
            w = release * wj[g]
            P00, P01, P02, P10, P11, P12, P20, P21, P22 = piola_t(
                w * (t0 - m + p_bar), w * (t1 - m + p_bar), w * (t2 - m + p_bar), w * g_stress[r, g, 3],
                w * g_stress[r, g, 4], w * g_stress[r, g, 5], a)
            k0 = offsets[base + g]
            k1 = offsets[base + g + 1]
            for e in range(k0, k1):
                I = nodes[e]
                d0 = dpsi_dX[e, 0]
                d1 = dpsi_dX[e, 1]
                d2 = dpsi_dX[e, 2]
                deposit(force, I, 0, P00 * d0 + P01 * d1 + P02 * d2, 3)
                deposit(force, I, 1, P10 * d0 + P11 * d1 + P12 * d2, 3)
                deposit(force, I, 2, P20 * d0 + P21 * d1 + P22 * d2, 3)
            if release == 1.0:
                if k1 - k0 > LONG_ROW:
                    g00, g11, g22, g01, g12, g02, l1 = _row_step_sums_long(dpsi_dX, k0, k1, a)
                else:
                    g00, g11, g22, g01, g12, g02, l1 = _row_step_sums(dpsi_dX, k0, k1, a)
                wgt = wj[g] / vol
                a00 += wgt * g00
                a11 += wgt * g11
                a22 += wgt * g22
                a01 += wgt * g01
                a12 += wgt * g12
                a02 += wgt * g02
                l1_bar += wgt * l1
        if release != 1.0:
            continue                          # spent in this call: no stress kept, no step limit
        # ---- the cell as one point: means for output, erosion and conversion
        write_cell_means(stress, history, p, g_stress, g_history, r, wj, vol)
        volume[p] = vol
        length = 2.0 * np.sqrt((a00 + a11 + a22) / sym3_max_eigenvalue(a00, a11, a22, a01, a12, a02)) / l1_bar
        e_int += d_int
        e_bv += d_bv
        dt_p = point_time_step(length, 1.0, wave_modulus[p], rho, tr_bar, bulk_quadratic, bulk_linear)
        if dt_p < dt_min:
            dt_min = dt_p
            dt_point = p
    return e_int, 0.0, e_bv, dt_min, dt_point, -1, FAIL_NONE, n_spent, j_seen, np.sqrt(s2_seen)
