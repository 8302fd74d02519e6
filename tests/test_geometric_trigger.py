"""The geometric conversion trigger (option ``geometric_trigger``): an FE point whose smallest corner Jacobian
ratio falls below the limit converts before its cell inverts (issues #11/#12)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from conftest import ROOT, mpi_command, mpi_env
from fecrk.mesh import box_mesh
from fecrk.meshfree.coupling import (TRIGGERED_GEOMETRIC, corner_jacobians_into, geometric_fired_points,
                                     min_corner_ratio)
from fecrk.options import OptionError
from fecrk.solver import ExplicitSolver, SolverFailure, SolverOptions
from geometric_trigger_case import DT, H, SIZE, SPEED, STEPS_TO_COLLAPSE, crush_model, crush_options

CASE = os.path.join(ROOT, "tests", "geometric_trigger_case.py")


def _ratios(md, x):
    ref = np.empty((md.num_cells, 8))
    corner_jacobians_into(md.cells, md.X, ref)
    inv = 1.0 / ref
    return np.array([min_corner_ratio(md.cells, x, inv, p) for p in range(md.num_cells)]), inv


def test_corner_ratio_is_det_F_of_an_affine_map_and_one_under_rotation():
    """Under x = F X every corner Jacobian scales by det F, on any (here distorted) mesh: the ratio is det F
    at every cell, 1 for a rotation, whatever the node ordering's sign."""
    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [3, 3, 3])
    rng = np.random.default_rng(3)
    inner = np.all((md.X > 1e-9) & (md.X < 1 - 1e-9), axis=1)
    md.X[inner] += 0.2 / 3 * rng.uniform(-1, 1, (inner.sum(), 3))
    F = np.array([[0.9, 0.3, 0.0], [-0.1, 0.7, 0.2], [0.05, 0.0, 0.6]])
    ratios, inv = _ratios(md, md.X @ F.T + 0.3)
    np.testing.assert_allclose(ratios, np.linalg.det(F), rtol=1e-12)
    c, s = np.cos(0.7), np.sin(0.7)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ratios, _ = _ratios(md, md.X @ rotation.T)
    np.testing.assert_allclose(ratios, 1.0, rtol=1e-12)
    # the kernel fires exactly below the limit, only in allowed parts; NaN fires
    x = md.X @ F.T
    x[md.cells[4, 0]] = np.nan
    candidates = np.arange(md.num_cells, dtype=np.int64)
    out = np.empty_like(candidates)
    part = np.zeros(md.num_cells, dtype=np.int64)
    part[10:] = 1
    n = geometric_fired_points(candidates, part, np.array([1, 1]), md.cells, x, inv, np.linalg.det(F) + 1e-9, out)
    assert n == md.num_cells
    n = geometric_fired_points(candidates, part, np.array([1, 1]), md.cells, x, inv, np.linalg.det(F) - 1e-9, out)
    assert sorted(out[:n]) == sorted(set(np.flatnonzero((md.cells == md.cells[4, 0]).any(axis=1))))
    n = geometric_fired_points(candidates, part, np.array([1, 0]), md.cells, x, inv, 1.0, out)
    assert n == 10


def test_crushed_cell_converts_before_it_inverts_and_stops_the_run_without():
    """A corner node shot along its cell's diagonal collapses that corner after STEPS_TO_COLLAPSE = 288.7
    steps (ratio 1 - sqrt(3) d / h). With the trigger off the run stops with the inversion message; with
    0.1 the point converts at the step where the ratio first falls below 0.1 (0.9 * 288.7 = 259.8 steps of
    travel) and the run reaches t_end (the converted point is spent later, its node flies on)."""
    _, model = crush_model(MPI.COMM_SELF)
    with pytest.raises(SolverFailure, match="corner Jacobian"):
        ExplicitSolver(model, crush_options(0.0)).run()
    md, model = crush_model(MPI.COMM_SELF)
    solver = ExplicitSolver(model, crush_options(0.1))
    result = solver.run()
    s = result.summary
    assert result.status == "completed"
    assert s["points_converted_geometric"] == 1 and s["points_converted"] == 1
    crushed = int(np.flatnonzero(solver.state.triggered == TRIGGERED_GEOMETRIC)[0])
    assert np.allclose(md.X[md.cells[crushed]].max(axis=0), 1.0)          # the cell of the shot node
    t_first = s["conversion_events"][0][0]
    assert t_first < STEPS_TO_COLLAPSE * DT
    # the node moves SPEED * DT a step (no resistance worth the name): it fires 260 or 261 steps in
    assert 0.9 * H / np.sqrt(3) / SPEED <= t_first <= 0.9 * H / np.sqrt(3) / SPEED + 2 * DT
    assert len(s["conversion_events"]) == 1


