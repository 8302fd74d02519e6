"""Which Gauss points are FE, RK or coupled: the blending field R, triggers and conversion (Sec. 2.1).

* ``method = "rk"``: every point is RK (R = 1) except cells that touch essential-BC nodes, which stay
  FE so that the constraints apply directly (RK shape functions lack the Kronecker-delta property).
  Symmetry planes declared with ``fe_layer = False`` (:func:`fecrk.loads.symmetry`) are the exception:
  their cells may be RK/coupled where the RK row of the cell's point is the cell's own 8 nodes
  (s <= 1.5 on regular grids), since zero nodal normal velocity is then exactly the mirror condition;
  cells whose rows reach further stay FE. Clamped and driven boundaries always keep their FE layer.
* ``method = "coupled"``: everything starts FE. After each step the trigger (default KCC normalised
  damage ``delta >= 1.995``, Eq. 30; any history variable by name, or "pressure" / "von_mises" in Pa)
  is tested at the FE points; for every point with distance ``d``
  (reference configuration) to the nearest triggered point, ``R = 1`` for ``d <= d1``,
  ``(d2 - d) / (d2 - d1)`` between, ``0`` beyond, and R never decreases. ``d1`` and ``d2`` are
  multiples (``blend_inner``, ``blend_outer``) of the largest support size ``s h`` of the mesh, or with
  ``blend_size = local`` of each triggered point's own ``s h`` (h the largest nodal spacing of its cell, any direction),
  ``R`` then being the largest of the ramps of the triggered points: on a graded mesh the blending zone of a
  fine cell is then a few fine cells wide instead of a few of the coarsest.

Geometric trigger (``geometric_trigger``, coupled only; 0 = off): an FE point whose smallest corner
Jacobian ratio ``det J(x) / det J(X)`` over the 8 corners of its trilinear map falls below the limit at
the end of a step converts as if its trigger had fired (``store.triggered = 2``; 1 for the damage
trigger, which takes precedence). Confined concrete (under a projectile's nose) crushes with little K&C
damage; without it such a cell inverts while FE and the run stops. It tests the same candidates as the
damage trigger (every FE point outside the FE layer of clamped and driven boundaries), in every part,
also those the damage trigger cannot convert (a steel projectile). ``fe``: no conversion at all; ``rk``: every point that may be RK
already is, so it does nothing there either.

A conversion only moves a point from the FE list to the RK/coupled list and rebuilds the CSR rows
of that list: stress and history stay where they are (:mod:`fecrk.state`), nodal masses and
velocities are untouched, so mass and momentum are conserved exactly and no energy jumps.

Spent points (``spend = true``, the default for rk and coupled): Lagrangian RK points stop at det F <= 0,
and harder loads get there. After every step a point whose end-of-step det F falls below
``spent_min_jacobian`` (0.05) or whose largest principal stretch exceeds ``spent_max_stretch`` (4) is
*spent*, and so is any point whose det F is not positive inside the kernel (mid-step or end of step),
which then adds nothing for that step instead of stopping the run. A spent point leaves the RK list for
good: it carries no stress (deviatoric, tensile or pressure), adds no hourglass force and limits no time
step; its nodes keep their mass and momentum and move on as particles, held by whatever live points
they still belong to. No mass is removed. The elastic energy of its last stress (initial moduli) moves
in the ledger from ``internal`` to ``spent``, so the balance is unchanged. Damage never spends a point:
fully damaged K&C rubble keeps its pressure-dependent strength until its kinematics degenerate. The
flags live in the store (``store.spent``), so a restart keeps them; output marks spent nodes (node
class 3, every local cell of the node spent) and the cell field ``spent``.

The FE layer (cells at essential constraints and the symmetry-plane cells that must stay FE) cannot
convert. Under ``coupled`` with the geometric trigger and ``spend``, an FE-layer point whose corner
Jacobian ratio falls below ``geometric_trigger``, or whose cell's largest principal stretch (of the mean F)
exceeds ``spent_max_stretch``, is spent the same way instead of inverting and stopping the run (summary
``fe_layer_spent``), as LS-DYNA's ERODE = 1 deletes solids whose step collapses instead of terminating: a
debris cell torn along the penetration's symmetry plane, or a projectile rim cell there.

MPI: a point's RK neighbours must be nodes this rank holds (owned or ghost: the nodes of its own
cells). At set-up every RK row is checked against a global search and the run is refused, naming the
largest support that works, if a support reaches beyond the rank's nodes.

Integration: ``rk_integration = "gauss"`` is the paper's one-point Gauss quadrature of the RK rows;
it fails the integration constraint on irregular meshes (a uniform stress leaves spurious interior
forces). ``"vci"`` corrects the RK gradients variationally consistently (:mod:`fecrk.meshfree.vci`), serial only.
"""
from __future__ import annotations

import os

import numba
import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from fecrk.contributors import NO_LIMIT, ForceContributor
from fecrk.jit import StepKernel
from fecrk.elements.hex_fe import hourglass_kernel_coefficient
from fecrk.elements.hex_ops import _corner_det
from fecrk.elements import hex_rk_sri
from fecrk.elements.hex_rk import (FAIL_MESSAGES_RK, build_point_tables, cell_centroids, make_rk_scratch,
                                   rk_forces_spending)
from fecrk.erosion import KIND_PRINCIPAL, reference_gradients, strain_measure
from fecrk.meshfree.rk import build_rk_tables, nodal_spacing

NODE_FE, NODE_COUPLED, NODE_RK, NODE_SPENT = 0, 1, 2, 3

#: Trigger variables computed from the stress (Pa); any material history variable also works
STRESS_TRIGGERS = ("pressure", "von_mises")


#: Trigger kinds of :func:`fired_points`
TRIGGER_HISTORY, TRIGGER_PRESSURE, TRIGGER_VON_MISES = 0, 1, 2


