"""Quasi-static expansion of a spherical cavity in an elastic-perfectly plastic solid, against Hill (1950).

The theory under the penetration checks (docs/penetration.md): a rigid nose meets the normal stress of
an expanding spherical cavity, A Y at low speed. This scene tests that number without contact, a free
surface or a projectile: one octant of a thick shell a0 <= r <= b (``meshes/cavity.py``, symmetry on
x = 0, y = 0, z = 0, the outer sphere free) of von Mises material without hardening or rate law (the
penetration scene's ``target_material = j2``: ``fecrk.materials.Steel`` with E_t = 0) is loaded by a
follower pressure on the cavity that rises linearly to ``pressure_ratio`` x Hill's limit A Y over
``ramp_time``. The cavity radius a (the mean of the cavity nodes' radii) is recorded against the
pressure and compared with Hill's quasi-static curve
(:func:`fecrk.penetration_formulas.hill_cavity_pressure`): elastic to 2Y/3, then
p = 2Y/3 (1 + ln(beta (1 - (a0 / a)^3))), beta = E / (3 (1 - nu) Y), which tends to A Y as a / a0 grows.

Read the result as the pressure the discretisation needs for a given expansion, over Hill's:
``pressure_over_hill`` at a / a0 = 1.1, 1.2, 1.5, 2 (those reached) and at the end. Above 1 the cells are
too stiff; below 1 too soft, the failing a penetration depth would show as too deep. The ramp is slow
(the wall speed stays a few m/s: the inertia term B rho (da/dt)^2 is below 1e-3 of A Y), so the dynamic
run is the static answer (the summary's ``kinetic_to_internal_end``). The outer sphere b = 20 a0 is free:
Hill's thick shell, p = 2Y/3 (1 - (c / b)^3 + 3 ln(c / a)), falls short of the infinite medium's by
2Y/3 (c / b)^3, below 1e-3 of A Y here (c, the plastic zone's radius, is about 5 a at the limit). A fixed
outer sphere (``outer = fixed``) is no infinite medium: the cavity's volume must then go into compressing
the shell, which stiffens it by about K (a^3 - a0^3) / b^3 (4 % of the pressure at nu = 0.45, 10 % at 0.49).

Every method and integration works here: ``method = coupled`` converts where the plastic strain reaches
``trigger_threshold`` (the scene's trigger variable is eps_p), and ``rk_integration = selective`` puts
eight Gauss rows on each RK point. The cavity is cut from the penetration problem's worst cells: the
innermost layer is compressed radially by (a0 / a)^2 and stretched around by a / a0.
"""
from __future__ import annotations

import os

import numpy as np
from mpi4py import MPI

from fecrk import dolfinx_compat as compat
from fecrk.loads import fixed, symmetry
from fecrk.mesh import mesh_data
from fecrk.model import Model
from fecrk.penetration_formulas import cavity_pressure_factor, hill_cavity_pressure
from fecrk.scenes.base import Field, Scene, SceneError

#: a / a0 at which the pressure is compared with Hill's
RADIUS_RATIOS = (1.1, 1.2, 1.5, 2.0)

POSITIVE = dict(open_low=True, open_high=True)


