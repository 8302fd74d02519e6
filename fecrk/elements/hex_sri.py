"""Selectively reduced integration of the trilinear hexahedron (``integration = selective``).

LS-DYNA's ELFORM 2 ("S/R fully integrated") and Hughes' B-bar with the mean dilatation: the deviatoric
strain rate at the 2 x 2 x 2 Gauss points, the volumetric strain rate of the cell's mean
(``tr D_bar = (1 / V) int div v dV``, one value per cell), so that

    d eps_g = (dev D_g + tr(D_bar) / 3 I) dt        (g = 1..8)

drives eight material updates per cell, and the internal force is

    f_I = sum_g det J_g dev(sigma_g) grad N_I(x_g) + p_bar dV/dx_I,
    p_bar = sum_g det J_g (tr(sigma_g) / 3 - q) / V.

The deviatoric part is integrated fully: no mode but the six rigid ones is free of deviatoric strain at
the eight points, so the cell needs **no hourglass control** and stores no hourglass energy, while the one
volumetric value per cell keeps a nearly incompressible flow (plastic metal, crushed concrete) from
locking. This is what the one-point cell cannot do under a penetrator's nose: there the hourglass
control, not the material, ends up resisting the flow (docs/penetration.md, session 12).

Cost: eight material updates, eight 3 x 3 inverses per state (mid-step and end-of-step) per cell: about
an order of magnitude more than the one-point SIMD batch, so a scene uses it where the flow is (the
penetration scene's ``selective_radius``). The kernel is scalar (one cell at a time).

State: the Gauss points keep their own stress, history and wave modulus in the store's
:class:`fecrk.state.GaussState` (shared with the RK family's selective points, :mod:`fecrk.elements.hex_rk_sri`);
after every step the cell's entries of :class:`fecrk.state.PointState` get the volume-weighted means
(stress, history) and the largest wave modulus, so that output, erosion and FE -> RK conversion see the
cell as one point (a converted or eroded cell leaves the FE points and its Gauss points are not used
again). The integral of ``grad N_I`` over the cell is ``dV/dx_I``, which 2 x 2 x 2 Gauss integrates
exactly, so the mean dilatation and the volumetric forces are those of the one-point cell.

Node order and notation: :mod:`fecrk.elements.hex_ops` (FB order, Voigt xx yy zz xy yz zx, tensor
shear strain). Stress rotation: the Hughes-Winget rotation of each point by its own spin.
"""
from __future__ import annotations

import numba
import numpy as np

from fecrk.elements.hex_fe import (FAIL_CORNER, FAIL_MATERIAL, FAIL_NONE, FAIL_VOLUME, bulk_pressure,
                                   rotate_stress_t, stress_work_density)
from fecrk.elements.hex_ops import cbrt_s, max_face_area
from fecrk.exact_sum import deposit
from fecrk.materials.dispatch import material_update