@numba.njit(cache=True)
def fired_points(candidates, kind, point_part, part_column, history, stress, threshold, out):
    """Write the ``candidates`` whose trigger value is >= ``threshold`` into ``out``; return how many.

    The value is ``history[p, part_column[part]]`` (kind TRIGGER_HISTORY; -inf in parts with column
    -1), the pressure ``-tr(sigma)/3`` (Pa) or the von Mises stress (Pa). NaN never fires. One pass,
    no allocation: this runs after every step.
    """
    n = 0
    for j in range(candidates.shape[0]):
        p = candidates[j]
        if kind == TRIGGER_HISTORY:
            column = part_column[point_part[p]]
            value = history[p, column] if column >= 0 else -np.inf
        else:
            s0 = stress[p, 0]
            s1 = stress[p, 1]
            s2 = stress[p, 2]
            mean = (s0 + s1 + s2) / 3.0
            if kind == TRIGGER_PRESSURE:
                value = -mean
            else:
                d0 = s0 - mean
                d1 = s1 - mean
                d2 = s2 - mean
                j2 = (0.5 * (d0 * d0 + d1 * d1 + d2 * d2)
                      + (stress[p, 3] * stress[p, 3] + stress[p, 4] * stress[p, 4] + stress[p, 5] * stress[p, 5]))
                value = np.sqrt(3.0 * j2)
        if value >= threshold:
            out[n] = p
            n += 1
    return n


#: Values of ``store.triggered``: the damage (or stress) trigger fired, or the geometric trigger alone
TRIGGERED_DAMAGE, TRIGGERED_GEOMETRIC = 1.0, 2.0


@numba.njit(cache=True, inline="always")
def _p3(x, n):
    return (x[n, 0], x[n, 1], x[n, 2])


@numba.njit(cache=True)
def corner_jacobians_into(cells, x, out):
    """The 8 corner Jacobian determinants of every cell (m^3, times 8: the triple products of the three
    edges at each corner, corners as in :func:`fecrk.elements.hex_ops.min_corner_jacobian_t`) into
    ``out`` (num_cells, 8)."""
    for p in range(cells.shape[0]):
        x0, x1, x2, x3 = _p3(x, cells[p, 0]), _p3(x, cells[p, 1]), _p3(x, cells[p, 2]), _p3(x, cells[p, 3])
        x4, x5, x6, x7 = _p3(x, cells[p, 4]), _p3(x, cells[p, 5]), _p3(x, cells[p, 6]), _p3(x, cells[p, 7])
        out[p, 0] = _corner_det(x0, x1, x3, x4)
        out[p, 1] = _corner_det(x1, x2, x0, x5)
        out[p, 2] = _corner_det(x2, x3, x1, x6)
        out[p, 3] = _corner_det(x3, x0, x2, x7)
        out[p, 4] = _corner_det(x4, x7, x5, x0)
        out[p, 5] = _corner_det(x5, x4, x6, x1)
        out[p, 6] = _corner_det(x6, x5, x7, x2)
        out[p, 7] = _corner_det(x7, x6, x4, x3)


@numba.njit(cache=True)
def min_corner_ratio(cells, x, inverse_reference, p):
    """Smallest of the 8 corner Jacobian ratios det J(x) / det J(X) of cell ``p`` (-): 1 undeformed (and
    under any rigid motion), 0 a corner collapsed, negative inverted. ``inverse_reference`` holds
    1 / det J(X) per corner, so the sign of the node ordering cancels."""
    x0, x1, x2, x3 = _p3(x, cells[p, 0]), _p3(x, cells[p, 1]), _p3(x, cells[p, 2]), _p3(x, cells[p, 3])
    x4, x5, x6, x7 = _p3(x, cells[p, 4]), _p3(x, cells[p, 5]), _p3(x, cells[p, 6]), _p3(x, cells[p, 7])
    inv = inverse_reference
    r = min(_corner_det(x0, x1, x3, x4) * inv[p, 0], _corner_det(x1, x2, x0, x5) * inv[p, 1])
    r = min(r, min(_corner_det(x2, x3, x1, x6) * inv[p, 2], _corner_det(x3, x0, x2, x7) * inv[p, 3]))
    r = min(r, min(_corner_det(x4, x7, x5, x0) * inv[p, 4], _corner_det(x5, x4, x6, x1) * inv[p, 5]))
    r = min(r, min(_corner_det(x6, x5, x7, x2) * inv[p, 6], _corner_det(x7, x6, x4, x3) * inv[p, 7]))
    return r


@numba.njit(cache=True)
def geometric_fired_points(candidates, point_part, part_allowed, cells, x, inverse_reference, limit, out):
    """Write the ``candidates`` (in parts with ``part_allowed[part] != 0``) whose smallest corner Jacobian
    ratio is below ``limit`` into ``out``; return how many. NaN fires (a broken cell must not stay FE).
    One pass, no allocation: this runs after every step."""
    n = 0
    for j in range(candidates.shape[0]):
        p = candidates[j]
        if part_allowed[point_part[p]] == 0:
            continue
        r = min_corner_ratio(cells, x, inverse_reference, p)
        if not r >= limit:
            out[n] = p
            n += 1
    return n


@numba.njit(cache=True)
def layer_spent_points(candidates, layer_cells, x, layer_inverse_reference, layer_gradients, low, log_stretch,
                       out):
    """Write the ``candidates`` (positions in the FE-layer arrays) whose smallest corner Jacobian ratio is below
    ``low`` or whose cell's largest principal log stretch exceeds ``log_stretch`` (inf when det F <= 0) into
    ``out``; return how many. NaN fires. One pass, no allocation: this runs after every step."""
    n = 0
    for j in range(candidates.shape[0]):
        k = candidates[j]
        r = min_corner_ratio(layer_cells, x, layer_inverse_reference, k)
        if not (r >= low and strain_measure(k, layer_cells, x, layer_gradients, KIND_PRINCIPAL) <= log_stretch):
            out[n] = k
            n += 1
    return n


@numba.njit(cache=True)
def _node_classes_into(cells, R, rmax, rmin, classes):
    for node in range(rmax.shape[0]):
        rmax[node] = 0.0
        rmin[node] = 1.0
    for p in range(cells.shape[0]):
        r = R[p]
        for a in range(cells.shape[1]):
            node = cells[p, a]
            rmax[node] = max(rmax[node], r)
            rmin[node] = min(rmin[node], r)
    for node in range(rmax.shape[0]):
        if rmin[node] >= 1.0:     # also a node no cell touches, as the np.minimum.at form had it
            classes[node] = NODE_RK
        elif rmax[node] == 0.0:
            classes[node] = NODE_FE
        else:
            classes[node] = NODE_COUPLED


class CouplingError(ValueError):
    """The RK set-up cannot work (support beyond the halo, trigger variable unknown, ...)."""


