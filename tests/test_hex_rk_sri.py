"""Selectively integrated RK / coupled points (fecrk.elements.hex_rk_sri, ``rk_integration = selective``).

Checked against what defines them: every Gauss row reproduces linear fields (values and derivatives) for any
support and R; with FE rows (R = 0) the kernel is the FE selective cell (fecrk.elements.hex_sri) written
total-Lagrangian, to round-off; the assembled stiffness of an RK block has exactly the six rigid modes free
(the one-point RK points without hourglass control have many more); the stable-step estimate stays on the
safe side of the assembled eigenvalue; in the solver, the punched cube needs no hourglass control, a coupled
run's Gauss points survive a restart, and two ranks give the serial history.

Run: .venv/bin/python -m pytest -q tests/test_hex_rk_sri.py
"""
import numpy as np
import pytest

from fecrk.elements import hex_fe, hex_ops, hex_rk, hex_rk_sri, hex_sri
from fecrk.meshfree import rk
from kernel_reference import random_cell, rel
from test_hex_rk import MAT, controls, hex_grid, make_materials, make_state, point_tables, warp


def gauss_tables(X, cells, points, support, R=1.0):
    """Eight Gauss rows per point: RK rows at the reference Gauss points blended with the FE rows."""
    sites = hex_rk_sri.gauss_sites(cells, X, points)[0]
    if support is None:                   # pure FE rows: empty RK rows
        T = (np.zeros(sites.shape[0] + 1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 3)))
        R = 0.0
    else:
        T = rk.build_rk_tables(X, rk.nodal_spacing(X, cells), sites, support)
        T = (T.offsets, T.nodes, T.psi, T.dpsi_dX)
    return hex_rk_sri.build_gauss_tables(cells, X, points, R, T)


def gauss_arrays(num_cells, stress0=None, lam_mu=None):
    g_stress = np.zeros((num_cells, 8, 6))
    if stress0 is not None:
        g_stress[:] = stress0
    return (np.arange(num_cells, dtype=np.int64), g_stress, np.zeros((num_cells, 8, 1)),
            np.full((num_cells, 8), MAT.wave_modulus()))


def sri_loop(points, geometry, tables, state, gauss, dt, force, spend=False):
    out = hex_rk_sri.rk_selective_forces(points, np.arange(points.size, dtype=np.int64), geometry, tables, state,
                                         gauss, make_materials(state[0].shape[0]), controls(dt), force,
                                         np.empty(hex_rk_sri.SCRATCH_SIZE),
                                         np.zeros(state[0].shape[0]) if spend else np.zeros(0), (0.05, 4.0))
    return out


@pytest.mark.parametrize("support,R", [(1.01, 1.0), (2.0, 1.0), (2.0, 0.3), (None, 0.0)])
def test_every_gauss_row_reproduces_linear_fields(support, R):
    X, cells = hex_grid(4, jitter=0.4, seed=3)
    points = np.arange(len(cells))
    off, nodes, psi, dpsi, w = gauss_tables(X, cells, points, support, R)
    sites, weights, _ = hex_rk_sri.gauss_sites(cells, X, points)
    assert off.size == 8 * points.size + 1 and np.array_equal(w, weights)
    worst = 0.0
    for r in range(8 * points.size):
        sl = slice(off[r], off[r + 1])
        worst = max(worst, abs(psi[sl].sum() - 1.0), np.abs(dpsi[sl].sum(axis=0)).max(),
                    np.abs(psi[sl] @ X[nodes[sl]] - sites[r]).max(), np.abs(X[nodes[sl]].T @ dpsi[sl] - np.eye(3)).max())
    assert worst < 1e-11
    # the weights are the reference volume of each cell, exactly as the trilinear map has it
    b = np.empty((8, 3))
    vols = [hex_ops.volume_gradients(np.ascontiguousarray(X[c]), b) for c in cells]
    np.testing.assert_allclose(weights.reshape(-1, 8).sum(axis=1), vols, rtol=1e-13)


