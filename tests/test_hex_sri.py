"""The selectively reduced hexahedron (fecrk.elements.hex_sri, ``integration = selective``).

Checked against what defines it: the 2 x 2 x 2 Gauss gradients reproduce linear fields, a uniform stress
gives the one-point cell's forces ``sigma dV/dx_I`` exactly, the element stiffness has exactly the six rigid
modes as zero-energy modes (the one-point cell without hourglass control has eighteen), the stiffness equals
a B-bar stiffness written independently in numpy, and the eight points' mean dilatation keeps the volumetric
stiffness of the one-point cell (no locking: one volumetric constraint per cell).

Run: .venv/bin/python -m pytest -q tests/test_hex_sri.py
"""
import numpy as np
import pytest

from fecrk.elements import hex_fe, hex_ops, hex_sri
from kernel_reference import CORNERS, LAM, MU, RHO, random_cell, rel, voigt


def sri_run(xe, v, stress0, dt, lam=LAM, mu=MU, bulk_quadratic=0.0, bulk_linear=0.0):
    """One selective kernel call on one elastic cell: (force (8, 3), Gauss stresses (8, 6), out, cell stress)."""
    cells = np.arange(8, dtype=np.int64)[None, :]
    st = (np.zeros((1, 6)), np.zeros((1, 1)), np.full(1, lam + 2 * mu), np.zeros(1), np.zeros(1), np.zeros((1, 13)))
    g_stress = np.repeat(np.asarray(stress0, float).reshape(1, 1, 6), 8, axis=1).copy()
    gauss = (np.zeros(1, dtype=np.int64), g_stress, np.zeros((1, 8, 1)), np.full((1, 8), lam + 2 * mu),
             hex_sri.SHAPE_DERIVATIVES)
    mats = (np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.array([[lam, mu]]), np.array([RHO]))
    f = np.zeros((8, 3))
    out = hex_sri.selective_forces(np.zeros(1, dtype=np.int64), (cells, xe, v), st, gauss, mats,
                                   (dt, bulk_quadratic, bulk_linear), f, np.empty(hex_sri.SCRATCH_SIZE))
    return f, g_stress[0], out, st[0][0]


def stiffness(xe, kernel="sri", eps=1e-9, lam=LAM, mu=MU):
    """The element stiffness (24 x 24, N/m) column by column: one small step with v = e_j eps, dt = 1."""
    size = np.max(np.ptp(xe, axis=0))
    K = np.empty((24, 24))
    for j in range(24):
        v = np.zeros(24)
        v[j] = eps * size
        v = v.reshape(8, 3)
        x1 = xe + 0.5 * v                    # mid-step geometry = xe
        if kernel == "sri":
            f = sri_run(x1, v, np.zeros(6), 1.0, lam=lam, mu=mu)[0]
        else:
            from kernel_reference import run
            f = run(x1, v, np.arange(8, dtype=np.int64)[None, :], np.zeros((1, 6)), 1.0, 0.0, lam=lam, mu=mu,
                    bulk_quadratic=0.0, bulk_linear=0.0)[0]
        K[:, j] = f.ravel() / (eps * size)
    return K


def bbar_stiffness(xe, lam=LAM, mu=MU):
    """B-bar (mean dilatation) stiffness of a trilinear hexahedron, straight from its definition."""
    g = CORNERS / np.sqrt(3.0)
    grads, dets = [], []
    for q in range(8):
        dN = np.array([[c[0] * (1 + c[1] * g[q, 1]) * (1 + c[2] * g[q, 2]),
                        c[1] * (1 + c[0] * g[q, 0]) * (1 + c[2] * g[q, 2]),
                        c[2] * (1 + c[0] * g[q, 0]) * (1 + c[1] * g[q, 1])] for c in CORNERS]) / 8.0
        J = xe.T @ dN
        grads.append(dN @ np.linalg.inv(J))
        dets.append(np.linalg.det(J))
    vol = sum(dets)
    mean_grad = sum(d * G for d, G in zip(dets, grads)) / vol            # (8, 3)
    bulk = lam + 2.0 * mu / 3.0
    K = np.zeros((24, 24))
    for G, d in zip(grads, dets):
        # strain (Voigt, engineering shear) of a nodal displacement: B (6, 24)
        B = np.zeros((6, 24))
        for n in range(8):
            a, b, c = G[n]
            B[:, 3 * n:3 * n + 3] = [[a, 0, 0], [0, b, 0], [0, 0, c], [b, a, 0], [0, c, b], [c, 0, a]]
        Bvol = np.zeros((6, 24))
        for n in range(8):
            Bvol[:3, 3 * n:3 * n + 3] = mean_grad[n] / 3.0
        Bdev = B.copy()
        tr = B[0] + B[1] + B[2]
        Bdev[:3] -= tr / 3.0
        Bbar = Bdev + Bvol
        D = np.diag([2 * mu] * 3 + [mu] * 3).astype(float)
        D[:3, :3] += lam
        K += d * Bbar.T @ D @ Bbar
    return K


