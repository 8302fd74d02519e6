"""Lagrangian reproducing-kernel (RK) shape functions and their CSR tables (paper Section 2.2).

For every RK Gauss point ``p`` at reference position ``X_p`` this module computes, once, in the
reference configuration:

* the neighbour nodes ``I`` whose box support contains ``X_p``;
* the linear RK shape functions (Eq. 13)::

      Psi_I(X) = H(0)^T M(X)^-1 H(X - X_I) Phi_I(X - X_I),
      M(X)     = sum_I H(X - X_I) H(X - X_I)^T Phi_I(X - X_I)           (Eq. 11)

  with the linear basis ``H(X - X_I) = [1, X - X_I, Y - Y_I, Z - Z_I]`` (Eq. 7, n = 1);
* their reference derivatives ``dPsi_I/dX_j`` (Eq. 18, product rule with
  ``d(M^-1) = -M^-1 dM M^-1``).

The solver maps the derivatives to the current configuration each step with the chain rule
(Eq. 19): ``F = sum_I x_I (x) dPsi_I/dX`` (:func:`deformation_gradient`) and
``dPsi_I/dx = dPsi_I/dX . F^-1``.

Kernel (Eq. 5): the cubic B-spline ``phi(z)`` with a tensor-product (box) support,
``Phi_I(X) = phi(z_x) phi(z_y) phi(z_z)``, ``z_j = |X_j - X_Ij| / a_Ij`` and ``a_I = s * h_I`` per
direction, where ``h_I`` is the nodal spacing (:func:`nodal_spacing`) and ``s`` the normalised
support (paper: 1.01).

Numerical choices (documented "why"s):

* **Scaled basis.** The monomials are divided by a per-point length ``c_j`` (the mean support of the
  point's neighbours in direction ``j``): ``H = [1, (X - X_I)/c_x, ...]``. This is ``H' = D H`` with a
  diagonal ``D`` whose first entry is 1, so ``H'(0) = H(0)`` and the shape functions are *identical*
  (``D`` cancels in Eq. 13); only the moment matrix becomes dimensionless, which makes its condition
  number a scale-free measure of how well the point is covered. The scale must be common to all
  neighbours of a point (a per-node scale would break linear reproduction), and since ``Psi`` is the
  same function for every fixed ``D``, the derivatives may treat ``c`` as a constant.
* **Support edge.** ``phi`` vanishes with its first two derivatives at ``z = 1``. A node is a
  neighbour only if ``z_j < 1 - 1e-10`` in all three directions; the nodes this drops have
  ``Phi < 1.4e-30`` (below round-off of any other term), and the cut makes "exactly at the edge"
  robust to the last-bit noise of coordinates (so a regular-grid centroid at s = 1.5 sees 8 nodes,
  not 8 plus 56 with ``Phi ~ 1e-48``).
* **Conditioning.** ``M`` is factored by Cholesky in place (it is symmetric positive semi-definite).
  Its 1-norm condition number ``kappa_1 = ||M||_1 ||M^-1||_1`` (within a factor 4 of the 2-norm one
  for a 4 x 4 matrix) is stored per point. The set-up fails with :class:`RKSetupError` when it exceeds
  ``cond_limit`` (default 1e8): the reproducing conditions hold only to about ``kappa * 1e-16``, so at
  1e8 half of the double-precision digits are gone, and a nearly singular ``M`` means the point is
  about to lose its last neighbour in some direction (coplanar or fewer than 4 nodes), where the
  shape functions and their gradients blow up and would wreck the explicit time step long before
  anything prints a NaN.

Conventions: lengths in the mesh's unit (SI: m), ``dpsi_dX`` in 1/m. Nothing here imports DOLFINx:
inputs are plain arrays (node coordinates, cell -> node connectivity, Gauss point coordinates).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial import cKDTree

#: Allowed range of the normalised support ``s`` (``a_I = s * h_I``).
SUPPORT_RANGE = (1.0, 3.0)

#: Supports tried, one point at a time, to suggest a fix when the set-up fails.
CANDIDATE_SUPPORTS = (1.01, 1.05, 1.1, 1.2, 1.3, 1.5, 1.75, 2.0, 2.5, 3.0)

#: Relative distance from the support edge inside which a node is not a neighbour (see module doc).
SUPPORT_EDGE_TOL = 1e-10

#: Default bound on the 1-norm condition number of the scaled moment matrix (see module doc).
DEFAULT_COND_LIMIT = 1e8


class RKSetupError(ValueError):
    """An RK point's moment matrix is singular or too ill-conditioned to trust.

    Attributes:
        point_index: index of the (first) failing point in ``point_X``.
        position: its reference coordinates, shape (3,).
        neighbour_count: number of nodes whose support contains it.
        condition: its moment-matrix condition number (``inf`` if singular).
        suggested_support: smallest support from :data:`CANDIDATE_SUPPORTS` that works for this
            point, or ``None`` if none does.
        num_failing: number of points that failed.
    """

    def __init__(self, message, *, point_index, position, neighbour_count, condition,
                 suggested_support, num_failing):
        super().__init__(message)
        self.point_index = point_index
        self.position = position
        self.neighbour_count = neighbour_count
        self.condition = condition
        self.suggested_support = suggested_support
        self.num_failing = num_failing


@dataclass
class RKTables:
    """CSR tables of RK shape functions at a set of points (reference configuration).

    Point ``p``'s neighbours are ``nodes[offsets[p]:offsets[p+1]]`` with values ``psi`` and
    reference gradients ``dpsi_dX`` at the same positions.

    Attributes:
        offsets: int64 (P+1,), CSR row pointers.
        nodes: int32 (int64 if N >= 2**31) (nnz,), neighbour node indices.
        psi: float64 (nnz,), shape function values Psi_I(X_p) (dimensionless).
        dpsi_dX: float64 (nnz, 3), reference derivatives dPsi_I/dX_j (1/length).
        support: the normalised support ``s`` used.
        condition: float64 (P,), 1-norm condition number of each point's scaled moment matrix.
    """

    offsets: np.ndarray
    nodes: np.ndarray
    psi: np.ndarray
    dpsi_dX: np.ndarray
    support: float
    condition: np.ndarray

    @property
    def num_points(self) -> int:
        return len(self.offsets) - 1

    @property
    def neighbour_counts(self) -> np.ndarray:
        """int64 (P,), number of neighbour nodes of each point."""
        return np.diff(self.offsets)

    @property
    def nbytes(self) -> int:
        """Memory held by the tables (bytes)."""
        return int(self.offsets.nbytes + self.nodes.nbytes + self.psi.nbytes
                   + self.dpsi_dX.nbytes + self.condition.nbytes)

    @property
    def bytes_per_point(self) -> float:
        return self.nbytes / max(self.num_points, 1)


# ---------------------------------------------------------------------------------------------------
# Kernel (Eq. 5)
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def cubic_bspline(z):
    """Cubic B-spline kernel phi(z) of Eq. (5), for z = |X - X_I| / a >= 0 (dimensionless)."""
    if z <= 0.5:
        return 2.0 / 3.0 - 4.0 * z * z + 4.0 * z * z * z
    if z <= 1.0:
        w = 1.0 - z
        return 4.0 / 3.0 * w * w * w  # = 4/3 - 4z + 4z^2 - 4/3 z^3, evaluated without cancellation
    return 0.0


@numba.njit(cache=True)
def cubic_bspline_dz(z):
    """Derivative dphi/dz of :func:`cubic_bspline` (z >= 0)."""
    if z <= 0.5:
        return -8.0 * z + 12.0 * z * z
    if z <= 1.0:
        w = 1.0 - z
        return -4.0 * w * w
    return 0.0


@numba.njit(cache=True)
def _axis_kernel(d, a):
    """phi(|d|/a) and its derivative with respect to the point coordinate, d(phi)/dX = phi'(z) sign(d)/a."""
    z = abs(d) / a
    return cubic_bspline(z), cubic_bspline_dz(z) * np.sign(d) / a