def test_fe_rows_give_the_fe_selective_cell():
    """R = 0 rows in the total-Lagrangian kernel = hex_sri's updated-Lagrangian selective cell, to round-off:
    forces, the eight stresses, the cell mean and the work, on a distorted cell moving non-affinely."""
    rng = np.random.default_rng(11)
    X = random_cell(rng, 0.2)
    cells = np.arange(8, dtype=np.int64)[None, :]
    x = X + 0.05 * 0.01 * rng.standard_normal((8, 3))
    v = rng.standard_normal((8, 3))
    s0 = rng.standard_normal(6) * 1e6
    dt = 1e-6
    lam, mu = MAT.lame
    # hex_sri: its own state bundles
    st_a = make_state(1, s0)
    g_a = np.repeat(s0[None, None, :], 8, axis=1).copy()
    gauss_a = (np.zeros(1, dtype=np.int64), g_a, np.zeros((1, 8, 1)), np.full((1, 8), MAT.wave_modulus()),
               hex_sri.SHAPE_DERIVATIVES)
    f_a = np.zeros((8, 3))
    out_a = hex_sri.selective_forces(np.zeros(1, dtype=np.int64), (cells, x, v), st_a, gauss_a, make_materials(1),
                                     (dt, 0.0, 0.0), f_a, np.empty(hex_sri.SCRATCH_SIZE))
    # the RK family's selective kernel with FE rows
    tables = gauss_tables(X, cells, np.zeros(1, dtype=np.int64), None)
    st_b = make_state(1, s0)
    gauss_b = gauss_arrays(1, s0)
    f_b = np.zeros((8, 3))
    out_b = sri_loop(np.zeros(1, dtype=np.int64), (cells, x, v), tables, st_b, gauss_b, dt, f_b)
    assert out_a[6] == out_b[6] == hex_fe.FAIL_NONE
    assert rel(f_b, f_a) < 1e-9
    assert rel(gauss_b[1][0], g_a[0]) < 1e-9
    assert rel(st_b[0][0], st_a[0][0]) < 1e-9
    assert out_b[0] == pytest.approx(out_a[0], rel=1e-8)
    assert out_b[1] == 0.0                                    # no hourglass energy, ever
    assert st_b[3][0] == pytest.approx(st_a[3][0], rel=1e-12)  # the current volume
    assert lam > 0 and mu > 0


def block_stiffness(X, cells, tables, kernel, eps=1e-9):
    """The assembled stiffness (N/m) of all points of a block, column by column: one step of length 1 with
    v = e_j eps h, geometry at mid-step = X."""
    n = X.shape[0]
    nc = len(cells)
    points = np.arange(nc, dtype=np.int64)
    h = np.max(np.ptp(X, axis=0))
    K = np.empty((3 * n, 3 * n))
    for j in range(3 * n):
        v = np.zeros(3 * n)
        v[j] = eps * h
        v = v.reshape(n, 3)
        x = X + 0.5 * v
        f = np.zeros_like(X)
        state = make_state(nc)
        if kernel == "selective":
            out = sri_loop(points, (cells, x, v), tables, state, gauss_arrays(nc), 1.0, f)
        else:
            out = hex_rk.rk_forces(points, points, (cells, x, v), tables, state, make_materials(nc), controls(1.0),
                                   f, hex_rk.make_rk_scratch())
        assert out[6] == hex_fe.FAIL_NONE
        K[:, j] = f.ravel() / (eps * h)
    return 0.5 * (K + K.T)


@pytest.mark.parametrize("support,jitter", [(1.01, 0.0), (1.01, 0.4), (2.0, 0.4)])
def test_only_rigid_modes_are_free(support, jitter):
    """A free 3 x 3 x 3 block of RK points: eight Gauss rows leave exactly the six rigid modes at zero energy;
    one-point rows without hourglass control leave spurious ones (the hourglass modes at s = 1.01)."""
    X, cells = hex_grid(3, jitter=jitter, seed=8)
    points = np.arange(len(cells))
    K8 = block_stiffness(X, cells, gauss_tables(X, cells, points, support), "selective")
    K1 = block_stiffness(X, cells, point_tables(X, cells, points, support), "one-point")
    e8 = np.linalg.eigvalsh(K8)
    e1 = np.linalg.eigvalsh(K1)
    zero8 = int(np.sum(np.abs(e8) < 1e-7 * e8[-1]))
    zero1 = int(np.sum(np.abs(e1) < 1e-7 * e1[-1]))
    print(f"s = {support}, jitter {jitter}: zero modes 8 rows {zero8}, one row {zero1}; "
          f"smallest non-rigid eigenvalue / largest {e8[6] / e8[-1]:.2e}")
    assert zero8 == 6
    assert zero1 > 6
    assert e8[0] > -1e-7 * e8[-1]                             # positive semi-definite


def lumped_critical_dt(X, cells, K):
    vol = np.array([hex_ops.volume_gradients(np.ascontiguousarray(X[c]), np.empty((8, 3))) for c in cells])
    m = np.zeros(X.shape[0])
    for c, V in zip(cells, vol):
        np.add.at(m, c, MAT.density * V / 8.0)
    s = 1.0 / np.sqrt(np.repeat(m, 3))
    return 2.0 / np.sqrt(np.linalg.eigvalsh(K * s[:, None] * s[None, :])[-1])


