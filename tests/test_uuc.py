"""Scene uuc (paper Section 4.1): unconfined uniaxial compression of a K&C concrete cube.

method fe (set explicitly): the peak load against f'c times the area (exactly for frictionless ends,
where the stress is homogeneous; with the paper's fixed ends the platen restraint raises it),
softening past the peak, the damage delta at and after the peak, the quasi-static kinetic/internal
energy ratio, the coupling trigger delta >= 1.995, symmetry (quarter vs whole cube) and input
validation.

method coupled (the default, the paper's Fig. 8): the peak is the fe run's (no point converts before
it), conversions start past the peak and only at points whose own delta reached 1.995 (their
neighbours and blended points are told apart), R never decreases, the snapshots and conversion.png.
"""
import os

import numpy as np
import pytest
from mpi4py import MPI

from fecrk import io
from fecrk.materials.kcc import KCCConcrete
from fecrk.materials.pointdriver import run_path, summarize
from fecrk.run import prepare, run_scene
from fecrk.scenes import SceneError, get_scene
from fecrk.scenes.uuc import TRIGGER_DELTA

FC = 39.9e6
SIDE = 0.15
AREA = SIDE ** 2
#: Load level of the stiffness checks, as a fraction of f'c: the single-point K&C uniaxial path first
#: yields at 0.45 f'c (test_stiffness_level_is_elastic), so the cube is elastic here
ELASTIC_LEVEL = 0.3


def elastic_constants():
    m = KCCConcrete.from_fc(FC)
    E, nu = m.youngs_modulus, m.poisson_ratio
    return E, E * (1 - nu) / ((1 + nu) * (1 - 2 * nu))       # Young's and the P-wave (constrained) modulus


def secant_stiffness(out):
    """Secant axial stiffness of the cube, K L / (E A), at the deflection u* where a homogeneous elastic
    cube carries ELASTIC_LEVEL f'c A (load interpolated between history rows; the deflection is the
    prescribed one, exact)."""
    E, _ = elastic_constants()
    h = io.read_history(os.path.join(out, "history.csv"))
    u = ELASTIC_LEVEL * FC / E * SIDE
    return float(np.interp(u, h["deflection"], h["axial_load"])) * SIDE / (E * AREA * u)


def _run(tmp_path_factory, name, **values):
    out = str(tmp_path_factory.mktemp(name))
    values.setdefault("progress_interval", 0)
    _, result = run_scene("uuc", values, output_dir=out, comm=MPI.COMM_WORLD)
    return result.summary, out


@pytest.fixture(scope="module")
def fixed_run(tmp_path_factory):
    """The default run with method fe: paper BCs, quarter model, 8 cells per side."""
    return _run(tmp_path_factory, "uuc_fixed", method="fe")


@pytest.fixture(scope="module")
def frictionless_run(tmp_path_factory):
    return _run(tmp_path_factory, "uuc_frictionless", ends="frictionless", method="fe")


@pytest.fixture(scope="module")
def coupled_run(tmp_path_factory):
    """The default run (method coupled): (solver, summary, output directory)."""
    out = str(tmp_path_factory.mktemp("uuc_coupled"))
    solver, result = run_scene("uuc", {"progress_interval": 0}, output_dir=out, comm=MPI.COMM_WORLD)
    return solver, result.summary, out


# ---- validation -----------------------------------------------------------------------------------
@pytest.mark.parametrize("values, field", [
    ({"fc": -1}, "fc"),
    ({"fc": 1e9}, "fc"),
    ({"cells": 0}, "cells"),
    ({"cells": 7}, "cells"),                      # odd with the quarter model
    ({"symmetry": "half"}, "symmetry"),
    ({"ends": "glued"}, "ends"),
    ({"loading_rate": 0}, "loading_rate"),
    ({"mass_scaling": 0.5}, "mass_scaling"),
    ({"ramp_time": 1.0}, "ramp_time"),            # the ramp alone would pass final_strain
    ({"final_strain": -0.01}, "final_strain"),
    ({"side": "big"}, "side"),
    ({"bogus": 1}, "bogus"),
    ({"snapshots": "0.5, 2"}, "snapshots"),       # multiples of the peak deflection are >= 1
    ({"snapshots": "peak"}, "snapshots"),
    ({"method": "xfem"}, "method"),
])
def test_bad_input_names_the_field(values, field):
    with pytest.raises(SceneError, match=field):
        prepare("uuc", values)


