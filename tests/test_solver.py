"""Explicit FE solver: exact solutions, energy balance, hourglass control, stability detection."""
import json
import os

import numpy as np
import pytest
from mpi4py import MPI

from fecrk.io import read_history
from fecrk.run import prepare, run_scene
from fecrk.solver import SolverFailure

serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="serial reference case")


def wave_error(cells, method="fe", **extra):
    values = dict(cells=cells, method=method, progress_interval=0, **extra)
    solver, result = run_scene("wave-bar", values)
    return result.summary["l2_velocity_error"], result


def test_wave_bar_converges_at_second_order():
    """L2 error of the axial velocity against d'Alembert at three resolutions."""
    cells = [50, 100, 200]
    errors = [wave_error(n)[0] for n in cells]
    orders = [np.log(errors[i] / errors[i + 1]) / np.log(2) for i in range(2)]
    print(f"\nwave-bar fe: cells {cells} errors {errors} observed orders {orders}")
    assert errors[0] > errors[1] > errors[2]
    assert min(orders) > 1.7, orders
    assert errors[1] < 0.01


def test_wave_bar_energy_balance_is_exact_for_linear_elasticity():
    """With constant dt, central differences conserve v^- M v^+ / 2 + strain energy exactly."""
    err, result = wave_error(100, hourglass=0.1)
    assert result.summary["energy_error"] < 1e-6
    e = result.summary["energies"]
    assert e["external_work"] > 0 and abs(e["kinetic"] - e["internal"]) / e["internal"] < 0.05  # equipartition


def test_hourglass_cube_control_bounds_the_modes(tmp_path):
    """Without control the hourglass mode grows until a cell inverts; with it HG < 10% of IE."""
    with_dir, without_dir = str(tmp_path / "hg"), str(tmp_path / "nohg")
    solver, result = run_scene("hourglass-cube", {"progress_interval": 0}, output_dir=with_dir)
    s = result.summary
    assert s["status"] == "completed"
    assert 0 < s["hourglass_ratio"] < 0.10
    h = read_history(os.path.join(with_dir, "history.csv"))
    late = h["time"] > 0.05 * h["time"][-1]
    assert np.max(h["energy_error"][late]) < 0.005       # energy balance within 0.5% with control on
    with pytest.raises(SolverFailure, match="corner Jacobian|cell volume"):
        run_scene("hourglass-cube", {"progress_interval": 0, "hourglass": 0.0}, output_dir=without_dir)
    g = read_history(os.path.join(without_dir, "history.csv"))
    # Compare the hourglass content at the same times (dt differs slightly once the meshes differ)
    n = len(g["time"]) - 1
    controlled = np.interp(g["time"], h["time"], h["hourglass_rms"])
    ratio = g["hourglass_rms"][n - 1] / controlled[n - 1]
    early = g["hourglass_rms"][n // 4] / controlled[n // 4]
    print(f"\nhourglass rms without/with control: {early:.2f} at t = {g['time'][n // 4]:.3g} s, "
          f"{ratio:.2f} at t = {g['time'][n - 1]:.3g} s")
    assert ratio > 3.0 and ratio > 2 * early            # grows, relative to the controlled run
    summary = json.load(open(os.path.join(without_dir, "summary.json")))
    assert summary["status"] == "failed" and "cell" in summary["failure"]


def test_time_step_above_stable_limit_is_detected(tmp_path):
    """dt_fixed above the limit stops at once; dt_safety > 1 diverges and the energy check stops it."""
    out = str(tmp_path / "fixed")
    with pytest.raises(SolverFailure, match="exceeds the stable time step"):
        run_scene("wave-bar", {"cells": 50, "dt_fixed": 1e-5, "progress_interval": 0}, output_dir=out)
    assert os.path.exists(os.path.join(out, "summary.json"))
    out = str(tmp_path / "safety")
    with pytest.raises(SolverFailure, match="energy error|non-finite|cell volume|Jacobian"):
        run_scene("wave-bar", {"cells": 50, "dt_safety": 1.4, "travel": 0.9, "progress_interval": 0},
                  output_dir=out)
    h = read_history(os.path.join(out, "history.csv"))
    assert len(h["time"]) > 5                            # output so far is kept
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["status"] == "failed"


def test_restart_from_checkpoint_reproduces_the_uninterrupted_run(tmp_path):
    values = dict(cells=40, progress_interval=0, travel=0.8)
    full, full_result = run_scene("wave-bar", values, output_dir=str(tmp_path / "full"))
    t_half = 0.5 * full_result.summary["t_end"]
    first, _ = run_scene("wave-bar", dict(values, t_end=t_half), output_dir=str(tmp_path / "a"))
    second, result = run_scene("wave-bar", dict(values, t_end=full_result.summary["t_end"]),
                               output_dir=str(tmp_path / "b"), restart=str(tmp_path / "a" / "checkpoint"))
    assert second.step == full.step
    assert np.allclose(second.v, full.v, rtol=1e-12, atol=1e-15)
    assert np.isclose(result.summary["energies"]["internal"], full_result.summary["energies"]["internal"],
                      rtol=1e-12)


def test_max_steps_before_t_end_is_a_distinct_status_and_exit_code(tmp_path, capsys):
    """A run cut short by max_steps says so: status "max_steps" in the API and summary.json (it does not
    raise: benchmarks cap runs on purpose), exit code 4 from the CLI, and a checkpoint to continue from."""
    from fecrk import cli
    from fecrk.io import read_summary
    out = tmp_path / "capped"
    code = cli.main(["run", "wave-bar", "--out", str(out), "--set", "cells=40", "--set", "max_steps=5",
                     "--set", "progress_interval=0"])
    s = read_summary(out / "summary.json")
    assert code == cli.EXIT_STOPPED_EARLY == 4
    assert s["status"] == "max_steps" and s["steps"] == 5 and s["t_end"] < s["options"]["t_end"]
    assert s["failure"] is None and "max_steps = 5 reached" in s["stop_reason"]
    err = capsys.readouterr().err
    assert "stopped early" in err and "--restart" in err
    assert (out / "checkpoint" / "checkpoint.json").exists()
    # continuing with a larger cap reaches t_end
    solver, result = run_scene("wave-bar", dict(cells=40, progress_interval=0), output_dir=str(tmp_path / "rest"),
                               restart=str(out / "checkpoint"))
    assert result.status == "completed" and result.summary["stop_reason"] is None


def test_checkpoint_of_the_old_layout_is_refused_with_one_line(tmp_path):
    """A checkpoint written before the element-family redesign (no 'layout' in its metadata: arrays named
    state_*, the energies in a dict) cannot be continued: one line says why, before any step."""
    import json

    from fecrk.io import CheckpointError
    values = dict(cells=10, progress_interval=0)
    run_scene("wave-bar", values, output_dir=str(tmp_path / "a"))
    info_path = tmp_path / "a" / "checkpoint" / "checkpoint.json"
    info = json.loads(info_path.read_text())
    info["meta"] = dict(dt_prev=info["meta"]["dt_prev"], energy={"internal": 0.0}, e0=0.0, scene="wave-bar",
                        dt_stable=info["meta"]["dt_stable"])           # what fecrk wrote before
    info_path.write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match=r"older fecrk \(layout 1; this fecrk reads layout 3\)") as exc:
        run_scene("wave-bar", values, output_dir=str(tmp_path / "b"), restart=str(tmp_path / "a" / "checkpoint"))
    assert "\n" not in str(exc.value)
    info["meta"]["layout"] = 2                                         # before the K&C crack opening
    info_path.write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match=r"older fecrk \(layout 2; this fecrk reads layout 3\)"):
        run_scene("wave-bar", values, output_dir=str(tmp_path / "b"), restart=str(tmp_path / "a" / "checkpoint"))


