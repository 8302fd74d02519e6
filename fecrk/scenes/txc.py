"""The paper's Section 4.2: triaxial compression (TXC) of a plain concrete cylinder (Figs. 9, 10).

A cylinder of 152.4 mm diameter and 304.8 mm height, K&C concrete with f'c = 45.4 MPa, strain-rate
effects off. Two phases:

1. confinement: a follower pressure on the lateral and top surfaces, ramped smoothly (sin^2) from 0
   to ``confinement`` over ``confinement_time``, then held for ``hold_time``;
2. axial push: the top is pushed down at ``loading_rate`` (sin^2 velocity ramp over ``ramp_time``)
   with the confinement held constant, until the net axial strain reaches ``final_strain``.

Model: the quarter x, y >= 0 of the O-grid cylinder (``fecrk.meshes.build_cylinder``), zero normal
velocity on the symmetry planes x = 0 and y = 0, zero axial velocity on the bottom. Loads are
reported for the full cylinder. These BCs, the geometry and the load are symmetric about both
planes, and the symmetry planes already remove the rigid-body modes, so nothing more is needed.

Constraint set fixed for the run: the solver builds its set of constrained dofs once
(``ExplicitSolver.bc_mask``), so a dof cannot be free in phase 1 and prescribed in phase 2. The
top's axial motion (and, with fixed ends, the ends' lateral motion) is therefore prescribed in
phase 1 too: it follows the homogeneous hydrostatic compression of the same material, taken from the
single-point driver (:func:`fecrk.materials.pointdriver.run_path`, hydrostatic phase of path ``txc``, as
logarithmic strain: a node at X moves to X exp(-eps_h(p(t)))). If the cylinder deforms as that
driver says, the constraint reactions vanish and phase 1 is pure pressure loading; the summary checks
it (``confinement_check``: mean pressure in the cylinder and the top's stress difference at the end
of phase 1). The top-face pressure acts on constrained axial dofs only, so it enters the top
reaction, exactly as the fluid thrust on the platen does in a real cell.

End friction (``ends``):

* ``fixed`` (default, the paper's "bottom fixed and the top laterally constrained"): during phase 1
  the end nodes follow the homogeneous lateral contraction, so confinement stays hydrostatic; from
  the start of phase 2 they are held laterally (the platens grip: no slip). This restraint confines
  the concrete near the platens; for the H/D = 2 cylinder its effect on the peak is small (see the
  test module for numbers), much smaller than on the uuc cube.
* ``frictionless``: only the axial component of both ends is constrained (bottom: 0; top: the push).
  The stress is then homogeneous, the single-point driver's, and the unconfined peak is f'c: the
  check of the scene against the material.

Bottom lateral friction: the bottom is treated like the top (same ``ends`` choice) because a real
TXC specimen sits on a steel base cap exactly as it is loaded by a steel top cap; fixing only the
bottom would make the specimen asymmetric for no physical reason.

Outputs (per the paper's Fig. 10): axial stress = the axial load through the top face (constraint
reaction plus the confining pressure's thrust on the top face, full cylinder) over the *original*
end area of the mesh; stress difference = axial stress - confinement; axial strain = top deflection /
height (engineering); net axial strain = axial strain - axial strain at the end of phase 1. The end
area is the mesh's own (the prism over the inscribed polygon, 2.5 % below pi D^2/4 at 16 cells
around), so that a homogeneous stress is read back exactly. The true-stress counterpart (the
volume-averaged Cauchy stress, ``mean_stress_difference``) is also in the history.

Loading rate: the test's 50 ms confinement and 76.2 mm/s push would need ~1e5 explicit steps at the
coarse mesh; the scene pushes at ``loading_rate`` (default 0.5 m/s, strain rate 1.6/s, the uuc
scene's) and confines over 5 ms (about 100 times the time a wave needs to cross the diameter: at
2 ms the inertial overshoot of the lateral contraction ratchets the compaction EOS, and at 68.9 MPa
the mean axial stress ends 1.3 % below the confinement, at 5 ms 0.3 %). With rate effects off the
material has no rate dependence: the only effect of the higher rates is inertia, reported as the
largest kinetic / internal energy ratio after the push ramp (``kinetic_to_internal_max``).

Method: the paper's runs are "performed using only RKPM"; ``method = "rk"`` (the default) does that:
every cell RK except the FE layer of cells touching constrained nodes -- here the symmetry planes
and both ends, 66 of 96 cells at the default mesh -- reported as ``model.fe_layer_points``. The RK
rows use variationally consistent gradients (``rk_integration = "vci"``, :mod:`fecrk.meshfree.vci`): with the
paper's one-point Gauss quadrature (``--set rk_integration=gauss``) the homogeneous state is not an
equilibrium on the O-grid (the integration constraint fails), an elastic uniaxial stress scatters by
+-30 % at rk_support 1.01, and the peaks come out 7-9 % low (0.935 and 0.912 of the single point at 0
and 20.7 MPa); with VCI they are 1.007 and 1.010. VCI is serial only: under MPI use
``--set rk_integration=gauss`` or ``--set method=fe``.

The paper's set of confinements (default :data:`DEFAULT_CONFINEMENTS`) runs as one series in
:mod:`fecrk.scenes.txc_series`.
"""
from __future__ import annotations