def test_defaults_and_derived_time():
    scene = prepare("uuc", {})
    c = scene.config
    assert c["method"] == "coupled" and c["symmetry"] == "quarter" and c["ends"] == "fixed"
    assert c["trigger_variable"] == "delta" and c["trigger_threshold"] == TRIGGER_DELTA
    assert c["snapshots"] == "1, 5, 7"
    assert not c["rate_effects"] and c["mass_scaling"] == 1.0
    assert c["bulk_quadratic"] == 0.0 and c["bulk_linear"] <= 0.06
    # t_end reaches final_strain * side: the prescribed deflection at end_time
    assert scene.deflection(scene.end_time()) == pytest.approx(c["final_strain"] * c["side"], rel=1e-12)
    # the ramp is smooth and continuous in velocity and deflection
    T = c["ramp_time"]
    assert scene.velocity(0.0) == 0.0 and scene.velocity(T) == pytest.approx(c["loading_rate"])
    assert scene.deflection(T * (1 - 1e-9)) == pytest.approx(scene.deflection(T), rel=1e-6)
    assert get_scene("uuc") is type(scene)


# ---- frictionless ends: homogeneous uniaxial stress, peak = f'c A -----------------------------------
def test_frictionless_peak_is_fc_times_area(frictionless_run):
    s, out = frictionless_run
    assert s["status"] == "completed"
    assert s["fc_times_area"] == pytest.approx(FC * AREA)
    assert abs(s["peak_ratio"] - 1.0) < 0.05, s["peak_ratio"]
    # at the single-point strain at peak the cube carries f'c A; with the compressive band the top of
    # the curve is a plateau on which the push's ringing (+-3%) picks the maximum, at or after it
    point = summarize(run_path(KCCConcrete.from_fc(FC), "uuc", max_strain=0.006, steps=1200))
    h = io.read_history(os.path.join(out, "history.csv"))
    d_pt = point["strain_at_peak"] * 0.15
    assert np.interp(d_pt, h["deflection"], h["axial_load"]) == pytest.approx(FC * AREA, rel=0.03)
    assert s["deflection_at_peak"] > 0.9 * d_pt


def test_stiffness_level_is_elastic():
    """The single-point K&C uniaxial path stays elastic (lambda = 0) up to ELASTIC_LEVEL f'c (it first
    yields at 0.45 f'c)."""
    p = run_path(KCCConcrete.from_fc(FC), "uuc", max_strain=0.006, steps=1200)
    first = int(np.argmax(p["stress_difference"] > ELASTIC_LEVEL * FC))    # loading rows up to the level
    assert first > 10 and np.all(p["lambda"][: first + 1] == 0.0)
    assert np.any(p["lambda"] > 0.0)


def test_frictionless_elastic_stiffness_is_EA_over_L(frictionless_run):
    """Homogeneous uniaxial stress: load = E A u / L exactly, on any mesh; what is left is the
    inertia of the 0.25 m/s push (measured K L / (E A) = 1.0024 at 8 cells)."""
    _, out = frictionless_run
    k = secant_stiffness(out)
    assert abs(k - 1.0) < 0.01, k


def test_frictionless_softening_and_damage(frictionless_run):
    """Homogeneous stress, no localisation: every cell layer dissipates Gc per unit area, so the
    cube as a whole softens slowly (measured at 8 cells: 0.96 of the peak at 2x, 0.90 at 9.8x)."""
    s, _ = frictionless_run
    assert s["final_deflection_over_peak"] >= 2.5
    assert 0.8 < s["post_peak_ratio_at_2x"] < 1.0
    assert s["final_load_over_peak"] < 0.95
    assert 0.9 <= s["mean_delta_at_peak"] <= 1.2
    assert s["mean_delta_final"] > 1.3
    assert s["kinetic_to_internal_max_pre_peak"] < 0.01


# ---- the paper's fixed ends -----------------------------------------------------------------------
def test_fixed_ends_peak_and_softening(fixed_run):
    s, out = fixed_run
    assert s["status"] == "completed" and s["energy_error"] < 0.01
    assert s["final_deflection_over_peak"] >= 2.5
    # softening, not a drop (compressive band): measured 0.76 of the peak at 2x, 0.15 at 3.9x
    assert 0.5 < s["post_peak_ratio_at_2x"] < 0.85
    assert s["final_load_over_peak"] < 0.2
    # quasi-static: top and base carry the same load, little kinetic energy after the ramp
    assert s["top_bottom_load_difference_at_peak"] < 1e-3
    assert s["kinetic_to_internal_max"] < 0.02
    assert s["bulk_viscosity_to_internal"] < 1e-3
    assert s["hourglass_ratio"] < 0.1


