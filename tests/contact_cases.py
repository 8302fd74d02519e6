"""The contact scenes of tests/test_contact.py, demos/contact_bar_wall.py and the 1-vs-2-rank check.

Each scene is two disjoint boxes in one mesh (:func:`fecrk.meshes.boxes_mesh`): box 0 the master
(a wall, a plane, a second block), box 1 the slave body. A :class:`Recorder` (an external contributor
that adds no force, asked last in each step) keeps per-step time series of this rank; ``gather``
sums them over ranks. Run as a script it prints one JSON line of a scene's results (rank 0), which
the MPI test compares between 1 and 2 ranks.
"""
from __future__ import annotations

import json
import math
import sys

import numpy as np
from mpi4py import MPI

from fecrk.contributors import NO_LIMIT, ForceContributor
from fecrk.loads import fixed
from fecrk.materials import LinearElastic
from fecrk.mesh import boxes_mesh
from fecrk.model import Model
from fecrk.solver import ExplicitSolver, SolverOptions


class Recorder(ForceContributor):
    """Per step: time (s), the body's momentum (N s, 3) and mass-weighted position (kg m), the contact
    normal force (N) and the total momentum of all nodes (N s, 3); this rank's owned nodes only."""

    name = "recorder"
    side = "external"

    def __init__(self, body_nodes, contact="contact"):
        self.body = np.asarray(body_nodes, dtype=np.int64)
        self.contact = contact
        self.rows = []

    def setup(self, nodes, ledger):
        super().setup(nodes, ledger)
        self.own = self.body[self.body < nodes.num_owned]

    def forces(self, dt):
        n = self.nodes
        if dt > 0:
            m = n.mass[self.own]
            p = (m[:, None] * n.v[self.own]).sum(axis=0)
            mx = (m[:, None] * n.x[self.own]).sum(axis=0)
            o = slice(0, n.num_owned)
            ptot = (n.mass[o, None] * n.v[o]).sum(axis=0)
            c = self.solver.contributor(self.contact)
            self.rows.append([n.t, *p, *mx, c.totals["force_N"], *ptot, m.sum()])
        return NO_LIMIT

    def gather(self, comm):
        """(steps, 12) rows summed over ranks (time taken from rank 0's column)."""
        a = np.array(self.rows).reshape(-1, 12)
        tot = np.zeros_like(a)
        comm.Allreduce(a, tot, op=MPI.SUM)
        tot[:, 0] = a[:, 0]
        return tot


def body_nodes(mesh, cells):
    return np.unique(mesh.cells[cells].ravel()).astype(np.int64)


def body_quads(mesh, nodes):
    q = mesh.boundary_facet_quads()
    return q[np.all(np.isin(q, nodes), axis=1)]


def run(model, options, recorder):
    solver = ExplicitSolver(model, options)
    recorder.solver = solver
    result = solver.run()
    return solver, result, recorder.gather(solver.comm)


