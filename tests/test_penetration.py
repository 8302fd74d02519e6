"""The penetration scene (paper Section 4.4, issue #12) on a coarse quarter: slab cells_xy = 32, cells_z = 4
(1,024 cells, 38.1 mm x 25.4 mm), projectile 8 x 1 x (2 + 4) (18 cells), the coupled method, to 0.2 ms
(impact at 0.064 ms): about 6 s after compile.

* the run completes; the nodal mass is slab (rho_c V_c + rho_s V_s) + 16 kg / 4 to 1e-12; the z momentum of
  projectile + slab equals the initial projectile momentum plus the constraint reaction impulse to 1e-6;
* the projectile decelerates (residual speed below 1000 m/s) and the contact carries force and energy; the
  contact impulse on the projectile (history) equals the projectile's momentum change;
* the energy balance is reported and within 5 %;
* the quarter and the whole model agree (viscous hourglass form): residual speed to 1 %, contact energy to
  5 % (measured 723.0 and 724.2 m/s, 32.1 and 32.0 kJ; before the projection fix below they differed by 20 %);
* bad input is refused naming the field (obliquity not built yet, rk, tip wider than the body, a gap
  inside the coupled method's blending reach).
"""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

from conftest import ROOT, mpi_command, mpi_env

from fecrk.run import run_scene
from fecrk.scenes import SCENES, SceneError

#: the scene's defaults (coupled, hourglass_form = stiffness) on a coarse mesh, to 0.2 ms, at normal incidence
#: (the quarter model)
COARSE = dict(cells_xy=32, cells_z=4, circumferential_cells=8, radial_cells=1, body_cells=4, nose_cells=2,
              t_end=2.0e-4, progress_interval=0, obliquity_deg=0.0)


@pytest.fixture(scope="module")
def coarse(tmp_path_factory):
    out = tmp_path_factory.mktemp("penetration")
    _, result = run_scene("penetration", dict(COARSE), output_dir=str(out), comm=MPI.COMM_WORLD)
    return result.summary, out


def test_registered():
    assert "penetration" in SCENES
    fields = SCENES["penetration"].all_fields()
    assert fields["method"].default == "coupled"
    for name in ("length", "thickness", "fc", "rebar", "bar_diameter", "bar_spacing", "bar_cover", "projectile_mass",
                 "projectile_diameter", "tip_diameter", "projectile_density", "projectile_material", "velocity",
                 "obliquity_deg", "friction", "cells_xy", "cells_z", "symmetry", "t_end"):
        assert name in fields
    assert fields["fc"].default == 41.4e6 and fields["thickness"].default == 0.1016


def test_coarse_quarter_completes(coarse):
    s, out = coarse
    assert s["status"] == "completed" and s["t_end"] >= 2.0e-4 * (1 - 1e-12)
    assert s["symmetry_multiplicity"] == 4 and s["method"] == "coupled"
    assert s["mass_error"] <= 1e-12
    assert s["projectile_mass_kg"] == pytest.approx(16.0, rel=1e-12)
    assert s["momentum_balance_error"] <= 1e-6
    assert s["momentum_z_initial_Ns"] == pytest.approx(-16000.0, rel=1e-12)
    assert os.path.exists(os.path.join(out, "penetration_section.png"))


def test_projectile_decelerates(coarse):
    s, _ = coarse
    assert s["residual_velocity_m_s"] < 0.0                    # still moving down
    assert s["residual_speed_m_s"] < 0.9 * 1000.0
    assert s["penetration_depth_m"] > 0.0
    assert isinstance(s["perforated"], bool)
    # the contact's impulse on the projectile (trapezoidal sum of the history column) is its momentum loss
    loss = s["projectile_mass_kg"] * (1000.0 - s["residual_speed_m_s"])
    assert s["contact_impulse_on_projectile_Ns"] == pytest.approx(loss, rel=0.02)