#: Natural coordinates of the nodes in FB order (fecrk.elements.hex_ops)
NODE_XI = np.array([[-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [1.0, 1.0, -1.0], [-1.0, 1.0, -1.0],
                    [-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [1.0, 1.0, 1.0], [-1.0, 1.0, 1.0]])


def gauss_shape_derivatives() -> np.ndarray:
    """``dN_I / dxi_j`` at the 2 x 2 x 2 Gauss points ``xi = +-1/sqrt(3)`` (weights 1): shape (8, 8, 3),
    indexed [point, node, j]; the points are the nodes' corners scaled by 1/sqrt(3)."""
    g = NODE_XI / np.sqrt(3.0)
    d = np.empty((8, 8, 3))
    for q in range(8):
        for n in range(8):
            a = 1.0 + NODE_XI[n] * g[q]                     # (1 + xi_I xi), (1 + eta_I eta), (1 + zeta_I zeta)
            d[q, n, 0] = NODE_XI[n, 0] * a[1] * a[2] / 8.0
            d[q, n, 1] = NODE_XI[n, 1] * a[0] * a[2] / 8.0
            d[q, n, 2] = NODE_XI[n, 2] * a[0] * a[1] / 8.0
    return d


#: Shape-function derivatives at the Gauss points, (8 points, 8 nodes, 3)
SHAPE_DERIVATIVES = gauss_shape_derivatives()

# scratch layout of one kernel call (float64): node coordinates, velocities, gradients, determinants, buffers
_XM, _XE, _VV = 0, 24, 48
_GRAD = 72                 # 8 points x 8 nodes x 3: grad N at the point (mid-step, then end of step)
_DET = _GRAD + 192         # 8 determinants
_SBUF = _DET + 8           # 6: stress handed to the material
_DBUF = _SBUF + 6          # 6: strain increment handed to the material
#: Length of the scratch array one kernel call needs (float64)
SCRATCH_SIZE = _DBUF + 6


@numba.njit(cache=True, inline="always")
def nodal_gradient(values, derivatives, q):
    """``sum_n values[n, i] derivatives[q, n, j]`` as a row-major 9-tuple: the gradient at point ``q`` of the
    field with nodal ``values`` (8, 3) (dx/dxi from coordinates and dN/dxi, or L from velocities and grad N)."""
    g00 = g01 = g02 = g10 = g11 = g12 = g20 = g21 = g22 = 0.0
    for n in range(8):
        a, b, c = derivatives[q, n, 0], derivatives[q, n, 1], derivatives[q, n, 2]
        u0, u1, u2 = values[n, 0], values[n, 1], values[n, 2]
        g00 += u0 * a
        g01 += u0 * b
        g02 += u0 * c
        g10 += u1 * a
        g11 += u1 * b
        g12 += u1 * c
        g20 += u2 * a
        g21 += u2 * b
        g22 += u2 * c
    return g00, g01, g02, g10, g11, g12, g20, g21, g22


@numba.njit(cache=True)
def gauss_gradients(xe, dshape, grad, det):
    """``grad N_I`` at the eight Gauss points of the cell with node coordinates ``xe`` (8, 3) (1/m) into
    ``grad`` (8, 8, 3), and ``det J`` (m^3 per unit natural volume) into ``det`` (8,); returns the smallest
    determinant (the cell is inverted at a Gauss point when it is <= 0)."""
    dmin = np.inf
    for q in range(8):
        j00, j01, j02, j10, j11, j12, j20, j21, j22 = nodal_gradient(xe, dshape, q)
        c00 = j11 * j22 - j12 * j21
        c01 = j12 * j20 - j10 * j22
        c02 = j10 * j21 - j11 * j20
        d = j00 * c00 + j01 * c01 + j02 * c02
        det[q] = d
        if d < dmin:
            dmin = d
        if not d > 0.0:
            continue
        inv = 1.0 / d
        # (J^-1)_{j i}: grad N_i = sum_j dN/dxi_j (J^-1)_{j i}, J_{i j} = dx_i / dxi_j
        k00, k01, k02 = c00 * inv, (j02 * j21 - j01 * j22) * inv, (j01 * j12 - j02 * j11) * inv
        k10, k11, k12 = c01 * inv, (j00 * j22 - j02 * j20) * inv, (j02 * j10 - j00 * j12) * inv
        k20, k21, k22 = c02 * inv, (j01 * j20 - j00 * j21) * inv, (j00 * j11 - j01 * j10) * inv
        for n in range(8):
            a, b, c = dshape[q, n, 0], dshape[q, n, 1], dshape[q, n, 2]
            grad[q, n, 0] = a * k00 + b * k10 + c * k20
            grad[q, n, 1] = a * k01 + b * k11 + c * k21
            grad[q, n, 2] = a * k02 + b * k12 + c * k22
    return dmin


@numba.njit(cache=True, inline="always")
def mean_dilatation_update(kind, prm, g_stress, g_history, g_modulus, r, g, L, tr_bar, dt, elem_length, sbuf, dbuf):
    """The material update of Gauss point ``g`` of row ``r`` with velocity gradient ``L`` (row-major 9-tuple,
    1/s) whose dilatation is replaced by the cell's mean ``tr_bar`` (1/s); Hughes-Winget rotation by its own
    spin. Writes the point's stress and modulus. Returns (wave modulus (Pa), stress work density (J/m^3),
    ok): ``ok`` is False, and nothing written, when the material's response is not finite."""
    l00, l01, l02, l10, l11, l12, l20, l21, l22 = L
    shift = (tr_bar - (l00 + l11 + l22)) / 3.0     # replace the point's dilatation by the mean
    rs = rotate_stress_t(g_stress[r, g, 0], g_stress[r, g, 1], g_stress[r, g, 2], g_stress[r, g, 3],
                         g_stress[r, g, 4], g_stress[r, g, 5], 0.5 * (l21 - l12) * dt,
                         0.5 * (l02 - l20) * dt, 0.5 * (l10 - l01) * dt)
    for i in range(6):
        sbuf[i] = rs[i]
    dbuf[0] = (l00 + shift) * dt
    dbuf[1] = (l11 + shift) * dt
    dbuf[2] = (l22 + shift) * dt
    dbuf[3] = 0.5 * (l01 + l10) * dt
    dbuf[4] = 0.5 * (l12 + l21) * dt
    dbuf[5] = 0.5 * (l20 + l02) * dt
    modulus = material_update(kind, prm, sbuf, g_history[r, g], dbuf, dt, elem_length)
    if not (np.isfinite(modulus) and modulus > 0.0 and np.isfinite(sbuf[0] + sbuf[1] + sbuf[2]
                                                                   + sbuf[3] + sbuf[4] + sbuf[5])):
        return modulus, 0.0, False
    work = stress_work_density(rs, (sbuf[0], sbuf[1], sbuf[2], sbuf[3], sbuf[4], sbuf[5]),
                               (dbuf[0], dbuf[1], dbuf[2], dbuf[3], dbuf[4], dbuf[5]))
    for i in range(6):
        g_stress[r, g, i] = sbuf[i]
    g_modulus[r, g] = modulus
    return modulus, work, True


@numba.njit(cache=True, inline="always")
def write_cell_means(stress, history, p, g_stress, g_history, r, weights, vol):
    """The cell as one point: point ``p``'s stress and history become the means of its Gauss row ``r``, weighted
    by ``weights`` (8, current volumes of the points, m^3) over ``vol`` (their sum)."""
    nh = history.shape[1]
    for i in range(6):
        stress[p, i] = 0.0
    for i in range(nh):
        history[p, i] = 0.0
    for g in range(8):
        wgt = weights[g] / vol
        for i in range(6):
            stress[p, i] += wgt * g_stress[r, g, i]
        for i in range(nh):
            history[p, i] += wgt * g_history[r, g, i]


@numba.njit(cache=True)
def selective_forces(points, geometry, state, gauss_state, materials, controls, force, scratch):
    """The selectively reduced FE loop over ``points`` (cells), scattering nodal forces into ``force`` (N).

    Bundles as :func:`fecrk.elements.hex_fe.fe_forces`; ``gauss_state = (slot, gauss_stress (m, 8, 6),
    gauss_history (m, 8, nh), gauss_modulus (m, 8), dshape (8, 8, 3))`` (:meth:`fecrk.state.GaussState.kernel_arrays`
    and :data:`SHAPE_DERIVATIVES`) with ``slot[p]`` the row of cell
    ``p``; ``controls = (dt (s), bulk_quadratic, bulk_linear)``. Writes the cell means into ``state`` (stress,
    history, wave modulus, volume) and the bulk-viscosity pressure into ``memory[p, 12]``. Returns
    (e_int, e_hourglass = 0, e_bulk (J), dt_min (s), dt_point, fail_point, fail_code) like ``fe_forces``.
    """
    cells, x, v = geometry
    stress, history, wave_modulus, volume, volume0, memory = state
    slot, g_stress, g_history, g_modulus, dshape = gauss_state
    point_part, kinds, params, density = materials
    dt, bulk_quadratic, bulk_linear = controls
    xm = scratch[_XM:_XM + 24].reshape(8, 3)
    xe = scratch[_XE:_XE + 24].reshape(8, 3)
    vv = scratch[_VV:_VV + 24].reshape(8, 3)
    grad = scratch[_GRAD:_GRAD + 192].reshape(8, 8, 3)
    det = scratch[_DET:_DET + 8]
    sbuf = scratch[_SBUF:_SBUF + 6]
    dbuf = scratch[_DBUF:_DBUF + 6]
    e_int = 0.0
    e_bv = 0.0
    dt_min = np.inf
    dt_point = -1
    hdt = 0.5 * dt
    for k in range(points.shape[0]):
        p = points[k]
        r = slot[p]
        part = point_part[p]
        kind = kinds[part]
        prm = params[part]
        rho = density[part]
        for n in range(8):
            node = cells[p, n]
            for i in range(3):
                xe[n, i] = x[node, i]
                vv[n, i] = v[node, i]
                xm[n, i] = x[node, i] - hdt * v[node, i]
        q = 0.0
        tr_bar = 0.0
        if dt > 0.0:
            # ---- mid-step kinematics: velocity gradients and the mean dilatation
            if not gauss_gradients(xm, dshape, grad, det) > 0.0:
                return e_int, 0.0, e_bv, dt_min, dt_point, p, FAIL_CORNER
            vol_mid = 0.0
            div = 0.0
            for g in range(8):
                vol_mid += det[g]
                tr = 0.0
                for n in range(8):
                    tr += vv[n, 0] * grad[g, n, 0] + vv[n, 1] * grad[g, n, 1] + vv[n, 2] * grad[g, n, 2]
                div += det[g] * tr
            tr_bar = div / vol_mid
            elem_length = cbrt_s(vol_mid)
            modulus_max = 0.0
            for g in range(8):
                modulus, work, ok = mean_dilatation_update(kind, prm, g_stress, g_history, g_modulus, r, g,
                                                           nodal_gradient(vv, grad, g), tr_bar, dt, elem_length,
                                                           sbuf, dbuf)
                if not ok:
                    return e_int, 0.0, e_bv, dt_min, dt_point, p, FAIL_MATERIAL
                e_int += det[g] * work
                if modulus > modulus_max:
                    modulus_max = modulus
            wave_modulus[p] = modulus_max
            # ---- bulk viscosity of the mean dilatation (trapezoidal work, as the one-point cell)
            v0 = volume0[p]
            rho_mid = rho * v0 / vol_mid if v0 > 0.0 else rho
            if tr_bar < 0.0:
                q = bulk_pressure(rho_mid, elem_length, np.sqrt(modulus_max / rho), tr_bar, bulk_quadratic,
                                  bulk_linear)
            e_bv += -0.5 * (memory[p, 12] + q) * tr_bar * dt * vol_mid
            memory[p, 12] = q
        # ---- end-of-step forces
        if not gauss_gradients(xe, dshape, grad, det) > 0.0:
            return e_int, 0.0, e_bv, dt_min, dt_point, p, FAIL_CORNER
        vol = 0.0
        p_sum = 0.0
        for g in range(8):
            vol += det[g]
            p_sum += det[g] * ((g_stress[r, g, 0] + g_stress[r, g, 1] + g_stress[r, g, 2]) / 3.0 - q)
        if not vol > 0.0:
            return e_int, 0.0, e_bv, dt_min, dt_point, p, FAIL_VOLUME
        p_bar = p_sum / vol
        for n in range(8):
            f0 = f1 = f2 = 0.0
            b0 = b1 = b2 = 0.0                       # dV/dx_I = sum_g det_g grad N_I(g)
            for g in range(8):
                s0, s1, s2 = g_stress[r, g, 0], g_stress[r, g, 1], g_stress[r, g, 2]
                m = (s0 + s1 + s2) / 3.0
                a, b, c = grad[g, n, 0] * det[g], grad[g, n, 1] * det[g], grad[g, n, 2] * det[g]
                f0 += (s0 - m) * a + g_stress[r, g, 3] * b + g_stress[r, g, 5] * c
                f1 += g_stress[r, g, 3] * a + (s1 - m) * b + g_stress[r, g, 4] * c
                f2 += g_stress[r, g, 5] * a + g_stress[r, g, 4] * b + (s2 - m) * c
                b0 += a
                b1 += b
                b2 += c
            node = cells[p, n]
            deposit(force, node, 0, f0 + p_bar * b0, 3)
            deposit(force, node, 1, f1 + p_bar * b1, 3)
            deposit(force, node, 2, f2 + p_bar * b2, 3)
        # ---- the cell as one point: volume-weighted means, for output, erosion and conversion
        write_cell_means(stress, history, p, g_stress, g_history, r, det, vol)
        volume[p] = vol
        # ---- stable step: L = V / A_max with the largest wave speed of the eight points
        length = vol / max_face_area(xe)
        c_dt = np.sqrt(max(wave_modulus[p], 0.0) / rho)
        qb = bulk_linear * c_dt + bulk_quadratic * length * abs(tr_bar) if tr_bar < 0.0 else 0.0
        dt_p = length / (qb + np.sqrt(qb * qb + c_dt * c_dt))
        if dt_p < dt_min:
            dt_min = dt_p
            dt_point = p
    return e_int, 0.0, e_bv, dt_min, dt_point, -1, FAIL_NONE


def attach(fe, model, options) -> None:
    """Give the FE family ``fe`` (:class:`fecrk.elements.hex_fe.HexFE`) its selectively integrated cells:
    every cell with ``integration = selective``, else ``model.selective_cells`` (none by default)."""
    cells = np.arange(model.mesh.num_cells) if options.integration == "selective" else model.selective_cells
    if cells is None or np.asarray(cells).size == 0:
        return
    cells = np.unique(np.asarray(cells, dtype=np.int64))
    fe.state.gauss_points().add(cells)
    fe.use_selective(cells, selective_forces, SCRATCH_SIZE, SHAPE_DERIVATIVES)