# ----------------------------------------------------------------------------------------------- scenes
def bar_wall(comm=MPI.COMM_WORLD, cells=100, length=1.0, v0=10.0, sofscl=0.5, soft=1, gap_cells=0.1,
             periods=1.4, **contact):
    """An elastic steel bar (nu = 0, c = sqrt(E / rho)) along x hits a fixed, heavy wall end-on.

    Returns a dict: contact time (s) and 2L/c, rebound and impact centre-of-mass speeds (m/s), max
    penetration (m and in cells), the energy error and the series (t, F_n, v_com).
    """
    E, rho = 200e9, 7850.0
    h = length / cells
    c = math.sqrt(E / rho)
    gap = gap_cells * h
    mesh, (wall, bar) = boxes_mesh(comm, [((-h, -0.5 * h, -0.5 * h), (0.0, 1.5 * h, 1.5 * h), (1, 1, 1)),
                                          ((gap, 0.0, 0.0), (gap + length, h, h), (cells, 1, 1))])
    model = Model(mesh)
    steel = LinearElastic(rho, E, 0.0)
    model.add_part("bar", steel, bar)
    model.add_part("wall", LinearElastic(100 * rho, E, 0.0), wall)
    wall_nodes, bar_nodes = body_nodes(mesh, wall), body_nodes(mesh, bar)
    model.add_bc(fixed(wall_nodes, "xyz", "wall"))
    model.initial_velocity = lambda X: np.where((X[:, 0] > gap / 2)[:, None], [[-v0, 0.0, 0.0]], 0.0)
    model.add_contact(bar_nodes, body_quads(mesh, wall_nodes), soft=soft, sofscl=sofscl, **contact)
    rec = model.add_contributor(Recorder(bar_nodes))
    t_contact = 2 * length / c
    opts = SolverOptions(t_end=gap / v0 + periods * t_contact, bulk_linear=0.0, bulk_quadratic=0.0,
                         progress_interval=None)
    solver, result, rows = run(model, opts, rec)
    t, force, mass = rows[:, 0], rows[:, 7], rows[:, 11]
    v_com = rows[:, 1] / mass
    on = np.flatnonzero(force > 0)
    dt = solver.dt_prev
    duration = (t[on[-1]] - t[on[0]] + dt) if on.size else 0.0
    s = result.summary
    return dict(cells=cells, t_contact=duration, two_L_over_c=t_contact, v0=v0, v_rebound=float(v_com[-1]),
                v_first=float(v_com[0]), rebound_ratio=float(v_com[-1] / v0),
                max_penetration_m=s["contact_max_penetration_m"], max_penetration_cells=s["contact_max_penetration_m"] / h,
                energy_error=s["energy_error"], contact_J=s["energies"]["contact"],
                kinetic_J=s["energies"]["kinetic"], omega_dt=s["contact_max_omega_dt"], steps=solver.step,
                dt=dt, t=t, force=force, v_com=v_com, summary=s)


class Switch(ForceContributor):
    """Calls ``action(solver)`` once, after step ``step`` (collective): a change of the contact's sets mid-run."""

    name = "switch"
    side = "external"

    def __init__(self, step, action):
        self.at, self.action, self.solver = step, action, None

    def after_step(self):
        if self.solver.step == self.at:
            self.action(self.solver)
        return False


def two_blocks(comm=MPI.COMM_WORLD, cells=3, friction=0.3, symmetric=True, t_end=None, output_dir=None,
               restart=None, switch=None, ignore=0):
    """A steel block flies obliquely (and spinning) into a free concrete block: the total momentum.

    Returns the total momentum per step (N s, 3), the contact's peak force, the energies, the velocity
    of every node at the end (``_solver``) and, per pair, how many slaves and master nodes each rank owns.
    """
    a = 0.1
    h = a / cells
    mesh, (lower, upper) = boxes_mesh(comm, [((0, 0, 0), (a, a, a), (cells, cells, cells)),
                                             ((0.3 * a, 0.2 * a, a + 0.05 * h), (1.2 * a, 1.1 * a, 1.6 * a),
                                              (cells, cells, 2))])
    model = Model(mesh)
    model.add_part("lower", LinearElastic(2400.0, 30e9, 0.2), lower)
    model.add_part("upper", LinearElastic(7850.0, 200e9, 0.3), upper)
    lo_nodes, up_nodes = body_nodes(mesh, lower), body_nodes(mesh, upper)
    is_up = np.zeros(mesh.num_nodes, dtype=bool)
    is_up[up_nodes] = True

    def velocity(X):
        v = np.zeros_like(X)
        w = np.array([0.0, 0.0, 150.0])                # spin about z (rad/s)
        centre = np.array([0.75 * a, 0.65 * a, 1.3 * a])
        v[is_up] = np.array([4.0, -2.0, -20.0]) + np.cross(w, X[is_up] - centre)
        return v

    model.initial_velocity = velocity
    model.add_contact(lo_nodes, body_quads(mesh, up_nodes), friction=friction, symmetric=symmetric,
                      slave_quads=body_quads(mesh, lo_nodes) if symmetric else None, ignore=ignore)
    rec = model.add_contributor(Recorder(up_nodes))
    sw = model.add_contributor(Switch(*switch)) if switch is not None else None
    c = math.sqrt(200e9 / 7850.0)
    opts = SolverOptions(t_end=t_end or 40 * h / c + 0.05 * h / 20.0, progress_interval=None, output_dir=output_dir)
    solver = ExplicitSolver(model, opts)
    rec.solver = solver
    if sw is not None:
        sw.solver = solver
    result = solver.run(restart_from=restart)
    rows = rec.gather(comm)
    s = result.summary
    contact = solver.contributor("contact")
    return dict(p_first=rows[0, 8:11], p_last=rows[-1, 8:11], p_series=rows[:, 8:11], t=rows[:, 0],
                force=rows[:, 7], peak_force=float(rows[:, 7].max()), energy_error=s["energy_error"],
                contact_J=s["energies"]["contact"], friction_J=s["energies"]["friction"], steps=solver.step,
                summary=s, v_upper_last=rows[-1, 1:4] / rows[-1, 11],
                slaves_per_rank=[comm.allgather(int(p.slaves.size)) for p in contact.pairs],
                master_nodes_per_rank=[comm.allgather(int(p.surface.send_local.size)) for p in contact.pairs],
                _solver=solver)