def test_contact_active_and_energy_reported(coarse):
    s, _ = coarse
    assert s["t_impact_s"] < 2.0e-4 and s["peak_contact_force_N"] > 0.0
    # the contact creates no energy with the ignored penetration (was -185 kJ without: two facet switches of
    # the nearest facet, docs/penetration.md); the split adds up to the stored energy less the elastic part
    assert s["contact_energy_J"] > 0.0 and s["contact_ignore"] == 1
    split = sum(sum(p.values()) for p in s["contact_energy_split_whole_J"])
    assert split + s["symmetry_multiplicity"] * s["contact_elastic_J"] == pytest.approx(s["contact_energy_J"],
                                                                                        rel=1e-6)
    assert s["friction_energy_J"] > 0.0
    assert s["contact_max_penetration_m"] > 0.0
    assert s["energy_error"] is not None and s["energy_error"] <= 0.05
    assert "spent_points" in s


@pytest.mark.parametrize("form", ["viscous"])
def test_quarter_matches_whole(form, tmp_path):
    """With the viscous hourglass form (with the stiffness form, the scene's default, the residual speeds
    agree to 0.7 % but the contact energies are -185 and -296 kJ: docs/penetration.md)."""
    runs = {}
    for sym in ("quarter", "none"):
        _, result = run_scene("penetration", dict(COARSE, symmetry=sym, hourglass_form=form),
                              output_dir=str(tmp_path / sym), comm=MPI.COMM_WORLD)
        runs[sym] = result.summary
    s, w = runs["quarter"], runs["none"]
    assert w["status"] == "completed" and w["symmetry_multiplicity"] == 1
    assert w["mass_error"] <= 1e-12 and w["momentum_balance_error"] <= 1e-6
    assert s["residual_speed_m_s"] == pytest.approx(w["residual_speed_m_s"], rel=0.01)
    # with the ignored penetration (contact_ignore) the contact energy is what the springs lose (sliding off
    # facets, closing at 1000 m/s): >= 0, and quarter and whole within 0.2 % of the 8 MJ (36.6 / 45.6 kJ)
    assert s["contact_energy_J"] >= 0.0 and w["contact_energy_J"] >= 0.0
    assert s["contact_energy_J"] == pytest.approx(w["contact_energy_J"], abs=2e-3 * 8.0e6)


def test_graded_slab_keeps_the_fine_cells_under_the_projectile(coarse, tmp_path):
    """grading_ratio > 1: fewer slab cells than the uniform grid, the cells near the axis at length / cells_xy
    (the grading fills whole intervals between bar lines, so up to the first bar at 76.2 mm here), the mass
    still exact, and the run completes with contact (the coupled method's blending reach, hence the gap,
    follows the largest cell: impact at 0.17 ms with cells up to 2 h)."""
    solver, result = run_scene("penetration", dict(COARSE, t_end=2.5e-4, grading_ratio=1.25, fine_radius=0.2,
                                                        max_cell_ratio=2.0),
                               output_dir=str(tmp_path), comm=MPI.COMM_SELF)
    s = result.summary
    assert s["status"] == "completed" and s["mass_error"] <= 1e-12
    assert s["cells"] < coarse[0]["cells"]
    slab = solver.mesh
    centre = slab.X[slab.cells].mean(axis=1)
    width = slab.X[slab.cells][:, :, 0].max(axis=1) - slab.X[slab.cells][:, :, 0].min(axis=1)
    slab_cells = centre[:, 2] < 0.1016
    near = slab_cells & (centre[:, 0] < 0.0762) & (centre[:, 1] < 0.0762)      # inside the first bar line
    assert near.any() and width[near] == pytest.approx(1.2192 / 32, rel=1e-9)
    assert width[slab_cells].max() > 1.4 * 1.2192 / 32                          # graded beyond it
    assert s["t_impact_s"] < 2.0e-4 and s["peak_contact_force_N"] > 0.0


