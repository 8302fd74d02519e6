# # A new force contributor in 30 lines: a constant force on a set of nodes
#
# Every source of nodal force in fecrk follows one contract (`fecrk.contributors`). This one pushes
# the free end of an elastic bar with a constant total force F. Nothing else about the bar is
# constrained, so Newton's second law fixes the bar's momentum exactly: p(t) = F t.
#
# Run with `python demos/custom_contributor.py` or `mpirun -n 2 python demos/custom_contributor.py`.

# +
import numpy as np
from mpi4py import MPI

from fecrk.contributors import NO_LIMIT, ForceContributor


class ConstantNodalForce(ForceContributor):
    """A constant total force (N), shared equally by a set of nodes: an applied load."""

    name = "constant-force"
    side = "external"             # adds to f_ext; the solver books its work in external_work

    def __init__(self, node_ids, total_force):
        self.node_ids = np.asarray(node_ids, dtype=np.int64)
        self.total_force = np.asarray(total_force, dtype=float)

    def setup(self, nodes, ledger):
        super().setup(nodes, ledger)
        # a node's share goes on its owning rank only: the reverse scatter then counts it once
        self.owned = self.node_ids[self.node_ids < nodes.num_owned]
        self.share = self.total_force / nodes.comm.allreduce(self.owned.size)

    def forces(self, dt):
        self.nodes.f_ext[self.owned] += self.share
        return NO_LIMIT           # it limits no time step and cannot fail

    def summary(self):
        return {"applied_force_N": self.total_force.tolist()}
# -

# The bar: 1 m of concrete-like elastic material, 20 cubic cells; the force pulls on its xmax face.

# +
if __name__ == "__main__":
    from fecrk.materials import LinearElastic
    from fecrk.mesh import box_mesh
    from fecrk.model import Model
    from fecrk.solver import ExplicitSolver, SolverOptions

    L, n, F = 1.0, 20, 1.0e4
    mesh = box_mesh(MPI.COMM_WORLD, [0, 0, 0], [L, L / n, L / n], [n, 1, 1])
    model = Model(mesh)
    model.add_part("bar", LinearElastic(density=2400.0, youngs_modulus=30e9, poissons_ratio=0.0))
    model.add_contributor(ConstantNodalForce(mesh.nodes_on_box_face("xmax"), [F, 0.0, 0.0]))
    dt = 1e-6                     # a fixed step (below the stable 2.6e-6 s), so that p = F N dt exactly
    solver = ExplicitSolver(model, SolverOptions(t_end=2e-4, dt_fixed=dt, progress_interval=None,
                                                 bulk_linear=0.0, bulk_quadratic=0.0))
    result = solver.run()
    own = slice(0, mesh.num_nodes_owned)
    p = MPI.COMM_WORLD.allreduce(float(np.sum(solver.mass[own] * solver.v[own, 0])))
    if MPI.COMM_WORLD.rank == 0:
        print(f"momentum {p:.10g} N s, F t = {F * solver.t:.10g} N s, energy error {result.summary['energy_error']:.2e}")
# -
