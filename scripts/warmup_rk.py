"""Compile the RK kernels without the FE ones: a free elastic block (no essential BC, so
``method = rk`` leaves no FE point) run for a few steps. ``scripts/warmup.sh`` runs it beside the FE
warm-up so that the two compile at the same time on two cores."""
import sys

import numpy as np
from mpi4py import MPI

from fecrk.materials import LinearElastic
from fecrk.mesh import box_mesh
from fecrk.model import Model
from fecrk.solver import ExplicitSolver, SolverOptions


def main() -> int:
    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [0.1, 0.1, 0.1], [3, 3, 3])
    model = Model(md)
    model.add_part("block", LinearElastic(2400.0, 30e9, 0.2))
    model.initial_velocity = lambda X: 0.1 * (X - 0.05)          # a uniform expansion
    solver = ExplicitSolver(model, SolverOptions(t_end=1.0, method="rk", rk_support=1.6, progress_interval=None,
                                                 max_steps=3))
    solver.run()
    fe_points = solver.state.fe_points.shape[0]
    if fe_points:
        print(f"warmup_rk: {fe_points} FE points (expected none)", file=sys.stderr)
        return 1
    print(f"warmup_rk: {solver.step} RK steps, kinetic energy {0.5 * np.sum(solver.mass[:, None] * solver.v ** 2):.3e} J")
    return 0


if __name__ == "__main__":
    sys.exit(main())