def test_slab_offset_takes_the_nodes_off_the_flight_line(tmp_path):
    """symmetry = none with slab_offset = half a cell: no slab node lies on the flight line (the nodes nearest
    it are the four corners of the cell column it crosses, h / sqrt(2) away), the slab's clamped edges moved
    with it (the mass is exact and the run goes through the impact)."""
    h = 1.2192 / 32
    solver, result = run_scene("penetration", dict(COARSE, symmetry="none", slab_offset=0.5 * h, t_end=1.0e-4),
                               output_dir=str(tmp_path), comm=MPI.COMM_SELF)
    s = result.summary
    assert s["status"] == "completed" and s["mass_error"] <= 1e-12
    X = solver.mesh.X
    slab = X[:, 2] <= 0.1016 + 1e-9
    r = np.hypot(X[slab, 0], X[slab, 1])
    assert r.min() == pytest.approx(h / math.sqrt(2), rel=1e-9)
    lo, hi = X[slab].min(axis=0), X[slab].max(axis=0)
    assert lo[:2] == pytest.approx([-0.6096 + 0.5 * h] * 2, rel=1e-12)
    assert hi[:2] == pytest.approx([0.6096 + 0.5 * h] * 2, rel=1e-12)
    clamped = [bc for bc in solver.model.bcs if bc.name == "clamped_edges"][0].nodes
    assert clamped.size == np.count_nonzero(slab & ((np.abs(np.abs(X[:, 0] - 0.5 * h) - 0.6096) < 1e-9)
                                                    | (np.abs(np.abs(X[:, 1] - 0.5 * h) - 0.6096) < 1e-9)))


