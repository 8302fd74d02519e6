"""FE -> RK conversion: the blending field R, conservation at conversion, patch test across the ramp."""
import numpy as np
import pytest
from mpi4py import MPI

from fecrk.loads import fixed
from fecrk.materials import LinearElastic
from fecrk.mesh import box_mesh
from fecrk.model import Model
from fecrk.solver import ExplicitSolver, SolverOptions


def block(n=8, distort=0.0, seed=0):
    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [n, n, n])
    if distort:
        rng = np.random.default_rng(seed)
        inner = np.all((md.X > 1e-9) & (md.X < 1 - 1e-9), axis=1)
        md.X[inner] += distort / n * rng.uniform(-1, 1, (inner.sum(), 3))
    model = Model(md)
    model.add_part("block", LinearElastic(2400.0, 30e9, 0.2))
    return md, model


def test_forced_conversion_conserves_mass_momentum_and_energy():
    """Elastic impact on a clamped base; points convert once their pressure passes a threshold."""
    md, model = block(8)
    model.add_bc(fixed(md.nodes_on_box_face("zmin")))
    model.initial_velocity = lambda X: np.column_stack([0 * X[:, 0], 0 * X[:, 0], -2.0 * np.ones(len(X))])
    opts = dict(t_end=600e-6, method="coupled", trigger_variable="pressure", trigger_threshold=1.0e6,
                progress_interval=None, blend_inner=0.5, blend_outer=1.5, bulk_linear=0.0, bulk_quadratic=0.0,
                hourglass=0.1)
    solver = ExplicitSolver(model, SolverOptions(**opts))
    events = []
    rk = solver.contributor("hex-rk")
    original = rk.after_step
    s = solver

    def watched():
        e_before = list(s.ledger.totals)
        momentum = np.sum(s.mass[:, None] * s.v, axis=0)
        mass = s.mass.sum()
        converted = original()
        if converted:
            events.append((converted, mass, s.mass.sum(), momentum, np.sum(s.mass[:, None] * s.v, axis=0),
                           e_before, list(s.ledger.totals)))
        return converted
    rk.after_step = watched         # observe the family's conversions from outside
    result = solver.run()
    assert events, "the trigger never fired"
    assert result.summary["rk_points"] > 0 and result.summary["points_converted"] > 0
    for n, m0, m1, p0, p1, e0, e1 in events:
        assert m1 == m0                                  # lumped mass never recomputed: exact
        np.testing.assert_array_equal(p1, p0)            # velocities untouched: exact
        assert e1 == e0                                  # no energy moves at conversion
    assert np.all(np.diff([t for t, _ in result.summary["conversion_events"]]) > 0)
    R = solver.state.coupling
    assert np.all((R >= 0) & (R <= 1)) and np.any((R > 0) & (R < 1))   # a real transition zone
    assert np.all(R[rk.fe_only] == 0)                              # BC layer stays FE
    # conversions update R only near the newly triggered points: the result is still the ramp of the
    # distance to the nearest point ever triggered (the triggered set only grows, so max over time = now)
    centres = rk.centroids
    triggered = centres[solver.state.triggered > 0.0]
    d = np.min(np.linalg.norm(centres[:, None, :] - triggered[None, :, :], axis=2), axis=1)
    expected = np.clip((rk.d2 - d) / (rk.d2 - rk.d1), 0.0, 1.0)
    expected[rk.fe_only] = 0.0
    np.testing.assert_allclose(R, expected, rtol=0, atol=1e-12)
    assert len(result.summary["conversion_events"]) > 1              # several conversions, not one
    assert result.summary["energy_error"] < 1e-4        # the same balance as a pure FE run (2e-5)


def test_patch_test_across_a_transition_zone():
    """R = 0, 0 < R < 1 and R = 1 side by side on a distorted mesh: a linear field is exact everywhere."""
    md, model = block(6, distort=0.25, seed=4)
    A = np.array([[0.5, -0.2, 0.1], [0.3, 0.2, -0.4], [0.1, 0.0, -0.6]]) * 1e-3
    model.initial_velocity = lambda X: X @ A.T
    solver = ExplicitSolver(model, SolverOptions(t_end=1e-9, method="coupled", trigger_variable="pressure",
                                                 trigger_threshold=1e30, rk_support=1.6, max_steps=1,
                                                 bulk_linear=0.0, bulk_quadratic=0.0, progress_interval=None))
    # Impose a transition: R ramps with x across the block
    rk = solver.contributor("hex-rk")
    centres = rk.centroids
    solver.state.coupling[:] = np.clip((centres[:, 0] - 0.3) / 0.4, 0.0, 1.0)
    rk._rebuild()
    R = solver.state.coupling
    assert np.any(R == 0) and np.any(R == 1) and np.any((R > 0) & (R < 1))
    solver.run()
    lam, mu = model.parts[0].material.lame
    D = 0.5 * (A + A.T) * solver.dt_prev
    expect = np.array([lam * np.trace(D) + 2 * mu * D[0, 0], lam * np.trace(D) + 2 * mu * D[1, 1],
                       lam * np.trace(D) + 2 * mu * D[2, 2], 2 * mu * D[0, 1], 2 * mu * D[1, 2], 2 * mu * D[2, 0]])
    err = np.abs(solver.state.stress - expect).max() / np.abs(expect).max()
    print(f"\npatch test across R in [0, 1]: max relative stress error {err:.2e}")
    assert err < 1e-6   # strain of one step in mid-step geometry: exact up to the geometric update