@pytest.mark.parametrize("support,jitter", [(1.01, 0.0), (1.01, 0.4), (2.0, 0.4)])
def test_time_step_estimate_against_assembled_eigenvalue(support, jitter):
    """The point's step (row sums averaged over the eight Gauss rows) is below the assembled block's
    2 / omega_max (lumped mass) and not far: measured 1.18 (regular, s = 1.01), 1.35, 1.27 times below."""
    X, cells = hex_grid(3, jitter=jitter, seed=8)
    nc = len(cells)
    points = np.arange(nc, dtype=np.int64)
    tables = gauss_tables(X, cells, points, support)
    K = block_stiffness(X, cells, tables, "selective")
    out = sri_loop(points, (cells, X.copy(), np.zeros_like(X)), tables, make_state(nc), gauss_arrays(nc), 0.0,
                   np.zeros_like(X))
    ratio = lumped_critical_dt(X, cells, K) / out[3]
    print(f"s = {support}, jitter {jitter}: dt_crit / dt_estimate = {ratio:.3f}")
    assert 1.0 < ratio < 1.5


def test_degenerate_points_are_spent_not_fatal():
    """An inverted Gauss point stops the loop with FAIL_RK_JACOBIAN, or, when spending, is spent alone."""
    X, cells = hex_grid(3, seed=8)
    nc = len(cells)
    points = np.arange(nc, dtype=np.int64)
    tables = gauss_tables(X, cells, points, 1.01)
    x = X.copy()
    bad = 13                                      # the centre cell: turn it inside out through its centroid
    c = X[cells[bad]].mean(axis=0)
    x[cells[bad]] = c - 2.0 * (X[cells[bad]] - c)
    out = sri_loop(points, (cells, x, np.zeros_like(X)), tables, make_state(nc), gauss_arrays(nc), 1e-6,
                   np.zeros_like(X))
    assert out[6] == hex_rk.FAIL_RK_JACOBIAN and out[5] in set(range(nc))
    out = sri_loop(points, (cells, x, np.zeros_like(X)), tables, make_state(nc), gauss_arrays(nc), 1e-6,
                   np.zeros_like(X), spend=True)
    assert out[6] == hex_fe.FAIL_NONE and out[7] >= 1


def test_rigid_rotation_keeps_prestress_objective():
    """A large rigid rotation of a prestressed RK block: no strain, the stresses turn with it and the forces
    stay self-equilibrated (sum f = 0)."""
    X, cells = hex_grid(2, jitter=0.3, seed=1)
    nc = len(cells)
    points = np.arange(nc, dtype=np.int64)
    tables = gauss_tables(X, cells, points, 1.6)
    s0 = np.array([2.0, -1.0, 0.5, 0.3, 0.0, -0.2]) * 1e6
    theta = 0.3
    W = np.array([[0.0, -theta, 0.0], [theta, 0.0, 0.0], [0.0, 0.0, 0.0]])          # spin (rad/s), dt = 1 s
    # x_mid = X rotated by theta / 2, v = W x_mid: the Hughes-Winget rotation of the step is exactly
    # (I - W/2)^-1 (I + W/2), and so is the end-of-step map
    Q = np.linalg.solve(np.eye(3) - 0.5 * W, np.eye(3) + 0.5 * W)
    Qh = np.linalg.solve(np.eye(3) - 0.25 * W, np.eye(3) + 0.25 * W)
    x_mid = warp(X, 0.0) @ Qh.T
    v = x_mid @ W.T
    x = x_mid + 0.5 * v
    gauss = gauss_arrays(nc, s0)
    f = np.zeros_like(X)
    out = sri_loop(points, (cells, x, v), tables, make_state(nc, s0), gauss, 1.0, f)
    assert out[6] == hex_fe.FAIL_NONE
    S0 = np.array([[s0[0], s0[3], s0[5]], [s0[3], s0[1], s0[4]], [s0[5], s0[4], s0[2]]])
    S1 = Q @ S0 @ Q.T
    expect = np.array([S1[0, 0], S1[1, 1], S1[2, 2], S1[0, 1], S1[1, 2], S1[2, 0]])
    assert np.abs(gauss[1] - expect).max() < 1e-6 * np.abs(s0).max()
    assert np.abs(f.sum(axis=0)).max() < 1e-9 * np.abs(f).max()


# ---- in the solver ----------------------------------------------------------------------------------------

def _summary(scene, **fields):
    from fecrk.run import run_scene
    _, result = run_scene(scene, dict(progress_interval=0, **fields))
    return result.summary


