"""The paper's Section 4.1: unconfined uniaxial compression (UUC) of a plain concrete cube (Fig. 7).

A 150 mm cube of K&C concrete (f'c = 39.9 MPa, strain-rate effects off). As in the paper
(``ends = "fixed"``, the default), the bottom face is fixed (all components) and the top face is
laterally constrained and pushed down axially. The load is the axial constraint reaction on the top
face (compression positive), the deflection the axial displacement of the top face.

End restraint: fixed ends confine the concrete near the platens (the lateral expansion is
prevented there), which is why a cube test reads above the cylinder strength f'c. With the K&C model
the fixed-end peak is about 1.5 f'c A at 8 cells (ACI modulus, full plastic-strain norm).
``ends = "frictionless"`` constrains only the axial component of both faces: the stress is then
homogeneous uniaxial and the peak is f'c A, the check against the single-point driver.

Symmetry: these boundary conditions, the geometry and the material are symmetric about the planes
x = 0 and y = 0, so by default (``symmetry = "quarter"``) only the quarter x, y >= 0 is modelled,
with zero normal velocity on the two symmetry planes; loads are reported for the full cube (4x the
quarter's reaction). ``symmetry = "none"`` models the whole cube (for checking the quarter model).

Loading rate: the test pushes at 25.4 mm/s, which is quasi-static. An explicit step is a few
microseconds here, so the physical rate would need ~1e7 steps to reach the softening branch. The
scene therefore pushes at ``loading_rate`` (default 0.25 m/s, strain rate 1.7/s: about 50x the
time the elastic wave needs to cross the cube is spent before the peak), started with a smooth
sin^2 velocity ramp over ``ramp_time``. With rate effects off the material has no rate dependence,
so the only effect of the higher rate is inertia; the summary reports the largest kinetic /
internal energy ratio after the ramp (``kinetic_to_internal_max``) to show that it stays small.
``mass_scaling`` (factor on the density, default 1 = off) is the other, explicit, way to speed the
run up. Bulk viscosity: small defaults for a quasi-static run (no quadratic term, linear 0.02 only
to damp the start-up ringing); the dissipation it causes is reported (``bulk_viscosity_to_internal``).

Method and mesh conversion (the paper's Fig. 8): the scene runs ``method = "coupled"`` by default.
Everything starts FE; a Gauss point converts to RK when its K&C damage delta reaches 1.995 (the
coupling trigger), its neighbours within ``blend_inner`` supports convert fully (R = 1) and those up
to ``blend_outer`` are blended (0 < R < 1). Cells touching constrained nodes (the platens and, in the
quarter model, the two symmetry planes) stay FE. Up to the first conversion the coupled run is the FE
run bit for bit, so the peak load is that of ``method = "fe"``. Snapshots are taken at the deflections
``snapshots`` x the peak deflection and at the end: the node positions, the node classes
(FE / coupled / RK) and every cell's R; ``conversion.png`` draws them (FE cells as grey solids,
coupled and RK nodes as dots, quarter model as computed) and ``conversion_snapshots.npz`` holds
them. Every conversion is recorded with the delta of the converted points at that moment: triggered
points (their own delta >= 1.995) are told apart from neighbours converted with them (R = 1, within
``blend_inner`` supports of a triggered point) and blended points (0 < R < 1).
"""
from __future__ import annotations

import math
import os

import numpy as np
from mpi4py import MPI

from fecrk.loads import VelocityBC, fixed, symmetry
from fecrk.materials.kcc import KCCConcrete
from fecrk.mesh import box_mesh
from fecrk.model import Model
from fecrk.scenes.base import Field, Scene, SceneError

#: Normalised damage at which a point is due for FE -> RK conversion (DESIGN.md, coupling trigger)
TRIGGER_DELTA = 1.995       # the paper's conversion damage (default trigger_threshold)

#: Displacement magnification of the conversion.png panels (the strains are ~1 %)
PICTURE_DISPLACEMENT_SCALE = 10.0


def parse_snapshots(text: str) -> list:
    """'1, 1.5, 2' -> [1.0, 1.5, 2.0]: sorted, distinct multiples (>= 1) of the peak deflection."""
    try:
        values = sorted({float(v) for v in str(text).replace(";", ",").split(",") if v.strip()})
    except ValueError:
        raise SceneError(f"snapshots = {text!r}: expected comma-separated numbers >= 1, e.g. '1, 1.5, 2'")
    if not values or values[0] < 1.0 or not all(np.isfinite(values)) or len(values) > 8:
        raise SceneError(f"snapshots = {text!r}: expected 1 to 8 comma-separated numbers >= 1 "
                         "(multiples of the peak deflection), e.g. '1, 1.5, 2'")
    return values