def test_unknown_trigger_variable_is_refused():
    from fecrk.meshfree.coupling import CouplingError
    md, model = block(2)
    with pytest.raises(CouplingError, match="trigger_variable"):
        ExplicitSolver(model, SolverOptions(t_end=1e-6, method="coupled", trigger_variable="lambda"))


def _last_fields(out, names):
    import h5py
    with h5py.File(out / "fields.h5", "r") as f:
        keys = list(f["Function/velocity"].keys())
        last = keys[int(np.argmax([float(k.replace("_", ".")) for k in keys]))]
        return {n: f[f"Function/{n}"][last][:] for n in names}


def test_restart_of_a_coupled_run_with_conversions(tmp_path):
    """A coupled uuc run restarted after its first conversions reproduces the uninterrupted run to
    round-off: the final fields, the summary (conversion counters and events, energies, energy error)
    and every column of the final history row.

    Fails on the code of this commit: the conversion counters (points_converted, the conversion events)
    are not in the checkpoint, so the restarted run only counts the conversions after the restart.
    """
    from fecrk.io import read_history, read_summary
    from fecrk.run import run_scene
    values = dict(progress_interval=0)
    _, full_result = run_scene("uuc", values, output_dir=str(tmp_path / "full"))
    t_end = full_result.summary["t_end"]
    _, first = run_scene("uuc", dict(values, t_end=0.6 * t_end), output_dir=str(tmp_path / "a"))
    assert 0 < first.summary["rk_points"] < full_result.summary["rk_points"] + 1      # converted before the stop
    run_scene("uuc", dict(values, t_end=t_end), output_dir=str(tmp_path / "b"),
              restart=str(tmp_path / "a" / "checkpoint"))
    full = read_summary(tmp_path / "full" / "summary.json")
    again = read_summary(tmp_path / "b" / "summary.json")
    wrong = []

    def same(name, a, b, rtol=1e-10, atol=0.0):
        a, b = np.asarray(a, float), np.asarray(b, float)
        if a.shape != b.shape or not np.allclose(a, b, rtol=rtol, atol=atol):
            wrong.append(f"{name}: restarted {a.tolist()} vs uninterrupted {b.tolist()}")

    for key in ("steps", "t_end", "rk_points", "points_converted", "fe_layer_points"):
        same(f"summary {key}", again.get(key, np.nan), full.get(key, np.nan), rtol=1e-13)
    same("summary conversion_events", again["conversion_events"], full["conversion_events"], rtol=1e-13)
    same("summary energy_error", again["energy_error"], full["energy_error"], rtol=0, atol=1e-12)
    for key, value in full["energies"].items():
        atol = 1e-12 if key == "energy_error" else 1e-12 * abs(full["energies"]["external_work"])
        same(f"summary energies.{key}", again["energies"][key], value, atol=atol)
    h_full = read_history(tmp_path / "full" / "history.csv")
    h_again = read_history(tmp_path / "b" / "history.csv")
    assert list(h_again) == list(h_full)
    for col in h_full:
        same(f"history {col} (last row)", h_again[col][-1], h_full[col][-1],
             atol=1e-12 * max(np.abs(h_full[col]).max(), 1e-300))
    names = ("velocity", "displacement", "stress", "coupling", "triggered")
    f_full, f_again = _last_fields(tmp_path / "full", names), _last_fields(tmp_path / "b", names)
    for n in names:
        same(f"final field {n}", f_again[n], f_full[n], rtol=0, atol=1e-10 * max(np.abs(f_full[n]).max(), 1e-300))
    assert not wrong, "the restarted run differs from the uninterrupted one:\n  " + "\n  ".join(wrong)