def test_smooth_compression_does_not_trigger():
    """A uniform compression to det F = 0.4 (every corner ratio 0.4) converts nothing at the limit 0.1;
    the same run converts every candidate once its ratio passes a limit of 0.5."""
    def run(limit):
        md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [2, 2, 2])
        from fecrk.materials import LinearElastic
        from fecrk.model import Model
        model = Model(md)
        model.add_part("block", LinearElastic(2400.0, 2.4e4, 0.2))
        model.initial_velocity = lambda X: np.column_stack([0 * X[:, 0], 0 * X[:, 0], -1000.0 * X[:, 2]])
        solver = ExplicitSolver(model, crush_options(limit, steps=600))      # 0.6 strain at 1000 1/s
        result = solver.run()
        ratios, _ = _ratios(md, solver.nodes.x)
        return result.summary, ratios
    s, ratios = run(0.1)
    assert s["points_converted"] == 0 and s["points_converted_geometric"] == 0
    np.testing.assert_allclose(ratios, 0.4, rtol=1e-3)      # the soft block barely resists
    s, _ = run(0.5)
    assert s["points_converted_geometric"] == 8 == s["points_converted"]
    assert s["conversion_events"][0][0] == pytest.approx(0.5e-3, abs=2 * DT)


def test_bad_geometric_trigger_is_refused():
    for value in (1.0, -0.1, float("nan"), True):
        with pytest.raises(OptionError, match=r"geometric_trigger = .* is outside the allowed range \[0, 1\)"):
            SolverOptions(t_end=1.0, geometric_trigger=value).validate()


def test_geometric_trigger_does_nothing_in_fe_and_rk():
    for method in ("fe", "rk"):
        _, model = crush_model(MPI.COMM_SELF)
        opts = crush_options(0.5, steps=50, method=method)
        s = ExplicitSolver(model, opts).run().summary
        assert "points_converted_geometric" not in s


def test_restart_keeps_the_geometric_flags(tmp_path):
    """Stopped after the conversion (300 steps) and restarted to 400 steps: the flags (store.triggered = 2),
    the counts and the conversion events equal the uninterrupted run's."""
    _, model = crush_model(MPI.COMM_SELF)
    full = ExplicitSolver(model, crush_options(0.1, output_dir=str(tmp_path / "full"))).run().summary
    _, model = crush_model(MPI.COMM_SELF)
    ExplicitSolver(model, crush_options(0.1, steps=300, output_dir=str(tmp_path / "a"))).run()
    _, model = crush_model(MPI.COMM_SELF)
    solver = ExplicitSolver(model, crush_options(0.1, output_dir=str(tmp_path / "b")))
    again = solver.run(restart_from=str(tmp_path / "a" / "checkpoint")).summary
    for key in ("steps", "points_converted", "points_converted_geometric", "rk_points", "spent_points"):
        assert again[key] == full[key], key
    assert again["conversion_events"] == full["conversion_events"]
    assert np.count_nonzero(solver.state.triggered == TRIGGERED_GEOMETRIC) == 1