def test_gauss_gradients_reproduce_linear_fields():
    rng = np.random.default_rng(3)
    xe = random_cell(rng, 0.2)
    grad = np.empty((8, 8, 3))
    det = np.empty(8)
    dmin = hex_sri.gauss_gradients(xe, hex_sri.SHAPE_DERIVATIVES, grad, det)
    assert dmin > 0.0
    A = rng.standard_normal((3, 3))
    u = xe @ A.T                                  # u = A x: grad u = A at every point
    for q in range(8):
        assert rel(u.T @ grad[q], A) < 1e-12
    b = np.empty((8, 3))
    vol = hex_ops.volume_gradients(xe, b)
    assert abs(det.sum() - vol) < 1e-13 * vol                  # 2x2x2 Gauss: the exact trilinear volume
    assert rel(np.einsum("q,qnj->nj", det, grad), b) < 1e-12   # int grad N_I dV = dV/dx_I


def test_uniform_stress_gives_the_one_point_forces():
    rng = np.random.default_rng(4)
    xe = random_cell(rng, 0.2)
    s = rng.standard_normal(6) * 1e6
    f, _, out, cell_stress = sri_run(xe, np.zeros((8, 3)), s, 0.0)
    assert out[6] == hex_fe.FAIL_NONE
    b = np.empty((8, 3))
    hex_ops.volume_gradients(xe, b)
    assert rel(f, b @ voigt(s)) < 1e-12
    assert rel(cell_stress, s) < 1e-14
    assert out[1] == 0.0                                          # no hourglass energy, ever


def test_linear_velocity_strains_every_point_alike():
    """A linear velocity field (patch test): the eight points get the same strain and stress increment."""
    rng = np.random.default_rng(5)
    xe = random_cell(rng, 0.2)
    L = rng.standard_normal((3, 3)) * 10.0
    dt = 1e-7
    v = xe @ L.T
    f, gs, out, _ = sri_run(xe + 0.5 * dt * v, v, np.zeros(6), dt)
    assert out[6] == hex_fe.FAIL_NONE
    assert np.max(np.abs(gs - gs[0])) < 1e-9 * np.max(np.abs(gs[0]))
    D = 0.5 * (L + L.T) * dt
    expected = LAM * np.trace(D) * np.eye(3) + 2 * MU * D
    assert rel(voigt(gs[0]), expected) < 1e-5                    # rotation and mid-step geometry: O(L dt)


@pytest.mark.parametrize("distortion", [0.0, 0.25])
def test_only_rigid_modes_are_free(distortion):
    """Eigenvalues of the stiffness: the selective cell has 6 zero modes, the one-point cell 18 (its 12
    hourglass modes need the hourglass control)."""
    rng = np.random.default_rng(6)
    xe = random_cell(rng, distortion)
    for kernel, zeros in (("sri", 6), ("one_point", 18)):
        K = stiffness(xe, kernel)
        ev = np.linalg.eigvalsh(0.5 * (K + K.T))
        assert np.sum(np.abs(ev) < 1e-5 * ev.max()) == zeros, (kernel, ev / ev.max())
        assert ev.min() > -1e-5 * ev.max()


def test_stiffness_is_the_bbar_stiffness():
    rng = np.random.default_rng(7)
    xe = random_cell(rng, 0.25)
    K = stiffness(xe, "sri")
    assert rel(K, bbar_stiffness(xe)) < 1e-5