@numba.njit(cache=True)
def box_kernel(X, X_I, a_I, grad_out):
    """Tensor-product kernel Phi_I(X) = phi(z_x) phi(z_y) phi(z_z) and its gradient.

    Args:
        X: (3,) evaluation point (length).
        X_I: (3,) node position (length).
        a_I: (3,) support half-widths of node I per direction (length, > 0).
        grad_out: (3,) written with dPhi_I/dX_j (1/length).

    Returns:
        Phi_I(X) (dimensionless).
    """
    w0, g0 = _axis_kernel(X[0] - X_I[0], a_I[0])
    w1, g1 = _axis_kernel(X[1] - X_I[1], a_I[1])
    w2, g2 = _axis_kernel(X[2] - X_I[2], a_I[2])
    grad_out[0] = g0 * w1 * w2
    grad_out[1] = w0 * g1 * w2
    grad_out[2] = w0 * w1 * g2
    return w0 * w1 * w2


# ---------------------------------------------------------------------------------------------------
# Nodal spacing
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _nodal_spacing_kernel(node_X, cell_nodes, h_out):
    num_cells, nodes_per_cell = cell_nodes.shape
    for c in range(num_cells):
        for j in range(3):
            lo = np.inf
            hi = -np.inf
            for k in range(nodes_per_cell):
                v = node_X[cell_nodes[c, k], j]
                lo = min(lo, v)
                hi = max(hi, v)
            extent = hi - lo
            for k in range(nodes_per_cell):
                n = cell_nodes[c, k]
                if extent > h_out[n, j]:
                    h_out[n, j] = extent