class Cavity(Scene):
    name = "cavity"
    summary = "quasi-static spherical cavity expansion in a von Mises solid against Hill's solution"
    fields = {
        "cavity_radius": Field(0.01, float, 0.0, np.inf, open_low=True, unit="m", help="initial cavity radius a0"),
        "outer_ratio": Field(20.0, float, 2.0, 1000.0, help="outer radius b over a0"),
        "outer": Field("free", str, choices=("free", "fixed"),
                       help="outer sphere: free (the infinite medium's stand-in) or fixed (stiffer: it forces "
                            "the cavity's volume into compression of the shell)"),
        "cells": Field(6, int, 1, 200, help="cells along each edge of the three angular patches (2 cells = 90 deg)"),
        "growth": Field(None, float, 1.0, 10.0, open_low=True,
                        help="ratio of successive layer radii (unset: cells about cubic at every radius)"),
        "material": Field("j2", str, choices=("j2", "kcc"),
                          help="j2: von Mises without hardening (against Hill); kcc: K&C concrete of fc, rate effects "
                               "off (against Forrestal's S f'c, the quasi-static resistance his formula fits)"),
        "fc": Field(58.4e6, float, 5.0e6, 200.0e6, unit="Pa", help="kcc: unconfined strength f'c"),
        "density": Field(2300.0, float, 0.0, np.inf, unit="kg/m^3", **POSITIVE),
        "youngs_modulus": Field(30.0e9, float, 0.0, np.inf, unit="Pa", help="E", **POSITIVE),
        "poissons_ratio": Field(0.45, float, 0.0, 0.5, open_high=True, help="nu"),
        "yield_stress": Field(136.0e6, float, 0.0, np.inf, unit="Pa", help="Y (von Mises, no hardening)", **POSITIVE),
        "symmetry_fe_layer": Field(False, bool, help="keep the cells on the symmetry planes FE (false: they may "
                                   "convert where their RK rows are their own nodes, as in the penetration scene)"),
        "pressure_ratio": Field(0.97, float, 0.0, 5.0, open_low=True,
                                help="peak cavity pressure over the reference: Hill's limit A Y for j2 (at most 1: "
                                     "it would expand without bound), Forrestal's S f'c for kcc"),
        "follower": Field(True, bool, help="the cavity pressure follows the current facets (false: it acts on the "
                                           "reference facets' area vectors)"),
        "ramp_time": Field(1.0e-3, float, 0.0, np.inf, unit="s", help="time of the linear pressure ramp (= t_end "
                           "unless t_end is set)", **POSITIVE),
    }
    overrides = {"trigger_variable": "eps_p", "trigger_threshold": 0.1, "progress_interval": 0.0}

    @classmethod
    def check(cls, config):
        if config["material"] == "j2" and config["pressure_ratio"] > 1.0:
            raise SceneError(f"pressure_ratio = {config['pressure_ratio']} is outside the allowed range (0, 1] with "
                             "material = 'j2' (Hill's limit A Y: the cavity would expand without bound)")
        if config["t_end"] is not None and config["t_end"] > config["ramp_time"]:
            raise SceneError(f"t_end = {config['t_end']} s must not exceed ramp_time = {config['ramp_time']} s "
                             "(the pressure is defined on the ramp only)")

    def material(self):
        from fecrk.materials import Steel
        from fecrk.materials.kcc import KCCConcrete
        c = self.config
        if c["material"] == "kcc":
            return KCCConcrete.from_fc(c["fc"], density=c["density"], rate_effects=False)
        return Steel(density=c["density"], youngs_modulus=c["youngs_modulus"], poissons_ratio=c["poissons_ratio"],
                     yield_stress=c["yield_stress"], tangent_modulus=0.0, rate_law="none")

    def limit_pressure(self) -> float:
        """Hill's A Y (Pa)."""
        c = self.config
        return cavity_pressure_factor(c["youngs_modulus"], c["poissons_ratio"], c["yield_stress"]) * c["yield_stress"]

    def reference_pressure(self) -> float:
        """The pressure the ramp is scaled by (Pa): Hill's A Y (j2) or Forrestal's S f'c (kcc)."""
        from fecrk.penetration_formulas import forrestal_s
        c = self.config
        return self.limit_pressure() if c["material"] == "j2" else forrestal_s(c["fc"]) * c["fc"]

    def pressure(self, t: float) -> float:
        """Cavity pressure at time t (Pa)."""
        c = self.config
        return c["pressure_ratio"] * self.reference_pressure() * min(max(t / c["ramp_time"], 0.0), 1.0)

    def hill_pressure(self, radius_ratio: float) -> float:
        c = self.config
        return hill_cavity_pressure(radius_ratio, c["youngs_modulus"], c["poissons_ratio"], c["yield_stress"])

    def lame_compliance(self) -> float:
        """Elastic (a / a0 - 1) / p of the thick sphere with a free outer surface (1/Pa), Lame:
        u(a) / a = p [(1 - 2 nu) a^3 + (1 + nu) b^3 / 2] / (E (b^3 - a^3))."""
        c = self.config
        b3, nu = c["outer_ratio"] ** 3, c["poissons_ratio"]
        if c["outer"] == "fixed":       # u(b) = 0: u = A r + B / r^2 with A b^3 = -B
            lam = c["youngs_modulus"] * nu / ((1 + nu) * (1 - 2 * nu))
            mu = c["youngs_modulus"] / (2 * (1 + nu))
            # sigma_r(a) = -p: (3 lam + 2 mu) A - 4 mu B = -p, B = -A b^3
            A = -1.0 / ((3 * lam + 2 * mu) + 4 * mu * b3)
            return A * (1 - b3)
        return ((1 - 2 * nu) + (1 + nu) * b3 / 2) / (c["youngs_modulus"] * (b3 - 1))

    def build(self, comm, output_dir=None):
        import gmsh

        from fecrk.meshes.cavity import build_cavity
        c = self.config
        a0 = c["cavity_radius"]
        gmsh.initialize()
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.model.add("cavity")
            if comm.rank == 0:
                build_cavity(a0, c["outer_ratio"] * a0, c["cells"], c["growth"])
            msh, cell_tags, facet_tags = compat.mesh_from_gmsh(comm, gmsh.model, rank=0, gdim=3)
        finally:
            gmsh.finalize()
        mesh = mesh_data(msh, facet_tags, cell_tags)
        model = Model(mesh)
        model.add_part("solid", self.material())
        radius = np.linalg.norm(mesh.X, axis=1)
        tol = 1e-9 * c["outer_ratio"] * a0
        if c["outer"] == "fixed":
            model.add_bc(fixed(np.flatnonzero(radius > c["outer_ratio"] * a0 - tol), "xyz", "outer"))
        for axis, name in enumerate("xyz"):
            model.add_bc(symmetry(np.flatnonzero(np.abs(mesh.X[:, axis]) < tol), name, f"symmetry_{name}",
                                  fe_layer=c["symmetry_fe_layer"]))
        self._cavity_nodes = np.flatnonzero(radius < a0 + tol)
        model.add_pressure(self.cavity_quads(mesh, radius, a0 + tol), self.pressure, follower=c["follower"],
                          name="cavity")
        self._curve = []
        self._solver = None
        probes = [("cavity_pressure", "Pa", lambda s: self.pressure(s.t)),
                  ("cavity_radius", "m", self.cavity_radius)]
        return model, self.solver_options(c["ramp_time"], output_dir), probes

    @staticmethod
    def cavity_quads(mesh, radius, limit) -> np.ndarray:
        """(n, 4) node quads of the owned cells' faces on the cavity (all four nodes inside ``limit``)."""
        from fecrk.elements.hex_ops import HEX_FACES
        faces = mesh.cells[:, np.asarray(HEX_FACES)]                 # (cells, 6, 4)
        on = np.all(radius[faces] < limit, axis=2)
        return faces[on].reshape(-1, 4)

    def cavity_radius(self, solver) -> float:
        """Mean current radius of the cavity's owned nodes (m); records (pressure, radius) for the summary."""
        own = self._cavity_nodes[self._cavity_nodes < solver.mesh.num_nodes_owned]
        local = np.array([float(np.sum(np.linalg.norm(solver.x[own], axis=1))), float(own.size)])
        total = np.empty(2)
        solver.comm.Allreduce(local, total, op=MPI.SUM)
        a = total[0] / total[1]
        self._curve.append((self.pressure(solver.t), a))
        return a

    def postprocess(self, solver, result):
        c = self.config
        a0 = c["cavity_radius"]
        self.cavity_radius(solver)
        p, a = (np.array(v) for v in zip(*self._curve))
        if result.output_dir:         # the whole run's curve, also after a restart (the probe's list starts there)
            from fecrk import io
            h = io.read_history(os.path.join(result.output_dir, "history.csv"))
            p, a = np.append(h["cavity_pressure"], p[-1]), np.append(h["cavity_radius"], a[-1])
        ratio = a / a0
        j2 = c["material"] == "j2"
        out = {"reference_pressure_Pa": self.reference_pressure(), "radius_ratio_end": float(ratio[-1]),
               "pressure_end_Pa": float(p[-1]),
               "kinetic_to_internal_end": result.summary["energies"]["kinetic"] / result.summary["energies"]["internal"],
               "pressure_at_radius_ratio_Pa": {}}
        if j2:
            out.update(hill_limit_pressure_Pa=self.limit_pressure(), pressure_over_hill={},
                       pressure_over_hill_end=float(p[-1] / self.hill_pressure(float(ratio[-1]))))
        elastic = (p > 0) & (p < 0.5 * 2.0 / 3.0 * c["yield_stress"])
        if j2 and np.count_nonzero(elastic) >= 2:
            slope = float(np.polyfit(p[elastic], ratio[elastic] - 1.0, 1)[0])
            out["elastic_compliance_over_lame"] = slope / self.lame_compliance()
        grows = np.maximum.accumulate(ratio)
        for target in RADIUS_RATIOS:
            k = int(np.searchsorted(grows, target))
            if 0 < k < ratio.size:
                w = (target - grows[k - 1]) / (grows[k] - grows[k - 1])
                reached = (1 - w) * p[k - 1] + w * p[k]
                out["pressure_at_radius_ratio_Pa"][f"{target:g}"] = float(reached)
                if j2:
                    out["pressure_over_hill"][f"{target:g}"] = float(reached / self.hill_pressure(target))
        if result.output_dir and solver.comm.rank == 0 and j2:
            self._plot(p, ratio, result.output_dir, solver.options)
        return out

    def _plot(self, p, ratio, directory, opts):
        from matplotlib.figure import Figure
        c = self.config
        Y = c["yield_stress"]
        fig = Figure(figsize=(6.5, 4))
        ax = fig.add_subplot()
        r = np.linspace(1.0, max(2.5, float(ratio.max())), 400)
        ax.plot(r, [self.hill_pressure(x) / Y for x in r], "k-", lw=1, label="Hill (1950), quasi-static")
        ax.axhline(self.limit_pressure() / Y, color="k", ls=":", lw=1, label=f"limit A Y = {self.limit_pressure() / 1e6:.0f} MPa")
        ax.plot(ratio, p / Y, "o-", ms=2.5, lw=1, label=f"fecrk {opts.method}, integration {opts.integration}")
        ax.set_xlabel("cavity radius a / a0")
        ax.set_ylabel("cavity pressure p / Y")
        ax.set_title(f"cavity, {c['cells']} cells per patch edge")
        ax.legend(loc="lower right")
        fig.tight_layout()
        fig.savefig(os.path.join(directory, "cavity_pressure.png"), dpi=120)


