"""Spherical cavity expansion (scene ``cavity``): the octant shell mesh, Hill's solution, and the solver against both.

The scene is the quasi-static check under the penetration scene's J2 target: the pressure a cavity needs to
grow, with no contact and no free surface. Checked: the cubed-sphere mesh (exact sphere radii, nodes on the
symmetry planes, positive cells, the shell's volume); Hill's curve (its inverse, its limit, the incompressible
closed form); the elastic compliance against Lame's thick sphere; the elastic-plastic pressure against Hill's
at a / a0 = 1.1 and 1.2; and the same answer on two ranks.

Run: .venv/bin/python -m pytest -q tests/test_cavity.py
"""
import math

import numpy as np
import pytest
from mpi4py import MPI

from fecrk.penetration_formulas import cavity_pressure_factor, hill_cavity_pressure, hill_cavity_radius_ratio

E, NU, Y = 30.0e9, 0.45, 136.0e6
QUICK = dict(cells=4, progress_interval=0, field_interval=0)


def shell_mesh(radius, outer, cells):
    import gmsh

    from fecrk import dolfinx_compat as compat
    from fecrk.mesh import mesh_data
    from fecrk.meshes.cavity import build_cavity
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("cavity")
        build_cavity(radius, outer, cells)
        msh, ct, ft = compat.mesh_from_gmsh(MPI.COMM_SELF, gmsh.model, 0, 3)
    finally:
        gmsh.finalize()
    return mesh_data(msh, ft, ct)


