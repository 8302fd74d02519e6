"""The paper's Fig. 3 situation: a cube compressed through a rigid punch with 1-point hexahedra.

An elastic cube on a fixed base is pushed down over the central quarter of its top face. The
punch edge excites the zero-energy (hourglass) modes of 1-point integration; without control they
grow freely, with Flanagan-Belytschko viscous control (qh = 0.1) they stay bounded. The history
records the RMS hourglass displacement, i.e. the projection of the displacement on the FB
hourglass vectors gamma (orthogonal to every linear field), next to the energies.
"""
from __future__ import annotations

import numba
import numpy as np

from fecrk.elements.hex_ops import hourglass_shape_vectors, volume_gradients
from fecrk.loads import VelocityBC, fixed
from fecrk.materials import LinearElastic
from fecrk.mesh import box_mesh
from fecrk.model import Model
from fecrk.scenes.base import Field, Scene


@numba.njit(cache=True)
def hourglass_displacement_sum(cells, x, X):
    """Sum over cells and the 4 modes of |sum_I gamma_aI u_I|^2 / 8 (m^2), u = x - X."""
    xe = np.empty((8, 3))
    b = np.empty((8, 3))
    gamma = np.empty((4, 8))
    total = 0.0
    for c in range(cells.shape[0]):
        for node in range(8):
            for i in range(3):
                xe[node, i] = x[cells[c, node], i]
        vol = volume_gradients(xe, b)
        hourglass_shape_vectors(xe, b, vol, gamma)
        for a in range(4):
            for i in range(3):
                acc = 0.0
                for node in range(8):
                    n = cells[c, node]
                    acc += gamma[a, node] * (x[n, i] - X[n, i])
                total += acc * acc / 8.0
    return total


class HourglassCube(Scene):
    name = "hourglass-cube"
    summary = "punch into an elastic cube on 1-point hexahedra, with and without hourglass control (Fig. 3)"
    fields = {
        "side": Field(0.15, float, 0.0, np.inf, open_low=True, unit="m"),
        "cells": Field(8, int, 4, 200, help="cells per side (even)"),
        "density": Field(2400.0, float, 0.0, np.inf, open_low=True, open_high=True, unit="kg/m^3"),
        "youngs_modulus": Field(30e9, float, 0.0, np.inf, open_low=True, open_high=True, unit="Pa"),
        "poissons_ratio": Field(0.2, float, -1.0, 0.5, open_low=True, open_high=True),
        "punch_velocity": Field(5.0, float, 0.0, np.inf, open_low=True, unit="m/s", help="downward punch speed"),
        "ramp_time": Field(20e-6, float, 0.0, np.inf, unit="s", help="punch velocity ramp"),
    }
    overrides = {"t_end": 1.2e-3}

    def build(self, comm, output_dir=None):
        c = self.config
        s, n = c["side"], c["cells"]
        mesh = box_mesh(comm, [-s / 2, -s / 2, 0.0], [s / 2, s / 2, s], [n, n, n])
        model = Model(mesh)
        model.add_part("cube", LinearElastic(c["density"], c["youngs_modulus"], c["poissons_ratio"]))
        model.add_bc(fixed(mesh.nodes_on_box_face("zmin"), "xyz", "base"))
        quarter = s / 4 + 1e-9 * s
        punch = mesh.nodes_where(lambda X: (np.abs(X[2] - s) < 1e-9 * s) & (np.abs(X[0]) <= quarter)
                                 & (np.abs(X[1]) <= quarter))
        v0, ramp = c["punch_velocity"], c["ramp_time"]
        model.add_bc(VelocityBC(punch, "z", lambda t: -v0 * min(1.0, t / ramp) if ramp > 0 else -v0, "punch"))
        self._mesh = mesh
        probes = [("hourglass_rms", "m", self.hourglass_rms)]
        return model, self.solver_options(c["t_end"], output_dir), probes

    def hourglass_rms(self, solver):
        """Global RMS hourglass displacement per cell and mode (m)."""
        md = solver.mesh
        local = hourglass_displacement_sum(md.cells, solver.x, md.X)
        total = solver.comm.allreduce(local)
        cells = solver.comm.allreduce(md.num_cells)
        return float(np.sqrt(total / (4 * cells)))

    def postprocess(self, solver, result):
        return {"hourglass_rms_final": self.hourglass_rms(solver)}     # the energy share: hourglass_ratio