def nodal_spacing(node_X, cell_nodes) -> np.ndarray:
    """Nodal spacing h_I per direction: the largest bounding-box extent of the cells touching node I.

    With this choice a cell's centroid (indeed any point of its bounding box) is within ``h_I`` of
    each of the cell's nodes in every direction, so for ``s > 1`` every point of a cell sees at least
    that cell's 8 nodes, which are never coplanar: the moment matrix is invertible.

    Args:
        node_X: (N, 3) node coordinates (length).
        cell_nodes: (num_cells, 8) int node indices of each hexahedron (any vertex order).

    Returns:
        float64 (N, 3) spacing (length); 0 for a node that no cell touches.
    """
    node_X = np.ascontiguousarray(node_X, dtype=np.float64)
    cell_nodes = np.ascontiguousarray(cell_nodes)
    if node_X.ndim != 2 or node_X.shape[1] != 3:
        raise ValueError(f"node_X must have shape (N, 3), got {node_X.shape}")
    if cell_nodes.ndim != 2 or cell_nodes.shape[1] != 8:
        raise ValueError(f"cell_nodes must have shape (num_cells, 8), got {cell_nodes.shape}")
    if not np.issubdtype(cell_nodes.dtype, np.integer):
        raise ValueError(f"cell_nodes must be integer, got {cell_nodes.dtype}")
    if cell_nodes.size and (cell_nodes.min() < 0 or cell_nodes.max() >= len(node_X)):
        raise ValueError(f"cell_nodes has indices outside [0, {len(node_X)})")
    h = np.zeros((len(node_X), 3))
    _nodal_spacing_kernel(node_X, cell_nodes, h)
    return h


# ---------------------------------------------------------------------------------------------------
# Shape functions
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def _filter_candidates(cand_offsets, cand_nodes, node_X, node_a, point_X, keep, counts):
    """Exact box test on the KD-tree's Chebyshev candidates: keep[k] iff z_j < 1 - tol for all j."""
    edge = 1.0 - SUPPORT_EDGE_TOL
    for p in range(len(counts)):
        n = 0
        for k in range(cand_offsets[p], cand_offsets[p + 1]):
            I = cand_nodes[k]
            inside = True
            for j in range(3):
                if abs(point_X[p, j] - node_X[I, j]) >= edge * node_a[I, j]:
                    inside = False
                    break
            keep[k] = inside
            if inside:
                n += 1
        counts[p] = n