def incline(comm=MPI.COMM_WORLD, angle_deg=20.0, friction=0.5, v0=0.5, t_end=0.3, cells=2):
    """A soft block slides down an incline (gravity tilted onto a fixed horizontal plane) with Coulomb friction.

    Returns the measured down-slope acceleration (least squares over the window after a settling time)
    and Coulomb's ``g (sin a - mu cos a)``.
    """
    g = 9.81
    a = 0.1
    h = a / cells
    th = math.radians(angle_deg)
    mesh, (plane, block) = boxes_mesh(comm, [((-0.1, -0.1, -h), (0.4, 0.2, 0.0), (10, 6, 1)),
                                             ((0.0, 0.0, 0.0), (a, a, a), (cells, cells, cells))])
    model = Model(mesh)
    soft_mat = LinearElastic(1000.0, 1e7, 0.25)
    model.add_part("plane", soft_mat, plane)
    model.add_part("block", soft_mat, block)
    plane_nodes, block_nodes = body_nodes(mesh, plane), body_nodes(mesh, block)
    model.add_bc(fixed(plane_nodes, "xyz", "plane"))
    model.body_force = (g * math.sin(th), 0.0, -g * math.cos(th))
    is_block = np.zeros(mesh.num_nodes, dtype=bool)
    is_block[block_nodes] = True
    model.initial_velocity = lambda X: np.where(is_block[:, None], [[v0, 0.0, 0.0]], 0.0)
    model.add_contact(block_nodes, body_quads(mesh, plane_nodes), friction=friction)
    rec = model.add_contributor(Recorder(block_nodes))
    solver, result, rows = run(model, SolverOptions(t_end=t_end, progress_interval=None), rec)
    t, mass = rows[:, 0], rows[:, 11]
    v = rows[:, 1] / mass
    window = (t > 0.1 * t_end) & (v > 0.05 * v0)
    slope = np.polyfit(t[window], v[window], 1)[0]
    expected = g * (math.sin(th) - friction * math.cos(th))
    s = result.summary
    return dict(acceleration=float(slope), expected=expected, energy_error=s["energy_error"],
                friction_J=s["energies"]["friction"], contact_J=s["energies"]["contact"], steps=solver.step,
                t=t, v=v, window=(float(t[window][0]), float(t[window][-1])), summary=s,
                max_penetration_m=s["contact_max_penetration_m"], v_lateral=float(rows[-1, 2] / mass[-1]))


SCENES = {"bar_wall": bar_wall, "two_blocks": two_blocks, "incline": incline}


def _plain(d):
    out = {}
    for k, v in d.items():
        if k == "summary" or k.startswith("_"):
            continue
        out[k] = np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
    return out


if __name__ == "__main__":
    name = sys.argv[1]
    kw = json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
    r = SCENES[name](**kw)
    if MPI.COMM_WORLD.rank == 0:
        print("RESULT " + json.dumps(_plain(r)))
