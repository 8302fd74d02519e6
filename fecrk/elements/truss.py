"""The truss element family: 2-node steel bars on the hexahedral mesh's own nodes (rebar).

A bar joins two mesh nodes (a hex edge, or any two nodes of one cell); sharing the nodes with the
concrete is perfect bond. Per bar and step (:func:`truss_forces`, one numba loop over flat arrays):

* axial strain increment at mid-step, ``deps = (d_mid . dv) dt / |d_mid|^2`` (logarithmic strain rate
  times dt, ``d = x_j - x_i``, ``dv = v_j - v_i``; from velocities, so a tiny increment is exact to
  round-off relative to itself);
* axial stress from the steel's uniaxial-stress return (:func:`fecrk.materials.steel.steel_uniaxial_update`);
* axial force ``N = phi sigma A`` along the current bar direction, ``A = pi d^2 / 4`` constant (small
  strain bars: sigma is force per original area, as LS-DYNA's truss with constant area);
* stable time step ``L / c``, ``c = sqrt(phi E / rho_bar)``, at the current length L;
* energies: the trapezoidal stress work ``phi A L_mid (sigma^n + sigma^n+1) / 2 deps`` split into plastic
  work ``phi A L_mid (sigma^n + sigma^n+1) / 2 deps_p`` (dissipated, ``truss_plastic_work``) and the rest
  (stored, ``truss_elastic``, which is ``phi A L_mid d(sigma^2 / 2E)``). A bar that fails releases its
  elastic energy into ``truss_plastic_work``; it then carries no force and limits no step, and keeps its
  mass (nothing is ever removed).

Overlap with the concrete (``overlap`` of a bar set). The hexahedra fill the whole volume, so the bars
displace concrete that is already there:

* ``"subtract"`` (default): the bar carries ``rho_s - rho_c`` and a force scaled by
  ``phi = 1 - E_c / E_s`` (the whole steel curve scaled, i.e. modulus E_s - E_c with the steel's yield
  strain), so in the elastic range the composite has exactly ``E_c A_c + E_s A_s`` with
  ``A_c = A - A_s`` and the mass is ``rho_c V_c + rho_s V_s``. E_c and rho_c come from the material of
  the cell the bar is assigned to (``youngs_modulus``, ``density``) unless given. Scaling the curve
  (not subtracting ``E_c eps``) keeps the bar's tangent positive after yield.
* ``"double"``: the bar is full steel on top of the concrete (the overlap counted twice: an extra
  ``rho_c V_s`` of mass and ``E_c A_s`` of stiffness).

MPI. A bar is integrated by exactly one rank: among the owned cells (all ranks) that contain both of
its nodes, the one with the smallest global index decides; its rank adds the bar's force and mass to
the local (owned or ghost) entries of the two nodes, and the solver's reverse scatter completes them.

Output: ``rebar.pvd`` with one VTU line mesh per field output (``rebar_NNNN.vtu``: axial stress,
effective plastic strain, strain rate, DIF, axial strain, failed flag), written by rank 0.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numba
import numpy as np
from mpi4py import MPI

from fecrk.contributors import ForceContributor
from fecrk.exact_sum import deposit, deposit_at
from fecrk.jit import StepKernel
from fecrk.materials.steel import (H_EPS_P, H_FAILED, HISTORY_NAMES, N_HISTORY, P_E, Steel,
                                   steel_uniaxial_update)

FAIL_LENGTH = 1      # a bar of zero length
OVERLAPS = ("subtract", "double")


@dataclass
class BarSet:
    """Bars of one material and diameter, declared on the model (:meth:`fecrk.model.Model.add_bars`).

    Attributes:
        material: the steel (:class:`fecrk.materials.steel.Steel`).
        area: cross-section area (m^2).
        points: (n, 2, 3) endpoint coordinates (m), or None; the same on every rank.
        nodes: (n, 2) *global* node indices (``mesh.global_nodes``), or None.
        overlap: "subtract" or "double" (module docstring).
        concrete: (E_c (Pa), rho_c (kg/m^3)) to subtract, or None to take them from the cell's material.
        name: label of the set (in messages).
    """

    material: Steel
    area: float
    points: np.ndarray = None
    nodes: np.ndarray = None
    overlap: str = "subtract"
    concrete: tuple = None
    name: str = "rebar"

    def count(self) -> int:
        return int(self.points.shape[0] if self.points is not None else self.nodes.shape[0])


def bar_set(material, diameter=None, area=None, points=None, nodes=None, overlap="subtract", concrete=None,
            name="rebar") -> BarSet:
    """Validate a bar set: exactly one of diameter (m) / area (m^2), and one of points / nodes."""
    if not isinstance(material, Steel):
        raise ValueError(f"bars {name!r}: material must be a fecrk.materials.Steel, got {type(material).__name__}")
    if (diameter is None) == (area is None):
        raise ValueError(f"bars {name!r}: give exactly one of diameter (m) or area (m^2)")
    if diameter is not None:
        if not (np.isfinite(diameter) and diameter > 0):
            raise ValueError(f"bars {name!r}: diameter = {diameter!r} is outside the allowed range (0, inf) m")
        area = np.pi * float(diameter) ** 2 / 4.0
    if not (np.isfinite(area) and area > 0):
        raise ValueError(f"bars {name!r}: area = {area!r} is outside the allowed range (0, inf) m^2")
    if (points is None) == (nodes is None):
        raise ValueError(f"bars {name!r}: give exactly one of points ((n, 2, 3) coordinates) or nodes ((n, 2) "
                         "global node indices)")
    if points is not None:
        points = np.asarray(points, dtype=float).reshape(-1, 2, 3)
    if nodes is not None:
        nodes = np.asarray(nodes, dtype=np.int64).reshape(-1, 2)
    if overlap not in OVERLAPS:
        raise ValueError(f"bars {name!r}: overlap = {overlap!r} is not allowed; allowed: {', '.join(OVERLAPS)}")
    if concrete is not None:
        concrete = (float(concrete[0]), float(concrete[1]))
    return BarSet(material, float(area), points, nodes, overlap, concrete, name)


@numba.njit(cache=True)
def truss_forces(bars, bar_set_index, x, v, dt, params, area, scale, slowness, stress, history, strain, force):
    """Axial forces of all bars into ``force`` (n, 3) (N, added; internal-force sign).

    ``bars`` (nb, 2) local node indices, ``bar_set_index`` (nb,) row of ``params`` (steel parameter
    rows), ``area`` (m^2), ``scale`` (phi, -), ``slowness`` (1 / wave speed, s/m) per bar; state ``stress`` (Pa),
    ``history`` (nb, 4), ``strain`` (axial log strain, -) updated in place. ``dt`` (s), 0 for the
    initial evaluation. Returns (stored work increment (J), plastic work increment (J), dt_min (s),
    dt_bar, fail_bar, fail_code).
    """
    e_stored = 0.0
    e_plastic = 0.0
    dt_min = np.inf
    dt_bar = -1
    for b in range(bars.shape[0]):
        i = bars[b, 0]
        j = bars[b, 1]
        dx = x[j, 0] - x[i, 0]
        dy = x[j, 1] - x[i, 1]
        dz = x[j, 2] - x[i, 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        if not length > 0.0:
            return e_stored, e_plastic, dt_min, dt_bar, b, FAIL_LENGTH
        hist = history[b]
        if hist[H_FAILED] != 0.0:
            continue                        # a failed bar: no force, no step limit (its mass stays)
        deps = 0.0
        length_mid = length
        if dt > 0.0:
            dvx = v[j, 0] - v[i, 0]
            dvy = v[j, 1] - v[i, 1]
            dvz = v[j, 2] - v[i, 2]
            mx = dx - 0.5 * dt * dvx
            my = dy - 0.5 * dt * dvy
            mz = dz - 0.5 * dt * dvz
            lm2 = mx * mx + my * my + mz * mz
            deps = (mx * dvx + my * dvy + mz * dvz) * dt / lm2
            length_mid = np.sqrt(lm2)
        p = params[bar_set_index[b]]
        s_old = stress[b]
        s_new, deps_p, failed = steel_uniaxial_update(p, s_old, hist, deps, dt)
        stress[b] = s_new
        strain[b] += deps
        w = scale[b] * area[b] * length_mid
        work = w * 0.5 * (s_old + s_new) * deps
        if failed:
            # all the step's work and the released elastic energy leave as dissipation
            dp = work + w * s_old * s_old / (2.0 * p[P_E])
        else:
            dp = w * 0.5 * (s_old + s_new) * deps_p
        e_plastic += dp
        e_stored += work - dp
        n_over_l = scale[b] * s_new * area[b] / length
        fx = n_over_l * dx
        fy = n_over_l * dy
        fz = n_over_l * dz
        deposit(force, j, 0, fx, 3)
        deposit(force, j, 1, fy, 3)
        deposit(force, j, 2, fz, 3)
        deposit(force, i, 0, -fx, 3)
        deposit(force, i, 1, -fy, 3)
        deposit(force, i, 2, -fz, 3)
        if not failed:
            dt_b = length * slowness[b]
            if dt_b < dt_min:
                dt_min = dt_b
                dt_bar = b
    return e_stored, e_plastic, dt_min, dt_bar, -1, 0


def _local_nodes(mesh, bs: BarSet) -> np.ndarray:
    """(n, 2) local node indices of the set's bar ends, -1 where the node is not on this rank."""
    if bs.nodes is not None:
        lookup = {int(g): k for k, g in enumerate(mesh.global_nodes)}
        return np.array([[lookup.get(int(g), -1) for g in pair] for pair in bs.nodes], dtype=np.int64).reshape(-1, 2)
    from scipy.spatial import cKDTree
    out = np.full((bs.points.shape[0], 2), -1, dtype=np.int64)
    if mesh.num_nodes == 0 or out.size == 0:
        return out
    lo, hi = mesh.bounding_box()
    tol = 1e-8 * float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))
    dist, idx = cKDTree(mesh.X).query(bs.points.reshape(-1, 3), distance_upper_bound=tol)
    found = np.isfinite(dist)
    out.reshape(-1)[found] = idx[found]
    return out