def hex_volume(x):
    """Exact trilinear hexahedron volume (m^3) by 2x2x2 Gauss quadrature of det J."""
    g = 1.0 / math.sqrt(3.0)
    signs = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                      [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    total = 0.0
    for p in signs * g:
        dN = np.empty((8, 3))
        for a in range(8):
            s = signs[a]
            f = 1 + s * p
            dN[a] = 0.125 * s * np.array([f[1] * f[2], f[0] * f[2], f[0] * f[1]])
        total += np.linalg.det(x.T @ dN)
    return total


def test_cubed_sphere_octant_mesh():
    """Every node on its layer's sphere, the plane nodes on the planes to round-off, every cell right-handed,
    and the cells fill the octant shell: the faceted volume converges to (pi / 6)(b^3 - a^3) at second order."""
    a, b = 0.01, 0.05
    errors = []
    for cells in (4, 8):
        md = shell_mesh(a, b, cells)
        r = np.linalg.norm(md.X, axis=1)
        assert r.min() == pytest.approx(a, rel=1e-12) and r.max() == pytest.approx(b, rel=1e-12)
        assert np.all(md.X > -1e-15)
        layers = np.unique(np.round(r, 12))
        assert np.allclose(r, layers[np.argmin(np.abs(r[:, None] - layers[None, :]), axis=1)], rtol=1e-12)
        assert md.num_cells == 3 * cells * cells * (layers.size - 1)
        vols = np.array([hex_volume(md.X[c]) for c in md.cells])
        assert vols.min() > 0
        errors.append(abs(vols.sum() / (math.pi / 6 * (b ** 3 - a ** 3)) - 1))
    assert errors[0] < 0.02 and 3.5 < errors[0] / errors[1] < 4.5      # faceting error ~ h^2


def test_hill_curve():
    """Hill's curve: the radius ratio inverts the pressure; the limit is A Y; at nu = 1/2 it is Hill's
    incompressible closed form 2Y/3 (1 + ln(2E / 3Y (1 - (a0 / a)^3))); elastic below 2Y/3."""
    limit = cavity_pressure_factor(E, NU, Y) * Y
    assert limit == pytest.approx(534.5e6, rel=1e-3)
    for ratio in (1.0005, 1.01, 1.1, 1.5, 3.0):
        p = hill_cavity_pressure(ratio, E, NU, Y)
        assert hill_cavity_radius_ratio(p, E, NU, Y) == pytest.approx(ratio, rel=1e-12)
        assert p < limit
    assert hill_cavity_radius_ratio(limit, E, NU, Y) == math.inf
    assert hill_cavity_pressure(1e6, E, NU, Y) == pytest.approx(limit, rel=1e-9)
    ratio = 1.3
    exact = 2 * Y / 3 * (1 + math.log(2 * E / (3 * Y) * (1 - ratio ** -3)))
    assert hill_cavity_pressure(ratio, E, 0.5, Y) == pytest.approx(exact, rel=1e-12)
    G = E / (2 * (1 + NU))
    assert hill_cavity_pressure(1.001, E, NU, Y) == pytest.approx(4 * G * 0.001, rel=1e-12)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    from fecrk.run import run_scene
    return run_scene("cavity", QUICK, output_dir=str(tmp_path_factory.mktemp("cavity")))


def test_one_point_cells_meet_lame_and_hill(quick_run):
    """One-point FE cells (the default), 4 cells per patch edge, 1 ms ramp to 0.97 A Y: the elastic compliance
    is Lame's to 1 %, the pressure for a / a0 = 1.1 and 1.2 is Hill's to 4 % (measured 1.021, 1.028: the
    elastic-plastic cells are, if anything, stiff), energy is kept and the ramp is quasi-static."""
    _, result = quick_run
    s = result.summary
    assert s["status"] == "completed"
    assert s["elastic_compliance_over_lame"] == pytest.approx(1.0, abs=0.01)
    for key in ("1.1", "1.2"):
        assert 1.0 <= s["pressure_over_hill"][key] < 1.04
    assert s["radius_ratio_end"] > 1.3
    assert s["kinetic_to_internal_end"] < 0.03
    assert s["energy_error"] < 1e-4


def test_fixed_outer_sphere_is_stiffer(tmp_path, quick_run):
    """outer = fixed forces the cavity's volume into the shell: Lame's fixed-outer compliance (to 1 %), and a
    plastic pressure above the free shell's (the stiffening K (a^3 - a0^3) / b^3 grows with the expansion)."""
    from fecrk.run import run_scene
    _, result = run_scene("cavity", dict(QUICK, outer="fixed"), output_dir=str(tmp_path))
    s, free = result.summary, quick_run[1].summary
    assert s["elastic_compliance_over_lame"] == pytest.approx(1.0, abs=0.01)
    assert s["pressure_over_hill"]["1.2"] > free["pressure_over_hill"]["1.2"] + 0.005
    assert s["radius_ratio_end"] < free["radius_ratio_end"]


RK = dict(QUICK, method="rk", rk_integration="selective", hourglass=0.0)


def test_rk_points_follow_lame_in_the_elastic_range(tmp_path):
    """Every cell off the symmetry planes an RK point with eight Gauss rows, elastic range (0.15 A Y, below
    2Y/3): the compliance is Lame's to 8 % (measured 1.060 at 4 cells, 1.030 at 6: softer than the FE cells'
    0.999, because on this curved mesh the axis-aligned box supports at s = 1.01 hold 33-41 nodes, so the
    points are not the FE cells, as they are on an axis-aligned regular grid)."""
    from fecrk.run import run_scene
    _, result = run_scene("cavity", dict(RK, pressure_ratio=0.15), output_dir=str(tmp_path))
    s = result.summary
    assert s["status"] == "completed" and s["rk_points"] > 0
    assert 1.0 < s["elastic_compliance_over_lame"] < 1.08
    assert s["energy_error"] < 1e-6


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="RK points on the loaded cavity fold at a / a0 = 1.09-1.14 (FE cells reach "
                   "1.64): the node at the cubed-sphere's three-cell vertex lags its neighbours (14.6 against 20.8 "
                   "um already in the elastic range, the RK field there 17.8 um: the nodal values are not the "
                   "surface) and the follower pressure on the nodal facets deepens the dimple under plastic flow; "
                   "see docs/penetration.md, session 15")
