"""Variationally consistent integration (VCI) of the RK / coupled rows with one Gauss point per cell.

The problem. A Galerkin method passes the linear patch test only if its quadrature satisfies the
*integration constraint* (Chen et al. 2001; Chen, Hillman & Rueter 2013, IJNME 95): for every node I

    sum_p dPsi_I/dX(X_p) V0_p  =  b_I := oint_Gamma Psi_I N dGamma                          (1)

(the discrete divergence theorem in the reference configuration; the sum runs over ALL Gauss points,
FE and RK). Then a uniform stress sigma gives nodal forces ``f_I = sigma . b_I``: zero at interior
nodes and exactly the consistent traction load at boundary nodes. One-point Gauss quadrature of a
trilinear cell satisfies (1) cell by cell (the FB vectors are the exact cell integrals of dN/dX), but
one point per cell does not integrate the rational RK functions exactly: on irregular cells a uniform
stress leaves spurious interior forces (``tests/test_rk_method.py``: 28 % stress scatter at s = 1.01).

The correction ("consistency-preserving linear VCI", this module's variant). The RK/coupled rows'
gradients get an additive correction ``dPsi~_I(X_p) = dPsi_I(X_p) + delta_Ip`` with

    delta_Ip = w_Ip (lambda_I - a_p - G_p (X_I - Xbar_p)),   w_Ip = |Psi_I(X_p)|               (2)

where ``lambda_I`` (3-vector per node, 1/m) are unknowns and ``(a_p, G_p)`` is the w-weighted
least-squares linear fit of ``lambda`` over the row of point p. Without the fit term (2) is Chen,
Hillman & Rueter's linear VCI ``Psi_I xi_I``, whose ``xi_I`` follows node by node, but which destroys
the pointwise reproducing conditions of the gradient (``sum_I delta_Ip != 0``): they apply it to the
*test* functions only (Petrov-Galerkin). Here one set of gradients gives both the kinematics
(``F = sum x_I (x) dPsi_I/dX``) and the forces, so that variant would make a rigid translation strain
the body and break conservation of linear and angular momentum. Removing the row's linear fit makes
``delta_p`` orthogonal to ``{1, X_I}`` over the row, so at every point, exactly:

    sum_I dPsi~_I = 0,    sum_I X_I (x) dPsi~_I = I                                          (3)

(linear reproduction of the gradients kept: ``F`` exact for affine motion, ``sum_I f_I = 0`` and
``sum_I f_I (x) x_I`` symmetric for any stress). The price: (1) couples the nodes,
``A lambda = r`` with ``r = b - sum_p V0_p dPsi`` (the constraint residual) and

    A = sum_p V0_p E_p^T (W_p - W_p H_p M_p^-1 H_p^T W_p) E_p,   M_p = H_p^T W_p H_p,
    H_p rows = [1, (X_I - Xbar_p)/l_p]                                                        (4)

symmetric positive semi-definite. It is the minimum-norm (weighted) correction satisfying (1) and (3),
solved by Jacobi-preconditioned conjugate gradients with a matrix-free product: O(nnz) work per
iteration, no assembly (one 4x4 matrix per point). A's null space holds every ``lambda`` that is
linear over each row: global linear fields, and mesh-dependent ones (at s = 1.01 rows do not straddle
a plane of nodes, so functions piecewise linear across such planes are null too); the system is
solvable when ``r`` is orthogonal to all of them, which the FE boundary trace guarantees (below). A
is like a fourth-order difference operator, so Jacobi-CG needs O((L/h)^2) iterations: measured
(one core) 0.06 s for the 192-cell test cylinder, 3.8 s / 2.3 s for the 4608-cell TXC cylinder
(s = 1.01 / 1.6, 1700 / 370 iterations), 25 s / 20 s for a distorted 24^3 box. At conversions pass
the previous multipliers (``lam0``). FE rows are never changed (they already integrate exactly);
coupled rows are corrected as a whole (their FE part included).

What is lost: the corrected gradient is no longer the derivative of a function (it is an "assumed
gradient", as in SCNI or VCI); ``psi`` is unchanged. Nodes whose residual is non-zero but that sit in
no RK row cannot be corrected; :func:`vci_correct` reports them (``info["uncorrectable"]``).

The boundary term b (:func:`boundary_shape_integrals`). Sum over the exterior facets of the
reference mesh of ``int Psi_I N dGamma`` by 2x2 Gauss on each bilinear quadrilateral facet. Which
``Psi`` a facet carries is the test function of the boundary term, and must match how boundary loads
are assembled:

* ``trace="fe"`` (default): the bilinear facet functions ``N_I`` on every facet. This is how
  :func:`fecrk.loads.add_pressure_forces` distributes tractions (exactly so on parallelogram facets),
  and 2x2 Gauss is exact for it. It is also the trace for which (1)+(3) is *provably* solvable: then
  ``r = sum_{RK p} rho_p`` with ``rho_p = b^FE_p - V0_p dPsi_p`` (``b^FE_p`` the cell's FB vectors,
  ``b^FE_pI = oint_cell N_I N dGamma``), supported on row p (a row holds its cell's 8 vertices)
  and annihilated by every lambda that is linear on row p, i.e. by every null vector of A. On a
  regular grid at s <= 1.5 the rows are FE rows, rho_p = 0 and the correction is zero.
* ``trace="active"``: the approximation active in the facet's cell; the cell's R is one number, so
  on its facets ``Psi_I = (1 - R_c) N_I + R_c Psi_I^RK`` (5), exactly as its blended row at the
  centroid (RK values from :func:`fecrk.meshfree.rk.build_rk_tables` at the facet Gauss points); each exterior
  facet belongs to one cell, so (5) is unambiguous. Consistent with tractions distributed by the RK
  functions (which :mod:`fecrk.loads` does not do). The extra boundary term ``b^active - b^FE`` need
  not be orthogonal to A's mesh-dependent null vectors: e.g. the O-grid cylinder at s = 1.01 with an
  FE layer at z = 0 and RK trace on the lateral facets above it leaves 3e-5 of the residual that no
  correction of this form can remove (``residual_after`` reports it; CG stops on stagnation). With
  all cells RK, or at s = 1.6, it was solvable in every case tried.

Both traces satisfy ``sum_I b_I = 0`` and ``sum_I X_I (x) b_I = V I`` exactly (2x2 Gauss integrates
``N dGamma`` and ``X N dGamma`` on bilinear facets exactly, and Psi^RK reproduces linear fields).

Why a target over the *exterior* boundary only: the blended approximation (5) jumps across faces
between cells of different R; integrating cell by cell would add those jumps to b and leave interior
forces under a uniform stress. (1) with exterior facets only is what "uniform stress -> zero interior
nodal forces" requires.

Usage (set-up and at each conversion; serial, or per rank with the rank's exterior facets)::

    quads, owners = exterior_facets(cells)            # or md.boundary_facet_quads() + facet_owners
    b = boundary_shape_integrals(X, node_h, support, cells, R, quads, owners)
    tables = vci_correct(tables, points, cells, X, fe_points, b)

MPI note: (1) is a sum over all cells touching node I's support; a rank sees only its own cells, so
the residual of shared nodes must be summed over ranks before solving, and the solve is global. This
module is serial: per rank it makes each rank's own constraint hold, which is exact only for nodes
whose support lies inside the rank.
"""
from __future__ import annotations

