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
AREA = 0.15 ** 2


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
    assert c["snapshots"] == "1, 1.5, 2"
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
    s, _ = frictionless_run
    assert s["status"] == "completed"
    assert s["fc_times_area"] == pytest.approx(FC * AREA)
    assert abs(s["peak_ratio"] - 1.0) < 0.05, s["peak_ratio"]
    # the deflection at the peak is the single-point strain at peak times the side
    point = summarize(run_path(KCCConcrete.from_fc(FC), "uuc", max_strain=0.006, steps=1200))
    assert s["deflection_at_peak"] == pytest.approx(point["strain_at_peak"] * 0.15, rel=0.1)


def test_frictionless_softening_and_damage(frictionless_run):
    s, _ = frictionless_run
    assert s["final_deflection_over_peak"] >= 2.5
    assert s["post_peak_ratio_at_2x"] < 0.7
    assert 0.9 <= s["mean_delta_at_peak"] <= 1.2
    assert s["mean_delta_final"] > 1.9
    assert s["kinetic_to_internal_max_pre_peak"] < 0.01


# ---- the paper's fixed ends -----------------------------------------------------------------------
def test_fixed_ends_peak_and_softening(fixed_run):
    s, out = fixed_run
    assert s["status"] == "completed" and s["energy_error"] < 0.01
    # platen restraint confines the ends: above f'c A, by the amount the K&C surfaces give at 8 cells
    assert 1.2 < s["peak_ratio"] < 1.45, s["peak_ratio"]
    assert s["final_deflection_over_peak"] >= 2.5
    assert s["post_peak_ratio_at_2x"] < 0.7
    # quasi-static: top and base carry the same load, little kinetic energy after the ramp
    assert s["top_bottom_load_difference_at_peak"] < 1e-3
    assert s["kinetic_to_internal_max"] < 0.02
    assert s["bulk_viscosity_to_internal"] < 1e-3
    assert s["hourglass_to_internal"] < 0.1


def test_fixed_ends_damage_at_and_past_peak(fixed_run):
    s, out = fixed_run
    h = io.read_history(os.path.join(out, "history.csv"))
    assert 0.9 <= s["mean_delta_at_peak"] <= 1.2
    i = int(np.argmax(h["axial_load"]))
    assert np.all(np.diff(h["mean_delta"][i:]) >= -1e-12)          # damage never heals
    assert s["mean_delta_final"] > s["mean_delta_at_peak"] + 0.5


def test_trigger_first_reached_after_peak_at_the_bulging_edges(fixed_run):
    """delta >= 1.995 (the FE -> RK trigger) first appears past the peak, at mid-height of the
    vertical edges of the cube, where the unconfined bulge is largest."""
    s, _ = fixed_run
    t = s["trigger"]
    assert t["reached"]
    assert 1.0 < t["deflection_over_peak"] < 2.0
    c = np.asarray(t["first_centres"])
    assert np.all(np.abs(c[:, 0]) > 0.05) and np.all(np.abs(c[:, 1]) > 0.05)    # outer column of cells
    assert 0.05 < t["first_centre_z_range"][0] and t["first_centre_z_range"][1] < 0.1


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
    assert 1.2 < s["peak_ratio"] < 1.45, s["peak_ratio"]
    assert s["final_deflection_over_peak"] >= 2.5
    assert s["post_peak_ratio_at_2x"] < 0.7
    h = io.read_history(os.path.join(out, "history.csv"))
    i = int(np.argmax(h["axial_load"]))
    past = h["deflection"] >= 1.5 * h["deflection"][i]
    assert np.max(h["axial_load"][past]) < 0.7 * s["peak_load"]
    assert s["kinetic_to_internal_max"] < 0.02 and s["hourglass_to_internal"] < 0.1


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
    due = (delta >= TRIGGER_DELTA) & ~solver.rk.fe_only
    assert due.sum() > 0 and np.all(solver.state.coupling[due] > 0.0)
    assert np.all(solver.state.coupling[solver.rk.fe_only] == 0.0)
    assert s["fe_layer_points"] == int(solver.rk.fe_only.sum())