import math
import os

import numpy as np

from fecrk.loads import VelocityBC, fixed, symmetry
from fecrk.materials.kcc import KCCConcrete
from fecrk.model import Model
from fecrk.scenes.base import Field, Scene, SceneError

#: Confinements of the series (Pa): the WES TXC levels of Crawford et al. 2011 used in the paper's
#: Fig. 10 (3, 5, 10 and 15 ksi = 20.7, 34.5, 68.9, 103.4 MPa) plus the unconfined case
DEFAULT_CONFINEMENTS = (0.0, 20.7e6, 34.5e6, 68.9e6, 103.4e6)

#: physical-group ids of fecrk.meshes.build_cylinder
LATERAL, TOP = 14, 12


class TXC(Scene):
    name = "txc"
    summary = "triaxial compression of a plain concrete cylinder, K&C model (paper 4.2, Fig. 10)"
    fields = {
        "diameter": Field(0.1524, float, 0.0, 10.0, open_low=True, unit="m", help="cylinder diameter"),
        "height": Field(0.3048, float, 0.0, 10.0, open_low=True, unit="m", help="cylinder height"),
        "fc": Field(45.4e6, float, 5.0e6, 200.0e6, unit="Pa", help="unconfined compressive strength f'c"),
        "density": Field(2300.0, float, 0.0, np.inf, open_low=True, open_high=True, unit="kg/m^3"),
        "confinement": Field(0.0, float, 0.0, 2.0e9, unit="Pa",
                             help="confining pressure on the lateral and top surfaces (<= 10 f'c)"),
        "circumferential_cells": Field(16, int, 8, 512,
                                       help="cells around the full circumference (multiple of 8)"),
        "radial_cells": Field(2, int, 1, 100, help="cells across the O-grid ring"),
        "axial_cells": Field(8, int, 1, 1000, help="cells along the height"),
        "ends": Field("fixed", str, choices=("fixed", "frictionless"),
                      help="fixed: ends held laterally during the push (the paper); "
                           "frictionless: axial constraint only (homogeneous stress)"),
        "confinement_time": Field(5.0e-3, float, 0.0, np.inf, open_low=True, unit="s",
                                  help="sin^2 ramp of the confining pressure (the test: 0.05)"),
        "hold_time": Field(0.2e-3, float, 0.0, np.inf, unit="s", help="confinement held before the push"),
        "loading_rate": Field(0.5, float, 0.0, 100.0, open_low=True, unit="m/s",
                              help="top push speed after the ramp (the test: 0.0762)"),
        "ramp_time": Field(1.0e-3, float, 0.0, np.inf, unit="s", help="sin^2 ramp of the push speed"),
        "final_strain": Field(None, float, 0.0, 0.3, open_low=True,
                              help="net axial strain at t_end (default: max(0.008, 1.5 x the "
                                   "single-point strain at peak))"),
        "mass_scaling": Field(1.0, float, 1.0, 1.0e6, help="factor on the density (1 = off)"),
        "rate_effects": Field(False, bool, help="K&C dynamic increase factors (the paper: off)"),
        "mesh_file": Field(None, str, help="a gmsh .msh of the quarter cylinder to read instead of meshing "
                                           "(e.g. the mesh.msh another run wrote); its size must match "
                                           "diameter and height"),
    }
    # Quasi-static: no quadratic bulk viscosity, a small linear term. method stays "fe" (module doc)
    overrides = {"method": "rk", "rk_integration": "vci", "bulk_quadratic": 0.0, "bulk_linear": 0.02}

    @classmethod
    def check(cls, config):
        if config["mesh_file"] is not None and not os.path.isfile(config["mesh_file"]):
            raise SceneError(f"mesh_file = {config['mesh_file']!r}: no such file")
        if config["circumferential_cells"] % 8:
            raise SceneError(f"circumferential_cells = {config['circumferential_cells']} must be a multiple "
                             "of 8 (one eighth per 45-degree block of the O-grid)")
        if config["confinement"] > 10.0 * config["fc"]:
            raise SceneError(f"confinement = {config['confinement']:g} Pa is above 10 f'c = "
                             f"{10 * config['fc']:g} Pa (outside the K&C calibration)")
        if config["final_strain"] is not None:
            d_ramp = 0.5 * config["loading_rate"] * config["ramp_time"]
            d_end = config["final_strain"] * config["height"]
            if d_ramp >= d_end:
                raise SceneError(f"ramp_time = {config['ramp_time']:g} s is too long: the ramp alone pushes "
                                 f"{d_ramp:.3g} m, beyond final_strain * height = {d_end:.3g} m")

    def __init__(self, config):
        super().__init__(config)
        self._reference = None

    # ---- material and single-point reference ------------------------------------------------------
    def material(self) -> KCCConcrete:
        c = self.config
        return KCCConcrete.from_fc(c["fc"], density=c["density"] * c["mass_scaling"],
                                   rate_effects=c["rate_effects"])

    def reference(self) -> dict:
        """Single-point TXC at the scene's confinement (cached), plus the hydrostatic table.

        Keys: ``point`` (the :func:`run_path` result), ``p_table``/``eps_table`` (pressure (Pa) ->
        logarithmic hydrostatic strain per direction, compression positive), ``peak`` (Pa),
        ``net_strain_at_peak`` (engineering, as the scene measures it).
        """
        if self._reference is None:
            from fecrk.materials.pointdriver import run_path
            P = self.config["confinement"]
            point = run_path(self.material(), "txc", confinement=P, max_strain=0.12, steps=4000,
                             hydro_steps=400)
            h = int(point["hydro_rows"])
            p_tab = np.concatenate([[0.0], point["pressure"][1:h + 1]]) if h else np.array([0.0, 1.0])
            e_tab = np.concatenate([[0.0], point["axial_strain"][1:h + 1]]) if h else np.zeros(2)
            if np.any(np.diff(p_tab) <= 0):
                raise SceneError("confinement: the single-point hydrostatic phase is not monotone in pressure")
            eng = engineering_net_strain(point["axial_strain"], point["axial_strain"][h])
            sd = point["stress_difference"]
            i = h + int(np.argmax(sd[h:]))
            self._reference = dict(point=point, p_table=p_tab, eps_table=e_tab, hydro_rows=h,
                                   net_strain_eng=eng, peak=float(sd[i]), net_strain_at_peak=float(eng[i]))
        return self._reference

    # ---- timeline ---------------------------------------------------------------------------------
    @property
    def push_start(self) -> float:
        """Start of phase 2 (s): 0 without confinement (no phase 1)."""
        c = self.config
        return c["confinement_time"] + c["hold_time"] if c["confinement"] > 0 else 0.0

    @property
    def final_strain(self) -> float:
        fs = self.config["final_strain"]
        if fs is None:
            fs = max(0.008, 1.5 * self.reference()["net_strain_at_peak"])
            fs = max(fs, 1.01 * 0.5 * self.config["loading_rate"] * self.config["ramp_time"] / self.config["height"])
        return fs

    def end_time(self) -> float:
        c = self.config
        return self.push_start + self.final_strain * c["height"] / c["loading_rate"] + 0.5 * c["ramp_time"]

    def pressure(self, t: float) -> float:
        """Applied confining pressure (Pa): P sin^2(pi t / (2 Tc)) for t < Tc, then P."""
        P, T = self.config["confinement"], self.config["confinement_time"]
        if t < T:
            return P * math.sin(0.5 * math.pi * t / T) ** 2
        return P

    def _pressure_rate(self, t: float) -> float:
        P, T = self.config["confinement"], self.config["confinement_time"]
        if t < T:
            return P * 0.5 * math.pi / T * math.sin(math.pi * t / T)
        return 0.0

    def hydro_strain(self, t: float) -> float:
        """Logarithmic hydrostatic strain per direction at time t of phase 1 (compression positive)."""
        if self.config["confinement"] <= 0:
            return 0.0
        r = self.reference()
        return float(np.interp(self.pressure(t), r["p_table"], r["eps_table"]))

    def _hydro_strain_rate(self, t: float) -> float:
        if self.config["confinement"] <= 0 or t >= self.config["confinement_time"]:
            return 0.0
        r = self.reference()
        p, e = r["p_table"], r["eps_table"]
        k = int(np.clip(np.searchsorted(p, self.pressure(t)) - 1, 0, p.size - 2))
        return float((e[k + 1] - e[k]) / (p[k + 1] - p[k])) * self._pressure_rate(t)

    def contraction_rate(self, t: float) -> float:
        """Phase-1 velocity of a node per metre of its coordinate (1/s, negative = contraction)."""
        return -math.exp(-self.hydro_strain(t)) * self._hydro_strain_rate(t)

    def push_velocity(self, t: float) -> float:
        """Phase-2 downward push speed (m/s, positive down): v0 sin^2(pi s / (2 T)) for s < T, then v0."""
        v0, T = self.config["loading_rate"], self.config["ramp_time"]
        s = t - self.push_start
        if s < 0:
            return 0.0
        if T > 0 and s < T:
            return v0 * math.sin(0.5 * math.pi * s / T) ** 2
        return v0

    def push_deflection(self, t: float) -> float:
        """Phase-2 deflection of the top (m, positive down): the integral of :meth:`push_velocity`."""
        v0, T = self.config["loading_rate"], self.config["ramp_time"]
        s = t - self.push_start
        if s <= 0:
            return 0.0
        if T > 0 and s < T:
            return v0 * (0.5 * s - T / (2 * math.pi) * math.sin(math.pi * s / T))
        return v0 * (s - 0.5 * T)

    def top_velocity(self, t: float) -> float:
        """Axial velocity of the top (m/s, up positive): phase 1 contraction, then the push."""
        if t < self.push_start:
            return self.config["height"] * self.contraction_rate(t)
        return -self.push_velocity(t)

    def deflection(self, t: float) -> float:
        """Top deflection (m, positive down) at time t: confinement part plus push."""
        H = self.config["height"]
        return H * (1.0 - math.exp(-self.hydro_strain(min(t, self.push_start)))) + self.push_deflection(t)

    @property
    def confinement_strain(self) -> float:
        """Axial strain (engineering) at the end of phase 1."""
        return 1.0 - math.exp(-self.hydro_strain(self.push_start))

    # ---- model ------------------------------------------------------------------------------------
    def build(self, comm, output_dir=None):
        c = self.config
        mesh = self._mesh_cylinder(comm, output_dir)
        H = c["height"]
        model = Model(mesh)
        model.add_part("concrete", self.material())
        tol = 1e-9 * max(H, c["diameter"])
        X = mesh.X
        bottom = mesh.nodes_where(lambda x: np.abs(x[2]) < tol)
        top = mesh.nodes_where(lambda x: np.abs(x[2] - H) < tol)
        model.add_bc(fixed(bottom, "z", "bottom"))
        model.add_bc(VelocityBC(top, "z", self.top_velocity, "top_axial"))
        if c["ends"] == "fixed":
            # lateral velocity X_i * contraction_rate(t) in phase 1, 0 (gripped) from the push on
            for nodes, name in ((bottom, "bottom"), (top, "top")):
                for axis, comp in ((0, "x"), (1, "y")):
                    coord = np.round(X[nodes, axis] / tol) * tol
                    for value in np.unique(coord):
                        group = nodes[coord == value]
                        model.add_bc(VelocityBC(group, comp, self._lateral_velocity(float(X[group[0], axis])),
                                                f"{name}_{comp}"))
        model.add_bc(symmetry(mesh.nodes_where(lambda x: np.abs(x[0]) < tol), "x", "symmetry_x"))
        model.add_bc(symmetry(mesh.nodes_where(lambda x: np.abs(x[1]) < tol), "y", "symmetry_y"))
        if c["confinement"] > 0:
            for tag, name in ((LATERAL, "confinement_lateral"), (TOP, "confinement_top")):
                quads = mesh.facet_node_quads(mesh.facets_of(tag))
                model.add_pressure(quads, self.pressure, follower=True, name=name)
        self._mesh = mesh
        own = mesh.num_nodes_owned
        self._top_all = top
        self._top = top[top < own]
        self._bottom = bottom[bottom < own]
        self._area0 = self._end_area(mesh)
        probes = [("deflection", "m", lambda s: self.deflection(s.t)),
                  ("axial_strain", "-", lambda s: self.deflection(s.t) / H),
                  ("net_axial_strain", "-", lambda s: self.deflection(s.t) / H - self.confinement_strain
                   if s.t >= self.push_start else 0.0),
                  ("applied_pressure", "Pa", lambda s: self.pressure(s.t)),
                  ("axial_stress", "Pa", self.axial_stress),
                  ("stress_difference", "Pa", lambda s: self.axial_stress(s) - self.pressure(s.t)),
                  ("bottom_stress_difference", "Pa", lambda s: self.bottom_stress(s) - self.pressure(s.t)),
                  ("mean_pressure", "Pa", lambda s: self.mean_stress(s)[0]),
                  ("mean_lateral_stress", "Pa", lambda s: self.mean_stress(s)[1]),
                  ("mean_axial_stress", "Pa", lambda s: self.mean_stress(s)[2]),
                  ("mean_stress_difference", "Pa", lambda s: self.mean_stress(s)[2] - self.mean_stress(s)[1]),
                  ("mean_delta", "-", self.mean_delta)]
        self._mean_cache = (None, None)
        return model, self.solver_options(self.end_time(), output_dir), probes

    def _lateral_velocity(self, coordinate: float):
        def value(t, a=coordinate):
            return a * self.contraction_rate(t) if t < self.push_start else 0.0
        return value

    def _mesh_cylinder(self, comm, output_dir=None):
        """The quarter cylinder: built by gmsh, or read from ``mesh_file``; the model is written to
        ``output_dir/mesh.msh`` so the same mesh can be read by another run (another DOLFINx or gmsh)."""
        import gmsh

        from fecrk import dolfinx_compat as compat
        from fecrk.mesh import mesh_data
        from fecrk.meshes import build_cylinder
        c = self.config
        gmsh.initialize()
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            groups = None
            if comm.rank == 0:
                if c["mesh_file"] is not None:
                    gmsh.open(c["mesh_file"])
                    groups = {gmsh.model.getPhysicalName(dim, tag): tag
                              for dim, tag in gmsh.model.getPhysicalGroups()}
                    # a bad file is reported to every rank (after the broadcast), not raised here alone
                    groups = self._mesh_file_problem(gmsh.model.getBoundingBox(-1, -1), groups) or groups
                else:
                    gmsh.model.add("txc")
                    groups = build_cylinder(diameter=c["diameter"], height=c["height"],
                                            radial_cells=c["radial_cells"], axial_cells=c["axial_cells"],
                                            quarter=True, circumferential_cells=c["circumferential_cells"])
                if output_dir is not None:
                    os.makedirs(output_dir, exist_ok=True)
                    gmsh.write(os.path.join(output_dir, "mesh.msh"))
            groups = comm.bcast(groups, root=0)
            if isinstance(groups, str):
                raise SceneError(groups)
            msh, cell_tags, facet_tags = compat.mesh_from_gmsh(comm, gmsh.model, rank=0, gdim=3)
        finally:
            gmsh.finalize()
        return mesh_data(msh, facet_tags, cell_tags, {k: v for k, v in groups.items() if k != "concrete"})

    def _mesh_file_problem(self, box, groups):
        """Why a mesh file is not this scene's quarter cylinder (size, physical groups), or None."""
        c = self.config
        need = {"concrete", "bottom", "top", "lateral"}
        if not need <= set(groups):
            return (f"mesh_file = {c['mesh_file']!r} lacks the physical groups "
                    f"{sorted(need - set(groups))} (it must come from fecrk's cylinder builder)")
        size = np.array([box[3] - box[0], box[4] - box[1], box[5] - box[2]])
        want = np.array([0.5 * c["diameter"], 0.5 * c["diameter"], c["height"]])
        if np.any(np.abs(size - want) > 1e-9 * np.max(want)) or np.any(np.abs(box[:3]) > 1e-9 * np.max(want)):
            return (f"mesh_file = {c['mesh_file']!r} spans {size.tolist()} m from {list(box[:3])}; "
                    f"diameter and height ask for a quarter cylinder {want.tolist()} m from the origin")
        return None

    @staticmethod
    def _end_area(mesh) -> float:
        """Full-cylinder end area of the mesh (m^2): 4 x the quarter's bottom facets (reference)."""
        quads = mesh.facet_node_quads(mesh.facets_of("bottom"))
        from fecrk.loads import orient_outward
        quads, _ = orient_outward(quads, mesh.cells, mesh.X)
        X = mesh.X
        a = 0.5 * np.cross(X[quads[:, 2]] - X[quads[:, 0]], X[quads[:, 3]] - X[quads[:, 1]])
        return 4.0 * mesh.comm.allreduce(float(np.sum(np.abs(a[:, 2]))))

    @property
    def area(self) -> float:
        """Original end area of the (full) mesh cylinder (m^2)."""
        return self._area0

    # ---- probes (collective; every rank returns the global value) ----------------------------------
    def axial_load(self, solver) -> float:
        """Full-cylinder axial load through the top face (N, compression positive): the constraint
        reaction plus the confining pressure's thrust on the top face."""
        r = -float(np.sum(solver.reaction[self._top, 2]))
        f = -float(np.sum(solver.f_ext[self._top_all, 2]))      # each facet's share is on one rank only
        return 4.0 * solver.comm.allreduce(r + f)

    def axial_stress(self, solver) -> float:
        """Axial load over the original end area (Pa, compression positive)."""
        return self.axial_load(solver) / self.area

    def bottom_stress(self, solver) -> float:
        """Axial reaction of the base over the original end area (Pa, compression positive)."""
        local = float(np.sum(solver.reaction[self._bottom, 2]))
        return 4.0 * solver.comm.allreduce(local) / self.area

    def mean_stress(self, solver):
        """Volume averages (Pa, compression positive): (pressure, lateral stress, axial stress)."""
        key = (solver.step, solver.t)
        if self._mean_cache[0] == key:
            return self._mean_cache[1]
        s = solver.state.stress
        w = solver.state.volume
        local = np.array([np.sum(w * s[:, 0]), np.sum(w * s[:, 1]), np.sum(w * s[:, 2]), np.sum(w)])
        glob = np.array(solver.comm.allreduce(local))
        sxx, syy, szz = glob[:3] / glob[3] if glob[3] > 0 else (0.0, 0.0, 0.0)
        out = (-(sxx + syy + szz) / 3.0, -0.5 * (sxx + syy), -szz)
        self._mean_cache = (key, out)
        return out

    def mean_delta(self, solver) -> float:
        """Volume-weighted mean normalised damage delta (-)."""
        d = solver.state.history_column("delta")
        w = solver.state.volume0
        num = solver.comm.allreduce(float(np.sum(w * d)))
        den = solver.comm.allreduce(float(np.sum(w)))
        return num / den if den > 0 else 0.0

    # ---- results ----------------------------------------------------------------------------------
    def postprocess(self, solver, result):
        from fecrk import io
        if not result.output_dir:
            return {"note": "no output_dir: no history, so no stress-strain results"}
        h = io.read_history(os.path.join(result.output_dir, "history.csv"))
        out = self.curve_results(h)
        e = result.summary["energies"]
        out["bulk_viscosity_to_internal"] = e["bulk_viscosity"] / e["internal"] if e["internal"] > 0 else 0.0
        n_cells = solver.mesh.global_counts()[0]
        fe_layer = result.summary.get("fe_layer_points", 0)
        out["model"] = dict(symmetry="quarter", load_factor=4.0, end_area=self.area,
                            nominal_area=math.pi * self.config["diameter"] ** 2 / 4,
                            youngs_modulus=self.material().youngs_modulus, ends=self.config["ends"],
                            push_start=self.push_start, final_strain=self.final_strain,
                            fe_layer_points=fe_layer, fe_layer_fraction=fe_layer / n_cells if n_cells else 0.0,
                            fe_layer_note="cells touching constrained nodes (symmetry planes, ends) stay FE")
        self._plot(h, os.path.join(result.output_dir, "stress_strain.png"), solver.comm)
        if solver.comm.rank == 0:
            self._write_curve(h, os.path.join(result.output_dir, "txc_curve.csv"))
        return out

    def curve_results(self, h: dict) -> dict:
        """Peak, confinement-phase check and quasi-static measures from a history dict."""
        P = self.config["confinement"]
        t0 = self.push_start
        push = h["time"] >= t0
        sd = np.where(push, h["stress_difference"], -np.inf)
        i = int(np.argmax(sd))
        ref = self.reference()
        after = h["time"] >= t0 + self.config["ramp_time"]
        ie, ke = h["internal"][after], h["kinetic"][after]
        ratio = ke / np.where(ie > 0, ie, np.inf)
        # state at the end of phase 1: the last history row before the push
        k = int(np.flatnonzero(h["time"] <= t0 + 1e-12)[-1])
        conf = dict(time=float(h["time"][k]), applied=float(h["applied_pressure"][k]),
                    mean_pressure=float(h["mean_pressure"][k]),
                    mean_lateral_stress=float(h["mean_lateral_stress"][k]),
                    mean_axial_stress=float(h["mean_axial_stress"][k]),
                    stress_difference=float(h["stress_difference"][k]),
                    kinetic_to_internal=float(h["kinetic"][k] / h["internal"][k]) if h["internal"][k] > 0 else None)
        if P > 0:
            conf["mean_pressure_ratio"] = conf["mean_pressure"] / P
            conf["stress_difference_over_confinement"] = conf["stress_difference"] / P
        msd = np.where(push, h["mean_stress_difference"], -np.inf)
        j = int(np.argmax(msd))
        return {
            "confinement": float(P),
            "peak_stress_difference": float(h["stress_difference"][i]),
            "net_strain_at_peak": float(h["net_axial_strain"][i]),
            "single_point_peak": ref["peak"],
            "single_point_net_strain_at_peak": ref["net_strain_at_peak"],
            "peak_vs_single_point": float(h["stress_difference"][i]) / ref["peak"],
            "peak_mean_stress_difference": float(h["mean_stress_difference"][j]),
            "mean_stress_peak_vs_single_point": float(h["mean_stress_difference"][j]) / ref["peak"],
            "peak_over_fc": float(h["stress_difference"][i]) / self.config["fc"],
            "final_net_strain": float(h["net_axial_strain"][-1]),
            "final_stress_difference": float(h["stress_difference"][-1]),
            "mean_delta_at_peak": float(h["mean_delta"][i]),
            "mean_delta_final": float(h["mean_delta"][-1]),
            "kinetic_to_internal_max": float(np.max(ratio)) if ratio.size else None,
            "top_bottom_difference_at_peak": float(abs(h["bottom_stress_difference"][i] - h["stress_difference"][i])
                                                   / max(abs(h["stress_difference"][i]), 1.0)),
            "confinement_check": conf,
        }

    def _write_curve(self, h: dict, path: str) -> None:
        push = h["time"] >= self.push_start
        data = np.column_stack([h["net_axial_strain"][push], h["stress_difference"][push],
                                h["mean_stress_difference"][push]])
        np.savetxt(path, data, delimiter=",", comments="",
                   header="net_axial_strain [-],stress_difference [Pa],mean_stress_difference [Pa]")

    def _plot(self, h: dict, png: str, comm) -> None:
        """Stress difference - net axial strain PNG (rank 0) with the single-point K&C curve."""
        if comm.rank != 0:
            return
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        c = self.config
        ref = self.reference()
        hr = ref["hydro_rows"]
        push = h["time"] >= self.push_start
        fig = Figure(figsize=(7, 4.5))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        ax.plot(h["net_axial_strain"][push] * 100, h["stress_difference"][push] * 1e-6, label="top (load / A0 - P)")
        ax.plot(h["net_axial_strain"][push] * 100, h["bottom_stress_difference"][push] * 1e-6, "--", lw=1,
                label="base")
        ax.plot(h["net_axial_strain"][push] * 100, h["mean_stress_difference"][push] * 1e-6, "-.", lw=1,
                label="volume-mean Cauchy")
        xmax = float(h["net_axial_strain"][-1])
        keep = ref["net_strain_eng"][hr:] <= xmax * 1.001
        ax.plot(ref["net_strain_eng"][hr:][keep] * 100, ref["point"]["stress_difference"][hr:][keep] * 1e-6, ":",
                color="gray", label="single point")
        ax.set_xlabel("net axial strain [%]")
        ax.set_ylabel("axial stress difference [MPa]")
        ax.set_title(f"txc: f'c = {c['fc'] / 1e6:g} MPa, confinement {c['confinement'] / 1e6:g} MPa, "
                     f"{c['method']}, {c['ends']} ends")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(png, dpi=120)


def engineering_net_strain(log_axial: np.ndarray, log_at_confinement: float) -> np.ndarray:
    """Net axial strain as the scene measures it (top deflection / height, minus its value at the end
    of confinement) from the single-point driver's logarithmic (summed-increment) axial strain."""
    return np.exp(-log_at_confinement) - np.exp(-np.asarray(log_axial))


# ---- the paper's set of confinements -----------------------------------------------------------------