import numba
import numpy as np

from fecrk.elements.hex_ops import HEX_FACES, volume_gradients

#: 2-point Gauss abscissae on [-1, 1] (weights 1).
GAUSS2 = np.array([-1.0, 1.0]) / np.sqrt(3.0)
#: Corner coordinates of a cyclic quad (q0, q1, q2, q3) in its (xi, eta) square.
QUAD_CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


# ---------------------------------------------------------------------------------------------------
# Exterior facets and their quadrature
# ---------------------------------------------------------------------------------------------------

def _face_keys(faces):
    s = np.sort(np.asarray(faces, dtype=np.int64), axis=1)
    return np.ascontiguousarray(s).view(np.dtype((np.void, 32))).ravel()


def exterior_facets(cells):
    """Faces of ``cells`` that belong to exactly one cell: ((n, 4) cyclic node quads, (n,) owner cell).

    Serial meshes only (a face shared with another rank's cell would appear exterior here); under
    MPI pass ``md.boundary_facet_quads()`` to :func:`facet_owners` instead.
    """
    cells = np.asarray(cells, dtype=np.int64)
    faces = cells[:, HEX_FACES].reshape(-1, 4)
    keys = _face_keys(faces)
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    once = counts[inverse] == 1
    idx = np.flatnonzero(once)
    return faces[idx], (idx // 6).astype(np.int64)


def facet_owners(quads, cells):
    """Owning cell of each quad (-1 if no cell of ``cells`` has this face)."""
    cells = np.asarray(cells, dtype=np.int64)
    faces = cells[:, HEX_FACES].reshape(-1, 4)
    fkeys = _face_keys(faces)
    order = np.argsort(fkeys)
    sk = fkeys[order]
    qk = _face_keys(quads)
    pos = np.searchsorted(sk, qk)
    pos = np.minimum(pos, len(sk) - 1)
    found = sk[pos] == qk
    return np.where(found, order[pos] // 6, -1).astype(np.int64)


def facet_quadrature(quads, owners, cells, X, order=2):
    """Gauss points of the exterior facets and their outward area vectors.

    Each quad ``(q0, q1, q2, q3)`` (ordered around the face) is the bilinear map of the square with
    corners :data:`QUAD_CORNERS`; the area vector at ``(xi, eta)`` is ``w dX/dxi x dX/deta``, turned
    outward of the owning cell (as :func:`fecrk.loads.orient_outward` decides it).

    Returns:
        (points (n*q, 3), area (n*q, 3) outward N dGamma weights (m^2), N (q, 4) bilinear corner
        values at the q = order^2 points of every facet).
    """
    X = np.asarray(X, dtype=np.float64)
    quads = np.asarray(quads, dtype=np.int64)
    if order == 2:
        g, gw = GAUSS2, np.ones(2)
    else:
        g, gw = np.polynomial.legendre.leggauss(order)
    xi, eta = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    w = np.outer(gw, gw).ravel()
    cx, cy = QUAD_CORNERS[:, 0], QUAD_CORNERS[:, 1]
    N = 0.25 * (1 + np.outer(xi, cx)) * (1 + np.outer(eta, cy))          # (q, 4)
    dNx = 0.25 * cx[None, :] * (1 + np.outer(eta, cy))
    dNy = 0.25 * cy[None, :] * (1 + np.outer(xi, cx))
    Xq = X[quads]                                                           # (n, 4, 3)
    pts = np.einsum("qa,nai->nqi", N, Xq)
    t1 = np.einsum("qa,nai->nqi", dNx, Xq)
    t2 = np.einsum("qa,nai->nqi", dNy, Xq)
    area = np.cross(t1, t2) * w[None, :, None]
    d = np.cross(Xq[:, 2] - Xq[:, 0], Xq[:, 3] - Xq[:, 1])
    centre = X[cells[owners]].mean(axis=1)
    sign = np.where(np.einsum("ni,ni->n", d, Xq.mean(axis=1) - centre) > 0, 1.0, -1.0)
    area *= sign[:, None, None]
    return pts.reshape(-1, 3), area.reshape(-1, 3), N


def boundary_shape_integrals(node_X, node_h, support, cells, R, quads, owners=None, *, trace="fe",
                             order=2, rk_tables=None):
    """``b_I = sum over exterior facets of int Psi_I N dGamma`` (reference configuration), (N, 3).

    Args:
        node_X: (N, 3) reference node coordinates (m).
        node_h: (N, 3) nodal spacing used for the RK rows (``RKPointSet.node_h``); unused for "fe".
        support: normalised RK support s; unused for "fe".
        cells: (C, 8) FB cell table.
        R: (C,) coupling value of every cell (0: FE; ``solver.state.coupling``); a scalar broadcasts.
        quads: (n, 4) node quads of the exterior facets, ordered around each face.
        owners: (n,) owning cell of each quad; None: found with :func:`facet_owners` (quads with no
            owner among ``cells`` are dropped, as :func:`fecrk.loads.orient_outward` does).
        trace: "fe" (the bilinear facet functions everywhere; default, see the module doc) or
            "active" (Eq. 5: the blended function of the facet's cell).
        order: Gauss points per direction on each facet (2: exact for the FE trace).
        rk_tables: optional prebuilt :class:`fecrk.meshfree.rk.RKTables` at the facet Gauss points of the
            facets with R > 0 (in the order of :func:`facet_quadrature`), to skip the RK build.

    Returns:
        float64 (N, 3), m^2.
    """
    from fecrk.meshfree.rk import build_rk_tables
    if trace not in ("active", "fe"):
        raise ValueError(f"trace = {trace!r}: use 'active' or 'fe'")
    X = np.ascontiguousarray(node_X, dtype=np.float64)
    cells = np.asarray(cells, dtype=np.int64)
    quads = np.asarray(quads, dtype=np.int64).reshape(-1, 4)
    R = np.broadcast_to(np.asarray(R, dtype=np.float64), (cells.shape[0],))
    if owners is None:
        owners = facet_owners(quads, cells)
    owners = np.asarray(owners, dtype=np.int64)
    keep = owners >= 0
    quads, owners = quads[keep], owners[keep]
    b = np.zeros((X.shape[0], 3))
    if quads.shape[0] == 0:
        return b
    pts, area, N = facet_quadrature(quads, owners, cells, X, order)
    q = N.shape[0]
    Rf = R[owners] if trace == "active" else np.zeros(owners.shape[0])
    # FE part: (1 - R) sum_q N_a(q) area_q to the facet's 4 nodes
    wfe = (1.0 - Rf)[:, None, None] * np.einsum("qa,nqi->nai", N, area.reshape(-1, q, 3))
    for i in range(3):
        b[:, i] += np.bincount(quads.ravel(), wfe[:, :, i].ravel(), minlength=X.shape[0])
    rk_facets = np.flatnonzero(Rf > 0.0)
    if rk_facets.size:
        sel = (rk_facets[:, None] * q + np.arange(q)[None, :]).ravel()
        T = rk_tables if rk_tables is not None else build_rk_tables(X, node_h, pts[sel], support)
        counts = np.diff(T.offsets)
        weight = np.repeat(Rf[rk_facets], q)[:, None] * area[sel]           # (m, 3)
        contrib = T.psi[:, None] * np.repeat(weight, counts, axis=0)
        nodes = np.asarray(T.nodes, dtype=np.int64)
        for i in range(3):
            b[:, i] += np.bincount(nodes, contrib[:, i], minlength=X.shape[0])
    return b


# ---------------------------------------------------------------------------------------------------
# Volume side: sum_p V0_p dPsi_I/dX(X_p)
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _fe_integrals(cells, X, fe_points, out, gross):
    xe = np.empty((8, 3))
    bb = np.empty((8, 3))
    for k in range(fe_points.shape[0]):
        c = fe_points[k]
        for a in range(8):
            for i in range(3):
                xe[a, i] = X[cells[c, a], i]
        volume_gradients(xe, bb)            # V0 dN/dX at the centroid (FB uniform gradient)
        for a in range(8):
            for i in range(3):
                out[cells[c, a], i] += bb[a, i]
                gross[cells[c, a]] += abs(bb[a, i])


@numba.njit(cache=True)
def _rk_integrals(offsets, nodes, dpsi, volume0, out, gross):
    for k in range(volume0.shape[0]):
        v = volume0[k]
        for m in range(offsets[k], offsets[k + 1]):
            I = nodes[m]
            for i in range(3):
                out[I, i] += v * dpsi[m, i]
                gross[I] += abs(v * dpsi[m, i])


def volume_integrals(tables, cells, X, fe_points, num_nodes=None):
    """(sum over all Gauss points of V0_p dPsi_I/dX (N, 3), gross (N,) = sum of |terms|).

    FE points contribute their FB vectors (``V0 dN/dX``), RK / coupled points their table rows.
    ``gross`` is the size of the terms that cancel in the sum: the scale for relative errors.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    n = X.shape[0] if num_nodes is None else num_nodes
    out = np.zeros((n, 3))
    gross = np.zeros(n)
    offsets, nodes, psi, dpsi, volume0 = tables
    _rk_integrals(np.asarray(offsets, dtype=np.int64), np.asarray(nodes, dtype=np.int64),
                  np.ascontiguousarray(dpsi, dtype=np.float64), np.asarray(volume0, dtype=np.float64), out, gross)
    _fe_integrals(np.ascontiguousarray(cells, dtype=np.int64), X, np.asarray(fe_points, dtype=np.int64), out, gross)
    return out, gross


def constraint_residual(tables, cells, X, fe_points, b):
    """``r_I = b_I - sum_p V0_p dPsi_I/dX`` (N, 3) and its scale ``gross`` (N,) (see volume_integrals)."""
    vol, gross = volume_integrals(tables, cells, X, fe_points, b.shape[0])
    return np.asarray(b, dtype=np.float64) - vol, gross


# ---------------------------------------------------------------------------------------------------
# The correction (Eqs. 2-4 of the module doc)
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _point_frames(offsets, nodes, psi, X, centre, scale, Minv):
    """Per point: w-weighted centre, length scale and the inverse of M = H^T W H (4x4)."""
    M = np.zeros((4, 4))
    H = np.zeros(4)
    for k in range(centre.shape[0]):
        k0 = offsets[k]
        k1 = offsets[k + 1]
        ws = 0.0
        for i in range(3):
            centre[k, i] = 0.0
        for m in range(k0, k1):
            w = abs(psi[m])
            ws += w
            for i in range(3):
                centre[k, i] += w * X[nodes[m], i]
        for i in range(3):
            centre[k, i] /= ws
        l2 = 0.0
        for m in range(k0, k1):
            w = abs(psi[m])
            for i in range(3):
                d = X[nodes[m], i] - centre[k, i]
                l2 += w * d * d
        scale[k] = np.sqrt(l2 / ws)
        for i in range(4):
            for j in range(4):
                M[i, j] = 0.0
        for m in range(k0, k1):
            w = abs(psi[m])
            H[0] = 1.0
            for i in range(3):
                H[i + 1] = (X[nodes[m], i] - centre[k, i]) / scale[k]
            for i in range(4):
                for j in range(4):
                    M[i, j] += w * H[i] * H[j]
        Minv[k] = np.linalg.inv(M)


@numba.njit(cache=True)
def _fit(k0, k1, nodes, psi, X, c, s, Minv, lam, coef, H):
    """coef (4, 3) = M^-1 H^T W lam over one row."""
    t = np.zeros((4, 3))
    for m in range(k0, k1):
        w = abs(psi[m])
        I = nodes[m]
        H[0] = 1.0
        for i in range(3):
            H[i + 1] = (X[I, i] - c[i]) / s
        for a in range(4):
            for j in range(3):
                t[a, j] += w * H[a] * lam[I, j]
    for a in range(4):
        for j in range(3):
            v = 0.0
            for b in range(4):
                v += Minv[a, b] * t[b, j]
            coef[a, j] = v


@numba.njit(cache=True)
def _apply(offsets, nodes, psi, X, volume0, centre, scale, Minv, lam, out):
    """out = A lam (Eq. 4), matrix-free; O(nnz)."""
    out[:] = 0.0
    coef = np.zeros((4, 3))
    H = np.zeros(4)
    for k in range(volume0.shape[0]):
        k0 = offsets[k]
        k1 = offsets[k + 1]
        _fit(k0, k1, nodes, psi, X, centre[k], scale[k], Minv[k], lam, coef, H)
        v = volume0[k]
        for m in range(k0, k1):
            w = abs(psi[m])
            I = nodes[m]
            H[0] = 1.0
            for i in range(3):
                H[i + 1] = (X[I, i] - centre[k, i]) / scale[k]
            for j in range(3):
                fitted = coef[0, j] * H[0] + coef[1, j] * H[1] + coef[2, j] * H[2] + coef[3, j] * H[3]
                out[I, j] += v * w * (lam[I, j] - fitted)


@numba.njit(cache=True)
def _diagonal(offsets, nodes, psi, X, volume0, centre, scale, Minv, out):
    H = np.zeros(4)
    for k in range(volume0.shape[0]):
        for m in range(offsets[k], offsets[k + 1]):
            w = abs(psi[m])
            I = nodes[m]
            H[0] = 1.0
            for i in range(3):
                H[i + 1] = (X[I, i] - centre[k, i]) / scale[k]
            q = 0.0
            for a in range(4):
                for b in range(4):
                    q += H[a] * Minv[k, a, b] * H[b]
            out[I] += volume0[k] * w * (1.0 - w * q)


@numba.njit(cache=True)
def _corrected(offsets, nodes, psi, dpsi, X, centre, scale, Minv, lam, out):
    """out = dpsi + delta (Eq. 2), then delta re-projected once (H^T delta = 0 to round-off of delta).

    lam can be much larger than delta (it has components along nearly null directions of A), so
    the fit subtraction loses digits; the second projection, with delta itself, restores the
    reproducing conditions (3) to round-off relative to delta.
    """
    coef = np.zeros((4, 3))
    t = np.zeros((4, 3))
    H = np.zeros(4)
    for k in range(centre.shape[0]):
        k0 = offsets[k]
        k1 = offsets[k + 1]
        _fit(k0, k1, nodes, psi, X, centre[k], scale[k], Minv[k], lam, coef, H)
        for a in range(4):
            for j in range(3):
                t[a, j] = 0.0
        for m in range(k0, k1):
            w = abs(psi[m])
            I = nodes[m]
            H[0] = 1.0
            for i in range(3):
                H[i + 1] = (X[I, i] - centre[k, i]) / scale[k]
            for j in range(3):
                fitted = coef[0, j] * H[0] + coef[1, j] * H[1] + coef[2, j] * H[2] + coef[3, j] * H[3]
                d = w * (lam[I, j] - fitted)
                out[m, j] = d
                for a in range(4):
                    t[a, j] += H[a] * d
        for a in range(4):
            for j in range(3):
                v = 0.0
                for c in range(4):
                    v += Minv[k, a, c] * t[c, j]
                coef[a, j] = v
        for m in range(k0, k1):
            w = abs(psi[m])
            I = nodes[m]
            H[0] = 1.0
            for i in range(3):
                H[i + 1] = (X[I, i] - centre[k, i]) / scale[k]
            for j in range(3):
                fitted = coef[0, j] * H[0] + coef[1, j] * H[1] + coef[2, j] * H[2] + coef[3, j] * H[3]
                out[m, j] = dpsi[m, j] + (out[m, j] - w * fitted)


def _solve(offsets, nodes, psi, X, volume0, centre, length, Minv, rhs, inv_d, active, tol, maxiter,
           lam0=None, patience=1000):
    """Jacobi-preconditioned CG for A lam = rhs (three independent columns at once).

    A is singular (module doc); the right-hand side is orthogonal to its null space, and the
    residual is kept orthogonal to the known part of it (the linear fields over the active nodes) to
    stop round-off from accumulating there. Round-off in the other (mesh-dependent) null or nearly
    null directions makes plain CG wander once it reaches ~1e-13: the best iterate is kept and the
    iteration stops after ``patience`` iterations without improvement.
    """
    n = rhs.shape[0]
    Q = np.zeros((n, 4))
    Q[active, 0] = 1.0
    Q[active, 1:] = X[active]
    Q, _ = np.linalg.qr(Q)

    def deflate(v):
        return v - Q @ (Q.T @ v)

    def apply(v, out):
        _apply(offsets, nodes, psi, X, volume0, centre, length, Minv, v, out)
        return out

    Ap = np.empty((n, 3))
    if lam0 is None:
        lam = np.zeros((n, 3))
        res = deflate(rhs)
    else:
        lam = np.where(active[:, None], np.asarray(lam0, dtype=np.float64), 0.0)
        res = deflate(rhs - apply(lam, Ap))
    best, best_err, since = lam.copy(), np.abs(res).max(), 0
    z = res * inv_d[:, None]
    p = z.copy()
    rz = np.einsum("ij,ij->j", res, z)
    it = 0
    while best_err > tol and it < maxiter and since < patience:
        apply(p, Ap)
        pAp = np.einsum("ij,ij->j", p, Ap)
        alpha = np.where(pAp > 0, rz / np.where(pAp > 0, pAp, 1.0), 0.0)
        lam += alpha * p
        if it % 50 == 49:                   # true residual now and then (no drift)
            res = deflate(rhs - apply(lam, Ap))
        else:
            res = deflate(res - alpha * Ap)
        err = np.abs(res).max()
        if err < best_err:
            best, best_err, since = lam.copy(), err, 0
        else:
            since += 1
        z = res * inv_d[:, None]
        rz_new = np.einsum("ij,ij->j", res, z)
        beta = np.where(rz > 0, rz_new / np.where(rz > 0, rz, 1.0), 0.0)
        p = z + beta * p
        rz = rz_new
        it += 1
    return best, it


def vci_correct(tables, points, cells, X, fe_points, b, *, rtol=1e-13, maxiter=20000, lam0=None,
                return_info=False):
    """RK / coupled tables whose gradients satisfy the integration constraint (1) for every node.

    Args:
        tables: ``(offsets, nodes, psi, dpsi_dX, volume0)`` of :func:`fecrk.elements.hex_rk.build_point_tables`.
        points: (P,) cell ids of the rows (row k is cell ``points[k]``); only checked against fe_points.
        cells: (C, 8) FB cell table; X: (N, 3) reference coordinates (m).
        fe_points: cell ids of the FE Gauss points (all cells not in ``points``; ``store.fe_points``).
        b: (N, 3) boundary integrals of :func:`boundary_shape_integrals`.
        rtol: CG stops when every node's residual is below ``rtol`` times the largest ``gross``
            (sum of the magnitudes of its terms; see :func:`volume_integrals`).
        maxiter: CG iteration limit.
        lam0: (N, 3) warm start, e.g. ``info["lam"]`` of the previous call (after a conversion the
            rows change only near the converted points, so the previous multipliers are close).
        return_info: also return a dict of diagnostics.

    Returns:
        Tables with the same offsets, nodes, psi and volume0 (the same arrays) and a new dpsi_dX
        satisfying (1) and the pointwise reproducing conditions (3); with ``return_info``,
        ``(tables, info)`` where info has "residual_before", "residual_after" (max_I |r_I| / max gross),
        "iterations", "max_correction" (max |delta| / max |dPsi|), "uncorrectable" (nodes with a
        residual above tolerance that are in no RK row) and "lam" (the multipliers, for ``lam0``).
    """
    offsets, nodes, psi, dpsi, volume0 = tables
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    nodes = np.ascontiguousarray(nodes, dtype=np.int64)
    psi = np.ascontiguousarray(psi, dtype=np.float64)
    dpsi = np.ascontiguousarray(dpsi, dtype=np.float64)
    volume0 = np.ascontiguousarray(volume0, dtype=np.float64)
    X = np.ascontiguousarray(X, dtype=np.float64)
    points = np.asarray(points, dtype=np.int64)
    fe_points = np.asarray(fe_points, dtype=np.int64)
    if np.intersect1d(points, fe_points).size:
        raise ValueError("a cell is both an RK point and an FE point")
    n = X.shape[0]
    r, gross = constraint_residual((offsets, nodes, psi, dpsi, volume0), cells, X, fe_points, b)
    scale = float(gross.max()) if gross.size else 1.0
    tol = rtol * scale
    info = {"residual_before": float(np.abs(r).max() / scale) if r.size else 0.0}
    P = volume0.shape[0]
    active = np.zeros(n, dtype=bool)
    active[nodes] = True
    bad = np.flatnonzero(~active & (np.abs(r).max(axis=1) > max(tol, 1e-12 * scale)))
    info["uncorrectable"] = bad
    if P == 0:
        info.update(residual_after=info["residual_before"], iterations=0, max_correction=0.0,
                    lam=np.zeros((n, 3)))
        return ((offsets, nodes, psi, dpsi, volume0), info) if return_info else (offsets, nodes, psi, dpsi, volume0)
    centre = np.empty((P, 3))
    length = np.empty(P)
    Minv = np.empty((P, 4, 4))
    _point_frames(offsets, nodes, psi, X, centre, length, Minv)
    diag = np.zeros(n)
    _diagonal(offsets, nodes, psi, X, volume0, centre, length, Minv, diag)
    dmax = diag.max()
    inv_d = np.where(active & (diag > 1e-14 * dmax), 1.0 / np.where(diag > 0, diag, 1.0), 0.0)
    rr = np.where(active[:, None], r, 0.0)
    lam, it = _solve(offsets, nodes, psi, X, volume0, centre, length, Minv, rr, inv_d, active, tol, maxiter,
                     lam0)
    out = np.empty_like(dpsi)
    _corrected(offsets, nodes, psi, dpsi, X, centre, length, Minv, lam, out)
    new = (offsets, nodes, psi, out, volume0)
    if not return_info:
        return new
    r_after, _ = constraint_residual(new, cells, X, fe_points, b)
    info.update(residual_after=float(np.abs(r_after).max() / scale), iterations=it, lam=lam,
                max_correction=float(np.abs(out - dpsi).max() / max(np.abs(dpsi).max(), 1e-300)))
    return new, info