def test_fixed_ends_confine_the_cube(fixed_run, frictionless_run):
    """Fixed ends only add constraints to the frictionless problem (the lateral motion of both faces).

    Elastic range, energy theorems (they hold for the discrete quasi-static problem too): the stiffness
    is at least the frictionless one, E A / L (the minimum of the energy over a smaller set of
    admissible displacements is larger), and at most M A / L, M the constrained modulus (the uniaxial-
    strain field u_z = u z / L is admissible for fixed ends, and its energy bounds the minimum). Both
    runs carry the same push inertia, so they are compared with each other at the same deflection.

    Peak: the homogeneous uniaxial stress state at f'c is statically admissible for both problems, so by
    the lower-bound theorem of limit analysis the fixed-end collapse load is at least the frictionless
    one (exact for an associated perfectly plastic material; K&C is neither, so this is the physical
    expectation the test checks, not a proof). Measured at 8 cells: K 1.0260 vs 1.0024 E A / L
    (M / E = 1.098), peak 1.375 vs 1.020 f'c A.
    """
    s_fix, out_fix = fixed_run
    s_fr, out_fr = frictionless_run
    E, M = elastic_constants()
    k_fix, k_fr = secant_stiffness(out_fix), secant_stiffness(out_fr)
    print(f"\nuuc 8 cells: K L / (E A) fixed {k_fix:.4f}, frictionless {k_fr:.4f}, bound M / E {M / E:.4f}; "
          f"peak / (f'c A) fixed {s_fix['peak_ratio']:.4f}, frictionless {s_fr['peak_ratio']:.4f}")
    assert k_fr < k_fix < M / E
    assert s_fix["peak_ratio"] > s_fr["peak_ratio"]


def test_fixed_ends_damage_at_and_past_peak(fixed_run):
    s, out = fixed_run
    h = io.read_history(os.path.join(out, "history.csv"))
    assert 0.9 <= s["mean_delta_at_peak"] <= 1.2
    i = int(np.argmax(h["axial_load"]))
    assert np.all(np.diff(h["mean_delta"][i:]) >= -1e-12)          # damage never heals
    assert s["mean_delta_final"] > s["mean_delta_at_peak"] + 0.5


def test_trigger_first_reached_after_peak_at_the_bulging_edges(fixed_run):
    """delta >= 1.995 (the FE -> RK trigger) first appears well past the peak (the compressive band
    stretches the softening branch: measured 4.5x the peak deflection, 6% of the peak load left), in
    the outer cells at mid-height, where the unconfined bulge is largest."""
    s, _ = fixed_run
    t = s["trigger"]
    assert t["reached"]
    assert 3.0 < t["deflection_over_peak"] < 6.0
    c = np.asarray(t["first_centres"])
    assert np.all(np.maximum(np.abs(c[:, 0]), np.abs(c[:, 1])) > 0.05)       # cells on the free faces
    assert 0.0375 < t["first_centre_z_range"][0] and t["first_centre_z_range"][1] < 0.1125   # middle half