def test_punched_cube_of_rk_points_needs_no_hourglass_control():
    """The Fig. 3 punch with every point RK (s = 1.01): one-point rows need the viscous control; eight Gauss
    rows, with none, keep the hourglass displacement below the controlled run's, store no hourglass energy
    and conserve energy."""
    controlled = _summary("hourglass-cube", cells=6, method="rk")
    selective = _summary("hourglass-cube", cells=6, method="rk", rk_integration="selective", hourglass=0.0)
    print(f"hourglass rms: one-point controlled {controlled['hourglass_rms_final']:.3e}, "
          f"selective free {selective['hourglass_rms_final']:.3e}; energy error {selective['energy_error']:.2e}")
    assert selective["hourglass_rms_final"] < 0.5 * controlled["hourglass_rms_final"]
    assert selective["hourglass_ratio"] == 0.0
    assert selective["energy_error"] < 1e-5
    assert selective["rk_rows_per_point"] == 8 and selective["rk_points"] == controlled["rk_points"] > 0


def test_restart_of_a_coupled_selective_run(tmp_path):
    """A coupled uuc run with selective RK points, stopped after its first conversions and resumed: the
    eight Gauss points of the converted cells come back from the checkpoint (the store grew after set-up),
    so the resumed run ends with the uninterrupted run's nodes bit for bit."""
    from fecrk.run import run_scene
    vals = dict(progress_interval=0, field_interval=0, rk_integration="selective", hourglass=0.0, cells=6)
    full_solver, full = run_scene("uuc", vals, output_dir=str(tmp_path / "full"))
    t_end = full.summary["t_end"]
    _, first = run_scene("uuc", dict(vals, t_end=0.7 * t_end), output_dir=str(tmp_path / "a"))
    assert 0 < first.summary["rk_points"]
    solver, second = run_scene("uuc", dict(vals, t_end=t_end), output_dir=str(tmp_path / "b"),
                               restart=str(tmp_path / "a" / "checkpoint"))
    assert second.summary["steps"] == full.summary["steps"]
    assert second.summary["rk_points"] == full.summary["rk_points"] > first.summary["rk_points"] - 1
    assert np.array_equal(solver.x, full_solver.x) and np.array_equal(solver.v, full_solver.v)


@pytest.mark.mpi
def test_two_ranks_give_the_serial_selective_rk_history(tmp_path):
    """mpirun -n 2 fecrk run hourglass-cube, every point RK with eight Gauss rows: the serial history."""
    from conftest import assert_same_history, serial_and_two_rank_histories
    args = ["run", "hourglass-cube", "--set", "cells=6", "--set", "method=rk", "--set", "rk_integration=selective",
            "--set", "hourglass=0", "--set", "t_end=4e-4", "--set", "progress_interval=0"]
    h1, h2 = serial_and_two_rank_histories(tmp_path, args)
    assert_same_history(h1, h2, ("time", "kinetic", "internal", "external_work", "hourglass_rms"), rtol=1e-9,
                        atol_scale=1e-12)


def test_gauss_state_grows_keeps_rows_and_restores():
    """The store's Gauss-point state: added cells start from their point state (all eight points), rows given
    earlier keep their values when the arrays grow, a checkpoint restores more cells than the set-up had, and
    one that lacks a set-up cell is refused naming the cause."""
    from fecrk.materials import LinearElastic
    from fecrk.state import GaussState, PointState

    class Part:
        def __init__(self, cells):
            self.cells = cells
            self.material = LinearElastic(2400.0, 30e9, 0.2)

    ps = PointState(50, [Part(np.arange(50))])
    ps.stress[:] = np.arange(300.0).reshape(50, 6)
    g = ps.gauss_points()
    assert g is ps.gauss_points() and g.cells.size == 0
    assert g.add([3, 7, 3]) == 2 and g.add([7]) == 0
    np.testing.assert_array_equal(g.stress[g.slot[7]], np.repeat(ps.stress[7][None, :], 8, axis=0))
    g.stress[g.slot[3], 2, 0] = -1.0
    g.add(np.arange(10, 40))                      # grows past its capacity: old rows keep their values
    assert g.stress[g.slot[3], 2, 0] == -1.0 and g.cells.size == 32
    saved = {k: np.array(v) for k, v in ps.arrays().items()}
    fresh = PointState(50, [Part(np.arange(50))])
    fresh.gauss_points().add([3])                 # a set-up cell; the checkpoint holds it and 31 more
    fresh.restore(saved)
    assert np.array_equal(fresh.gauss.cells, g.cells) and fresh.gauss.stress[fresh.gauss.slot[3], 2, 0] == -1.0
    other = PointState(50, [Part(np.arange(50))])
    other.gauss_points().add([45])
    with pytest.raises(ValueError, match="selectively integrated"):
        other.restore(saved)
