"""Spent points: RK points whose kinematics degenerate stop carrying stress; nothing else changes.

Two elastic half-bars are driven into each other or apart, with the spending limits set low enough that
a mild, well-resolved motion reaches them: the points past a limit are spent, mass is untouched,
momentum is conserved to round-off and the energy balance closes with the elastic energy the spent
points gave up booked as ``spent``. Kernel level: a point whose det F is not positive, or past either
limit, adds no force and limits no step, and the other points give exactly the forces they give alone.
"""
import numpy as np
import pytest
from mpi4py import MPI

from fecrk.elements import hex_rk
from fecrk.materials import LinearElastic
from fecrk.mesh import box_mesh
from fecrk.model import Model
from fecrk.solver import ExplicitSolver, SolverOptions

RHO, E, NU = 2400.0, 30e9, 0.2


def colliding_blocks(speed, n=12, youngs=E):
    """A free bar of n x 2 x 2 cells with the smooth velocity v_x = -speed sin(pi (x - 1/2)) (m/s): positive
    speed squeezes its middle, negative stretches it (strain there about speed / c, c = 3.7 km/s)."""
    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1.0 / 3, 1.0 / 3], [n, 2, 2])
    model = Model(md)
    model.add_part("block", LinearElastic(RHO, youngs, NU))
    model.initial_velocity = lambda X: np.column_stack([-speed * np.sin(np.pi * (X[:, 0] - 0.5)), 0 * X[:, 0],
                                                        0 * X[:, 0]])
    return md, model


def run(speed, t_end=1.0e-3, **extra):
    md, model = colliding_blocks(speed)
    opts = dict(t_end=t_end, method="rk", progress_interval=None, hourglass=0.05, bulk_linear=0.0,
                bulk_quadratic=0.0, **extra)
    solver = ExplicitSolver(model, SolverOptions(**opts))
    return solver, solver.run()


def check_conservation(solver, s, speed):
    m0 = RHO / 9.0
    assert abs(solver.mass.sum() - m0) / m0 < 1e-14                 # lumped once, never touched
    p = np.sum(solver.mass[:, None] * solver.v, axis=0)
    assert np.all(np.abs(p) <= 1e-12 * m0 * abs(speed))             # internal forces cancel: zero stays zero
    assert s["energy_error"] < 1e-2


def test_torn_bar_spends_its_middle_and_flies_apart():
    """The middle stretched to about 0.8%: with spent_max_stretch = 1.003 its points are spent once
    stretched 0.3%, giving up their elastic energy; the halves then fly apart."""
    speed = -30.0
    solver, result = run(speed, spent_max_stretch=1.003)
    s = result.summary
    assert s["status"] == "completed" and s["spent_points"] > 0 and s["spent_events"]
    assert sum(k for _, k in s["spent_events"]) == s["spent_points"]
    assert s["rk_max_stretch_seen"] <= 1.003
    assert s["energies"]["spent"] > 0.0
    check_conservation(solver, s, speed)
    left = solver.mesh.X[:, 0] < 0.5 - 1e-9
    assert np.mean(solver.v[left, 0]) < 0.0 < np.mean(solver.v[~left, 0])
    # without the limit the same bar only rings: nothing spent, stretch above the limit
    _, plain = run(speed)
    assert plain.summary["spent_points"] == 0 and plain.summary["rk_max_stretch_seen"] > 1.003


def test_crushed_points_are_spent_by_the_jacobian_limit():
    speed = 30.0
    solver, result = run(speed, spent_min_jacobian=0.998)
    s = result.summary
    assert s["status"] == "completed" and s["spent_points"] > 0
    assert s["rk_min_jacobian_seen"] >= 0.998
    check_conservation(solver, s, speed)


def test_spend_false_keeps_every_point():
    solver, result = run(30.0, spend=False, spent_min_jacobian=0.995)
    s = result.summary
    assert s["spent_points"] == 0 and s["energies"]["spent"] == 0.0 and s["rk_min_jacobian_seen"] == np.inf


def _unit_cell_tables(X, cells):
    """Pure RK rows (R = 1, s = 1.01: on this regular grid the cells' own trilinear rows) of every cell."""
    from fecrk.meshfree import rk
    points = np.arange(cells.shape[0], dtype=np.int64)
    T = rk.build_rk_tables(X, rk.nodal_spacing(X, cells), hex_rk.cell_centroids(cells, X), 1.01)
    return hex_rk.build_point_tables(cells, X, points, np.ones(points.size), T), points