def global_node_classes(cells: np.ndarray, R: np.ndarray, num_nodes: int) -> np.ndarray:
    """Node classes from every cell's R, the rule of RKPointSet.node_classes: 0 FE (all touching
    cells R = 0), 2 RK (all R >= 1), 1 coupled otherwise."""
    from fecrk.meshfree.coupling import NODE_COUPLED, NODE_FE, NODE_RK
    rmax = np.zeros(num_nodes)
    rmin = np.ones(num_nodes)
    np.maximum.at(rmax, cells.ravel(), np.repeat(R, cells.shape[1]))
    np.minimum.at(rmin, cells.ravel(), np.repeat(R, cells.shape[1]))
    cls = np.full(num_nodes, NODE_COUPLED, dtype=np.int64)
    cls[rmax == 0.0] = NODE_FE
    cls[rmin >= 1.0] = NODE_RK
    return cls


class UUC(Scene):
    name = "uuc"
    summary = "unconfined uniaxial compression of a plain concrete cube, K&C model (paper 4.1, Fig. 7)"
    fields = {
        "side": Field(0.15, float, 0.0, 10.0, open_low=True, unit="m", help="cube side"),
        "fc": Field(39.9e6, float, 5.0e6, 200.0e6, unit="Pa", help="unconfined compressive strength f'c"),
        "density": Field(2300.0, float, 0.0, np.inf, open_low=True, open_high=True, unit="kg/m^3"),
        "cells": Field(8, int, 2, 400, help="cells per side of the full cube (even with symmetry = quarter)"),
        "symmetry": Field("quarter", str, choices=("quarter", "none"),
                          help="quarter: model x, y >= 0 with two symmetry planes; none: the whole cube"),
        "ends": Field("fixed", str, choices=("fixed", "frictionless"),
                      help="fixed: the paper's (base fixed, top laterally constrained); "
                           "frictionless: axial constraint only (homogeneous uniaxial stress)"),
        "loading_rate": Field(0.25, float, 0.0, 100.0, open_low=True, unit="m/s",
                              help="top-face push speed after the ramp (the test: 0.0254)"),
        "ramp_time": Field(1.0e-3, float, 0.0, np.inf, unit="s", help="sin^2 ramp of the push speed"),
        "final_strain": Field(0.025, float, 0.0, 0.2, open_low=True,
                              help="nominal axial strain (deflection / side) at t_end"),
        "mass_scaling": Field(1.0, float, 1.0, 1.0e6, help="factor on the density (1 = off)"),
        "rate_effects": Field(False, bool, help="K&C dynamic increase factors (the paper: off)"),
        "regularization": Field(True, bool, help="K&C crack bands: post-peak damage scaled to Gf (tension) "
                                                 "and Gc (compression, faded out above p = f'c/3) over the "
                                                 "cell length (LS-DYNA regularises too); false: raw"),
        "compressive_fracture_energy": Field(0.0, float, 0.0, 1.0e6, unit="J/m^2",
                                             help="K&C compressive crack band Gc (0 = the default, Nakamura "
                                                  "& Higai's 8.8 sqrt(f'c/MPa) N/mm; raw with "
                                                  "regularization = false)"),
        "load": Field("compression", str, choices=("compression", "tension"),
                      help="push the top face down (uuc) or pull it up (uniaxial tension)"),
        "weak_layer_ratio": Field(1.0, float, 0.1, 1.0, open_low=False,
                                  help="f'c of a weakened horizontal layer / fc (1 = no layer); it "
                                       "localises the failure for mesh-objectivity studies"),
        "weak_layer_position": Field(0.5, float, 0.0, 1.0, help="height of the weak layer's centre / side"),
        "weak_layer_thickness": Field(0.0, float, 0.0, 10.0, unit="m",
                                      help="weak layer thickness (0 = the one cell layer at its centre)"),
        "snapshots": Field("1, 5, 7", str,
                           help="coupled: conversion.png panels at these multiples (>= 1) of the peak "
                                "deflection, plus the end"),
    }
    # Quasi-static: no shocks, so no quadratic bulk viscosity; a small linear term damps the ringing.
    # The paper's coupled FE-RK run (Fig. 8) is the default; method = fe gives the same curve up to
    # the first conversion.
    overrides = {"bulk_quadratic": 0.0, "bulk_linear": 0.02, "method": "coupled"}

    @classmethod
    def check(cls, config):
        parse_snapshots(config["snapshots"])
        if config["cells"] % 2 and (config["symmetry"] == "quarter" or config["ends"] == "frictionless"):
            raise SceneError(f"cells = {config['cells']} must be even with symmetry = quarter or "
                             "ends = frictionless (the planes x = 0 and y = 0 must lie on cell faces)")
        d_ramp = 0.5 * config["loading_rate"] * config["ramp_time"]
        d_end = config["final_strain"] * config["side"]
        if d_ramp >= d_end:
            raise SceneError(f"ramp_time = {config['ramp_time']:g} s is too long: the ramp alone pushes "
                             f"{d_ramp:.3g} m, beyond final_strain * side = {d_end:.3g} m")

    # ---- loading ----------------------------------------------------------------------------------
    def velocity(self, t: float) -> float:
        """Downward push speed (m/s, positive down): v0 sin^2(pi t / (2 T)) for t < T, then v0."""
        v0, T = self.config["loading_rate"], self.config["ramp_time"]
        if T > 0 and t < T:
            return v0 * math.sin(0.5 * math.pi * t / T) ** 2
        return v0

    def deflection(self, t: float) -> float:
        """Prescribed top deflection (m, positive down): the integral of :meth:`velocity`."""
        v0, T = self.config["loading_rate"], self.config["ramp_time"]
        if T > 0 and t < T:
            return v0 * (0.5 * t - T / (2 * math.pi) * math.sin(math.pi * t / T))
        return v0 * (t - 0.5 * T)

    def end_time(self) -> float:
        c = self.config
        return c["final_strain"] * c["side"] / c["loading_rate"] + 0.5 * c["ramp_time"]

    def material(self, strength_ratio: float = 1.0) -> KCCConcrete:
        """The K&C concrete of the cube (of the weak layer with ``strength_ratio`` < 1)."""
        c = self.config
        extra = {}
        if c["compressive_fracture_energy"] > 0.0:
            extra["compressive_fracture_energy"] = c["compressive_fracture_energy"]
        return KCCConcrete.from_fc(c["fc"] * strength_ratio, density=c["density"] * c["mass_scaling"],
                                   rate_effects=c["rate_effects"], regularization=c["regularization"], **extra)

    @property
    def direction(self) -> float:
        """+1 for compression (push down), -1 for tension (pull up)."""
        return 1.0 if self.config["load"] == "compression" else -1.0

    def weak_layer_cells(self, mesh) -> np.ndarray:
        """Local cells of the weakened layer: centroid height within half the thickness of its centre;
        with thickness 0, the one cell layer that holds the centre (the lower one on a cell face)."""
        c = self.config
        side, n = c["side"], c["cells"]
        z_c = c["weak_layer_position"] * side
        z = mesh.X[mesh.cells, 2].mean(axis=1)
        if c["weak_layer_thickness"] > 0.0:
            return np.flatnonzero(np.abs(z - z_c) <= 0.5 * c["weak_layer_thickness"])
        h = side / n
        layer = min(n - 1, max(0, int(np.ceil(z_c / h * (1.0 - 1e-12))) - 1))
        return np.flatnonzero(np.abs(z - (layer + 0.5) * h) < 0.25 * h)

    @property
    def area(self) -> float:
        return self.config["side"] ** 2

    @property
    def load_factor(self) -> float:
        return 4.0 if self.config["symmetry"] == "quarter" else 1.0

    # ---- model ------------------------------------------------------------------------------------
    def build(self, comm, output_dir=None):
        c = self.config
        s, n = c["side"], c["cells"]
        if c["symmetry"] == "quarter":
            mesh = box_mesh(comm, [0.0, 0.0, 0.0], [s / 2, s / 2, s], [n // 2, n // 2, n])
        else:
            mesh = box_mesh(comm, [-s / 2, -s / 2, 0.0], [s / 2, s / 2, s], [n, n, n])
        model = Model(mesh)
        if c["weak_layer_ratio"] < 1.0:
            weak = self.weak_layer_cells(mesh)
            rest = np.setdiff1d(np.arange(mesh.cells.shape[0]), weak)
            model.add_part("concrete", self.material(), rest)
            model.add_part("weak_layer", self.material(c["weak_layer_ratio"]), weak)
        else:
            model.add_part("concrete", self.material())
        bottom = mesh.nodes_on_box_face("zmin")
        top = mesh.nodes_on_box_face("zmax")
        if c["ends"] == "fixed":
            model.add_bc(fixed(bottom, "xyz", "bottom"))
            model.add_bc(fixed(top, "xy", "top_lateral"))
        else:
            model.add_bc(fixed(bottom, "z", "bottom"))
            if c["symmetry"] == "none":
                # no lateral constraint anywhere: pin the base's centre lines against rigid sliding/spin
                tol = 1e-9 * s
                model.add_bc(fixed(bottom[np.abs(mesh.X[bottom, 0]) < tol], "x", "base_pin_x"))
                model.add_bc(fixed(bottom[np.abs(mesh.X[bottom, 1]) < tol], "y", "base_pin_y"))
        model.add_bc(VelocityBC(top, "z", lambda t: -self.direction * self.velocity(t), "top_push"))
        if c["symmetry"] == "quarter":
            model.add_bc(symmetry(mesh.nodes_on_box_face("xmin"), "x", "symmetry_x"))
            model.add_bc(symmetry(mesh.nodes_on_box_face("ymin"), "y", "symmetry_y"))
        self._mesh = mesh
        own = mesh.num_nodes_owned
        self._top = top[top < own]               # owned copies only: each reaction counted once
        self._bottom = bottom[bottom < own]
        self._trigger = None
        self._multiples = parse_snapshots(c["snapshots"])
        self._snaps = {}                          # multiple -> snapshot dict (local arrays)
        self._peak = (-np.inf, 0.0)               # (load, deflection) of the running maximum
        self._row_load = 0.0
        self._conversions = []                    # local records, one per conversion (see _watch)
        self._watching = False
        # the damage at which points convert: the configured threshold when delta triggers
        self.trigger_delta = c["trigger_threshold"] if c["trigger_variable"] == "delta" else TRIGGER_DELTA
        probes = [("deflection", "m", self.top_deflection),
                  ("axial_load", "N", self.axial_load),
                  ("bottom_load", "N", self.bottom_load),
                  ("mean_delta", "-", self.mean_delta),
                  ("triggered_fraction", "-", self.triggered_fraction),
                  ("converted_fraction", "-", self.converted_fraction)]
        return model, self.solver_options(self.end_time(), output_dir), probes

    # ---- probes (collective; every rank returns the global value) ----------------------------------
    def top_deflection(self, solver) -> float:
        """Axial deflection of the top face at the history time t^n (m, positive down).

        The top nodes follow the prescribed velocity exactly, so this is the integral of the push
        speed; the node positions held by the solver when probes run are already those of t^{n+1}.
        """
        return self.deflection(solver.t)

    def axial_load(self, solver) -> float:
        """Full-cube axial load on the top face (N, positive in the loading direction)."""
        local = -self.direction * float(np.sum(solver.reaction[self._top, 2]))
        self._row_load = self.load_factor * solver.comm.allreduce(local)
        return self._row_load

    def bottom_load(self, solver) -> float:
        """Full-cube axial reaction of the base (N, compression positive); equals the top load
        in a quasi-static response."""
        local = self.direction * float(np.sum(solver.reaction[self._bottom, 2]))
        return self.load_factor * solver.comm.allreduce(local)

    def _delta(self, solver):
        return solver.state.history_column("delta")

    def mean_delta(self, solver) -> float:
        """Volume-weighted mean normalised damage delta over the cube (-)."""
        d = self._delta(solver)
        w = solver.state.volume0
        num = solver.comm.allreduce(float(np.sum(w * d)))
        den = solver.comm.allreduce(float(np.sum(w)))
        return num / den if den > 0 else 0.0

    def triggered_fraction(self, solver) -> float:
        """Volume fraction of points whose delta reached the conversion threshold; records the first."""
        d = self._delta(solver)
        w = solver.state.volume0
        hit = d >= self.trigger_delta
        num = solver.comm.allreduce(float(np.sum(w[hit])))
        den = solver.comm.allreduce(float(np.sum(w)))
        if self._trigger is None and num > 0:
            cells = solver.mesh.cells[np.flatnonzero(hit)]
            centres = solver.mesh.X[cells].mean(axis=1) if cells.size else np.zeros((0, 3))
            centres = np.concatenate(solver.comm.allgather(centres))
            self._trigger = dict(time=solver.t, deflection=self.deflection(solver.t),
                                 points=int(centres.shape[0]), reference_centres=centres.tolist())
        return num / den if den > 0 else 0.0

    def converted_fraction(self, solver) -> float:
        """Volume fraction of RK / coupled points (R > 0); takes the conversion snapshots.

        The snapshot at multiple 1 (the peak) is refreshed at every new load maximum, which also
        drops the later ones; a snapshot at multiple m > 1 is taken at the first history row with
        deflection >= m x the deflection at the peak.
        """
        if solver.contributor("hex-rk") is None:
            return 0.0
        self._watch(solver)
        R = solver.state.coupling
        w = solver.state.volume0
        num = solver.comm.allreduce(float(np.sum(w[R > 0.0])))
        den = solver.comm.allreduce(float(np.sum(w)))
        load, d = self._row_load, self.deflection(solver.t)
        if load > self._peak[0]:
            self._peak = (load, d)
            self._snaps = {}
            if self._multiples[0] == 1.0:
                self._snaps[1.0] = self._snapshot(solver, "peak", load)
        for m in self._multiples:
            if m > 1.0 and m not in self._snaps and d >= m * self._peak[1] and self._peak[1] > 0:
                self._snaps[m] = self._snapshot(solver, f"{m:g}x peak", load)
        return num / den if den > 0 else 0.0

    def _snapshot(self, solver, label, load) -> dict:
        """Node positions (owned nodes), node classes and every cell's R now (local arrays)."""
        own = solver.mesh.num_nodes_owned
        return dict(label=label, time=solver.t, deflection=self.deflection(solver.t), load=load,
                    x=solver.x[:own].copy(), R=solver.state.coupling.copy(),
                    classes=solver.contributor("hex-rk").node_classes()[:own].copy(),
                    triggered=sum(int(r["triggered"].sum()) for r in self._conversions))

    def _watch(self, solver):
        """Record every conversion with the damage of the converted points at that moment.

        Registered on the RK family's conversion listeners (fecrk.meshfree.coupling.HexRK) at the
        first history row, before the first step. Per conversion: the local cells whose R left 0,
        their delta and R, and which of them were triggered (their own trigger variable reached the
        threshold).
        """
        rk = solver.contributor("hex-rk")
        if self._watching or rk is None or rk.method != "coupled":
            return
        self._watching = True
        records = self._conversions

        def record(family, new, R_before):
            trig = family.trigger_values(new) >= family.trigger_threshold
            records.append(dict(time=solver.t, cells=new, delta=self._delta(solver)[new].copy(),
                                R=family.R[new].copy(), triggered=trig,
                                r_decreased=bool(np.any(family.R < R_before))))

        rk.listeners.append(record)

    # ---- results ----------------------------------------------------------------------------------
    def postprocess(self, solver, result):
        from fecrk import io
        if not result.output_dir:
            return {"note": "no output_dir: no history, so no load-deflection results"}
        csv = os.path.join(result.output_dir, "history.csv")
        h = io.read_history(csv)
        out = self.curve_results(h)
        out["fc_times_area"] = self.config["fc"] * self.area
        out["trigger"] = self._trigger_summary(out, h)
        e = result.summary["energies"]
        out["bulk_viscosity_to_internal"] = e["bulk_viscosity"] / e["internal"] if e["internal"] > 0 else 0.0
        # K&C dissipation of the whole cube per unit cross-section: the stress work of the points less
        # what they would give back on unloading (hourglass and bulk-viscosity energy left out)
        stored = solver.comm.allreduce(self._recoverable_energy(solver))
        out["dissipated_energy_per_area_J_m2"] = (self.load_factor * (e["internal"] - stored) / self.area)
        out["work_of_fracture_J_m2"] = float(np.sum(0.5 * (h["axial_load"][1:] + h["axial_load"][:-1])
                                                    * np.diff(h["deflection"]))) / self.area
        weak = self.config["weak_layer_ratio"]
        out["model"] = dict(symmetry=self.config["symmetry"], load_factor=self.load_factor,
                            youngs_modulus=self.material().youngs_modulus, area=self.area,
                            cell_length=self.config["side"] / self.config["cells"],
                            tensile_fracture_energy=self.material().tensile_fracture_energy,
                            compressive_fracture_energy=self.material().compressive_fracture_energy,
                            weak_layer_tensile_fracture_energy=(self.material(weak).tensile_fracture_energy
                                                                if weak < 1.0 else None))
        self._plot(h, os.path.join(result.output_dir, "load_deflection.png"), solver.comm)
        if solver.contributor("hex-rk") is not None:
            out.update(self.conversion_results(solver, result, h, out))
        return out

    def _recoverable_energy(self, solver) -> float:
        """Elastic energy (J) the local K&C points would give back on unloading now, with their current
        unloading moduli (the point driver's measure, times the current cell volume)."""
        from fecrk.materials.pointdriver import _elastic_energy
        st = solver.state
        return float(sum(_elastic_energy(st.params[st.part[i]], st.stress[i], st.history[i]) * st.volume[i]
                         for i in range(st.stress.shape[0])))

    def curve_results(self, h: dict) -> dict:
        """Peak, post-peak and quasi-static measures from a history dict."""
        fca = self.config["fc"] * self.area
        d, load = h["deflection"], h["axial_load"]
        i = int(np.argmax(load))
        d_pk = float(d[i])
        post = float(np.interp(2.0 * d_pk, d, load)) if 2.0 * d_pk <= d[-1] else None   # not reached
        # area under the load-deflection curve past the peak, per unit cross-section (J/m^2). Not the
        # fracture energy of a tension test: it leaves out the band's pre-peak work and is reduced by the
        # elastic energy the rest of the cube gives back (dissipated_energy_per_area_J_m2 is that)
        post_energy = float(np.sum(0.5 * (load[i + 1:] + load[i:-1]) * np.diff(d[i:]))) / self.area
        half = np.flatnonzero(load[i:] <= 0.5 * load[i])
        after = h["time"] >= self.config["ramp_time"]
        ie = h["internal"][after]
        ke = h["kinetic"][after]
        ratio = ke / np.where(ie > 0, ie, np.inf)
        before_pk = after & (h["time"] <= h["time"][i])
        ratio_pre = (h["kinetic"][before_pk] / np.where(h["internal"][before_pk] > 0, h["internal"][before_pk],
                                                        np.inf))
        return {
            "peak_load": float(load[i]),
            "deflection_at_peak": d_pk,
            "peak_ratio": float(load[i]) / fca,
            "post_peak_ratio_at_2x": post / float(load[i]) if post is not None else None,
            "post_peak_energy_per_area_J_m2": post_energy,
            "deflection_at_half_peak_after_peak": float(d[i + half[0]]) if half.size else None,
            "final_load_over_peak": float(load[-1]) / float(load[i]) if load[i] > 0 else None,
            "final_deflection": float(d[-1]),
            "final_deflection_over_peak": float(d[-1]) / d_pk if d_pk > 0 else None,
            "mean_delta_at_peak": float(h["mean_delta"][i]),
            "mean_delta_final": float(h["mean_delta"][-1]),
            "kinetic_to_internal_max": float(np.max(ratio)) if ratio.size else None,
            "kinetic_to_internal_max_pre_peak": float(np.max(ratio_pre)) if ratio_pre.size else None,
            "top_bottom_load_difference_at_peak": float(abs(h["bottom_load"][i] - load[i]) / load[i]),
        }

    def _trigger_summary(self, curve, h):
        t = self._trigger
        hit = np.flatnonzero(h["triggered_fraction"] > 0)
        if hit.size == 0:
            return {"reached": False}
        k = int(hit[0])
        if t is None or t["time"] > h["time"][k] * (1 + 1e-9):
            # reached before a restart: time and deflection from the history, no positions
            return {"reached": True, "time": float(h["time"][k]), "deflection": float(h["deflection"][k]),
                    "deflection_over_peak": float(h["deflection"][k]) / curve["deflection_at_peak"]}
        out = {"reached": True, "time": t["time"], "deflection": t["deflection"],
               "deflection_over_peak": t["deflection"] / curve["deflection_at_peak"], "points": t["points"]}
        c = np.asarray(t["reference_centres"])
        out["first_centres"] = c[:20].tolist()
        out["first_centre_z_range"] = [float(c[:, 2].min()), float(c[:, 2].max())]
        return out

    # ---- mesh conversion (coupled / rk) -------------------------------------------------------------
    def conversion_results(self, solver, result, h: dict, curve: dict) -> dict:
        """Conversion summary, ``conversion_snapshots.npz`` and ``conversion.png`` (collective)."""
        from scipy.spatial import cKDTree

        from fecrk.meshfree.coupling import NODE_COUPLED, NODE_RK
        comm, md, rk = solver.comm, solver.mesh, solver.contributor("hex-rk")
        snaps = [self._snaps[m] for m in self._multiples if m in self._snaps]
        snaps.append(self._snapshot(solver, "end", float(h["axial_load"][-1])))
        d_pk, p_pk = curve["deflection_at_peak"], curve["peak_load"]
        out = {}
        # first conversion, from the solver's events (time of the step that converted)
        events = result.summary.get("conversion_events") or []
        if events:
            t0 = float(events[0][0])
            out["first_conversion_time"] = t0
            out["first_conversion_deflection"] = self.deflection(t0)
            out["first_conversion_over_peak"] = self.deflection(t0) / d_pk if d_pk > 0 else None
            out["first_conversion_load_over_peak"] = float(np.interp(t0, h["time"], h["axial_load"])) / p_pk
        else:
            out.update(first_conversion_time=None, first_conversion_deflection=None,
                       first_conversion_over_peak=None, first_conversion_load_over_peak=None)
        out["rk_points_final"] = int(result.summary.get("rk_points", rk.global_count()))
        out["fe_layer_points"] = int(result.summary.get("fe_layer_points", 0))
        # the damage of the converted points at the moment they converted
        recs = self._conversions
        kinds = {"triggered": lambda r: r["triggered"],
                 "neighbours": lambda r: ~r["triggered"] & (r["R"] >= 1.0),
                 "blended": lambda r: ~r["triggered"] & (r["R"] < 1.0)}
        conv = {}
        for name, pick in kinds.items():
            vals = [r["delta"][pick(r)] for r in recs]
            vals = np.concatenate(vals) if vals else np.zeros(0)
            lo = comm.allreduce(float(vals.min()) if vals.size else np.inf, op=MPI.MIN)
            hi = comm.allreduce(float(vals.max()) if vals.size else -np.inf, op=MPI.MAX)
            conv[name] = dict(points=comm.allreduce(int(vals.size)), delta_min=lo if np.isfinite(lo) else None,
                              delta_max=hi if np.isfinite(hi) else None)
        out["delta_min_of_converted_at_conversion"] = conv["triggered"]["delta_min"]
        out["converted_at_conversion"] = conv
        n_events = len(recs)
        per_event = [comm.allreduce(int(r["triggered"].sum())) for r in recs]
        out["conversion_steps"] = n_events
        out["every_conversion_has_a_triggered_point"] = bool(all(n > 0 for n in per_event))
        # R > 0 exactly within d2 of a triggered point (reference centroids)
        trig_local = np.concatenate([r["cells"][r["triggered"]] for r in recs]) if recs else np.zeros(0, int)
        centres = rk.centroids[trig_local.astype(np.int64)]
        centres = np.concatenate(comm.allgather(centres)) if comm.size > 1 else centres
        conv_cells = np.flatnonzero(rk.R > 0.0)
        if centres.shape[0]:
            dist = cKDTree(centres).query(rk.centroids[conv_cells])[0] if conv_cells.size else np.zeros(0)
            dmax = comm.allreduce(float(dist.max()) if dist.size else 0.0, op=MPI.MAX)
            out["max_distance_converted_to_triggered_over_d2"] = dmax / rk.d2
        else:                                   # nothing triggered (or method rk: R = 1 from the start)
            out["max_distance_converted_to_triggered_over_d2"] = None
        # R never decreases: between the snapshots and at every conversion
        ok = all(bool(np.all(b["R"] >= a["R"])) for a, b in zip(snaps, snaps[1:]))
        ok = ok and not any(r["r_decreased"] for r in recs)
        out["R_never_decreases"] = bool(comm.allreduce(int(not ok)) == 0)
        # snapshots: global arrays on rank 0 (nodes by global index), summary rows everywhere
        own = md.num_nodes_owned
        gids = md.global_nodes[:own]
        cells_g = md.global_nodes[md.cells]
        gathered = comm.gather((gids, md.X[:own], cells_g, [(s["x"], s["R"]) for s in snaps]), root=0)
        rows = None
        if comm.rank == 0:
            n_glob = max(int(g[0].max()) + 1 for g in gathered if g[0].size)
            X0 = np.zeros((n_glob, 3))
            for g in gathered:
                X0[g[0]] = g[1]
            cells = np.concatenate([g[2] for g in gathered])
            xs = np.zeros((len(snaps), n_glob, 3))
            Rs = np.zeros((len(snaps), cells.shape[0]))
            for k in range(len(snaps)):
                for g in gathered:
                    xs[k][g[0]] = g[3][k][0]
                Rs[k] = np.concatenate([g[3][k][1] for g in gathered])
            cls = np.stack([global_node_classes(cells, R, n_glob) for R in Rs])
            rows = []
            for k, s in enumerate(snaps):
                R = Rs[k]
                rows.append(dict(label=s["label"], time=s["time"], deflection=s["deflection"],
                                 deflection_over_peak=s["deflection"] / d_pk if d_pk > 0 else None,
                                 load=s["load"], load_over_peak=s["load"] / p_pk if p_pk else None,
                                 points_converted=int(np.sum(R > 0)), points_rk=int(np.sum(R >= 1.0)),
                                 points_blended=int(np.sum((R > 0) & (R < 1.0))),
                                 nodes_coupled=int(np.sum(cls[k] == NODE_COUPLED)),
                                 nodes_rk=int(np.sum(cls[k] == NODE_RK))))
            if result.output_dir:
                np.savez_compressed(os.path.join(result.output_dir, "conversion_snapshots.npz"),
                                    X0=X0, cells=cells, x=xs, R=Rs, node_classes=cls,
                                    deflection=[s["deflection"] for s in snaps], load=[s["load"] for s in snaps],
                                    time=[s["time"] for s in snaps], labels=[s["label"] for s in snaps])
                self._plot_conversion(os.path.join(result.output_dir, "conversion.png"), X0, cells, xs, Rs, cls,
                                      rows, int(cells.shape[0]))
        rows = comm.bcast(rows, root=0)
        for k, s in enumerate(snaps):        # cumulative triggered points (local counts -> global)
            rows[k]["points_triggered"] = comm.allreduce(s["triggered"])
        out["snapshots"] = rows
        return out

    def _plot_conversion(self, png, X0, cells, xs, Rs, cls, rows, n_points) -> None:
        """One 3D panel per snapshot: FE cells as grey solids, coupled / RK nodes as dots (rank 0)."""
        import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        from fecrk.meshfree.coupling import NODE_COUPLED, NODE_RK
        from fecrk.elements.hex_ops import HEX_FACES
        c = self.config
        scale = PICTURE_DISPLACEMENT_SCALE
        light = np.array([0.55, 0.25, 0.8])
        light /= np.linalg.norm(light)
        colours = {NODE_COUPLED: "#f39c12", NODE_RK: "#1f4e9c"}
        n = len(rows)
        fig = Figure(figsize=(2.5 * n, 3.6))
        FigureCanvasAgg(fig)
        shown = X0[None] + scale * (xs - X0[None])
        lo, hi = shown.reshape(-1, 3).min(axis=0), shown.reshape(-1, 3).max(axis=0)    # same box in all panels
        for k, row in enumerate(rows):
            ax = fig.add_subplot(1, n, k + 1, projection="3d", computed_zorder=False)
            x = shown[k]
            fe = Rs[k] == 0.0
            faces = cells[fe][:, HEX_FACES].reshape(-1, 4)        # outward quads of the FE cells
            if faces.size:
                key = np.sort(faces, axis=1)
                _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
                faces = faces[count[inv.ravel()] == 1]              # faces not shared by two FE cells
                verts = x[faces]
                normal = np.cross(verts[:, 2] - verts[:, 0], verts[:, 3] - verts[:, 1])
                normal /= np.linalg.norm(normal, axis=1, keepdims=True)
                grey = 0.62 + 0.3 * np.clip(normal @ light, 0.0, 1.0)
                ax.add_collection3d(Poly3DCollection(verts, facecolors=np.repeat(grey[:, None], 3, axis=1),
                                                     edgecolors="0.4", linewidths=0.25, zorder=1))
            for cl, colour in colours.items():
                pick = cls[k] == cl
                if np.any(pick):
                    p = x[pick]
                    ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=5, c=colour, depthshade=False, lw=0, zorder=2)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            ax.set_box_aspect(tuple(hi - lo), zoom=1.3)
            ax.view_init(elev=18, azim=38)
            ax.set_axis_off()
            over = row["deflection_over_peak"]      # None before a peak exists (very short runs)
            over_text = f"{over:.2f} x peak" if over is not None else "no peak yet"
            ax.set_title(f"{row['label']}: deflection {row['deflection'] * 1e3:.2f} mm\n"
                         f"({over_text}), load {row['load'] * 1e-3:.0f} kN\n"
                         f"{row['points_converted']} of {n_points} points RK/coupled", fontsize=8)
        handles = [Patch(facecolor="0.8", edgecolor="0.4", label="FE cells (solids)"),
                   Line2D([], [], ls="", marker="o", ms=4, color=colours[NODE_RK], label="RK nodes"),
                   Line2D([], [], ls="", marker="o", ms=4, color=colours[NODE_COUPLED], label="coupled nodes")]
        fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
        model = "quarter model (x, y >= 0)" if c["symmetry"] == "quarter" else "whole cube"
        fig.suptitle(f"uuc, method {c['method']}: mesh conversion as compression increases (paper Fig. 8); "
                     f"{model}, {c['cells']} cells/side, displacements x{scale:g}", fontsize=9)
        fig.subplots_adjust(left=0.0, right=1.0, bottom=0.06, top=0.8, wspace=0.02)
        fig.savefig(png, dpi=100)

    def _plot(self, h: dict, png: str, comm) -> None:
        """Load-deflection PNG (rank 0) with f'c A and the homogeneous single-point K&C curve."""
        if comm.rank != 0:
            return
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from fecrk.materials.pointdriver import run_path
        c = self.config
        side = c["side"]
        path = "uuc" if c["load"] == "compression" else "tension"
        point = run_path(self.material(), path, max_strain=float(h["deflection"][-1]) / side, steps=1000,
                         elem_length=side / c["cells"])
        fig = Figure(figsize=(7, 4.5))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        ax.plot(h["deflection"] * 1e3, h["axial_load"] * 1e-3, label="top reaction")
        ax.plot(h["deflection"] * 1e3, h["bottom_load"] * 1e-3, "--", lw=1, label="base reaction")
        ax.plot(point["axial_strain"] * side * 1e3, point["stress_difference"] * self.area * 1e-3, ":",
                color="gray", label="single point x area (homogeneous)")
        strength = c["fc"] if c["load"] == "compression" else self.material().ft
        ax.axhline(strength * self.area * 1e-3, color="k", lw=0.8, alpha=0.5,
                   label="f'c x area" if c["load"] == "compression" else "ft x area")
        ax.set_xlabel("axial deflection [mm]")
        ax.set_ylabel(f"axial load [kN] ({c['load']} positive)")
        weak = f", weak layer {c['weak_layer_ratio']:g} f'c" if c["weak_layer_ratio"] < 1 else ""
        ax.set_title(f"uuc ({c['load']}): f'c = {c['fc'] / 1e6:g} MPa, {c['cells']} cells/side, "
                     f"{c['symmetry']} model, {c['ends']} ends{weak}", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(png, dpi=120)