def test_fired_points_matches_the_numpy_trigger_values():
    """The per-step trigger kernel fires exactly where the trigger value (RKPointSet._trigger_values'
    formulas) reaches the threshold: history column per part (-inf without one), pressure, von Mises."""
    from fecrk.meshfree import coupling
    rng = np.random.default_rng(4)
    n = 500
    stress = 1e6 * rng.standard_normal((n, 6))
    history = rng.random((n, 3)) * 2.0
    history[7, 1] = np.nan                                  # NaN never fires
    part = rng.integers(0, 2, n)
    part_column = np.array([1, -1])                         # part 1 lacks the variable
    candidates = np.sort(rng.choice(n, 300, replace=False)).astype(np.int64)
    candidates[0] = 7
    candidates.sort()
    out = np.empty_like(candidates)
    p = -(stress[:, 0] + stress[:, 1] + stress[:, 2]) / 3.0
    dev = stress[:, :3] + p[:, None]
    vm = np.sqrt(3.0 * (0.5 * np.sum(dev ** 2, axis=1) + np.sum(stress[:, 3:] ** 2, axis=1)))
    hist = np.where(part_column[part] >= 0, history[np.arange(n), np.maximum(part_column[part], 0)], -np.inf)
    for kind, values, threshold in ((coupling.TRIGGER_HISTORY, hist, 1.2), (coupling.TRIGGER_HISTORY, hist, -np.inf),
                                    (coupling.TRIGGER_PRESSURE, p, 3e5), (coupling.TRIGGER_VON_MISES, vm, 2.5e6)):
        count = coupling.fired_points(candidates, kind, part, part_column, history, stress, threshold, out)
        expected = candidates[values[candidates] >= threshold]
        assert count > 0
        np.testing.assert_array_equal(out[:count], expected)


def test_node_classes_kernel_matches_scatter_max_min():
    from fecrk.meshfree import coupling
    rng = np.random.default_rng(5)
    cells = rng.integers(0, 60, (40, 8)).astype(np.int64)
    R = np.where(rng.random(40) < 0.3, 1.0, np.where(rng.random(40) < 0.5, 0.0, rng.random(40)))
    rmax = np.zeros(70)
    rmin = np.ones(70)
    np.maximum.at(rmax, cells.ravel(), np.repeat(R, 8))
    np.minimum.at(rmin, cells.ravel(), np.repeat(R, 8))
    expected = np.full(70, coupling.NODE_COUPLED)
    expected[rmax == 0.0] = coupling.NODE_FE
    expected[rmin >= 1.0] = coupling.NODE_RK
    classes = np.empty(70, dtype=np.int64)
    coupling._node_classes_into(cells, R, np.empty(70), np.empty(70), classes)
    np.testing.assert_array_equal(classes, expected)
    assert set(classes[:60]) == {coupling.NODE_FE, coupling.NODE_COUPLED, coupling.NODE_RK}


def test_conversion_keeps_unchanged_rows_bit_for_bit():
    """After a coupled run with many conversions (each rebuilding only the rows of new points and of points
    whose R rose), the RK/coupled point tables equal those of one full rebuild exactly, and the row cache
    holds only the points at 0 < R < 1 that can still change (the coarse slab with the raw compression and
    viscous hourglass control: 13 conversions, 353 RK points, 19 of them spent, in about a second)."""
    from fecrk.meshfree.coupling import HexRK
    from fecrk.run import run_scene
    finish = HexRK.finish
    HexRK.finish = lambda self: None                      # keep the row cache past the end of the run
    try:
        solver, result = run_scene("slab-blast", dict(cells_xy=16, cells_z=4, compressive_band=False,
                                                      hourglass_form="viscous", progress_interval=0))
    finally:
        HexRK.finish = finish
    rk = solver.contributor("hex-rk")
    assert len(rk.conversion_events) > 5 and rk.points.size > 100 and result.summary["spent_points"] > 0
    incremental, rows, points = rk.tables, rk.rows.copy(), rk.points.copy()    # rows: points spent since stay out
    cached = rk._rk_cache[0]
    assert np.all((rk.R[cached] > 0.0) & (rk.R[cached] < 1.0))
    rk._rk_cache, rk._table_points = None, None          # as after a restart: every row built anew
    rk._rebuild()
    assert np.array_equal(rk.points, points)
    full = rk.tables
    offsets = incremental[0]
    index = np.concatenate([np.arange(offsets[r], offsets[r + 1]) for r in rows])
    assert np.array_equal(np.diff(full[0]), np.diff(offsets)[rows])
    for name, k in (("nodes", 1), ("psi", 2), ("dpsi_dX", 3)):
        assert incremental[k].dtype == full[k].dtype and np.array_equal(incremental[k][index], full[k]), name
    assert np.array_equal(incremental[4][rows], full[4])
    rk.finish()                                           # what a run does at its end: the cache goes
    assert rk._rk_cache is None and rk._node_tree is None and rk._centroid_tree is None