def _owning_cells(cells: np.ndarray, global_cells: np.ndarray, pairs: np.ndarray, num_nodes: int):
    """Per bar: (local cell, global cell) of the owned cell with the smallest global index containing
    both nodes; (-1, int64 max) where no owned cell does."""
    none = np.iinfo(np.int64).max
    counts = np.bincount(cells.ravel(), minlength=num_nodes)
    offsets = np.zeros(num_nodes + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    order = np.argsort(cells.ravel(), kind="stable") // 8          # node -> owned cells
    local = np.full(pairs.shape[0], -1, dtype=np.int64)
    glob = np.full(pairs.shape[0], none, dtype=np.int64)
    for b, (i, j) in enumerate(pairs):
        if i < 0 or j < 0 or i == j:
            continue
        ci = order[offsets[i]:offsets[i + 1]]
        cj = order[offsets[j]:offsets[j + 1]]
        both = np.intersect1d(ci, cj)
        if both.size:
            k = both[np.argmin(global_cells[both])]
            local[b], glob[b] = k, global_cells[k]
    return local, glob


class Truss(ForceContributor):
    """Steel bars of the model's bar sets (:class:`BarSet`): a ForceContributor named "truss"."""

    name = "truss"
    side = "internal"
    energy_terms = (("truss_elastic", "stored"), ("truss_plastic_work", "dissipated"))

    def __init__(self, model, options=None):
        mesh = self.mesh = model.mesh
        comm = mesh.comm
        cell_material = [None] * mesh.num_cells
        for part in model.parts:
            for c in part.cells:
                cell_material[c] = part.material
        global_cells = mesh.global_cells if mesh.global_cells is not None else np.arange(mesh.num_cells)
        global_cells = np.asarray(global_cells, dtype=np.int64)
        self.sets = list(model.bars)
        pairs_all, set_all, gid_all, local_all = [], [], [], []
        offset = 0
        for k, bs in enumerate(self.sets):
            pairs = _local_nodes(mesh, bs)
            local, glob = _owning_cells(mesh.cells, global_cells, pairs, mesh.num_nodes)
            best = np.empty_like(glob)
            comm.Allreduce(glob, best, op=MPI.MIN)
            missing = np.flatnonzero(best == np.iinfo(np.int64).max)
            if missing.size:
                b = int(missing[0])
                where = (f"from {bs.points[b, 0].tolist()} to {bs.points[b, 1].tolist()} m" if bs.points is not None
                         else f"between global nodes {bs.nodes[b].tolist()}")
                raise ValueError(f"bars {bs.name!r}: {missing.size} bars join no two nodes of one cell "
                                 f"(first: bar {b} {where}); bars must lie on the hexahedral mesh's nodes")
            mine = np.flatnonzero((glob == best) & (local >= 0))
            pairs_all.append(pairs[mine])
            set_all.append(np.full(mine.size, k, dtype=np.int64))
            gid_all.append(mine + offset)
            local_all.append(local[mine])
            offset += bs.count()
        empty = np.zeros(0, dtype=np.int64)
        self.bars = np.concatenate(pairs_all).reshape(-1, 2) if pairs_all else empty.reshape(0, 2)
        self.set_index = np.concatenate(set_all) if set_all else empty
        self.bar_ids = np.concatenate(gid_all) if gid_all else empty        # index in the declared order
        cell_of_bar = np.concatenate(local_all) if local_all else empty
        self.num_bars_global = offset
        nb = self.bars.shape[0]
        self.params = np.array([bs.material.params for bs in self.sets]).reshape(max(len(self.sets), 1), -1)
        self.area = np.array([self.sets[s].area for s in self.set_index], dtype=float)
        self.scale = np.ones(nb)
        self.density = np.empty(nb)
        for b in range(nb):
            bs = self.sets[self.set_index[b]]
            steel = bs.material
            rho_c, e_c = 0.0, 0.0
            if bs.overlap == "subtract":
                if bs.concrete is not None:
                    e_c, rho_c = bs.concrete
                else:
                    m = cell_material[cell_of_bar[b]]
                    if not hasattr(m, "youngs_modulus"):
                        raise ValueError(f"bars {bs.name!r}: the material {m.name!r} of the cell around bar "
                                         f"{self.bar_ids[b]} has no youngs_modulus; give concrete=(E_c, rho_c)")
                    e_c, rho_c = float(m.youngs_modulus), float(m.density)
                if not (e_c < steel.youngs_modulus and rho_c < steel.density):
                    raise ValueError(f"bars {bs.name!r}: overlap = 'subtract' needs E_c < E_s and rho_c < rho_s, "
                                     f"got E_c = {e_c:g} Pa, rho_c = {rho_c:g} kg/m^3")
            self.scale[b] = 1.0 - e_c / steel.youngs_modulus
            self.density[b] = steel.density - rho_c
        E = np.array([self.params[s, P_E] for s in self.set_index], dtype=float)
        self.wave_speed = np.sqrt(self.scale * E / self.density) if nb else np.zeros(0)
        self.slowness = 1.0 / self.wave_speed
        self.stress = np.zeros(nb)
        self.strain = np.zeros(nb)
        self.history = np.zeros((nb, N_HISTORY))
        for b in range(nb):
            self.history[b] = self.sets[self.set_index[b]].material.initial_history()
        self.length0 = np.zeros(nb)
        self._kernel = StepKernel(truss_forces)
        self._output = None

    # ---- the contract -----------------------------------------------------------------------------
    def setup(self, nodes, ledger):
        super().setup(nodes, ledger)
        self._k_el = self.energy_index["truss_elastic"]
        self._k_pl = self.energy_index["truss_plastic_work"]
        X = nodes.X
        self.length0 = np.linalg.norm(X[self.bars[:, 1]] - X[self.bars[:, 0]], axis=1) if self.bars.size \
            else np.zeros(0)

    def add_mass(self, mass_local):
        share = 0.5 * self.density * self.area * self.length0
        share = np.broadcast_to(share, self.bars.shape[:1]).astype(float)
        for end in (0, 1):
            deposit_at(mass_local, np.ascontiguousarray(self.bars[:, end]), share, 1, 0)

    def forces(self, dt):
        n = self.nodes
        out = self._kernel(self.bars, self.set_index, n.x, n.v, float(dt), self.params, self.area, self.scale,
                           self.slowness, self.stress, self.history, self.strain, n.f_int)
        step = self.ledger.step
        step[self._k_el] += out[0]
        step[self._k_pl] += out[1]
        return out[2], out[3], out[5], out[4]

    def describe(self, place):
        if place < 0 or place >= self.bars.shape[0]:
            return f"truss bar ? (local {place})"
        a, b = self.nodes.x[self.bars[place]]
        bs = self.sets[self.set_index[place]]
        return (f"{bs.name} bar {int(self.bar_ids[place])} from ({a[0]:.4g}, {a[1]:.4g}, {a[2]:.4g}) to "
                f"({b[0]:.4g}, {b[1]:.4g}, {b[2]:.4g}) m")

    def failure_message(self, code):
        return "bar of zero length" if code == FAIL_LENGTH else f"truss failure code {code}"

    # ---- global values ------------------------------------------------------------------------------
    def _gmax(self, values):
        return self.mesh.comm.allreduce(float(values.max()) if values.size else 0.0, op=MPI.MAX)

    def max_plastic_strain(self) -> float:
        return self._gmax(self.history[:, H_EPS_P])

    def failed_bars(self) -> int:
        return self.mesh.comm.allreduce(int(np.count_nonzero(self.history[:, H_FAILED])))

    def mass(self) -> float:
        """Mass the bars add (kg), summed over ranks."""
        return self.mesh.comm.allreduce(float(np.sum(self.density * self.area * self.length0)))

    def history_columns(self):
        return [("rebar_max_plastic_strain", "-", self.max_plastic_strain),
                ("rebar_max_abs_stress", "Pa", lambda: self._gmax(np.abs(self.stress))),
                ("rebar_failed_bars", "-", self.failed_bars)]

    def summary(self):
        comm = self.mesh.comm
        dt0 = np.min(self.length0 / self.wave_speed) if self.bars.size else np.inf
        return {"rebar_bars": self.num_bars_global, "rebar_failed_bars": self.failed_bars(),
                "max_rebar_plastic_strain": self.max_plastic_strain(),
                "rebar_plastic_work_J": comm.allreduce(float(self.ledger.totals[self._k_pl])),
                "rebar_mass_kg": self.mass(),
                "rebar_dt_initial_s": comm.allreduce(float(dt0), op=MPI.MIN),
                "rebar_overlap": sorted({bs.overlap for bs in self.sets})}

    def checkpoint(self):
        return {"stress": self.stress, "history": self.history, "strain": self.strain}, \
            {"bars": int(self.num_bars_global)}

    def restore(self, arrays, meta):
        if int(meta.get("bars", self.num_bars_global)) != self.num_bars_global:
            raise ValueError(f"truss checkpoint has {meta['bars']} bars, the model {self.num_bars_global}")
        for name in ("stress", "history", "strain"):
            if name in arrays:
                getattr(self, name)[...] = arrays[name]

    # ---- output: a line mesh of the bars ------------------------------------------------------------
    def bar_fields(self) -> dict:
        """Per-bar output fields of this rank: name -> (nb,) array."""
        h = self.history
        return {"axial_stress": self.stress, "axial_force": self.scale * self.stress * self.area,
                "eps_p": h[:, 0], "strain_rate": h[:, 1], "dif": h[:, 2], "failed": h[:, 3],
                "axial_strain": self.strain}

    def open_output(self, directory):
        self._output = dict(directory=directory, steps=[])

    def write_output(self, t):
        if self._output is None:
            return
        comm = self.mesh.comm
        x = self.nodes.x
        ends = np.concatenate([x[self.bars[:, 0]], x[self.bars[:, 1]]], axis=1) if self.bars.size \
            else np.zeros((0, 6))
        local = dict(ends=ends, ids=self.bar_ids, **self.bar_fields())
        gathered = comm.gather(local, root=0)
        if comm.rank != 0:
            return
        data = {k: np.concatenate([g[k] for g in gathered]) for k in local}
        order = np.argsort(data["ids"])
        data = {k: v[order] for k, v in data.items()}
        k = len(self._output["steps"])
        fname = f"rebar_{k:04d}.vtu"
        write_vtu_lines(os.path.join(self._output["directory"], fname), data.pop("ends").reshape(-1, 3), data)
        self._output["steps"].append((t, fname))
        write_pvd(os.path.join(self._output["directory"], "rebar.pvd"), self._output["steps"])

    def close_output(self):
        self._output = None


def write_vtu_lines(path: str, points: np.ndarray, cell_data: dict) -> None:
    """A VTK UnstructuredGrid (ASCII XML) of 2-point lines: points (2 n, 3) (m), one value per line."""
    n = points.shape[0] // 2

    def arr(a, fmt):
        return " ".join(fmt % v for v in np.asarray(a).ravel())

    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">',
             "<UnstructuredGrid>", f'<Piece NumberOfPoints="{2 * n}" NumberOfCells="{n}">',
             '<Points><DataArray type="Float64" NumberOfComponents="3" format="ascii">',
             arr(points, "%.9g"), "</DataArray></Points>", "<Cells>",
             '<DataArray type="Int64" Name="connectivity" format="ascii">', arr(np.arange(2 * n), "%d"),
             "</DataArray>", '<DataArray type="Int64" Name="offsets" format="ascii">',
             arr(2 * np.arange(1, n + 1), "%d"), "</DataArray>",
             '<DataArray type="UInt8" Name="types" format="ascii">', arr(np.full(n, 3), "%d"),
             "</DataArray>", "</Cells>", "<CellData>"]
    for name, values in cell_data.items():
        lines += [f'<DataArray type="Float64" Name="{name}" format="ascii">', arr(values, "%.9g"), "</DataArray>"]
    lines += ["</CellData>", "</Piece>", "</UnstructuredGrid>", "</VTKFile>"]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def write_pvd(path: str, steps) -> None:
    """A ParaView collection of (time (s), file) pairs."""
    rows = "\n".join(f'<DataSet timestep="{t:.9g}" part="0" file="{f}"/>' for t, f in steps)
    with open(path, "w") as f:
        f.write('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
                f"{rows}\n</Collection>\n</VTKFile>\n")


def trusses(model, options) -> list:
    """The truss family when the model declares bars (``model.add_bars``)."""
    return [Truss(model, options)] if getattr(model, "bars", None) else []