@numba.njit(cache=True)
def _spd_inverse(M, L, W, Minv):
    """Minv = M^-1 for a symmetric positive definite 4x4 M via Cholesky M = L L^T, in place.

    ``L`` and ``W`` are 4x4 scratch. Returns False if M is not numerically positive definite
    (a non-positive or NaN pivot), in which case Minv is undefined.
    """
    n = 4
    for i in range(n):
        for j in range(n):
            L[i, j] = 0.0
            W[i, j] = 0.0
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also catches NaN
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = M[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    # W = L^-1 (lower triangular), by forward substitution column by column.
    for j in range(n):
        W[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= L[i, k] * W[k, j]
            W[i, j] = v / L[i, i]
    # M^-1 = W^T W.
    for i in range(n):
        for j in range(i, n):
            v = 0.0
            for k in range(j, n):
                v += W[k, i] * W[k, j]
            Minv[i, j] = v
            Minv[j, i] = v
    return True


@numba.njit(cache=True)
def _norm1(A):
    best = 0.0
    for j in range(A.shape[1]):
        col = 0.0
        for i in range(A.shape[0]):
            col += abs(A[i, j])
        if col > best:
            best = col
    return best


@numba.njit(cache=True)
def _fill_shape_functions(offsets, nodes, node_X, node_a, point_X, psi, dpsi_dX, condition):
    """Values and reference gradients of the linear RK shape functions, written into the CSR arrays.

    ``psi``/``dpsi_dX`` first hold the kernel Phi_I and its gradient (so nothing is recomputed or
    allocated per point), then are overwritten with Psi_I and dPsi_I/dX. A point whose moment matrix
    is singular gets ``condition = inf`` and zero shape functions (the caller raises).
    """
    # Scratch, allocated once for the whole loop.
    M = np.zeros((4, 4))
    dM = np.zeros((3, 4, 4))
    Minv = np.zeros((4, 4))
    L = np.zeros((4, 4))
    W = np.zeros((4, 4))
    H = np.zeros(4)
    b = np.zeros(4)
    db = np.zeros((3, 4))
    t = np.zeros(4)
    r = np.zeros(4)
    c = np.zeros(3)
    w = np.zeros(3)
    g = np.zeros(3)

    for p in range(len(condition)):
        k0 = offsets[p]
        k1 = offsets[p + 1]
        if k1 == k0:
            condition[p] = np.inf
            continue
        # Per-point basis scale: mean support of the neighbours (any common positive scale works).
        for j in range(3):
            c[j] = 0.0
        for k in range(k0, k1):
            for j in range(3):
                c[j] += node_a[nodes[k], j]
        for j in range(3):
            c[j] /= k1 - k0

        for i in range(4):
            for m in range(4):
                M[i, m] = 0.0
                for j in range(3):
                    dM[j, i, m] = 0.0

        # Pass 1: kernel values, moment matrix (Eq. 11) and its derivatives.
        for k in range(k0, k1):
            I = nodes[k]
            H[0] = 1.0
            for j in range(3):
                d = point_X[p, j] - node_X[I, j]
                w[j], g[j] = _axis_kernel(d, node_a[I, j])
                H[j + 1] = d / c[j]
            phi = w[0] * w[1] * w[2]
            dphi0 = g[0] * w[1] * w[2]
            dphi1 = w[0] * g[1] * w[2]
            dphi2 = w[0] * w[1] * g[2]
            psi[k] = phi
            dpsi_dX[k, 0] = dphi0
            dpsi_dX[k, 1] = dphi1
            dpsi_dX[k, 2] = dphi2
            for i in range(4):  # upper triangle only; mirrored after the loop
                for m in range(i, 4):
                    hh = H[i] * H[m]
                    M[i, m] += hh * phi
                    dM[0, i, m] += hh * dphi0
                    dM[1, i, m] += hh * dphi1
                    dM[2, i, m] += hh * dphi2
            # d(H H^T)/dX_j = (e_{j+1} H^T + H e_{j+1}^T) / c_j, upper triangle.
            for j in range(3):
                f = phi / c[j]
                for m in range(4):
                    if m < j + 1:
                        dM[j, m, j + 1] += f * H[m]
                    elif m == j + 1:
                        dM[j, m, m] += 2.0 * f * H[m]
                    else:
                        dM[j, j + 1, m] += f * H[m]
        for i in range(4):
            for m in range(i + 1, 4):
                M[m, i] = M[i, m]
                for j in range(3):
                    dM[j, m, i] = dM[j, i, m]

        if not _spd_inverse(M, L, W, Minv):
            condition[p] = np.inf
            for k in range(k0, k1):
                psi[k] = 0.0
                for j in range(3):
                    dpsi_dX[k, j] = 0.0
            continue
        condition[p] = _norm1(M) * _norm1(Minv)

        # b = M^-1 H(0), plus one step of iterative refinement (cheap; keeps the reproducing
        # conditions at round-off even for moderately ill-conditioned points).
        for i in range(4):
            b[i] = Minv[i, 0]
        for i in range(4):
            v = 1.0 if i == 0 else 0.0
            for m in range(4):
                v -= M[i, m] * b[m]
            r[i] = v
        for i in range(4):
            v = 0.0
            for m in range(4):
                v += Minv[i, m] * r[m]
            b[i] += v
        # db_j = d(M^-1)/dX_j H(0) = -M^-1 dM_j b  (Eq. 18's first term).
        for j in range(3):
            for i in range(4):
                v = 0.0
                for m in range(4):
                    v += dM[j, i, m] * b[m]
                t[i] = v
            for i in range(4):
                v = 0.0
                for m in range(4):
                    v -= Minv[i, m] * t[m]
                db[j, i] = v
            # Refine: residual of M db_j = -dM_j b.
            for i in range(4):
                v = -t[i]
                for m in range(4):
                    v -= M[i, m] * db[j, m]
                r[i] = v
            for i in range(4):
                v = 0.0
                for m in range(4):
                    v += Minv[i, m] * r[m]
                db[j, i] += v

        # Pass 2: Psi_I = (b . H_I) Phi_I (Eq. 13) and Eq. 18's three terms.
        for k in range(k0, k1):
            I = nodes[k]
            H[0] = 1.0
            for j in range(3):
                H[j + 1] = (point_X[p, j] - node_X[I, j]) / c[j]
            phi = psi[k]
            bH = b[0] * H[0] + b[1] * H[1] + b[2] * H[2] + b[3] * H[3]
            for j in range(3):
                dbH = db[j, 0] * H[0] + db[j, 1] * H[1] + db[j, 2] * H[2] + db[j, 3] * H[3]
                dpsi_dX[k, j] = dbH * phi + b[j + 1] / c[j] * phi + bH * dpsi_dX[k, j]
            psi[k] = bH * phi


#: k-nearest queries with more (point, neighbour) entries than this use all cores
PARALLEL_QUERY_ENTRIES = 200_000


def _candidate_neighbours(tree, point_X, radius):
    """Nodes within Chebyshev distance ``radius`` of each point, as CSR (offsets int64, nodes int64).

    Why not just ``query_ball_point``: it returns one Python list per point, which costs more than the
    search itself at 64 neighbours per point. A k-nearest query returns a dense (P, k) array instead;
    k is taken from the ball counts at a sample of points, and the few points whose k-th neighbour is
    still inside the radius (so that they may have more) are redone with an exact ball query.
    """
    num_points = point_X.shape[0]
    num_nodes = tree.n
    bound = radius * (1.0 + 1e-9)  # candidates only; the exact box test follows
    if num_points <= 2000:
        sample = point_X
    else:
        sample = point_X[np.random.default_rng(12345).choice(num_points, 2000, replace=False)]
    k = int(np.max(tree.query_ball_point(sample, bound, p=np.inf, return_length=True)))
    k = max(1, min(num_nodes, k + k // 4 + 1))
    # Threads only pay for large queries: starting them costs about 2 ms, more than a conversion's
    # few dozen points take to search (the result does not depend on the number of workers)
    workers = -1 if num_points * k > PARALLEL_QUERY_ENTRIES else 1
    _, index = tree.query(point_X, k=k, distance_upper_bound=bound, p=np.inf, workers=workers)
    index = np.asarray(index, dtype=np.int64).reshape(num_points, k)
    valid = index < num_nodes
    counts = valid.sum(axis=1)
    nodes = index[valid]
    full = np.flatnonzero(counts == k) if k < num_nodes else np.zeros(0, np.int64)
    if len(full) == 0:
        offsets = np.zeros(num_points + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return offsets, nodes
    # Redo the points that may have more than k candidates with an exact ball query.
    lists = tree.query_ball_point(point_X[full], bound, p=np.inf, return_sorted=False)
    extra_counts = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
    extra_nodes = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64,
                              count=int(extra_counts.sum()))
    counts[full] = extra_counts
    offsets = np.zeros(num_points + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    is_full = np.zeros(num_points, dtype=np.bool_)
    is_full[full] = True
    merged = np.empty(int(offsets[-1]), dtype=np.int64)
    _merge_candidates(offsets, index, valid, is_full, extra_nodes, merged)
    return offsets, merged


@numba.njit(cache=True)
def _merge_candidates(offsets, index, valid, is_full, extra_nodes, merged):
    """Merge k-nearest candidates with the exact ball lists of the ``full`` points into CSR."""
    e = 0
    for p in range(len(offsets) - 1):
        k = offsets[p]
        if is_full[p]:
            n = offsets[p + 1] - offsets[p]
            for m in range(n):
                merged[k + m] = extra_nodes[e + m]
            e += n
        else:
            for m in range(index.shape[1]):
                if valid[p, m]:
                    merged[k] = index[p, m]
                    k += 1


@numba.njit(cache=True)
def _sort_rows_by_key(offsets, nodes, key):
    """Sort every CSR row of ``nodes`` by ``key[node]`` in place (insertion sort: rows are short)."""
    for p in range(offsets.shape[0] - 1):
        for a in range(offsets[p] + 1, offsets[p + 1]):
            node = nodes[a]
            k = key[node]
            b = a - 1
            while b >= offsets[p] and key[nodes[b]] > k:
                nodes[b + 1] = nodes[b]
                b -= 1
            nodes[b + 1] = node


def _build_unchecked(tree, node_X, node_h, point_X, support, node_key=None):
    """Tables for ``point_X`` without the conditioning check (internal)."""
    node_a = support * node_h
    num_points = point_X.shape[0]
    if num_points == 0:
        return RKTables(np.zeros(1, np.int64), np.zeros(0, np.int32), np.zeros(0), np.zeros((0, 3)),
                        float(support), np.zeros(0))
    cand_offsets, cand_nodes = _candidate_neighbours(tree, point_X, float(node_a.max()))
    keep = np.empty(len(cand_nodes), dtype=np.bool_)
    counts = np.empty(num_points, dtype=np.int64)
    _filter_candidates(cand_offsets, cand_nodes, node_X, node_a, point_X, keep, counts)
    offsets = np.zeros(num_points + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    index_type = np.int32 if len(node_X) < 2**31 else np.int64
    nodes = cand_nodes[keep].astype(index_type)
    if node_key is not None:
        _sort_rows_by_key(offsets, nodes, node_key)
    psi = np.empty(len(nodes))
    dpsi_dX = np.empty((len(nodes), 3))
    condition = np.empty(num_points)
    _fill_shape_functions(offsets, nodes, node_X, node_a, point_X, psi, dpsi_dX, condition)
    return RKTables(offsets, nodes, psi, dpsi_dX, float(support), condition)


def _check_support(support):
    lo, hi = SUPPORT_RANGE
    if not (np.isfinite(support) and lo <= support <= hi):
        raise ValueError(f"support = {support!r} is outside the allowed range [{lo:g}, {hi:g}] "
                         f"(normalised support s, a_I = s * h_I; the paper uses 1.01)")


def _validated(node_X, node_h, point_X):
    node_X = np.ascontiguousarray(node_X, dtype=np.float64)
    point_X = np.ascontiguousarray(point_X, dtype=np.float64)
    if node_X.ndim != 2 or node_X.shape[1] != 3:
        raise ValueError(f"node_X must have shape (N, 3), got {node_X.shape}")
    if point_X.ndim != 2 or point_X.shape[1] != 3:
        raise ValueError(f"point_X must have shape (P, 3), got {point_X.shape}")
    node_h = np.asarray(node_h, dtype=np.float64)
    if node_h.ndim == 1:
        node_h = np.repeat(node_h[:, None], 3, axis=1)
    node_h = np.ascontiguousarray(node_h)
    if node_h.shape != node_X.shape:
        raise ValueError(f"node_h must have shape {node_X.shape} (or ({len(node_X)},)), got {node_h.shape}")
    if not np.all(np.isfinite(node_X)):
        raise ValueError("node_X has non-finite coordinates")
    if not np.all(np.isfinite(point_X)):
        bad = int(np.flatnonzero(~np.isfinite(point_X).all(axis=1))[0])
        raise ValueError(f"point_X has non-finite coordinates at point {bad}")
    bad_h = ~(np.isfinite(node_h) & (node_h > 0.0))
    if np.any(bad_h):
        n = int(np.flatnonzero(bad_h.any(axis=1))[0])
        raise ValueError(f"node_h must be positive and finite; node {n} has h = {node_h[n]} "
                         f"(a node no cell touches? see nodal_spacing)")
    return node_X, node_h, point_X


def _smallest_working_support(tree, node_X, node_h, points, support, cond_limit):
    """First candidate support > ``support`` at which all ``points`` are well conditioned."""
    for s in CANDIDATE_SUPPORTS:
        if s <= support:
            continue
        trial = _build_unchecked(tree, node_X, node_h, points, s)
        if np.all(trial.condition <= cond_limit):
            return s
    return None


def build_rk_tables(node_X, node_h, point_X, support, cond_limit=DEFAULT_COND_LIMIT, tree=None,
                    node_key=None) -> RKTables:
    """Linear Lagrangian RK shape functions and reference gradients at ``point_X``, as CSR tables.

    Neighbours come from a KD-tree (``scipy.spatial.cKDTree``) query in the Chebyshev norm with the
    largest support, filtered exactly by each node's box; cost O((N + P) log N + nnz).

    Args:
        node_X: (N, 3) reference node coordinates (length).
        node_h: (N, 3) nodal spacing per direction (length, > 0), usually :func:`nodal_spacing`;
            (N,) is broadcast to all directions.
        point_X: (P, 3) reference coordinates of the RK points (Gauss points; length).
        support: normalised support s in [1, 3]; node I's box half-widths are ``s * node_h[I]``.
        cond_limit: largest accepted 1-norm condition number of a point's scaled moment matrix
            (see the module docstring for why 1e8).
        tree: a ``cKDTree(node_X)`` to reuse (callers that build rows for a few points at a time,
            as the coupled method's conversions do); built here when None.
        node_key: (N,) int64 or None: each row's nodes in increasing key, so that the row (and the
            rounding of its moment matrix) does not depend on the local node numbering (a key that is
            the same on every partition, such as the input node index, gives the same row on any
            number of ranks). None: the KD-tree's order.

    Returns:
        The :class:`RKTables`.

    Raises:
        ValueError: ``support`` outside [1, 3], or malformed inputs.
        RKSetupError: some point's moment matrix is singular or its condition number exceeds
            ``cond_limit``; the message names the first such point, its position, its neighbour
            count and the smallest candidate support that would fix it.
    """
    _check_support(support)
    if not cond_limit > 1.0:
        raise ValueError(f"cond_limit = {cond_limit!r} must be > 1")
    node_X, node_h, point_X = _validated(node_X, node_h, point_X)
    if tree is None:
        tree = cKDTree(node_X)
    elif tree.n != len(node_X):
        raise ValueError(f"tree holds {tree.n} nodes, node_X {len(node_X)}")
    if node_key is not None:
        node_key = np.ascontiguousarray(node_key, dtype=np.int64)
        if node_key.shape != (len(node_X),):
            raise ValueError(f"node_key has shape {node_key.shape}; expected ({len(node_X)},)")
    tables = _build_unchecked(tree, node_X, node_h, point_X, support, node_key)

    failing = np.flatnonzero(~(tables.condition <= cond_limit))  # NaN condition fails too
    if len(failing) == 0:
        # Cannot happen for finite inputs and a finite condition number; guard against silent NaN anyway.
        bad_entries = np.flatnonzero(~(np.isfinite(tables.psi) & np.isfinite(tables.dpsi_dX).all(axis=1)))
        failing = np.unique(np.searchsorted(tables.offsets, bad_entries, side="right") - 1)
    if len(failing):
        _raise_setup_error(tree, node_X, node_h, point_X, tables, failing, support, cond_limit)
    return tables


def _raise_setup_error(tree, node_X, node_h, point_X, tables, failing, support, cond_limit):
    p = int(failing[0])
    X = point_X[p]
    count = int(tables.offsets[p + 1] - tables.offsets[p])
    cond = float(tables.condition[p])
    fix = _smallest_working_support(tree, node_X, node_h, point_X[p:p + 1], support, cond_limit)
    if count < 4:
        why = f"only {count} neighbour node(s), fewer than the 4 a linear basis needs"
    elif not np.isfinite(cond):
        why = f"{count} neighbour nodes, but the moment matrix is singular (neighbours coplanar?)"
    else:
        why = f"{count} neighbour nodes, moment-matrix condition number {cond:.3g} > cond_limit {cond_limit:g}"
    msg = (f"RK set-up failed at point {p}, X = ({X[0]:.6g}, {X[1]:.6g}, {X[2]:.6g}), with support "
           f"s = {support:g}: {why}. ")
    if fix is not None:
        msg += f"The smallest support among {CANDIDATE_SUPPORTS} that works for this point is s = {fix:g}."
    else:
        msg += (f"No support up to s = {CANDIDATE_SUPPORTS[-1]:g} works for this point: is it outside "
                f"the mesh?")
    if len(failing) > 1:
        many = failing[:1000]  # bounded retry cost
        fix_all = _smallest_working_support(tree, node_X, node_h, point_X[many], support, cond_limit)
        msg += f" {len(failing)} points fail in all"
        msg += (f"; s = {fix_all:g} works for all of them." if fix_all is not None and len(many) == len(failing)
                else f"; s = {fix_all:g} works for the first {len(many)}." if fix_all is not None
                else "; no candidate support works for all of them.")
    raise RKSetupError(msg, point_index=p, position=X.copy(), neighbour_count=count, condition=cond,
                       suggested_support=fix, num_failing=len(failing))


# ---------------------------------------------------------------------------------------------------
# Reference helper for the solver
# ---------------------------------------------------------------------------------------------------

@numba.njit(cache=True)
def deformation_gradient(offsets, nodes, dpsi_dX, x_current, p, F_out):
    """Deformation gradient at RK point p: F_ij = sum_I x_Ii dPsi_I/dX_j (Eq. 19), in place.

    Args:
        offsets, nodes, dpsi_dX: the CSR arrays of :class:`RKTables`.
        x_current: (N, 3) current node coordinates (length).
        p: point index.
        F_out: (3, 3) written with F (dimensionless).
    """
    for i in range(3):
        for j in range(3):
            F_out[i, j] = 0.0
    for k in range(offsets[p], offsets[p + 1]):
        I = nodes[k]
        for i in range(3):
            xi = x_current[I, i]
            for j in range(3):
                F_out[i, j] += xi * dpsi_dX[k, j]