def test_two_ranks_give_the_serial_counts():
    """Two corners shot into a 4 x 4 x 4 block: the same conversions on one and on two ranks."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("launches its own mpirun")
    runs = []
    for ranks in (1, 2):
        out = subprocess.run(mpi_command([sys.executable, CASE], ranks), capture_output=True, text=True,
                             timeout=300, cwd=ROOT, env=mpi_env())
        assert out.returncode == 0, out.stderr
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    serial, parallel = runs
    assert parallel["ranks"] == 2
    assert serial["status"] == "completed" and serial["points_converted_geometric"] == 2
    for key in ("status", "steps", "points_converted", "points_converted_geometric", "rk_points", "spent_points"):
        assert parallel[key] == serial[key], key
    np.testing.assert_allclose(np.array(parallel["conversion_events"]), np.array(serial["conversion_events"]),
                               rtol=1e-12)


def test_a_spent_point_stays_out_of_the_fe_list_at_later_conversions():
    """A spent point (R > 0) is in neither family after a later rebuild of the lists. It used to return to
    the FE list: FE integrated it again, its damage trigger fired at every step (a conversion event a step)
    and its crushed cell stopped the medium penetration mesh at the FE corner check (docs/penetration.md)."""
    _, model = crush_model(MPI.COMM_SELF, cells=3)
    solver = ExplicitSolver(model, crush_options(0.1, steps=1))
    rk = solver.contributor("hex-rk")
    R = solver.state.coupling
    R[:4] = 1.0
    rk._rebuild()
    solver.state.spent[2] = 1.0            # as _spend_degenerate leaves it
    R[10] = 0.5                            # a later conversion elsewhere
    rk._rebuild()
    fe, points = set(solver.state.fe_points.tolist()), set(rk.points.tolist())
    assert 2 not in fe and 2 not in points
    assert points == {0, 1, 3, 10} and fe == set(range(27)) - {0, 1, 2, 3, 10}


def test_fe_layer_cell_is_spent_at_the_trigger_instead_of_stopping_the_run():
    """The shot cell made FE layer (a constraint on its inner corner, which every cell of the 2 x 2 x 2 block
    shares, so no cell may convert): without spending the run stops at the corner check; with it the cell
    is spent when its ratio falls below 0.1 (the step the trigger would have converted it at), its stress
    energy goes to spent, and the run reaches t_end with mass and the energy balance kept."""
    from fecrk.loads import fixed

    def layered():
        md, model = crush_model(MPI.COMM_SELF)
        centre = np.flatnonzero(np.all(np.abs(md.X - 0.5 * SIZE) < 1e-9, axis=1))
        model.add_bc(fixed(centre, "xyz", "centre"))
        return md, model
    _, model = layered()
    with pytest.raises(SolverFailure, match="corner Jacobian"):
        ExplicitSolver(model, crush_options(0.1, spend=False)).run()
    md, model = layered()
    solver = ExplicitSolver(model, crush_options(0.1))
    s = solver.run().summary
    assert s["status"] == "completed" and s["fe_layer_points"] == 8
    assert s["fe_layer_spent"] == 1 and s["spent_points"] == 1 and s["points_converted"] == 0
    crushed = int(np.flatnonzero(solver.state.spent)[0])
    assert np.allclose(md.X[md.cells[crushed]].max(axis=0), 1.0)          # the cell of the shot node
    assert crushed not in set(solver.state.fe_points.tolist())
    assert not solver.state.stress[crushed].any()
    rk = solver.contributor("hex-rk")
    t_spent = rk.fe_layer_spent_events[0][0]
    assert 0.9 * H / np.sqrt(3) / SPEED <= t_spent <= 0.9 * H / np.sqrt(3) / SPEED + 2 * DT
    assert abs(solver.mass.sum() - 2400.0 * SIZE ** 3) <= 1e-12 * 2400.0
    assert s["energy_error"] < 1e-2


def test_fe_layer_cell_torn_past_the_stretch_limit_is_spent():
    """The same FE-layer block with its corner node pulled outward along the diagonal: no corner collapses,
    but the cell's largest principal stretch passes spent_max_stretch = 1.1 and the cell is spent then;
    with the limit at 4 (the default) nothing is spent in the same run."""
    from fecrk.loads import fixed

    def pulled():
        md, model = crush_model(MPI.COMM_SELF)
        inward = model.initial_velocity
        model.initial_velocity = lambda X: -inward(X)
        centre = np.flatnonzero(np.all(np.abs(md.X - 0.5 * SIZE) < 1e-9, axis=1))
        model.add_bc(fixed(centre, "xyz", "centre"))
        return md, model
    md, model = pulled()
    solver = ExplicitSolver(model, crush_options(0.1, spent_max_stretch=1.1))
    s = solver.run().summary
    assert s["status"] == "completed" and s["fe_layer_spent"] == 1 and s["points_converted"] == 0
    crushed = int(np.flatnonzero(solver.state.spent)[0])
    assert np.allclose(md.X[md.cells[crushed]].max(axis=0), 1.0)
    _, model = pulled()
    s = ExplicitSolver(model, crush_options(0.1)).run().summary
    assert s["status"] == "completed" and s["fe_layer_spent"] == 0 and s["spent_points"] == 0