def test_kernel_spends_inverted_point_and_others_are_unchanged():
    """Two cells, one mirrored (det F = -1): rk_forces fails on it, rk_forces_spending spends it and
    gives the other cell exactly the forces it gets alone."""
    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [2, 1, 1], [2, 1, 1])
    X, cells = md.X, md.cells.astype(np.int64)
    tables, points = _unit_cell_tables(X, cells)
    x = X.copy()
    right = X[:, 0] > 1.5
    x[right, 0] = -2.0                     # the right cell's outer face pushed back through its inner one
    x[:, 0] *= 1.001                       # a small stretch: stress in the left cell
    v = np.zeros_like(X)
    nc = cells.shape[0]

    def state():
        return (np.zeros((nc, 6)), np.zeros((nc, 1)), np.full(nc, LinearElastic(RHO, E, NU).wave_modulus()),
                np.zeros(nc), np.ones(nc), np.zeros((nc, 13)))
    mat = LinearElastic(RHO, E, NU)
    mats = (np.zeros(nc, dtype=np.int64), np.array([mat.kind]), mat.params[None, :], np.array([RHO]))
    controls = (1e-7, 0.1, 0.0, 0.0, False)
    f_fail = np.zeros_like(X)
    out = hex_rk.rk_forces(points, np.arange(nc), (cells, x, v), tables, state(), mats, controls, f_fail,
                           hex_rk.make_rk_scratch())
    bad = out[5]
    assert out[6] == hex_rk.FAIL_RK_JACOBIAN and bad >= 0
    flags = np.zeros(nc)
    f_spend = np.zeros_like(X)
    out = hex_rk.rk_forces_spending(points, np.arange(nc), (cells, x, v), tables, state(), mats, controls, f_spend,
                                    hex_rk.make_rk_scratch(), True, flags, (0.0, np.inf))
    assert out[6] == hex_rk.FAIL_NONE and out[7] == 1 and flags[bad] == 1.0 and flags.sum() == 1.0
    good = np.array([p for p in points if p != bad])
    f_alone = np.zeros_like(X)
    out_alone = hex_rk.rk_forces(good, good, (cells, x, v), tables, state(), mats, controls, f_alone,
                                 hex_rk.make_rk_scratch())
    np.testing.assert_array_equal(f_spend, f_alone)
    assert out[3] == out_alone[3] and out[0] == out_alone[0]


@pytest.mark.parametrize("simd", [True, False])
def test_kernel_spend_limits(simd):
    """One cell held at a homogeneous F (v = 0): spent when det F < 0.05 or the largest stretch > 4, never
    otherwise; the kernel returns det F and the stretch of a point it keeps."""
    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [1, 1, 1])
    X, cells = md.X, md.cells.astype(np.int64)
    tables, points = _unit_cell_tables(X, cells)
    mat = LinearElastic(RHO, E, NU)
    mats = (np.zeros(1, dtype=np.int64), np.array([mat.kind]), mat.params[None, :], np.array([RHO]))
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    for F, spent in ((np.diag([5.0, 1, 1]), True),          # stretch 5 > 4
                     (rot @ np.diag([3.0, 1, 1]), False),   # stretch 3, rotated
                     (np.diag([0.04, 1, 1]), True),         # det F 0.04 < 0.05
                     (np.diag([0.06, 1.5, 1]), False),
                     (np.diag([-1.0, 1, 1]), True)):        # inverted
        flags = np.zeros(1)
        state = (np.zeros((1, 6)), np.zeros((1, 1)), np.full(1, mat.wave_modulus()), np.zeros(1), np.ones(1),
                 np.zeros((1, 13)))
        force = np.zeros_like(X)
        out = hex_rk.rk_forces_spending(points, np.arange(1), (cells, X @ F.T, np.zeros_like(X)), tables, state,
                                        mats, (1e-7, 0.1, 0.0, 0.0, False), force, hex_rk.make_rk_scratch(), simd,
                                        flags, (0.05, 4.0))
        assert out[6] == hex_rk.FAIL_NONE
        assert (out[7] == 1) == spent and (flags[0] == 1.0) == spent
        if spent:
            assert not force.any() and out[3] == np.inf
        else:
            assert out[8] == pytest.approx(np.linalg.det(F), rel=1e-12)
            assert out[9] == pytest.approx(np.max(np.linalg.svd(F, compute_uv=False)), rel=1e-9)


def test_free_particles_get_a_contact_thickness_and_nothing_else_changes():
    """The torn bar with a contact whose master (the bar's x = 0 end) no slave reaches: with
    particle_thickness = 0.5 the nodes freed by spending (every cell spent) become slaves of thickness half
    their mean spacing, the other slaves keep 0, and the motion is bit for bit that of the bar without it."""
    speed = -30.0
    solver0, _ = run(speed, spent_max_stretch=1.003)
    md, model = colliding_blocks(speed)
    quads = md.boundary_facet_quads()
    end = np.abs(md.X[quads].mean(axis=1)[:, 0]) < 1e-12
    middle = np.flatnonzero(np.abs(md.X[:, 0] - 0.5) < 0.2)
    model.add_contact(middle[:3], quads[end], particle_thickness=0.5)
    opts = dict(t_end=1.0e-3, method="rk", progress_interval=None, hourglass=0.05, bulk_linear=0.0,
                bulk_quadratic=0.0, spent_max_stretch=1.003)
    solver = ExplicitSolver(model, SolverOptions(**opts))
    s = solver.run().summary
    assert s["status"] == "completed" and s["spent_points"] > 0
    np.testing.assert_array_equal(solver.v, solver0.v)
    rk_family = next(c for c in solver.contributors if c.name == "hex-rk")
    contact = next(c for c in solver.contributors if c.name == "contact")
    free = np.flatnonzero(rk_family.free_particles())
    assert free.size > 0
    pair = contact.pairs[0]
    assert set(free) <= set(pair.slaves) and set(middle[:3]) <= set(pair.slaves)
    h = rk_family.node_h.mean(axis=1)
    thick = dict(zip(pair.slaves.tolist(), pair.thick.tolist()))
    assert all(thick[n] == 0.5 * h[n] for n in free)
    assert all(thick[n] == 0.0 for n in pair.slaves if n not in set(free))