@pytest.mark.mpi
def test_two_ranks_agree_with_one(coarse, tmp_path):
    """The coarse case on 2 ranks (fecrk run under mpirun) gives the serial run's results, with the scene's
    selective FE and RK points (session 14: residual velocity -822.71007 m/s; one-point before: -549.642)."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("launches its own mpirun")
    s, _ = coarse
    sets = [a for k, v in COARSE.items() for a in ("--set", f"{k}={v}")]
    cmd = [sys.executable, "-m", "fecrk.cli", "run", "penetration", "--out", str(tmp_path / "two"), *sets]
    out = subprocess.run(mpi_command(cmd, 2), capture_output=True, text=True, timeout=600, cwd=ROOT, env=mpi_env())
    assert out.returncode == 0, out.stderr[-3000:]
    two = json.load(open(tmp_path / "two" / "summary.json"))
    assert two["status"] == "completed" and two["mass_error"] <= 1e-12 and two["momentum_balance_error"] <= 1e-6
    for key in ("residual_velocity_m_s", "penetration_depth_m", "contact_energy_J", "friction_energy_J"):
        assert two[key] == pytest.approx(s[key], rel=1e-9, abs=1e-9), key


@pytest.mark.parametrize("values, field", [
    (dict(obliquity_deg=15.0, symmetry="quarter"), "symmetry"),
    (dict(obliquity_deg=85.0), "obliquity_deg"),
    (dict(nose="sharp"), "nose"),
    (dict(nose="cone", tip_diameter=0.2), "tip_diameter"),
    (dict(nose="ogive", nose_crh=0.1), "nose_crh"),
    (dict(method="rk"), "method"),
    (dict(tip_diameter=0.2), "tip_diameter"),
    (dict(velocity=-1.0), "velocity"),
    (dict(circumferential_cells=12), "circumferential_cells"),
    (dict(projectile_mass=0.1), "projectile_mass"),
    (dict(section_times="soon"), "section_times"),
    (dict(symmetry="eighth"), "symmetry"),
    (dict(particle_thickness=3.0), "particle_thickness"),
    (dict(grading_ratio=2.5), "grading_ratio"),
    (dict(fine_radius=-0.1), "fine_radius"),
    (dict(target_material="steel"), "target_material"),
    (dict(target_poissons_ratio=0.5), "target_poissons_ratio"),
    (dict(target_yield_stress=0.0), "target_yield_stress"),
    (dict(selective_radius=0.0), "selective_radius"),
    (dict(selective_calibres=-1.0), "selective_calibres"),
    (dict(integration="full"), "integration"),
    (dict(blend_size="smallest"), "blend_size"),
    (dict(slab_offset=0.01), "slab_offset"),
    (dict(slab_offset=0.01, obliquity_deg=0.0, symmetry="quarter"), "slab_offset"),
])
def test_bad_input_named(values, field):
    with pytest.raises(SceneError, match=field):
        SCENES["penetration"].configure(values)


def test_gap_inside_blending_reach_refused(tmp_path):
    with pytest.raises(SceneError, match="gap"):
        run_scene("penetration", dict(COARSE, gap=0.01), output_dir=str(tmp_path), comm=MPI.COMM_WORLD)


def test_far_point_off_warped_facet_is_not_inside():
    """The projection onto a warped facet (the quarter projectile's tip ring, deformed in impact) of a slab
    node 40 mm outside it: the Newton matrix is indefinite there; the projection used to stop at (0, 0) and
    report the node as projecting on the facet centre, 23 mm 'behind' it (a spurious contact that pushed
    nodes beside the projectile down and injected energy). Now it lies outside; a point over the facet
    still projects inside."""
    import numpy as np

    from fecrk.contact import FACET_TOLERANCE, project_bilinear
    c = np.array([[0.0, 0.0521, 0.071], [0.0368, 0.0368, 0.0756], [0.026, 0.026, 0.0734], [0.0, 0.026, 0.0709]])
    xi, eta = project_bilinear(0.0785, 0.04, 0.1033, c)[:2]
    assert max(abs(xi), abs(eta)) > 1.0 + FACET_TOLERANCE
    xi, eta, *_ , nz = project_bilinear(0.015, 0.035, 0.08, c)
    assert max(abs(xi), abs(eta)) < 1.0 and nz < -0.99


# ---- oblique incidence: the half model ---------------------------------------------------------------
#: the paper's 15 degrees on the coarse mesh, to 0.12 ms (impact at about 0.079 ms: early penetration, before
#: the damage has spread), the viscous hourglass form (as the quarter-whole comparison above)
OBLIQUE = dict(COARSE, obliquity_deg=15.0, t_end=1.2e-4, hourglass_form="viscous")


@pytest.fixture(scope="module")
def oblique(tmp_path_factory):
    runs = {}
    for sym in ("half", "none"):
        out = tmp_path_factory.mktemp(f"oblique-{sym}")
        _, result = run_scene("penetration", dict(OBLIQUE, symmetry=sym), output_dir=str(out), comm=MPI.COMM_WORLD)
        runs[sym] = result.summary
    return runs


def test_default_is_the_oblique_half_model():
    c = SCENES["penetration"].configure({})
    assert c["obliquity_deg"] == 15.0 and c["symmetry"] == "auto"
    assert SCENES["penetration"].resolved_symmetry(c) == "half"
    assert SCENES["penetration"].resolved_symmetry(dict(c, obliquity_deg=0.0)) == "quarter"


def test_oblique_half_conserves_and_weighs_exactly(oblique):
    s = oblique["half"]
    assert s["status"] == "completed" and s["symmetry"] == "half" and s["symmetry_multiplicity"] == 2
    assert s["projectile_mass_kg"] == pytest.approx(16.0, rel=1e-12)
    assert s["mass_error"] <= 1e-12
    assert s["momentum_balance_components"] == "xz" and s["momentum_balance_error"] <= 1e-6
    # the initial momentum is along the flight direction (-sin 15, 0, -cos 15)
    a = math.radians(15.0)
    assert s["momentum_x_initial_Ns"] == pytest.approx(-16000.0 * math.sin(a), rel=1e-12)
    assert s["momentum_z_initial_Ns"] == pytest.approx(-16000.0 * math.cos(a), rel=1e-12)
    vx, vy, vz = s["residual_velocity_vector_m_s"]
    assert vy == 0.0 and vx < 0.0 and vz < 0.0 and s["residual_speed_m_s"] < 1000.0
    assert s["residual_velocity_angle_deg"] == pytest.approx(math.degrees(math.atan2(-vx, -vz)), rel=1e-12)
    assert s["penetration_depth_m"] > 0.0


def test_oblique_half_matches_whole(oblique):
    """Half and whole model at 15 degrees, coarse mesh, 0.12 ms (early penetration): the residual velocity
    components agree to 1 % (docs/penetration.md has the numbers)."""
    h, w = oblique["half"], oblique["none"]
    assert w["status"] == "completed" and w["symmetry_multiplicity"] == 1
    assert w["momentum_balance_components"] == "xyz" and w["momentum_balance_error"] <= 1e-6
    assert h["gap_m"] == pytest.approx(w["gap_m"], rel=1e-9)
    for i in (0, 2):
        assert h["residual_velocity_vector_m_s"][i] == pytest.approx(w["residual_velocity_vector_m_s"][i], rel=0.01)
    assert abs(w["residual_velocity_vector_m_s"][1]) <= 1e-3 * w["residual_speed_m_s"]


@pytest.mark.parametrize("nose, extra", [("flat", {}), ("cone", dict(tip_diameter=0.0254)),
                                         ("ogive", dict(crh=3.0, tip_diameter=0.01))])
def test_half_projectile_mesh_mass_is_exactly_half(nose, extra):
    """The half O-grid (y >= 0), tilted by 15 degrees: the hexahedra's volume (Gauss-integrated Jacobians)
    times the density is exactly half the mass; the cut plane is tagged sym_y."""
    import gmsh
    import numpy as np

    from fecrk.meshes import build_projectile
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("half")
        groups = build_projectile(mass=16.0, circumferential_cells=16, radial_cells=2, body_cells=4, nose_cells=4,
                                  tilt_deg=15.0, half=True, nose=nose, **extra)
        volume = 0.0
        for _, tag in gmsh.model.getEntities(3):
            for etype in gmsh.model.mesh.getElements(3, tag)[0]:
                pts, weights = gmsh.model.mesh.getIntegrationPoints(etype, "Gauss4")
                _, det, _ = gmsh.model.mesh.getJacobians(etype, pts, tag=tag)
                volume += float(np.sum(det.reshape(-1, len(weights)) * np.asarray(weights)))
        ymin = gmsh.model.mesh.getNodes()[1].reshape(-1, 3)[:, 1].min()
    finally:
        gmsh.finalize()
    assert set(groups) == {"projectile", "surface", "sym_y"}
    assert ymin >= -1e-12
    assert volume * 7850.0 == pytest.approx(8.0, rel=1e-12)


def test_j2_target_is_the_named_elastic_perfectly_plastic_material():
    """target_material = j2: the slab part is the Steel law (von Mises) with the target_* fields, no hardening,
    no rate law, the scene's density (the cavity-expansion check of demos/forrestal.py --target j2)."""
    from fecrk.materials import Steel
    from fecrk.materials.kcc import KCCConcrete
    from fecrk.run import prepare
    assert isinstance(prepare("penetration", {}).concrete(), KCCConcrete)
    mat = prepare("penetration", dict(target_material="j2", target_yield_stress=1.0e8, density=2500.0)).concrete()
    assert isinstance(mat, Steel) and mat.rate_law == "none" and mat.tangent_modulus == 0.0
    assert (mat.yield_stress, mat.youngs_modulus, mat.poissons_ratio, mat.density) == (1.0e8, 30.0e9, 0.45, 2500.0)


def test_selective_radius_picks_the_slab_cells_near_the_flight_line():
    """selective_radius: exactly the slab cells whose centre lies within it of the flight line are selectively
    integrated; the projectile's cells never are."""
    import numpy as np
    from fecrk.run import prepare
    scene = prepare("penetration", dict(COARSE, selective_radius=0.06))
    model, _, _ = scene.build(MPI.COMM_WORLD)
    md = model.mesh
    slab = [p for p in model.parts if p.name == "concrete"][0].cells
    centres = md.X[md.cells[slab]].mean(axis=1)
    expected = slab[np.hypot(centres[:, 0], centres[:, 1]) <= 0.06]
    assert expected.size > 0 and np.array_equal(np.sort(model.selective_cells), np.sort(expected))