def global_nodal_spacing(mesh) -> np.ndarray:
    """Nodal spacing h (m, per direction) that does not depend on the partition.

    Each rank sees only its own cells, so the local maximum over touching cells is completed by a
    max over ranks, keyed by global node index (set-up only).
    """
    h = nodal_spacing(mesh.X, mesh.cells)
    comm = mesh.comm
    if comm.size == 1:
        return h
    gids = comm.allgather(mesh.global_nodes)
    hs = comm.allgather(h)
    n_global = max(int(g.max()) + 1 if g.size else 0 for g in gids)
    hmax = np.zeros((n_global, 3))
    for g, hh in zip(gids, hs):
        np.maximum.at(hmax, g, hh)
    return hmax[mesh.global_nodes]


class HexRK(ForceContributor):
    """The RK / coupled family: Gauss points of the hexahedral parts integrated with RK (R = 1) or
    blended (0 < R < 1) shape functions, their CSR rows, and the conversion of FE points.

    It shares the parts' store with the FE family (:class:`fecrk.elements.hex_fe.HexFE`): a
    conversion sets R and the trigger flag in the store and replaces ``store.fe_points``, so the
    FE family stops integrating the converted points. Objects in :attr:`listeners` are called as
    ``listener(family, new_cells, R_before)`` after every conversion, with the local cells whose R
    left 0 and a copy of R before the conversion. Objects in :attr:`spent_listeners` are called as
    ``listener(family)`` on every rank after a step in which points were spent on any rank (collective; a
    restart calls them once if the checkpoint holds spent points).
    """

    name = "hex-rk"
    side = "internal"
    energy_terms = (("internal", "stored"), ("hourglass", "dissipated"), ("bulk_viscosity", "dissipated"),
                    ("spent", "dissipated"))

    def __init__(self, model, options, store):
        md = model.mesh
        o = options
        self.mesh = md
        self.model = model
        self.store = store
        self.method = o.method
        self.support = o.rk_support
        self.integration = o.rk_integration
        # rk_integration = selective: eight Gauss rows per point (fecrk.elements.hex_rk_sri), "sites" 8 p + g
        self.selective = self.integration == "selective"
        self.hourglass = hourglass_kernel_coefficient(o.hourglass, o.hourglass_form)
        self.bulk_quadratic = float(o.bulk_quadratic)
        self.bulk_linear = float(o.bulk_linear)
        if self.integration == "vci" and md.comm.size > 1:
            raise CouplingError("rk_integration = 'vci' is serial only for now (its correction is a global solve); "
                                "allowed under MPI: 'gauss'")
        self.node_h = global_nodal_spacing(md)
        self.centroids = cell_centroids(md.cells, md.X)
        constrained = np.zeros(md.num_nodes, dtype=bool)
        constrained[model.constrained_nodes(fe_layer=True)] = True
        self.fe_only = constrained[md.cells].any(axis=1)          # cells touching essential BCs
        self.symmetry_cells_free = self._free_symmetry_cells(model)
        self.R = store.coupling
        self.points = np.zeros(0, dtype=np.int64)
        self.conversion_events = []        # (time, global RK point count) after each conversion
        self.listeners = []
        self.spent_listeners = []
        self._particles = None
        self._scratch = make_rk_scratch()               # the RK loop's batch scratch, reused every step
        self._kernel = StepKernel(rk_forces_spending)
        if self.selective:
            self._scratch = np.empty(hex_rk_sri.SCRATCH_SIZE)
            self._kernel = StepKernel(hex_rk_sri.rk_selective_forces)
        # spent points (module doc of fecrk.meshfree.coupling): flags live in the store, so a restart keeps them
        self.spend = bool(o.spend) and self.method in ("rk", "coupled")
        self.spent_min_jacobian = float(o.spent_min_jacobian)
        self.spent_max_stretch = float(o.spent_max_stretch)
        self._spend_flags = store.spent if self.spend else np.zeros(0)
        self._spend_limits = (self.spent_min_jacobian, self.spent_max_stretch)
        self._moduli = np.array([p.material.elastic_moduli() for p in store.parts] or [(1.0, 1.0)], dtype=float)
        self.spent_events = []             # (time, points spent on this rank at that step)
        self.fe_layer_spent_events = []    # (time, FE-layer points spent on this rank: crushed or torn)
        self._spent_in_kernel = 0
        self._dt_held = np.inf            # the last finite step this family set (s), held when all are spent
        self.min_jacobian_seen = np.inf
        self.max_stretch_seen = 1.0
        self.trigger_name = o.trigger_variable
        self.trigger_threshold = o.trigger_threshold
        self.geometric_limit = 0.0          # set by _setup_geometric_trigger (coupled only)
        length = self.support * float(np.max(self.node_h)) if md.num_nodes else 0.0
        length = md.comm.allreduce(length, op=MPI.MAX)
        self.d1 = o.blend_inner * length
        self.d2 = max(o.blend_outer * length, self.d1 * (1 + 1e-12))
        self.blend_local = o.blend_size == "local"
        self.blend_factors = (float(o.blend_inner), float(o.blend_outer))
        if self.method == "rk":
            self.R[~self.fe_only] = 1.0
            self._rebuild()
        elif self.method == "coupled":
            try:
                columns = self._trigger_columns()
            except KeyError as exc:
                raise CouplingError(f"trigger_variable = {self.trigger_name!r}: {exc.args[0]}") from None
            self._trigger_kind = {"pressure": TRIGGER_PRESSURE, "von_mises": TRIGGER_VON_MISES}.get(
                self.trigger_name, TRIGGER_HISTORY)
            self._part_column = np.full(max(len(model.parts), 1), -1, dtype=np.int64)
            for index, column in columns:
                self._part_column[index] = column
            self._setup_geometric_trigger(o)

    def _setup_geometric_trigger(self, o):
        """The geometric trigger (option ``geometric_trigger``, coupled only): 1 / reference corner Jacobians
        once. It covers every part, also those without the trigger variable (the steel projectile of the
        penetration scene: its crushed rim would otherwise stop the run); ``_geometric_parts`` (0/1 per
        part) can narrow it."""
        md = self.mesh
        self.geometric_limit = float(o.geometric_trigger)
        self._geometric_parts = np.ones(max(len(self.model.parts), 1), dtype=np.int64)
        if self.geometric_limit > 0.0:
            ref = np.empty((md.num_cells, 8))
            corner_jacobians_into(md.cells, md.X, ref)
            if md.num_cells and not np.all(ref != 0.0):
                raise CouplingError("geometric_trigger: a cell has a zero corner Jacobian in the reference mesh; "
                                    "use geometric_trigger = 0")
            # float32: the ratio is compared with a limit of order 0.1, and 32 B a cell are saved
            self._inverse_reference = (1.0 / ref).astype(np.float32)
        else:
            self._inverse_reference = np.zeros((0, 8), dtype=np.float32)
        self._layer_cells = None
        if self.geometric_limit > 0.0 and self.spend:
            # the FE layer's own arrays (it is a thin layer): cells, 1 / reference corner Jacobians, reference
            # gradients for the cell's mean F (the principal stretch test of spent RK points)
            self._layer = np.flatnonzero(self.fe_only).astype(np.int64)
            self._layer_cells = np.ascontiguousarray(md.cells[self._layer])
            self._layer_inverse_reference = np.ascontiguousarray(self._inverse_reference[self._layer])
            self._layer_gradients = np.empty((self._layer.size, 8, 3))
            reference_gradients(self._layer_cells, md.X, self._layer_gradients)

    def _layer_live_mask(self, store) -> np.ndarray:
        """Per FE-layer cell: still integrated by FE (R = 0 and not spent)."""
        cells = self._layer
        return (self.R[cells] == 0.0) & (store.spent[cells] == 0.0)

    def _free_symmetry_cells(self, model) -> int:
        """Keep FE the cells on ``fe_layer = False`` symmetry planes whose RK rows are not their own 8 nodes.

        Where a point's RK row is its cell's own nodes (s <= 1.5 on a regular grid: the next nodes are
        1.5 h from the centroid), the whole model's row would hold the same nodes and its mirror image
        the mirrored ones, so zero nodal normal velocity on the plane is exactly the mirror condition:
        such a cell may convert. A wider row would reach nodes whose mirror images the model lacks, so
        the cell stays FE. Returns how many plane cells may convert (set-up only; rows are rebuilt
        when the cells convert).
        """
        md = self.mesh
        free = np.zeros(md.num_nodes, dtype=bool)
        free[model.constrained_nodes(fe_layer=False)] = True
        cand = np.flatnonzero(free[md.cells].any(axis=1) & ~self.fe_only)
        if cand.size == 0:
            return 0
        per = 8 if self.selective else 1
        try:
            t = build_rk_tables(md.X, self.node_h, self._site_positions(cand), self.support)
        except ValueError:                     # a row that cannot be built: keep those cells FE
            self.fe_only[cand] = True
            return 0
        counts = np.diff(t.offsets)
        own_rows = counts == 8
        for k in np.flatnonzero(own_rows):     # set-up only
            row = np.sort(t.nodes[t.offsets[k]:t.offsets[k + 1]])
            own_rows[k] = np.array_equal(row, np.sort(md.cells[cand[k // per]]))
        own = own_rows.reshape(-1, per).all(axis=1)
        self.fe_only[cand[~own]] = True
        return int(own.sum())

    # ---- sites: where the rows are (the centroid of a point, or its eight Gauss points when selective)
    def _sites(self, points):
        """Row sites of sorted ``points``: the points themselves, or ``8 p + g`` (sorted too) when selective."""
        if not self.selective:
            return points
        return (8 * np.asarray(points, dtype=np.int64)[:, None] + np.arange(8)).ravel()

    def _site_cells(self, sites):
        return sites // 8 if self.selective else sites

    def _site_positions(self, points):
        """Reference positions (m) of the row sites of ``points``, in :meth:`_sites` order."""
        if not self.selective:
            return self.centroids[points]
        return hex_rk_sri.gauss_sites(self.mesh.cells, self.mesh.X, points)[0]

    def setup(self, nodes, ledger):
        super().setup(nodes, ledger)
        self._k_int, self._k_hg, self._k_bv, self._k_spent = (self.energy_index[n] for n in (
            "internal", "hourglass", "bulk_viscosity", "spent"))

    # ---- tables ---------------------------------------------------------------------------------
    def _rebuild(self):
        md = self.mesh
        self.points = np.flatnonzero((self.R > 0.0) & (self.store.spent == 0.0)).astype(np.int64)
        # FE: the points never converted. A spent point (R > 0) is in neither list: it must not come back
        # to the FE family at a later conversion (it would be integrated again, its trigger would fire every
        # step, and its cell, crushed beyond use, would stop the run at its FE corner check)
        # (an FE-layer cell spent at the geometric trigger has R = 0 and stays out too)
        self.store.fe_points = np.flatnonzero((self.R == 0.0) & (self.store.spent == 0.0)).astype(np.int64)
        # A table row depends only on its point's RK row and R: rows whose R did not change are kept as they
        # are (bit for bit what a rebuild gives) and only new points and points whose R rose are built
        # (vci corrects all rows together: always a full build there)
        kept_points, kept_rows = self._unchanged_rows()
        build = self.points if kept_points is None else np.setdiff1d(self.points, kept_points, assume_unique=True)
        rk_rows = self._rk_rows(md, build)         # collective under MPI, even with no points here
        if self.points.size:
            if self.selective:
                self.store.gauss_points().add(build)         # new points start from their cell's state
                fresh = (hex_rk_sri.build_gauss_tables(md.cells, md.X, build, self.R[build], rk_rows)
                         if build.size else None)
            else:
                fresh = build_point_tables(md.cells, md.X, build, self.R[build], rk_rows) if build.size else None
            if kept_points is None:
                self.tables = fresh
            else:
                old, self.tables = self.tables, None           # the old tables go as soon as they are copied
                if self.selective:
                    kept_rows = (8 * kept_rows[:, None] + np.arange(8)).ravel()
                self.tables = merge_tables(self._sites(self.points), self._sites(kept_points), kept_rows, old,
                                           self._sites(build), fresh)
                del old
            if self.integration == "vci":
                self._apply_vci()
        else:
            self.tables = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0),
                           np.zeros((0, 3)), np.zeros(0))
        self._table_points = self.points
        self._table_R = self.R[self.points]
        self._prune_rk_cache()
        self.rows = np.arange(self.points.size, dtype=np.int64)
        self.rk_neighbours = int(self.tables[0][-1])

    def _unchanged_rows(self):
        """(points, their rows in the current tables) of the points that keep their table row: still RK /
        coupled, with the R their row was built with; (None, None) when the tables are to be built anew."""
        table_points = getattr(self, "_table_points", None)
        if table_points is None or self.integration == "vci" or table_points.size == 0:
            return None, None
        position = np.searchsorted(table_points, self.points)
        position[position == table_points.size] = 0
        same = (table_points[position] == self.points) & (self._table_R[position] == self.R[self.points])
        return self.points[same], position[same]

    def _prune_rk_cache(self):
        """Drop the cached RK rows no rebuild will ask for again: points at R = 1 (R never decreases, so
        their table row is kept) and spent points (they never come back)."""
        cached = getattr(self, "_rk_cache", None)
        if cached is None or self.integration == "vci":
            return
        cells = self._site_cells(cached[0])
        keep = (self.R[cells] < 1.0) & (self.store.spent[cells] == 0.0)
        if keep.all():
            return
        cached = select_rows(cached, keep)
        self._rk_cache = cached
        self._has_row[:] = False
        self._has_row[self._site_cells(cached[0])] = True

    def _apply_vci(self):
        """Variationally consistent gradients (fecrk.meshfree.vci): a uniform stress leaves no interior force."""
        from fecrk.meshfree import vci
        md = self.mesh
        if not hasattr(self, "_vci_facets"):
            quads = md.boundary_facet_quads()
            self._vci_facets = (quads, vci.facet_owners(quads, md.cells))
        quads, owners = self._vci_facets
        b = vci.boundary_shape_integrals(md.X, self.node_h, self.support, md.cells, self.R, quads, owners)
        self.tables, info = vci.vci_correct(self.tables, self.points, md.cells, md.X, self.store.fe_points, b,
                                            lam0=getattr(self, "_vci_lam", None), return_info=True)
        self._vci_lam = info["lam"]
        self.vci_residual = info["residual_after"]

    def _rk_rows(self, md, points):
        """Pure RK rows (offsets, nodes, psi, dpsi_dX) of sorted ``points``; rows already built are reused.

        The RK part of a row does not depend on R (only the blend does), so a conversion builds rows
        for the new points alone and merges them with the cached ones.
        """
        cached = getattr(self, "_rk_cache", None)
        if cached is None:
            new = points
        else:
            new = points[~self._has_row[points]]
        positions = self._site_positions(new)
        if new.size:
            if getattr(self, "_node_tree", None) is None:
                self._node_tree = cKDTree(md.X)        # the reference nodes never move
            t = build_rk_tables(md.X, self.node_h, positions, self.support, tree=self._node_tree,
                                node_key=md.input_nodes)
            counts = np.diff(t.offsets)
            fresh = (self._sites(new), t.offsets.astype(np.int64), t.nodes.astype(np.int64), t.psi, t.dpsi_dX)
            cached = fresh if cached is None else merge_rows(cached, fresh)
            self._rk_cache = cached
            self._has_row = np.zeros(md.num_cells, dtype=bool)      # cell -> has cached RK rows
            self._has_row[self._site_cells(cached[0])] = True
        else:
            counts = np.zeros(0, dtype=np.int64)
        self._check_halo(md, counts, positions)    # collective: every rank takes part
        if cached is None:
            return None
        keep = np.zeros(md.num_cells * (8 if self.selective else 1), dtype=bool)
        keep[self._sites(points)] = True
        keep = keep[cached[0]]
        if not keep.all():
            cached = select_rows(cached, keep)
        return cached[1:]

    def _check_halo(self, md, counts, centres):
        """Refuse supports that reach nodes this rank does not hold (MPI only); ``counts`` are the neighbour
        counts of the rows at ``centres`` (m)."""
        comm = md.comm
        if comm.size == 1:
            return
        if getattr(self, "_halo_check", None) is None:
            # the reference nodes of all ranks and their supports never change: gather and index them once
            own = slice(0, md.num_nodes_owned)
            all_X = np.concatenate(comm.allgather(md.X[own]))
            a = self.support * np.concatenate(comm.allgather(self.node_h[own]))
            self._halo_check = (all_X, a, cKDTree(all_X))
        all_X, a, tree = self._halo_check
        radius = float(a.max()) * (1 + 1e-12) if a.size else 0.0
        bad = 0
        worst = None
        for k, cand in enumerate(tree.query_ball_point(centres, radius, p=np.inf)):
            cand = np.asarray(cand, dtype=np.int64)
            inside = np.all(np.abs(all_X[cand] - centres[k]) < a[cand] * (1 - 1e-10), axis=1)
            if inside.sum() > counts[k]:
                bad += 1
                worst = k
        bad = comm.allreduce(bad)
        if bad:
            msg = None
            if worst is not None:
                c = centres[worst]
                msg = (f"rk_support = {self.support:g}: the support of the point at ({c[0]:.4g}, {c[1]:.4g}, "
                       f"{c[2]:.4g}) m reaches nodes beyond this rank's halo (one layer of cells); with "
                       f"{comm.size} ranks use rk_support <= 1.5 on regular meshes, or run on one rank")
            msgs = [m for m in comm.allgather(msg) if m]
            raise CouplingError(msgs[0])

    # ---- the contributor contract ---------------------------------------------------------------
    def forces(self, dt):
        if self.points.size == 0:
            # every point of this rank spent: hold the last step (free particles do not set one, but the run
            # needs a finite step; the last one is stable for what is left)
            return (self._dt_held, -1, 0, -1) if self._dt_held < np.inf else NO_LIMIT
        s, n = self.store, self.nodes
        controls = (float(dt), self.hourglass, self.bulk_quadratic, self.bulk_linear, False)
        geometry = (self.mesh.cells, n.x, n.v)
        if self.selective:
            res = self._kernel(self.points, self.rows, geometry, self.tables, s.kernel_tuple(), s.gauss.kernel_arrays(),
                               s.materials(), controls, n.f_int, self._scratch, self._spend_flags, self._spend_limits)
        else:
            res = self._kernel(self.points, self.rows, geometry, self.tables, s.kernel_tuple(), s.materials(), controls,
                               n.f_int, self._scratch, True, self._spend_flags, self._spend_limits)
        self._spent_in_kernel = res[7]
        if res[3] < np.inf:
            self._dt_held = res[3]
        if self.spend:
            self.min_jacobian_seen = min(self.min_jacobian_seen, res[8])
            self.max_stretch_seen = max(self.max_stretch_seen, res[9])
        step = self.ledger.step
        step[self._k_int] += res[0]
        step[self._k_hg] += res[1]
        step[self._k_bv] += res[2]
        if res[3] == np.inf and res[7] > 0:
            return self._dt_held, -1, res[6], res[5]        # the last points just spent: hold the step
        return res[3], res[4], res[6], res[5]

    def describe(self, place):
        c = self.nodes.x[self.mesh.cells[place]].mean(axis=0)
        return f"cell {int(self.mesh.global_cells[place])} at ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) m"

    def failure_message(self, code):
        return FAIL_MESSAGES_RK.get(code, f"failure code {code}")

    def trigger_values(self, points) -> np.ndarray:
        """Trigger variable at ``points``: a stress measure (Pa) or a material history variable."""
        store = self.store
        stress = store.stress[points]
        if self.trigger_name == "pressure":
            return -(stress[:, 0] + stress[:, 1] + stress[:, 2]) / 3.0
        if self.trigger_name == "von_mises":
            p = (stress[:, 0] + stress[:, 1] + stress[:, 2]) / 3.0
            dev = stress[:, :3] - p[:, None]
            j2 = 0.5 * np.sum(dev ** 2, axis=1) + np.sum(stress[:, 3:] ** 2, axis=1)
            return np.sqrt(3.0 * j2)
        columns = self._trigger_columns()
        out = np.full(points.size, -np.inf)
        for index, column in columns:
            in_part = store.part[points] == index
            out[in_part] = store.history[points[in_part], column]
        return out

    def _trigger_columns(self):
        if self.trigger_name in STRESS_TRIGGERS:
            return []
        cols = []
        for index, part in enumerate(self.model.parts):
            if self.trigger_name in part.material.history_names:
                cols.append((index, part.material.history_index(self.trigger_name)))
        if not cols:
            names = sorted({n for p in self.model.parts for n in p.material.history_names})
            raise KeyError(f"no material has this history variable; known: {names}")
        return cols

    def after_step(self) -> bool:
        """Spend degenerate points, test the trigger and convert (collective); True when points converted on
        any rank."""
        spent_here = self._spend_degenerate() if self.spend and self.points.size else 0
        comm = self.mesh.comm
        if self.method != "coupled":
            if self.spent_listeners and (comm.allreduce(spent_here) if comm.size > 1 else spent_here):
                self._tell_spent()
            return False
        store = self.store
        if getattr(self, "_candidates_for", None) is not store.fe_points:
            # FE points that may convert; recomputed only when the FE list changes
            # (int32: cell indices of one rank; these lists live as long as the FE list)
            self._candidates = store.fe_points[~self.fe_only[store.fe_points]].astype(np.int32)
            self._candidates_for = store.fe_points
            self._fired = np.empty_like(self._candidates)
            self._fired_geometric = np.empty_like(self._candidates)
            # FE-layer points (constraints, symmetry planes) cannot convert: crushed to the geometric trigger
            # or stretched past spent_max_stretch they are spent (positions in the layer arrays)
            if self._layer_cells is not None:
                live = self._layer_live_mask(store)
                self._layer_candidates = np.flatnonzero(live).astype(np.int32)
            else:
                self._layer_candidates = np.zeros(0, dtype=np.int32)
            self._layer_fired = np.empty_like(self._layer_candidates)
        n_fired = fired_points(self._candidates, self._trigger_kind, store.part, self._part_column, store.history,
                               store.stress, float(self.trigger_threshold), self._fired)
        n_geometric = 0
        if self.geometric_limit > 0.0:
            n_geometric = geometric_fired_points(self._candidates, store.part, self._geometric_parts, self.mesh.cells,
                                                 self.nodes.x, self._inverse_reference, self.geometric_limit,
                                                 self._fired_geometric)
            if self._layer_candidates.size:
                n_layer = layer_spent_points(self._layer_candidates, self._layer_cells, self.nodes.x,
                                             self._layer_inverse_reference, self._layer_gradients,
                                             self.geometric_limit, np.log(self.spent_max_stretch),
                                             self._layer_fired)
                if n_layer:
                    spent_here += self._spend_fe_layer(self._layer[self._layer_fired[:n_layer]])
        n_local = n_fired + n_geometric
        if self.spent_listeners:
            # one reduction for both counts (the trigger's is there every step anyway)
            counts = np.array([n_local, spent_here], dtype=np.int64)
            if comm.size > 1:
                counts = comm.allreduce(counts)
            n_new = int(counts[0])
            if counts[1]:
                self._tell_spent()
        else:
            n_new = comm.allreduce(n_local) if comm.size > 1 else n_local
        if n_new == 0:
            return False
        fired = self._fired[:n_fired].astype(np.int64)
        store.triggered[fired] = TRIGGERED_DAMAGE
        if n_geometric:
            # the damage trigger takes precedence: only the points it did not fire count as geometric
            geometric = np.setdiff1d(self._fired_geometric[:n_geometric], fired)
            store.triggered[geometric] = TRIGGERED_GEOMETRIC
            fired = np.union1d(fired, geometric)
        centres = np.concatenate(comm.allgather(self.centroids[fired])) if comm.size > 1 else self.centroids[fired]
        if self.blend_local:
            # node_h is per node and direction: the cell's largest spacing in any direction
            own = (self.support * self.node_h[self.mesh.cells[fired]].reshape(fired.size, -1).max(axis=1)
                   if fired.size else np.zeros(0))
            lengths = np.concatenate(comm.allgather(own)) if comm.size > 1 else own
        self._triggered = centres if not hasattr(self, "_triggered") else np.vstack([self._triggered, centres])
        seen = self.R.copy() if self.listeners else None
        # R = f(distance to the nearest triggered point), f decreasing, and R never decreases: R already
        # holds f of the older points, so only cells within d2 of the new ones can change
        if getattr(self, "_centroid_tree", None) is None:
            self._centroid_tree = cKDTree(self.centroids)
        if self.blend_local:
            self._blend_local(centres, lengths)
        else:
            near = self._centroid_tree.query_ball_point(centres, self.d2, return_sorted=False)
            cells = np.unique(np.concatenate([np.asarray(c, dtype=np.int64) for c in near]))
            cells = cells[~self.fe_only[cells]]
            if cells.size:
                d, _ = cKDTree(centres).query(self.centroids[cells])
                R_new = np.clip((self.d2 - d) / (self.d2 - self.d1), 0.0, 1.0)
                self.R[cells] = np.maximum(self.R[cells], R_new)
        self._rebuild()
        self.conversion_events.append((self.nodes.t, self.global_count()))
        if self.listeners:
            new_cells = np.flatnonzero((seen == 0.0) & (self.R > 0.0))
            for listener in self.listeners:
                listener(self, new_cells, seen)
        return True

    def _blend_local(self, centres, lengths):
        """R from the new triggered points with ramps of their own support ``lengths`` (blend_size = local)."""
        inner, outer = self.blend_factors
        d1 = inner * lengths
        d2 = np.maximum(outer * lengths, d1 * (1 + 1e-12))
        near = self._centroid_tree.query_ball_point(centres, d2, return_sorted=False)
        counts = np.array([len(c) for c in near], dtype=np.int64)
        if counts.sum() == 0:
            return
        cells = np.concatenate([np.asarray(c, dtype=np.int64) for c in near])
        k = np.repeat(np.arange(centres.shape[0]), counts)
        keep = ~self.fe_only[cells]
        cells, k = cells[keep], k[keep]
        d = np.linalg.norm(self.centroids[cells] - centres[k], axis=1)
        R_new = np.clip((d2[k] - d) / (d2[k] - d1[k]), 0.0, 1.0)
        np.maximum.at(self.R, cells, R_new)

    def _spend_degenerate(self):
        """Drop the points the kernel spent this step (this rank only; the kernel tests the limits).

        A spent point leaves the RK list: no stress, no force, no step limit; its nodes keep their mass and
        momentum. The elastic energy of its last stress, ``(p^2 / K + s:s / (2 G)) V / 2`` with the
        material's initial moduli, moves in the ledger from ``internal`` to ``spent`` (the balance is
        unchanged: that energy can no longer be given back).
        """
        store = self.store
        if self._spent_in_kernel == 0:
            return 0
        self._spent_in_kernel = 0
        gone = self._spend_flags[self.points] != 0.0
        new = self.points[gone]
        self._release_stress(new)
        self.points = self.points[~gone]
        self.rows = self.rows[~gone]
        self.spent_events.append((self.nodes.t, int(new.size)))
        return int(new.size)

    def _release_stress(self, points):
        """Zero the stress of newly spent ``points``; their elastic energy moves from internal to spent."""
        store = self.store
        st = store.stress[points]
        moduli = self._moduli[store.part[points]]
        mean = st[:, :3].mean(axis=1)
        dev = st[:, :3] - mean[:, None]
        ss = np.sum(dev ** 2, axis=1) + 2.0 * np.sum(st[:, 3:] ** 2, axis=1)
        released = float(np.sum(0.5 * (mean ** 2 / moduli[:, 0] + ss / (2.0 * moduli[:, 1]))
                                * store.volume[points]))
        totals = self.ledger.totals
        totals[self._k_int] -= released
        totals[self._k_spent] += released
        store.stress[points] = 0.0

    def _spend_fe_layer(self, points) -> int:
        """Spend FE-layer ``points`` crushed to the geometric trigger or torn past ``spent_max_stretch`` (this
        rank; they cannot convert):
        no stress, no force, no step limit from now on, as a spent RK point; their nodes keep mass, momentum
        and constraints. Returns how many."""
        store = self.store
        store.spent[points] = 1.0
        self._release_stress(points)
        store.fe_points = store.fe_points[store.spent[store.fe_points] == 0.0]     # replaced, not edited
        self.fe_layer_spent_events.append((self.nodes.t, int(points.size)))
        return int(points.size)

    def _tell_spent(self):
        for listener in self.spent_listeners:
            listener(self)

    def global_count(self) -> int:
        """RK and coupled points on all ranks."""
        return self.mesh.comm.allreduce(int(self.points.size))

    def checkpoint(self):
        rank = self.mesh.comm.rank
        return {}, {"conversion_events": [list(e) for e in self.conversion_events],
                    f"spent_events_rank{rank}": [list(e) for e in self.spent_events],
                    f"fe_layer_spent_events_rank{rank}": [list(e) for e in self.fe_layer_spent_events],
                    f"spent_extremes_rank{rank}": [self.min_jacobian_seen, self.max_stretch_seen]}

    def restore(self, arrays, meta):
        self.conversion_events = [tuple(e) for e in meta.get("conversion_events", [])]
        rank = self.mesh.comm.rank
        self.spent_events = [tuple(e) for e in meta.get(f"spent_events_rank{rank}", [])]
        self.fe_layer_spent_events = [tuple(e) for e in meta.get(f"fe_layer_spent_events_rank{rank}", [])]
        self.min_jacobian_seen, self.max_stretch_seen = meta.get(f"spent_extremes_rank{rank}", [np.inf, 1.0])
        self._rk_cache = None
        self._table_points = None         # R and the spent flags come from the checkpoint: build every row
        comm = self.mesh.comm
        self._triggered = self.centroids[self.store.triggered > 0.0]
        if comm.size > 1:
            self._triggered = np.concatenate(comm.allgather(self._triggered))
        self._rebuild()
        if self.spent_listeners and comm.allreduce(int(np.count_nonzero(self.store.spent))):
            self._tell_spent()

    def node_classes(self) -> np.ndarray:
        """Per local node: 0 FE, 1 coupled, 2 RK (from the R of the points it touches), 3 spent (every local
        cell it belongs to is spent: a free particle)."""
        md = self.mesh
        cls = np.empty(md.num_nodes, dtype=np.int64)
        # np.maximum.at over the cells costs about 1 ms; the uuc scene asks at most history rows
        _node_classes_into(md.cells, self.R, np.empty(md.num_nodes), np.empty(md.num_nodes), cls)
        spent = self.store.spent != 0.0
        if spent.any():
            live = np.zeros(md.num_nodes, dtype=bool)
            live[md.cells[~spent].ravel()] = True
            cls[~live & (cls > 0)] = NODE_SPENT
        return cls

    def free_particles(self) -> np.ndarray:
        """Per local node: True when every cell it belongs to, on any rank, is spent (a free particle, held by
        nothing but contact); collective."""
        md = self.mesh
        spent = self.store.spent != 0.0
        if not spent.any() and md.comm.size == 1:
            return np.zeros(md.num_nodes, dtype=bool)
        if getattr(self, "_live", None) is None:
            self._live = md.node_vector("rk_live_cells", width=1)
        live = self._live.array
        live[:] = 0.0
        live[:, 0] = np.bincount(md.cells[~spent].ravel(), minlength=md.num_nodes)
        self._live.complete()
        return live[:, 0] == 0.0

    def open_output(self, directory):
        from fecrk import io
        self._particles = io.ParticleOutput(os.path.join(directory, "particles.pvd"), self.mesh.comm)

    def write_output(self, t):
        """The RK and coupled nodes as a point cloud (node class 1 coupled, 2 RK, 3 spent)."""
        if self._particles is None:
            return
        md, nodes = self.mesh, self.nodes
        own = slice(0, md.num_nodes_owned)
        cls = self.node_classes()[own]
        keep = cls > 0
        if md.comm.allreduce(int(keep.sum())) > 0:
            x, v = nodes.x[own], nodes.v[own]
            self._particles.write(t, x[keep], md.global_nodes[own][keep],
                                  {"velocity": v[keep], "displacement": (x - md.X[own])[keep],
                                   "node_class": cls[keep].astype(np.float64)})

    def close_output(self):
        if self._particles is not None:
            self._particles.close()
            self._particles = None

    def finish(self):
        # rows of future conversions and the trees that find them (about 170 B a cell on the slab);
        # every one is rebuilt on demand
        self._rk_cache = None
        self._has_row = None
        self._node_tree = None
        self._centroid_tree = None
        self._halo_check = None

    def spent_summary(self) -> dict:
        """Spent points on all ranks: count, events (time, count) merged over ranks, extremes of det F and of
        the largest principal stretch seen at RK points (collective)."""
        comm = self.mesh.comm
        events = {}
        for rank_events in comm.allgather(self.spent_events):
            for t, k in rank_events:
                key = round(float(t), 15)
                events[key] = events.get(key, 0) + int(k)
        return {"spent_points": comm.allreduce(int(np.count_nonzero(self.store.spent))),
                "spent_events": [[t, events[t]] for t in sorted(events)],
                "spend": self.spend, "spent_min_jacobian": self.spent_min_jacobian,
                "spent_max_stretch": self.spent_max_stretch,
                "rk_min_jacobian_seen": comm.allreduce(float(self.min_jacobian_seen), op=MPI.MIN),
                "rk_max_stretch_seen": comm.allreduce(float(self.max_stretch_seen), op=MPI.MAX)}

    def geometric_count(self) -> int:
        """Points converted by the geometric trigger alone, on all ranks (collective)."""
        return self.mesh.comm.allreduce(int(np.count_nonzero(self.store.triggered == TRIGGERED_GEOMETRIC)))

    def history_columns(self):
        if self.method != "coupled" or self.geometric_limit == 0.0:
            return []
        return [("points_converted_geometric", "-", self.geometric_count)]

    def summary(self) -> dict:
        comm = self.mesh.comm
        geometric = {}
        if self.method == "coupled":
            geometric = {"geometric_trigger": self.geometric_limit, "points_converted_geometric": self.geometric_count()}
        return {**self.spent_summary(), **geometric, "rk_points": self.global_count(),
                "fe_layer_points": comm.allreduce(int(self.fe_only.sum())),
                "fe_layer_spent": comm.allreduce(sum(k for _, k in self.fe_layer_spent_events)),
                "symmetry_cells_free": comm.allreduce(int(self.symmetry_cells_free)),
                "rk_support": self.support, "rk_integration": self.integration,
                "rk_rows_per_point": 8 if self.selective else 1,
                "vci_residual": getattr(self, "vci_residual", None),
                "blend_d1_m": self.d1, "blend_d2_m": self.d2, "blend_size": "local" if self.blend_local else "largest", "conversion_events": self.conversion_events}


def select_rows(rows, keep):
    """Rows (points, offsets, nodes, psi, dpsi) restricted to the boolean mask ``keep`` over points."""
    points, offsets, nodes, psi, dpsi = rows
    counts = np.diff(offsets)[keep]
    starts = offsets[:-1][keep]
    index = np.repeat(starts - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(counts.sum())
    new_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return points[keep], new_offsets, nodes[index], psi[index], dpsi[index]


def merge_rows(a, b):
    """Union of two row sets with disjoint points, ordered by point id."""
    points = np.concatenate([a[0], b[0]])
    counts = np.concatenate([np.diff(a[1]), np.diff(b[1])])
    starts = np.concatenate([a[1][:-1], b[1][:-1] + a[1][-1]])
    nodes = np.concatenate([a[2], b[2]])
    psi = np.concatenate([a[3], b[3]])
    dpsi = np.concatenate([a[4], b[4]])
    order = np.argsort(points, kind="stable")
    counts, starts = counts[order], starts[order]
    index = np.repeat(starts - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(counts.sum())
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return points[order], offsets, nodes[index], psi[index], dpsi[index]


@numba.njit(cache=True)
def _copy_rows(src_offsets, src_nodes, src_psi, src_dpsi, src_rows, out_offsets, out_rows, out_nodes, out_psi,
               out_dpsi):
    """Row ``src_rows[j]`` of a CSR source into row ``out_rows[j]`` of the output (``out_offsets`` complete)."""
    for j in range(src_rows.shape[0]):
        r = src_rows[j]
        s0 = src_offsets[r]
        o = out_offsets[out_rows[j]]
        for e in range(src_offsets[r + 1] - s0):
            out_nodes[o + e] = src_nodes[s0 + e]
            out_psi[o + e] = src_psi[s0 + e]
            for i in range(3):
                out_dpsi[o + e, i] = src_dpsi[s0 + e, i]


def merge_tables(points, kept_points, kept_rows, old, built_points, built):
    """Point tables ``(offsets, nodes, psi, dpsi_dX, volume0)`` of sorted ``points`` from rows ``kept_rows`` of
    the tables ``old`` (for ``kept_points``) and the tables ``built`` of ``built_points`` (None when empty);
    the two point sets are disjoint and together make ``points``. Each output array is allocated once."""
    sources = [(kept_points, old, kept_rows)]
    if built is not None:
        sources.append((built_points, built, np.arange(built_points.size, dtype=np.int64)))
    counts = np.zeros(points.size, dtype=np.int64)
    volume0 = np.empty(points.size)
    where = []
    for src_points, tables, rows in sources:
        at = np.searchsorted(points, src_points)
        counts[at] = tables[0][rows + 1] - tables[0][rows]
        volume0[at] = tables[4][rows]
        where.append(at)
    offsets = np.zeros(points.size + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    nnz = int(offsets[-1])
    nodes, psi, dpsi = np.empty(nnz, dtype=np.int64), np.empty(nnz), np.empty((nnz, 3))
    for (src_points, tables, rows), at in zip(sources, where):
        _copy_rows(tables[0], tables[1], tables[2], tables[3], rows, offsets, at, nodes, psi, dpsi)
    return offsets, nodes, psi, dpsi, volume0