def test_no_volumetric_locking():
    """One volumetric constraint per cell: raising lambda from 10 mu to 10^4 mu adds a rank-one stiffness
    (the mean dilatation), as in the one-point cell; a full 2 x 2 x 2 integration would add rank seven and
    lock a nearly incompressible flow."""
    rng = np.random.default_rng(8)
    xe = random_cell(rng, 0.2)
    mu = 1.0e9
    change = stiffness(xe, "sri", lam=1e4 * mu, mu=mu) - stiffness(xe, "sri", lam=10 * mu, mu=mu)
    sv = np.linalg.svd(change, compute_uv=False)
    assert np.sum(sv > 1e-6 * sv[0]) == 1, sv / sv[0]


# ---- in the solver ----------------------------------------------------------------------------------------

def _summary(scene, **fields):
    from fecrk.run import run_scene
    _, result = run_scene(scene, dict(progress_interval=0, **fields))
    return result.summary


def test_punched_cube_needs_no_hourglass_control():
    """The paper's Fig. 3 punch (hourglass-cube, 6 cells per side): without control the one-point cells'
    hourglass displacement grows tenfold; selective cells, with no control at all, keep it below the
    controlled one-point cells' (measured 2.9e-4 m against 1.06e-3 controlled and 9.7e-3 uncontrolled),
    store no hourglass energy and conserve energy as well."""
    controlled = _summary("hourglass-cube", cells=6)
    free = _summary("hourglass-cube", cells=6, hourglass=0.0, check_corners=False)
    selective = _summary("hourglass-cube", cells=6, integration="selective", hourglass=0.0)
    assert free["hourglass_rms_final"] > 5.0 * controlled["hourglass_rms_final"]
    assert selective["hourglass_rms_final"] < 0.5 * controlled["hourglass_rms_final"]
    assert selective["hourglass_ratio"] == 0.0
    assert selective["energy_error"] < 1e-5
    assert selective["selective_cells"] == 6 ** 3


def test_uniaxial_wave_is_the_one_point_wave():
    """A plane wave in the bar strains every cell uniformly in its cross-section (a velocity linear in each
    cell): the eight Gauss points see the one-point strain, so the selective bar runs the one-point bar's
    history to round-off (and the d'Alembert error with it)."""
    one = _summary("wave-bar", cells=40)
    sri = _summary("wave-bar", cells=40, integration="selective")
    assert sri["steps"] == one["steps"]
    assert np.isclose(sri["l2_velocity_error"], one["l2_velocity_error"], rtol=1e-8)
    assert np.isclose(sri["energy_error"], one["energy_error"], rtol=1e-6, atol=1e-12)


@pytest.mark.mpi
def test_two_ranks_give_the_serial_selective_history(tmp_path):
    """mpirun -n 2 fecrk run hourglass-cube with selective cells: the serial history to round-off."""
    from conftest import assert_same_history, serial_and_two_rank_histories
    args = ["run", "hourglass-cube", "--set", "cells=6", "--set", "integration=selective", "--set", "hourglass=0",
            "--set", "t_end=4e-4", "--set", "progress_interval=0"]
    h1, h2 = serial_and_two_rank_histories(tmp_path, args)
    assert_same_history(h1, h2, ("time", "kinetic", "internal", "external_work", "hourglass_rms"), rtol=1e-9,
                        atol_scale=1e-12)


def test_restart_continues_the_gauss_points_exactly(tmp_path):
    """The eight points' stresses are checkpointed: a run stopped and resumed ends with the uninterrupted
    run's nodes, bit for bit (the cell means alone would not do: they lose the points' differences)."""
    from fecrk.run import run_scene
    vals = dict(cells=6, integration="selective", hourglass=0.0, t_end=3e-4, progress_interval=0, field_interval=0)
    full_solver, full = run_scene("hourglass-cube", vals, output_dir=str(tmp_path / "full"))
    run_scene("hourglass-cube", dict(vals, t_end=1.5e-4), output_dir=str(tmp_path / "a"))
    solver, second = run_scene("hourglass-cube", vals, output_dir=str(tmp_path / "b"),
                               restart=str(tmp_path / "a" / "checkpoint"))
    assert second.summary["steps"] == full.summary["steps"]
    assert np.array_equal(solver.x, full_solver.x) and np.array_equal(solver.v, full_solver.v)