@serial
def test_non_hexahedral_mesh_is_refused():
    import dolfinx.mesh
    from fecrk.mesh import MeshError, mesh_data
    tets = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2, dolfinx.mesh.CellType.tetrahedron)
    with pytest.raises(MeshError, match="hexahedral"):
        mesh_data(tets)


def test_bad_scene_input_names_the_field():
    from fecrk.scenes import SceneError
    for values, field in [({"poissons_ratio": 0.5, "lateral": "roller"}, "poissons_ratio"),
                          ({"poissons_ratio": 0.2}, "poissons_ratio"), ({"density": -1}, "density"),
                          ({"t_end": 0}, "t_end"), ({"colour": 1}, "colour"), ({"method": "sph"}, "method")]:
        with pytest.raises(SceneError, match=field):
            prepare("wave-bar", values)


def test_hourglass_control_of_rk_cells(tmp_path):
    """Section 2.5: the same viscous control on RK cells (8 vertices, exact volume) bounds the modes."""
    with_dir, without_dir = str(tmp_path / "hg"), str(tmp_path / "nohg")
    solver, result = run_scene("hourglass-cube", {"progress_interval": 0, "method": "rk"}, output_dir=with_dir)
    s = result.summary
    assert s["status"] == "completed" and s["rk_points"] > 0.5 * s["cells"]
    assert 0 < s["hourglass_ratio"] < 0.10
    with pytest.raises(SolverFailure, match="corner Jacobian|cell volume|det F"):
        run_scene("hourglass-cube", {"progress_interval": 0, "method": "rk", "hourglass": 0.0},
                  output_dir=without_dir)
    h = read_history(os.path.join(with_dir, "history.csv"))
    g = read_history(os.path.join(without_dir, "history.csv"))
    controlled = np.interp(g["time"], h["time"], h["hourglass_rms"])
    assert g["hourglass_rms"][-2] > 3.0 * controlled[-2]