def test_outputs_written(fixed_run):
    s, out = fixed_run
    for name in ("history.csv", "summary.json", "load_deflection.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    units = io.history_units(os.path.join(out, "history.csv"))
    assert units["deflection"] == "m" and units["axial_load"] == "N" and units["mean_delta"] == "-"
    summary = io.read_summary(os.path.join(out, "summary.json"))
    assert summary["peak_load"] == pytest.approx(s["peak_load"])
    assert summary["config"]["ends"] == "fixed"


def test_quarter_model_matches_whole_cube(fixed_run, tmp_path_factory):
    s_q, out_q = fixed_run
    s_f, out_f = _run(tmp_path_factory, "uuc_full", symmetry="none", method="fe")
    assert s_f["cells"] == 4 * s_q["cells"]
    assert s_f["peak_load"] == pytest.approx(s_q["peak_load"], rel=2e-3)
    assert s_f["deflection_at_peak"] == pytest.approx(s_q["deflection_at_peak"], rel=0.02)
    hq = io.read_history(os.path.join(out_q, "history.csv"))
    hf = io.read_history(os.path.join(out_f, "history.csv"))
    d = np.linspace(0.0, 0.8 * hq["deflection"][-1], 50)
    lq = np.interp(d, hq["deflection"], hq["axial_load"])
    lf = np.interp(d, hf["deflection"], hf["axial_load"])
    assert np.max(np.abs(lq - lf)) < 0.02 * s_q["peak_load"]


# ---- the default, coupled FE-RK run: mesh conversion (paper Fig. 8) -------------------------------
def test_coupled_peak_is_the_fe_peak(coupled_run, fixed_run):
    """No point converts before the peak, so up to the first conversion the coupled run is the fe run."""
    _, s, out = coupled_run
    s_fe, out_fe = fixed_run
    assert s["method"] == "coupled" and s_fe["method"] == "fe" and s["status"] == "completed"
    assert s["peak_load"] == pytest.approx(s_fe["peak_load"], rel=1e-12, abs=0)
    assert s["deflection_at_peak"] == pytest.approx(s_fe["deflection_at_peak"], rel=1e-12, abs=0)
    assert s["peak_ratio"] == pytest.approx(s_fe["peak_ratio"], rel=1e-12, abs=0)
    h = io.read_history(os.path.join(out, "history.csv"))
    h_fe = io.read_history(os.path.join(out_fe, "history.csv"))
    before = h["time"] < s["first_conversion_time"]
    assert before.sum() > 100 and np.array_equal(h["time"][before], h_fe["time"][before])
    assert np.max(np.abs(h["axial_load"][before] - h_fe["axial_load"][before])) <= 1e-9 * s["peak_load"]


def test_coupled_softening_past_the_peak(coupled_run):
    _, s, out = coupled_run
    assert s["energy_error"] < 0.01
    assert s["final_deflection_over_peak"] >= 2.5
    assert 0.5 < s["post_peak_ratio_at_2x"] < 0.85
    h = io.read_history(os.path.join(out, "history.csv"))
    i = int(np.argmax(h["axial_load"]))
    past = h["deflection"] >= 3.0 * h["deflection"][i]
    assert np.max(h["axial_load"][past]) < 0.5 * s["peak_load"]
    assert s["kinetic_to_internal_max"] < 0.02 and s["hourglass_ratio"] < 0.1


def test_conversion_only_after_the_peak_and_only_where_triggered(coupled_run):
    solver, s, out = coupled_run
    h = io.read_history(os.path.join(out, "history.csv"))
    i = int(np.argmax(h["axial_load"]))
    assert np.all(h["rk_points"][: i + 1] == 0)                     # nothing converted up to the peak
    assert s["first_conversion_over_peak"] > 1.0
    assert s["first_conversion_deflection"] == pytest.approx(s["first_conversion_over_peak"] * s["deflection_at_peak"])
    assert s["first_conversion_load_over_peak"] < 1.0                # on the softening branch
    assert 0 < s["rk_points_final"] == s["rk_points"] == h["rk_points"][-1]
    conv = s["converted_at_conversion"]
    # triggered points: their own delta had reached 1.995 when they converted; every conversion has one
    assert conv["triggered"]["points"] == s["points_converted"] > 0  # the solver's count of fired points
    assert s["delta_min_of_converted_at_conversion"] == conv["triggered"]["delta_min"] >= TRIGGER_DELTA
    assert s["every_conversion_has_a_triggered_point"]
    # the others are not triggered: neighbours (R = 1) and blended points (0 < R < 1), delta < 1.995
    assert conv["neighbours"]["points"] + conv["blended"]["points"] > 0
    for kind in ("neighbours", "blended"):
        if conv[kind]["points"]:
            assert conv[kind]["delta_max"] < TRIGGER_DELTA, kind
    assert sum(c["points"] for c in conv.values()) == s["rk_points_final"]
    # every converted point lies within d2 of a triggered one, and at the end every point at
    # delta >= 1.995 outside the FE layer (cells touching constrained nodes) has converted
    assert s["max_distance_converted_to_triggered_over_d2"] < 1.0
    delta = solver.state.history_column("delta")
    due = (delta >= TRIGGER_DELTA) & ~solver.contributor("hex-rk").fe_only
    assert due.sum() > 0 and np.all(solver.state.coupling[due] > 0.0)
    assert np.all(solver.state.coupling[solver.contributor("hex-rk").fe_only] == 0.0)
    assert s["fe_layer_points"] == int(solver.contributor("hex-rk").fe_only.sum())


def test_snapshots_and_R_never_decreases(coupled_run):
    solver, s, out = coupled_run
    rows = s["snapshots"]
    assert [r["label"] for r in rows] == ["peak", "5x peak", "7x peak", "end"]
    assert [r["deflection_over_peak"] for r in rows[:3]] == pytest.approx([1.0, 5.0, 7.0], abs=0.02)
    assert rows[0]["load_over_peak"] == 1.0 and rows[0]["points_converted"] == 0
    assert rows[-1]["deflection"] == pytest.approx(s["final_deflection"])
    assert rows[-1]["points_converted"] == s["rk_points_final"]
    z = np.load(os.path.join(out, "conversion_snapshots.npz"))
    R = z["R"]
    assert R.shape == (4, s["cells"]) and z["x"].shape == (4, s["nodes"], 3)
    assert np.all(np.diff(R, axis=0) >= 0.0) and s["R_never_decreases"]    # R never decreases
    assert np.all((R >= 0.0) & (R <= 1.0))
    h = io.read_history(os.path.join(out, "history.csv"))
    counts = [r["points_converted"] for r in rows]
    assert counts == sorted(counts) and counts[2] > counts[1] > 0
    for k, r in enumerate(rows):
        assert r["points_converted"] == int(np.sum(R[k] > 0))
        assert r["points_rk"] + r["points_blended"] == r["points_converted"]
        assert r["points_converted"] == int(h["rk_points"][np.argmin(np.abs(h["time"] - r["time"]))])
    assert rows[-1]["points_triggered"] == s["points_converted"]
    # node classes of the last snapshot are the solver's (serial: local nodes are the global ones)
    if MPI.COMM_WORLD.size == 1:
        cls = solver.contributor("hex-rk").node_classes()
        assert np.array_equal(z["node_classes"][-1][solver.mesh.global_nodes], cls)
        assert np.allclose(z["x"][-1][solver.mesh.global_nodes], solver.x)
        assert rows[-1]["nodes_rk"] == int(np.sum(cls == 2)) and rows[-1]["nodes_coupled"] == int(np.sum(cls == 1))


def test_conversion_picture_written(coupled_run):
    _, s, out = coupled_run
    png = os.path.join(out, "conversion.png")
    with open(png, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert 20_000 < os.path.getsize(png) < 250_000
    for name in ("load_deflection.png", "conversion_snapshots.npz", "particles.pvd", "summary.json"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    summary = io.read_summary(os.path.join(out, "summary.json"))
    assert summary["config"]["method"] == "coupled"
    for key in ("first_conversion_deflection", "first_conversion_over_peak", "rk_points_final",
                "delta_min_of_converted_at_conversion", "snapshots"):
        assert summary[key] == s[key], key


def test_fe_run_has_no_conversion_outputs(fixed_run):
    s, out = fixed_run
    assert "snapshots" not in s and not os.path.exists(os.path.join(out, "conversion.png"))


# ---- mesh and loading-rate studies (fast at these sizes) -----------------------------------------
def test_mesh_study_fixed_and_frictionless_ends(fixed_run, frictionless_run, tmp_path_factory):
    """4, 8 and 16 cells per side.

    Fixed ends: the elastic stiffness converges at an observed order near 2 (measured 1.87; 1.80 from
    8-16-32), the Richardson limit inside the elastic bounds of test_fixed_ends_confine_the_cube. The
    fixed-end peak does not converge at these meshes (1.512, 1.375, 1.324 and 1.268 f'c A at 32 cells:
    differences 0.137, 0.051, 0.056): the edge where the fixed face meets the free face is a stress
    singularity and the material softens, so no rate is asserted for it, only that it stays above the
    frictionless peak on every mesh.
    Frictionless ends: the stress is homogeneous (up to the push inertia), which the one-point
    hexahedra represent exactly, so the peak barely depends on the mesh (measured 1.0180 and 1.0203).
    """
    s8, out8 = fixed_run
    s4, out4 = _run(tmp_path_factory, "uuc_4", cells=4, method="fe")
    s16, out16 = _run(tmp_path_factory, "uuc_16", cells=16, method="fe")
    f8, fout8 = frictionless_run
    f4, _ = _run(tmp_path_factory, "uuc_frictionless_4", cells=4, ends="frictionless", method="fe")
    assert s4["status"] == s16["status"] == f4["status"] == "completed"
    k4, k8, k16 = (secant_stiffness(o) for o in (out4, out8, out16))
    order = np.log2((k4 - k8) / (k8 - k16))
    k_limit = k16 + (k16 - k8) / (2.0 ** order - 1.0)
    E, M = elastic_constants()
    peaks = [s["peak_ratio"] for s in (s4, s8, s16)]
    print(f"\nuuc fixed ends, 4/8/16 cells: K L / (E A) {k4:.6f} {k8:.6f} {k16:.6f}, order {order:.2f}, "
          f"limit {k_limit:.6f}; peak / (f'c A) {[round(p, 4) for p in peaks]}; "
          f"frictionless {f4['peak_ratio']:.4f} {f8['peak_ratio']:.4f}")
    assert k4 > k8 > k16 and order > 1.5, (k4, k8, k16, order)
    assert secant_stiffness(fout8) < k_limit < M / E
    assert all(p > f8["peak_ratio"] for p in peaks), peaks
    assert abs(f4["peak_ratio"] - f8["peak_ratio"]) < 0.005


def test_slower_push_is_closer_to_static(frictionless_run, tmp_path_factory):
    """The excess over f'c A at 0.25 m/s is lateral inertia near the peak: it halves at 0.1 m/s."""
    s_fast, _ = frictionless_run
    s_slow, _ = _run(tmp_path_factory, "uuc_slow", ends="frictionless", loading_rate=0.1, method="fe")
    assert abs(s_slow["peak_ratio"] - 1.0) < 0.015
    assert abs(s_slow["peak_ratio"] - 1.0) < abs(s_fast["peak_ratio"] - 1.0)


# ---- benchmarks: they run, on the problem they say (timings are not asserted: machine dependent) -----
def test_bench_kcc_runs_the_whole_cube_past_the_peak():
    from fecrk.bench.kcc import bench_kcc
    r = bench_kcc(cells=6, steps=3, n_points=3000, rounds=2)
    assert r["cells"] == 6 ** 3                 # the whole cube (symmetry none), not the scene's quarter
    assert r["steps"] == 3 and len(r["fe_kcc_runs"]) == len(r["elastic_runs"]) == 2
    assert all(np.isfinite(x) and x > 0 for x in r["fe_kcc_runs"] + r["elastic_runs"])
    # the preload's nominal strain is past the single-point strain at peak (0.00245), so part of the
    # cube is on the softening branch (measured at 6 cells: 44 % softening, 56 % hardening, none elastic)
    point = summarize(run_path(KCCConcrete.from_fc(FC), "uuc", max_strain=0.006, steps=1200))
    assert r["preload"]["strain"] > point["strain_at_peak"]
    pop = r["population"]
    assert pop["softening"] > 0.0
    assert pop["elastic"] + pop["hardening"] + pop["softening"] == pytest.approx(1.0, abs=1e-12)  # no NaN state
    # the three populations, timed in the same rounds; what the timed calls saw (counted): all elastic,
    # the preload's mix, all plastic with both branches
    pops = r["populations"]
    assert set(pops) == {"elastic", "mix", "plastic"}
    assert pops["mix"]["ratio"] == r["ratio"] and len(pops["plastic"]["runs"]) == 2
    assert pops["elastic"]["seen"]["elastic"] == 1.0
    assert pops["plastic"]["seen"]["elastic"] == 0.0
    assert min(pops["plastic"]["seen"]["hardening"], pops["plastic"]["seen"]["softening"]) > 0.3
    assert pops["mix"]["seen"]["softening"] > 0.0
    for p in pops.values():
        assert sum(p["seen"].values()) == pytest.approx(1.0, abs=1e-12)


# slow: four more uuc runs (and its own kernel specialisations to compile); the fe and coupled runs it repeats
# are checked by this module's fixed_run / coupled_run tests, bench coupled's arguments by test_bad_inputs
@pytest.mark.slow
def test_bench_coupled_times_the_scene_runs(fixed_run, coupled_run):
    """bench coupled times the uuc scene with method fe and coupled: its runs are the module's own
    (same steps, conversions and peaks, to round-off), on the quarter model of 8 cells per side."""
    from fecrk.bench.coupled import bench_coupled
    r = bench_coupled(cells=8, repeat=1)
    _, s_c, _ = coupled_run
    s_fe, _ = fixed_run
    assert r["cells"] == 4 * 4 * 8
    assert r["steps"] == s_c["steps"]
    assert r["points_converted"] == s_c["points_converted"] > 0
    assert r["rk_points_final"] == s_c["rk_points"] == r["kernel_points"]
    assert r["peak_ratio_fe"] == pytest.approx(s_fe["peak_ratio"], rel=1e-12, abs=0)
    assert r["peak_ratio_coupled"] == pytest.approx(s_c["peak_ratio"], rel=1e-12, abs=0)
    assert len(r["overhead_per_round"]) == 1


def test_run_ending_before_any_peak_still_writes_its_pictures(tmp_path_factory):
    """A coupled run stopped after one step has no peak yet: the conversion picture says so."""
    summary, out = _run(tmp_path_factory, "uuc_tiny", t_end=1e-9)
    assert summary["status"] == "completed" and summary["steps"] == 1
    assert os.path.getsize(os.path.join(out, "conversion.png")) > 0


# ---- uniaxial tension with a weakened layer (the K&C tensile crack band in the FE kernel) -----------
def _tension_run(tmp_path_factory, name, **values):
    values = dict(ends="frictionless", load="tension", method="fe", weak_layer_ratio=0.9,
                  loading_rate=0.02, final_strain=0.0015, **values)
    return _run(tmp_path_factory, name, **values)


@pytest.mark.parametrize("cells", [4, 8])
def test_tension_weak_layer_peak_and_crack_band(tmp_path_factory, cells):
    """Pulled with frictionless ends, the cube fails in its weak layer (one cell layer at mid-height,
    f'c x 0.9) at that layer's tensile strength, and the crack band makes the cube dissipate the
    layer's fracture energy per unit cross-section at every cell size, where the raw rate dissipates a
    fixed energy per volume.

    The cracking layer is held laterally by its neighbours and opens at the tensile pressure cut-off,
    not along the uniaxial path of the band's calibration; the band's damage follows the work-equivalent
    strain, so it still dissipates Gf (README, K&C). Measured: 1.024 and 1.036 Gf at 4 and 8 cells, the
    weak layer itself 1.010 and 1.008 Gf (the rest is pre-peak plastic work elsewhere); raw 0.22 Gf at 8."""
    s, _ = _tension_run(tmp_path_factory, f"uut_band{cells}", cells=cells)
    weak = KCCConcrete.from_fc(0.9 * FC)
    assert s["status"] == "completed"
    assert s["peak_ratio"] == pytest.approx(weak.ft / FC, rel=0.015)
    assert abs(s["final_load_over_peak"]) < 0.02
    gf = weak.tensile_fracture_energy
    assert s["model"]["tensile_fracture_energy"] == pytest.approx(KCCConcrete.from_fc(FC).tensile_fracture_energy)
    assert s["model"]["weak_layer_tensile_fracture_energy"] == pytest.approx(gf, rel=1e-12)
    quarter = (SIDE / 2) ** 2
    dissipated = s["dissipated_energy_per_area_J_m2"]
    # nothing is left stored at zero load: the dissipation is the internal energy
    assert dissipated == pytest.approx(s["energies"]["internal"] / quarter, rel=1e-3)
    assert dissipated == pytest.approx(gf, rel=0.05), dissipated / gf
    # the work of the load is that plus the hourglass energy (and a little kinetic)
    e = s["energies"]
    assert s["work_of_fracture_J_m2"] == pytest.approx((e["internal"] + e["hourglass"] + e["kinetic"]
                                                        + e["bulk_viscosity"]) / quarter, rel=1e-2)
    if cells == 8:
        s_raw, _ = _tension_run(tmp_path_factory, "uut_raw", regularization=False)
        assert s_raw["dissipated_energy_per_area_J_m2"] < 0.35 * gf


@pytest.mark.slow
def test_tension_crack_band_at_16_cells(tmp_path_factory):
    """The third cell size of the tension check (16 cells, 20 s; 4 and 8 run in the default suite):
    measured 1.052 Gf for the cube, 1.006 Gf in the weak layer."""
    s, _ = _tension_run(tmp_path_factory, "uut_band16", cells=16)
    gf = KCCConcrete.from_fc(0.9 * FC).tensile_fracture_energy
    assert s["dissipated_energy_per_area_J_m2"] == pytest.approx(gf, rel=0.08)