def test_snapshots_and_R_never_decreases(coupled_run):
    solver, s, out = coupled_run
    rows = s["snapshots"]
    assert [r["label"] for r in rows] == ["peak", "1.5x peak", "2x peak", "end"]
    assert [r["deflection_over_peak"] for r in rows[:3]] == pytest.approx([1.0, 1.5, 2.0], abs=0.02)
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
    assert counts == sorted(counts) and counts[-1] > counts[1] > 0
    for k, r in enumerate(rows):
        assert r["points_converted"] == int(np.sum(R[k] > 0))
        assert r["points_rk"] + r["points_blended"] == r["points_converted"]
        assert r["points_converted"] == int(h["rk_points"][np.argmin(np.abs(h["time"] - r["time"]))])
    assert rows[-1]["points_triggered"] == s["points_converted"]
    # node classes of the last snapshot are the solver's (serial: local nodes are the global ones)
    if MPI.COMM_WORLD.size == 1:
        cls = solver.rk.node_classes(solver)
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
def test_fixed_end_peak_converges_with_the_mesh(fixed_run, tmp_path_factory):
    s8, _ = fixed_run
    s16, _ = _run(tmp_path_factory, "uuc_16", cells=16, method="fe")
    assert s16["status"] == "completed"
    assert 1.2 < s16["peak_ratio"] < s8["peak_ratio"]
    assert abs(s16["peak_ratio"] - s8["peak_ratio"]) < 0.1


def test_slower_push_is_closer_to_static(frictionless_run, tmp_path_factory):
    """The excess over f'c A at 0.25 m/s is lateral inertia near the peak: it halves at 0.1 m/s."""
    s_fast, _ = frictionless_run
    s_slow, _ = _run(tmp_path_factory, "uuc_slow", ends="frictionless", loading_rate=0.1, method="fe")
    assert abs(s_slow["peak_ratio"] - 1.0) < 0.015
    assert abs(s_slow["peak_ratio"] - 1.0) < abs(s_fast["peak_ratio"] - 1.0)


# ---- benchmark smoke test (timings themselves are not asserted: machine dependent) -----------------
def test_bench_kcc_smoke(monkeypatch):
    from fecrk.bench.kcc import bench_kcc
    from fecrk.scenes.uuc import UUC
    # bench_kcc times the FE force cycle (and an elastic copy of the model, which has no delta to
    # trigger on): it needs the uuc scene's former default method fe until it sets method = "fe"
    monkeypatch.setitem(UUC.overrides, "method", "fe")
    r = bench_kcc(cells=6, steps=3, n_points=3000, rounds=2)
    for key in ("kcc_ns_per_point_update", "fe_kcc_ns_per_element_cycle", "elastic_ns_per_element_cycle", "ratio",
                "ratio_median_of_rounds"):
        assert np.isfinite(r[key]) and r[key] > 0, key
    assert r["cells"] == 6 ** 3
    assert r["ratio"] == pytest.approx(r["fe_kcc_ns_per_element_cycle"] / r["elastic_ns_per_element_cycle"])
    assert r["population"]["elastic"] + r["population"]["hardening"] + r["population"]["softening"] == \
        pytest.approx(1.0)


def test_bench_coupled_smoke():
    """bench coupled: the overhead is the ratio of the best wall times; one ratio per timed round."""
    from fecrk.bench.coupled import bench_coupled
    r = bench_coupled(cells=8, repeat=2)
    assert r["overhead"] == pytest.approx(r["coupled_wall_s"] / r["fe_wall_s"] - 1.0)
    assert len(r["overhead_per_round"]) == 2
    assert min(r["overhead_per_round"]) <= r["overhead_median_of_rounds"] <= max(r["overhead_per_round"])
    assert r["cells"] == 8 * 4 * 4                      # quarter model of the cube, 8 cells per side
    assert r["points_converted"] > 0 and r["rk_points_final"] > 0
    assert r["peak_ratio_coupled"] == r["peak_ratio_fe"]  # damage converts points only after the peak
    assert r["fe_kernel_ns_per_point"] > 0 and r["rk_kernel_ns_per_point"] > 0


def test_run_ending_before_any_peak_still_writes_its_pictures(tmp_path_factory):
    """A coupled run stopped after one step has no peak yet: the conversion picture says so."""
    summary, out = _run(tmp_path_factory, "uuc_tiny", t_end=1e-9)
    assert summary["status"] == "completed" and summary["steps"] == 1
    assert os.path.getsize(os.path.join(out, "conversion.png")) > 0
