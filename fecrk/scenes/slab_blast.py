"""The paper's Section 4.3: a clamped reinforced-concrete slab under an impulsive pressure (Fig. 11-12).

Geometry (SI, metres): the slab is [-L/2, L/2] x [-W/2, W/2] x [0, t] (bottom z = 0, load on the top
z = t, centred on the z axis), L = W = 1.2192 m (48 in), t = 0.1524 m (6 in). The quarter model
(``symmetry = "quarter"``, default) keeps x, y >= 0 with zero normal velocity on the planes x = 0 and
y = 0; ``symmetry = "none"`` models the whole slab. Mesh: ``meshes/slab.py`` (structured hexahedra,
every bar on hex edges; ``cells_xy = 96``, ``cells_z = 12`` give 12.7 mm cells in plane and, because of
the 31.75 mm cover, 11 layers through the thickness: 25,344 cells in the quarter).

Supports: the four vertical outer faces are clamped (all components of every node on them fixed).

Concrete: K&C (``KCCConcrete.from_fc``, f'c = 34.5 MPa, 2300 kg/m^3), rate effects on by default.

Rebar: #8 bars (25.4 mm) of ASTM A615 Grade 60 (f_y = 414 MPa, E = 200 GPa, bilinear E_t = 2 GPa,
Malvar 1998 rate law, alpha = 0.034) at 76.2 mm on centre each way on each face, placed by the slab
builder (two stacked mats, 31.75 mm to the outer bar centre, no bar on a symmetry plane), as truss
bars on the hexahedra's nodes (``model.add_bars``: perfect bond). Overlap convention
(``overlap = "subtract"``, default): the bars displace concrete, so a bar carries rho_s - rho_c and a
force scaled by 1 - E_c/E_s; the mass is then exactly rho_c V_c + rho_s V_s with V_c = V - V_s.
``overlap = "double"`` counts the overlap twice (an extra rho_c V_s of mass).

Load: a triangular pressure pulse over the central ``patch_size`` x ``patch_size`` (0.2032 m square) of
the top face, applied as a **follower** pressure (LS-DYNA's *LOAD_SEGMENT): each load-patch facet
gets ``-p(t) A_out / 4`` at each of its four nodes, ``A_out`` its current outward area vector, so the
load follows the deforming surface. Pulse: ``p(t) = p0 (t - 0) / t_r`` for t < t_r, then a linear
decay to zero at ``duration``, with ``rise_time`` t_r = 0 by default: **instantaneous rise, linear
decay** (the idealised blast pulse: a reflected shock arrives as a jump and decays; the paper only
says "triangular"). ``rise_time = duration / 2`` gives a symmetric triangle. Either way the impulse
is p0 T / 2 x patch area = 0.5 x 345 MPa x 1 ms x 0.2032^2 m^2 = 7122.6 N s for the whole slab.
The facet forces are nodal forces on the facets' nodes whatever the nodes' class: once cells under
the patch convert to RK/coupled, the same nodes (now particles) carry the same follower load
(their RK shape functions do not interpolate, so this lumping is the nodal-integration form of the
load rather than the Galerkin integral of the RK functions; no load is ever dropped).
``follower = false`` uses the reference area vectors (fixed direction). With the follower load the z
impulse falls a few per cent short of p0 T A / 2 when the patch is driven in during the pulse (its
projected area shrinks: 4-5 % on the coarse meshes measured, docs/slab_blast.md); with the fixed
direction it is the analytic impulse plus p0 A dt / 2 (the first step weighs the jump at t = 0 by dt).

Symmetry planes and conversion: the planes are declared with ``fe_layer = False``
(:func:`fecrk.loads.symmetry`), so the cells on them, which include the cells under the load patch,
may convert to RK/coupled wherever the RK row of their point is the cell's own 8 nodes (s <= 1.5 on
regular grids, every plane cell of the default mesh); there zero nodal normal velocity is exactly the
mirror condition, and the quarter runs what the whole slab runs. Cells whose rows reach further (the
irregular coarse grids) stay FE, and so do the cells at the clamped edges. ``symmetry_fe_layer =
true`` restores the general rule (every cell touching a constrained node stays FE).

Results (summary.json): extensive quantities for the whole slab, i.e. the model's values times
``symmetry_multiplicity`` (4 for the quarter, 1 for the whole slab): impulses, reactions, momentum,
mass and energies; deflections and strains as they are. The momentum balance is taken exactly as the
central-difference update takes it: ``m v^{n+1/2} = m v^{n-1/2} + dt_avg^n (f^n + r^n)``, summed over
nodes (internal forces cancel), so ``P_z(v^{N-1/2}) = sum_n dt_avg^n (F_z^n + R_z^n)`` with F the applied
load and R the constraint reactions; both sums are accumulated after every step by the
``slab-monitor`` contributor (numpy sums over node columns, no element loop).
"""
from __future__ import annotations