def test_rk_points_expand_the_cavity_as_far_as_fe_cells(tmp_path):
    from fecrk.run import run_scene
    _, result = run_scene("cavity", RK, output_dir=str(tmp_path))
    assert result.summary["status"] == "completed"
    assert result.summary["pressure_over_hill"]["1.2"] < 1.05


def test_kcc_cavity_pressure_against_forrestal(tmp_path):
    """K&C concrete of 58.4 MPa (the Forrestal demo's; rate effects off), the ramp to 1.2 S f'c = 633 MPa:
    Forrestal's S f'c (528 MPa, the quasi-static resistance his formula fits to data) expands the cavity only
    to a / a0 < 1.1, and the pressure at a / a0 = 1.1 is 1.0-1.15 S f'c (measured 1.05 at 6 cells; the
    plateau lies near 1.35 S f'c): K&C resists cavity expansion more than the concrete of Forrestal's data."""
    from fecrk.penetration_formulas import forrestal_s
    from fecrk.run import run_scene
    _, result = run_scene("cavity", dict(QUICK, material="kcc", pressure_ratio=1.2), output_dir=str(tmp_path))
    s = result.summary
    s_fc = forrestal_s(58.4e6) * 58.4e6
    assert s["reference_pressure_Pa"] == pytest.approx(s_fc, rel=1e-12)
    assert 1.0 < s["pressure_at_radius_ratio_Pa"]["1.1"] / s_fc < 1.15
    assert s["energy_error"] < 1e-3


def test_bad_input_is_refused():
    from fecrk.run import prepare
    from fecrk.scenes import SceneError
    with pytest.raises(SceneError, match="pressure_ratio"):
        prepare("cavity", dict(pressure_ratio=1.2))
    with pytest.raises(SceneError, match="pressure_ratio"):
        prepare("cavity", dict(material="kcc", pressure_ratio=6.0))
    with pytest.raises(SceneError, match="t_end"):
        prepare("cavity", dict(t_end=2e-3))
    with pytest.raises(SceneError, match="outer"):
        prepare("cavity", dict(outer="rollers"))


@pytest.mark.mpi
def test_two_ranks_give_the_serial_cavity(tmp_path):
    """mpirun -n 2 fecrk run cavity: the serial history of the cavity radius to round-off."""
    from conftest import assert_same_history, serial_and_two_rank_histories
    args = ["run", "cavity", "--set", "cells=3", "--set", "ramp_time=4e-4", "--set", "progress_interval=0"]
    h1, h2 = serial_and_two_rank_histories(tmp_path, args)
    assert_same_history(h1, h2, ("time", "cavity_radius", "internal", "kinetic"), rtol=1e-9, atol_scale=1e-12)


def test_restart_keeps_the_whole_curve(tmp_path, quick_run):
    """Stopped half way and resumed from the checkpoint into the same folder (the README's way): the summary's
    comparison uses the whole history: the final radius is the uninterrupted run's to the bit, the compliance and
    the pressures over Hill's to 1e-3 (the first part's rows are sampled at its own, shorter, history interval)."""
    from fecrk.run import run_scene
    _, full = quick_run
    run_scene("cavity", dict(QUICK, t_end=5e-4), output_dir=str(tmp_path))
    _, second = run_scene("cavity", QUICK, output_dir=str(tmp_path), restart=str(tmp_path / "checkpoint"))
    assert second.summary["radius_ratio_end"] == full.summary["radius_ratio_end"]
    assert second.summary["elastic_compliance_over_lame"] == pytest.approx(full.summary["elastic_compliance_over_lame"],
                                                                           rel=1e-3)
    assert second.summary["pressure_over_hill"].keys() == full.summary["pressure_over_hill"].keys()
    for key, value in full.summary["pressure_over_hill"].items():
        assert second.summary["pressure_over_hill"][key] == pytest.approx(value, rel=1e-3)