import math
import os

import numpy as np

from fecrk.contributors import NO_LIMIT, ForceContributor
from fecrk.exact_sum import component_sum
from fecrk.loads import fixed, symmetry
from fecrk.model import Model
from fecrk.scenes.base import Field, Scene, SceneError

#: The pulse's analytic impulse in the paper's configuration (N s, whole slab)
PAPER_IMPULSE_NS = 0.5 * 345.0e6 * 1.0e-3 * 0.2032 ** 2


class SlabMonitor(ForceContributor):
    """Accumulates the applied-load and reaction impulses exactly as the node update takes them.

    An "external" contributor placed after the pressure load: its :meth:`forces` adds nothing and reads
    the z sum of this rank's ``f_ext`` (N; every facet's share is on one rank only), so after the
    external forces of t^{n+1} it holds F_z^{n+1} and F_z^n. :meth:`after_step` then adds
    ``dt_avg^n F_z^n`` and ``dt_avg^n R_z^n`` (N s, owned nodes for R) with the solver's
    ``dt_avg = (dt^{n-1} + dt^n) / 2`` (``dt^0`` in the first step), and counts which family set dt.
    It reads the constraint reactions and the name of the family that set dt from ``nodes``.
    """

    name = "slab-monitor"
    side = "external"

    def __init__(self, pressure=None, reference_area=0.0):
        self.impulse_applied = 0.0     # local sums (N s); global = allreduce
        self.impulse_reaction = 0.0
        # the same sum with the patch's reference area (N s, rank 0 only): what a fixed-area load would give
        self.pressure = pressure
        self.reference_area = float(reference_area)
        self.impulse_reference_area = 0.0
        self._p = 0.0
        self._p_prev = 0.0
        self.dt_last = None
        self.dt_owner_steps = {}
        self._fz = 0.0
        self._fz_prev = 0.0

    def forces(self, dt):
        self._fz_prev = self._fz
        self._fz = component_sum(self.nodes.f_ext, 3, 2)
        self._p_prev = self._p
        self._p = self.pressure(self.nodes.t) if self.pressure is not None else 0.0
        return NO_LIMIT

    def after_step(self):
        nodes = self.nodes
        dt = nodes.dt
        dt_avg = dt if self.dt_last is None else 0.5 * (self.dt_last + dt)
        own = nodes.num_owned
        self.impulse_applied += dt_avg * self._fz_prev
        self.impulse_reaction += dt_avg * float(np.sum(nodes.reaction[:own, 2]))
        if nodes.comm.rank == 0:
            self.impulse_reference_area += dt_avg * self._p_prev * self.reference_area
        self.dt_last = dt
        owner = nodes.dt_owner or "?"
        self.dt_owner_steps[owner] = self.dt_owner_steps.get(owner, 0) + 1
        return False

    def checkpoint(self):
        comm = self.nodes.comm
        # per-rank sums: the meta must be the same on every rank, so keep the rank's values by rank
        sums = comm.allgather((self.impulse_applied, self.impulse_reaction))
        return {}, {"sums": sums, "dt_last": self.dt_last, "dt_owner_steps": dict(self.dt_owner_steps),
                    "fz": comm.allgather((self._fz, self._fz_prev)),
                    "reference": comm.allgather((self.impulse_reference_area, self._p, self._p_prev))}

    def restore(self, arrays, meta):
        r = self.nodes.comm.rank
        self.impulse_applied, self.impulse_reaction = meta["sums"][r]
        self._fz, self._fz_prev = meta["fz"][r]
        if "reference" in meta:
            self.impulse_reference_area, self._p, self._p_prev = meta["reference"][r]
        self.dt_last = meta["dt_last"]
        self.dt_owner_steps = dict(meta["dt_owner_steps"])


class SlabBlast(Scene):
    name = "slab-blast"
    summary = "clamped RC slab under a 345 MPa triangular pressure pulse, K&C + Grade 60 rebar (paper 4.3)"
    fields = {
        "length": Field(1.2192, float, 0.0, 100.0, open_low=True, unit="m", help="slab extent L along x"),
        "width": Field(1.2192, float, 0.0, 100.0, open_low=True, unit="m", help="slab extent W along y"),
        "thickness": Field(0.1524, float, 0.0, 10.0, open_low=True, unit="m", help="slab thickness t"),
        "cells_xy": Field(96, int, 2, 2000, help="target cells across the whole length and width "
                                                  "(the quarter has about half each way)"),
        "cells_z": Field(12, int, 1, 400, help="target cells through the thickness"),
        "grading_ratio": Field(1.0, float, 1.0, 2.0, help="in-plane grading: largest size ratio of neighbouring "
                               "cells outside fine_radius (1: uniform; 1.25: 6,875 cells against 25,344 in the "
                               "default quarter)"),
        "fine_radius": Field(None, float, 0.0, 100.0, open_low=True, unit="m",
                             help="half-size of the central square kept at the finest cell L / cells_xy when "
                                  "grading (None: half the patch_size)"),
        "max_cell_ratio": Field(4.0, float, 1.0, 100.0, help="largest graded cell as a multiple of L / cells_xy "
                                "(between bars 76.2 mm apart the cells are 76.2 mm / n: 4 gives 38.1 mm)"),
        "symmetry": Field("quarter", str, choices=("quarter", "none"),
                          help="quarter: x, y >= 0 with two symmetry planes; none: the whole slab"),
        "decomposition": Field("sectors", str, choices=("sectors", "graph"),
                               help="MPI ranks: angular sectors about the slab centre, each with its share of "
                                    "the damage under the patch (sectors), or DOLFINx's graph partitioner"),
        "symmetry_fe_layer": Field(False, bool, help="keep the cells on the symmetry planes FE (the rule for "
                                                     "other constraints); false: they convert where RK rows are "
                                                     "their own nodes"),
        "fc": Field(34.5e6, float, 5.0e6, 200.0e6, unit="Pa", help="unconfined compressive strength f'c (K&C)"),
        "density": Field(2300.0, float, 0.0, np.inf, open_low=True, open_high=True, unit="kg/m^3",
                         help="concrete density"),
        "rate_effects": Field(True, bool, help="K&C dynamic increase factors and the steel's rate law"),
        "compressive_band": Field(True, bool, help="K&C compressive crack band (the default since #13); false: "
                                                   "the raw Release III compression (tension stays banded)"),
        "rebar": Field(True, bool, help="model the bars (false: plain concrete)"),
        "bar_diameter": Field(0.0254, float, 0.0, 1.0, open_low=True, unit="m", help="bar diameter (#8: 25.4 mm)"),
        "bar_spacing": Field(0.0762, float, 0.0, 10.0, open_low=True, unit="m",
                             help="on-centre spacing, each way, each face"),
        "bar_cover": Field(0.03175, float, 0.0, 1.0, open_low=True, unit="m",
                           help="slab face to the centre of the outer bars (19.05 mm clear for #8)"),
        "bars_stacked": Field(True, bool, help="y bars one diameter inside the x bars (touching mats)"),
        "overlap": Field("subtract", str, choices=("subtract", "double"),
                         help="bar volume: subtract the concrete it displaces, or count it twice"),
        "steel_density": Field(7850.0, float, 0.0, np.inf, open_low=True, open_high=True, unit="kg/m^3"),
        "steel_youngs_modulus": Field(200.0e9, float, 0.0, np.inf, open_low=True, open_high=True, unit="Pa"),
        "steel_yield_stress": Field(414.0e6, float, 290.0e6, 710.0e6, unit="Pa",
                                    help="static yield f_y (Grade 60: 414 MPa; Malvar's fit range)"),
        "steel_tangent_modulus": Field(2.0e9, float, 0.0, np.inf, open_high=True, unit="Pa",
                                       help="bilinear tangent modulus E_t after yield (< E)"),
        "steel_failure_strain": Field(0.0, float, 0.0, 10.0, help="effective plastic strain at bar failure "
                                                                  "(0 = no failure)"),
        "steel_rate_law": Field("malvar", str, choices=("malvar", "cowper_symonds"),
                                help="the steel's rate law when rate_effects is on"),
        "peak_pressure": Field(345.0e6, float, 0.0, np.inf, open_low=True, open_high=True, unit="Pa",
                               help="peak of the triangular pulse"),
        "duration": Field(1.0e-3, float, 0.0, np.inf, open_low=True, open_high=True, unit="s",
                          help="pulse duration (pressure zero after it)"),
        "rise_time": Field(0.0, float, 0.0, np.inf, open_high=True, unit="s",
                           help="linear rise to the peak (0: instantaneous rise, linear decay; "
                                "duration / 2: symmetric triangle)"),
        "follower": Field(True, bool, help="follower pressure on the current facet areas (LS-DYNA *LOAD_SEGMENT); "
                                           "false: fixed direction and reference areas"),
        "patch_size": Field(0.2032, float, 0.0, 100.0, open_low=True, unit="m",
                            help="side of the central square load patch on the top face"),
    }
    # A shock load: LS-DYNA's bulk viscosity defaults (1.5 / 0.06); the coupled method by default. Hourglass:
    # the FB stiffness form (viscous, the paper's, puts 0.86 of the concrete's internal energy into hourglass
    # modes on the default mesh and lets the slab breach through them; stiffness: 0.23, docs/slab_blast.md).
    # Inversion check on the cell volume, as LS-DYNA and as the RK points (det F at the centroid), so that
    # fe and coupled stop on the same kind of event.
    overrides = {"method": "coupled", "t_end": 5.0e-3, "hourglass_form": "stiffness", "check_corners": False}

    @classmethod
    def check(cls, config):
        c = config
        if not c["patch_size"] < min(c["length"], c["width"]):
            raise SceneError(f"patch_size = {c['patch_size']!r} is outside the allowed range "
                             f"(0, min(length, width) = {min(c['length'], c['width']):g}) m")
        if c["rise_time"] > c["duration"]:
            raise SceneError(f"rise_time = {c['rise_time']!r} is outside the allowed range "
                             f"[0, duration = {c['duration']:g}] s")
        if c["steel_tangent_modulus"] >= c["steel_youngs_modulus"]:
            raise SceneError(f"steel_tangent_modulus = {c['steel_tangent_modulus']!r} is outside the allowed range "
                             f"[0, steel_youngs_modulus = {c['steel_youngs_modulus']:g}) Pa")
        if c["rebar"]:
            d, cover, t = c["bar_diameter"], c["bar_cover"], c["thickness"]
            inner = cover + (d if c["bars_stacked"] else 0.0)
            if not d < c["bar_spacing"]:
                raise SceneError(f"bar_diameter = {d!r} is outside the allowed range (0, bar_spacing = "
                                 f"{c['bar_spacing']:g}) m (bars of one mat would overlap)")
            if not cover > d / 2:
                raise SceneError(f"bar_cover = {cover!r} is outside the allowed range (bar_diameter / 2 = "
                                 f"{d / 2:g}, ...) m (the bars must lie inside the slab)")
            if not inner + d / 2 <= t / 2 + 1e-12:
                raise SceneError(f"bar_cover = {cover!r} is outside the allowed range: the top and bottom mats "
                                 f"overlap (cover + {'bar_diameter + ' if c['bars_stacked'] else ''}"
                                 f"bar_diameter / 2 must be <= thickness / 2 = {t / 2:g} m)")
            if not 0.5 * c["bar_spacing"] + d / 2 <= 0.5 * min(c["length"], c["width"]):
                raise SceneError(f"bar_spacing = {c['bar_spacing']!r} is outside the allowed range: no bar fits "
                                 f"(spacing / 2 + bar_diameter / 2 must be <= min(length, width) / 2)")

    # ---- load and materials ----------------------------------------------------------------------
    def pressure(self, t: float) -> float:
        """Patch pressure (Pa, positive into the slab): linear rise over rise_time, linear decay to 0 at
        duration, 0 after; an instantaneous rise (rise_time = 0) gives p0 at t = 0."""
        p0, T, tr = self.config["peak_pressure"], self.config["duration"], self.config["rise_time"]
        if t < 0.0 or t >= T:
            return 0.0
        if t < tr:
            return p0 * t / tr
        return p0 * (T - t) / (T - tr)

    @property
    def analytic_impulse(self) -> float:
        """p0 T / 2 x patch area (N s, whole slab)."""
        c = self.config
        return 0.5 * c["peak_pressure"] * c["duration"] * c["patch_size"] ** 2

    @property
    def multiplicity(self) -> int:
        """Copies of the model in the whole slab (4 for the quarter)."""
        return 4 if self.config["symmetry"] == "quarter" else 1

    def concrete(self):
        from fecrk.materials.kcc import KCCConcrete
        c = self.config
        raw_compression = {} if c["compressive_band"] else {"compressive_fracture_energy": 0.0}
        return KCCConcrete.from_fc(c["fc"], density=c["density"], rate_effects=c["rate_effects"], **raw_compression)

    def steel(self):
        from fecrk.materials import Steel
        c = self.config
        fail = c["steel_failure_strain"] if c["steel_failure_strain"] > 0 else None
        return Steel(density=c["steel_density"], youngs_modulus=c["steel_youngs_modulus"], poissons_ratio=0.3,
                     yield_stress=c["steel_yield_stress"], tangent_modulus=c["steel_tangent_modulus"],
                     failure_strain=fail, rate_law=c["steel_rate_law"] if c["rate_effects"] else "none")

    def layout(self):
        from fecrk.meshes import RebarLayout
        c = self.config
        return RebarLayout(diameter=c["bar_diameter"], spacing=c["bar_spacing"], cover=c["bar_cover"],
                           stacked=c["bars_stacked"]) if c["rebar"] else None

    # ---- model -----------------------------------------------------------------------------------
    def _mesh_slab(self, comm):
        """The slab mesh (gmsh on rank 0) and the bar segments (m), the same on every rank."""
        import gmsh

        from fecrk import dolfinx_compat as compat
        from fecrk.mesh import angular_sectors, mesh_data
        from fecrk.meshes import build_slab, rebar_segments
        c = self.config
        gmsh.initialize()
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.model.add("slab")
            groups, segs = None, None
            if comm.rank == 0:
                groups = build_slab(length=c["length"], width=c["width"], thickness=c["thickness"],
                                    cells_xy=c["cells_xy"], cells_z=c["cells_z"],
                                    quarter=c["symmetry"] == "quarter", rebar=self.layout(),
                                    load_patch=c["patch_size"], grading_ratio=c["grading_ratio"],
                                    fine_radius=c["fine_radius"], max_cell_ratio=c["max_cell_ratio"])
                counts = getattr(groups, "cell_counts", None)
                groups = dict(groups)
                groups["__cell_counts__"] = counts
                segs = rebar_segments()
            groups, segs = comm.bcast((groups, segs), root=0)
            owner = angular_sectors((0.0, 0.0)) if c["decomposition"] == "sectors" else None
            msh, cell_tags, facet_tags = compat.mesh_from_gmsh(comm, gmsh.model, rank=0, gdim=3, cell_owner=owner)
        finally:
            gmsh.finalize()
        self.cell_counts = groups.pop("__cell_counts__", None)      # (graded, uniform at the finest size)
        mesh = mesh_data(msh, facet_tags, cell_tags, {k: v for k, v in groups.items() if k not in ("concrete", "rebar")})
        return mesh, segs

    def build(self, comm, output_dir=None):
        c = self.config
        mesh, segs = self._mesh_slab(comm)
        L, W, t = c["length"], c["width"], c["thickness"]
        model = Model(mesh)
        model.add_part("concrete", self.concrete())
        if c["rebar"]:
            model.add_bars(self.steel(), diameter=c["bar_diameter"], points=segs, overlap=c["overlap"])
        tol = 1e-9 * max(L, W)
        clamped = mesh.nodes_where(lambda x: (np.abs(np.abs(x[0]) - L / 2) < tol) | (np.abs(np.abs(x[1]) - W / 2) < tol))
        model.add_bc(fixed(clamped, "xyz", "clamped_edges"))
        if c["symmetry"] == "quarter":
            # the planes do not pin the load patch to FE: their cells convert where RK rows are own nodes
            model.add_bc(symmetry(mesh.nodes_where(lambda x: np.abs(x[0]) < tol), "x", "symmetry_x",
                                  fe_layer=c["symmetry_fe_layer"]))
            model.add_bc(symmetry(mesh.nodes_where(lambda x: np.abs(x[1]) < tol), "y", "symmetry_y",
                                  fe_layer=c["symmetry_fe_layer"]))
        quads = mesh.facet_node_quads(mesh.facets_of("load_patch"))
        model.add_pressure(quads, self.pressure, follower=c["follower"], name="blast")
        self.monitor = model.add_contributor(SlabMonitor(self.pressure, c["patch_size"] ** 2 / self.multiplicity))
        own = mesh.num_nodes_owned
        X = mesh.X[:own]
        centre = (np.abs(X[:, 0]) < tol) & (np.abs(X[:, 1]) < tol)
        self._top = np.flatnonzero(centre & (np.abs(X[:, 2] - t) < tol))       # owned copy: one rank
        self._bottom = np.flatnonzero(centre & (np.abs(X[:, 2]) < tol))
        if comm.allreduce(int(self._top.size)) != 1 or comm.allreduce(int(self._bottom.size)) != 1:
            raise SceneError("slab-blast: the centre nodes of the top and bottom faces are not mesh nodes "
                             "(internal error: the builder puts the centre planes on cell faces)")
        self._mesh = mesh
        self._segments = segs
        probes = [("deflection_top_centre", "m", self.top_deflection),
                  ("deflection_bottom_centre", "m", self.bottom_deflection),
                  ("support_reaction", "N", self.support_reaction),
                  ("applied_load", "N", self.applied_load)]
        return model, self.solver_options(c["t_end"], output_dir), probes

    # ---- probes (collective; every rank returns the global value) --------------------------------
    def _deflection(self, solver, nodes) -> float:
        # downward positive; x holds x^{n+1} when probes run (one step, < 3 us, after the row's time)
        local = float(np.sum(solver.mesh.X[nodes, 2] - solver.x[nodes, 2]))
        return solver.comm.allreduce(local)

    def top_deflection(self, solver) -> float:
        """Downward displacement of the top-face centre node (m)."""
        return self._deflection(solver, self._top)

    def bottom_deflection(self, solver) -> float:
        """Downward displacement of the bottom-face centre node (m)."""
        return self._deflection(solver, self._bottom)

    def support_reaction(self, solver) -> float:
        """Whole-slab z reaction of the clamped edges at t^n (N, upward positive; symmetry-plane
        reactions have no z component)."""
        own = solver.mesh.num_nodes_owned
        return self.multiplicity * solver.comm.allreduce(float(np.sum(solver.reaction[:own, 2])))

    def applied_load(self, solver) -> float:
        """Whole-slab z component of the applied pressure load at the last force evaluation (N, upward
        positive, so the blast reads negative)."""
        return self.multiplicity * solver.comm.allreduce(float(np.sum(solver.f_ext[:, 2])))

    # ---- results ---------------------------------------------------------------------------------
    def expected_mass(self) -> float:
        """rho_c V_c + sum rho_s A L of the model (kg), with the overlap convention."""
        c = self.config
        V = c["length"] * c["width"] * c["thickness"] / self.multiplicity
        if not c["rebar"]:
            return c["density"] * V
        seg = np.asarray(self._segments)
        Vs = math.pi * c["bar_diameter"] ** 2 / 4 * float(np.sum(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)))
        Vc = V - Vs if c["overlap"] == "subtract" else V
        return c["density"] * Vc + c["steel_density"] * Vs

    def postprocess(self, solver, result) -> dict:
        from fecrk import io
        comm, m = solver.comm, self.multiplicity
        own = solver.mesh.num_nodes_owned
        mon = self.monitor
        I_app = comm.allreduce(mon.impulse_applied)
        I_rea = comm.allreduce(mon.impulse_reaction)
        P_z = comm.allreduce(float(np.sum(solver.mass[:own] * solver.v[:own, 2])))   # v^{N-1/2}
        mass = comm.allreduce(float(np.sum(solver.mass[:own])))
        expected = self.expected_mass()
        e = result.summary["energies"]
        out = {
            "symmetry_multiplicity": m,
            "mesh_cells_model": None if self.cell_counts is None else int(self.cell_counts[0]),
            "mesh_cells_uniform_same_finest": None if self.cell_counts is None else int(self.cell_counts[1]),
            "extensive_note": "impulses, reactions, momentum, mass and energies are whole-slab values: "
                              "model values times symmetry_multiplicity",
            "pulse": dict(shape="instantaneous rise, linear decay" if self.config["rise_time"] == 0
                          else "linear rise, linear decay", peak_pressure_Pa=self.config["peak_pressure"],
                          duration_s=self.config["duration"], rise_time_s=self.config["rise_time"],
                          follower=self.config["follower"]),
            "impulse_analytic_Ns": self.analytic_impulse,
            # the load pushes down: report the magnitude of the (negative) z impulse
            "impulse_applied_Ns": -m * I_app,
            "impulse_applied_error": abs(-m * I_app - self.analytic_impulse) / self.analytic_impulse,
            "impulse_reaction_Ns": m * I_rea,
            # the same discrete sum with the patch's reference area: the follower load's shortfall is the
            # patch's shrinking projected area, not the time integration
            "impulse_reference_area_Ns": m * comm.allreduce(mon.impulse_reference_area),
            "impulse_reference_area_error": abs(m * comm.allreduce(mon.impulse_reference_area)
                                                - self.analytic_impulse) / self.analytic_impulse,
            "momentum_z_final_Ns": m * P_z,
            "momentum_balance_error": abs(P_z - (I_app + I_rea)) / abs(I_app) if I_app else None,
            "mass_kg": m * mass,
            "mass_expected_kg": m * expected,
            "mass_error": abs(mass - expected) / expected,
            "energies_whole_slab_J": {k: m * v for k, v in e.items() if k != "energy_error"},
            # steps per family that set this rank's smallest stable step (the global one on one rank)
            "dt_set_by_steps": dict(mon.dt_owner_steps),
            "dt_set_by_final": solver._dt_owner.name if solver._dt_owner is not None else None,
            "dt_place_final": solver._dt_place_text(),
            # the load balance of the decomposition: owned cells and RK points of each rank (model values)
            "decomposition": self.config["decomposition"],
            "cells_per_rank": comm.allgather(int(solver.state.coupling.shape[0])),
            "rk_points_per_rank": comm.allgather(int(np.count_nonzero(solver.state.coupling > 0.0))),
        }
        if "spent_points" not in result.summary:      # method = fe: no RK points, none spent
            out["spent_points"] = 0
        if "truss_plastic_work" in e:
            out["rebar_plastic_work_J"] = m * e["truss_plastic_work"]     # whole slab (the truss's own is the model's)
            out["rebar_plastic_work_model_J"] = e["truss_plastic_work"]
        if result.output_dir:
            h = io.read_history(os.path.join(result.output_dir, "history.csv"))
            top, bot = h["deflection_top_centre"], h["deflection_bottom_centre"]
            out.update(peak_deflection_top_m=float(np.max(top)), peak_deflection_bottom_m=float(np.max(bot)),
                       time_of_peak_top_s=float(h["time"][int(np.argmax(top))]),
                       final_deflection_top_m=float(top[-1]), final_deflection_bottom_m=float(bot[-1]),
                       peak_support_reaction_N=float(np.max(np.abs(h["support_reaction"]))),
                       dt_first_s=float(h["dt"][0]), dt_min_s=float(np.min(h["dt"][h["dt"] > 0])))
            if comm.rank == 0:
                self._write_curves(h, result.output_dir)
                self._write_section(result.output_dir)
        else:   # no history: the final values only
            out.update(final_deflection_top_m=self.top_deflection(solver),
                       final_deflection_bottom_m=self.bottom_deflection(solver))
        return out

    def _write_section(self, directory) -> None:
        """damage_section.png: the y = 0 section at five times to t_end (paper Fig. 12), from fields.h5."""
        from fecrk.scenes.slab_section import plot_section, read_section
        path = os.path.join(directory, "fields.h5")
        if not os.path.exists(path):
            return
        c = self.config
        times = [c["t_end"] * k / 5 for k in range(1, 6)]
        plot_section(read_section(path, times), os.path.join(directory, "damage_section.png"),
                     title=f"slab-blast {c['method']}, {c['symmetry']} model {c['cells_xy']} x {c['cells_z']}, "
                           f"{c['hourglass_form']} hourglass (rebar not shown)", mirror_x=c["symmetry"] == "quarter")

    def _write_curves(self, h, directory) -> None:
        """slab_response.csv and slab_response.png: centre deflections and support reaction vs time."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        cols = ("time", "deflection_top_centre", "deflection_bottom_centre", "support_reaction", "applied_load")
        units = ("s", "m", "m", "N", "N")
        np.savetxt(os.path.join(directory, "slab_response.csv"), np.column_stack([h[k] for k in cols]),
                   delimiter=",", header=",".join(f"{k} [{u}]" for k, u in zip(cols, units)), comments="")
        c = self.config
        fig = Figure(figsize=(7, 6))
        FigureCanvasAgg(fig)
        ax1 = fig.add_subplot(2, 1, 1)
        ax1.plot(h["time"] * 1e3, h["deflection_top_centre"] * 1e3, label="top centre")
        ax1.plot(h["time"] * 1e3, h["deflection_bottom_centre"] * 1e3, "--", label="bottom centre")
        ax1.set_ylabel("deflection [mm] (down positive)")
        ax1.grid(True, alpha=0.3)
        ax1.legend(fontsize=8)
        ax1.set_title(f"slab-blast ({c['method']}, {c['symmetry']} model, cells_xy = {c['cells_xy']}, "
                      f"cells_z = {c['cells_z']})", fontsize=9)
        ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
        ax2.plot(h["time"] * 1e3, h["support_reaction"] * 1e-6, label="support reaction (z, whole slab)")
        ax2.plot(h["time"] * 1e3, -h["applied_load"] * 1e-6, ":", label="applied load (down, whole slab)")
        ax2.set_xlabel("time [ms]")
        ax2.set_ylabel("force [MN]")
        ax2.grid(True, alpha=0.3)
        ax2.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(os.path.join(directory, "slab_response.png"), dpi=110)
