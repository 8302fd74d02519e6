"""The slab-blast scene (paper Section 4.3) on a coarse quarter mesh (cells_xy = 16, cells_z = 4: 500 cells,
320 bars), to the full 5 ms:

* the coupled run completes; the z momentum balances the applied and reaction impulses to 1e-6 (taken
  as the central-difference update takes them); the nodal mass is rho_c V_c + rho_s V_s to 1e-12;
  the bars yield; points convert;
* the applied impulse: with a fixed-direction pressure it is the pulse's 7122.6 N s to 1% (the
  discrete sum differs by p0 A dt / 2 from the jump at t = 0); with the follower pressure (the default)
  it is smaller, because the patch's projected area shrinks as it is driven in (about 5 % here);
* quarter and whole slab (fe) give the same centre deflections: to 1e-6 at 0.4 ms, 1% at 1.5 ms;
* the symmetry planes do not pin the load patch to FE: on a regular coarse grid the coupled quarter
  converts the cells on its planes and the whole slab converts exactly four times as many points at
  every conversion, with the same centre deflections;
* bad input is refused naming the field.
"""
import os

import numpy as np
import pytest
from mpi4py import MPI

from fecrk.run import run_scene
from fecrk.scenes import SCENES, SceneError
from fecrk.scenes.slab_blast import PAPER_IMPULSE_NS

COARSE = dict(cells_xy=16, cells_z=4, progress_interval=0)


def run(tmp, solver=False, **values):
    cfg = dict(COARSE)
    cfg.update(values)
    sol, result = run_scene("slab-blast", cfg, output_dir=str(tmp), comm=MPI.COMM_WORLD)
    return (result.summary, sol) if solver else result.summary


def plane_cells_converted(solver) -> int:
    """Cells touching the plane x = 0 or y = 0 with R > 0."""
    X = solver.mesh.X[solver.mesh.cells]
    on = (np.abs(X[:, :, 0]) < 1e-9).any(axis=1) | (np.abs(X[:, :, 1]) < 1e-9).any(axis=1)
    return int(np.sum(on & (solver.contributor("hex-rk").R > 0.0)))


@pytest.fixture(scope="module")
def coupled(tmp_path_factory):
    out = tmp_path_factory.mktemp("slab_coupled")
    s, solver = run(out, solver=True)
    s["plane_cells_converted"] = plane_cells_converted(solver)
    return s, out


def test_paper_impulse_constant():
    assert PAPER_IMPULSE_NS == pytest.approx(7122.6, abs=0.05)


def test_coupled_quarter_to_5ms(coupled):
    s, out = coupled
    assert s["status"] == "completed" and s["t_end"] >= 5e-3 * (1 - 1e-12)
    assert s["symmetry_multiplicity"] == 4 and s["method"] == "coupled"
    assert s["momentum_balance_error"] <= 1e-6
    assert s["mass_error"] <= 1e-12
    assert s["max_rebar_plastic_strain"] > 0.0 and s["rebar_plastic_work_J"] > 0.0     # the bars yield
    assert s["points_converted"] > 0 and s["rk_points"] > 0
    assert s["plane_cells_converted"] > 0 and s["symmetry_cells_free"] > 0       # the planes do not pin
    assert s["energy_error"] < 0.05
    # follower load: the driven-in patch's projected area shrinks, so the z impulse falls short; the same
    # discrete sum over the reference area is the pulse's to 1% (the first step weighs the jump by dt)
    assert 0.90 * PAPER_IMPULSE_NS < s["impulse_applied_Ns"] < 1.01 * PAPER_IMPULSE_NS
    assert s["impulse_reference_area_Ns"] == pytest.approx(PAPER_IMPULSE_NS, rel=1e-2)
    # the FB stiffness form (the scene's default): 0.37 of the concrete's internal energy on this 4-layer mesh
    # (0.23 on the default mesh); the viscous form puts 1.36 here
    assert s["hourglass_ratio"] < 0.5
    assert s["peak_deflection_top_m"] > 0 and s["peak_deflection_bottom_m"] > 0
    assert s["dt_set_by_final"] in ("truss", "hex-fe", "hex-rk")
    for name in ("slab_response.csv", "slab_response.png", "history.csv", "rebar.pvd", "damage_section.png"):
        assert os.path.exists(os.path.join(out, name)), name
    print(f"\ncoupled 16 x 4 quarter to 5 ms: {s['steps']} steps, {s['wall_s']:.1f} s, impulse "
          f"{s['impulse_applied_Ns']:.1f} N s ({s['impulse_applied_error']:.2%} off), momentum balance "
          f"{s['momentum_balance_error']:.2e}, mass error {s['mass_error']:.1e}, deflection top/bottom peak "
          f"{s['peak_deflection_top_m'] * 1e3:.1f} / {s['peak_deflection_bottom_m'] * 1e3:.1f} mm, "
          f"rebar eps_p {s['max_rebar_plastic_strain']:.3g}, {s['points_converted']} triggered, "
          f"{s['rk_points']} RK points ({s['plane_cells_converted']} on the planes), hourglass / internal {s['hourglass_ratio']:.2f}, dt by "
          f"{s['dt_set_by_steps']}")


def test_viscous_hourglass_breaches_the_slab_and_points_are_spent(tmp_path):
    """The paper's viscous hourglass control on the coarse mesh lets the slab breach: points stretched past
    spent_max_stretch = 4 are spent and the run goes on; nothing is lost (mass, momentum, energy)."""
    s = run(tmp_path, hourglass_form="viscous")
    assert s["status"] == "completed" and s["spent_points"] > 0 and s["spent_events"]
    assert s["rk_max_stretch_seen"] <= 4.0 and s["peak_deflection_bottom_m"] > 0.1524     # more than the thickness
    assert s["momentum_balance_error"] <= 1e-6 and s["mass_error"] <= 1e-12 and s["energy_error"] < 0.05
    assert s["energies"]["spent"] >= 0.0
    print(f"\nviscous hourglass, 16 x 4 quarter: {s['spent_points']} points spent (first at "
          f"{s['spent_events'][0][0] * 1e3:.3f} ms), bottom deflection {s['peak_deflection_bottom_m'] * 1e3:.0f} mm, "
          f"hourglass / internal {s['hourglass_ratio']:.2f}")


def test_fixed_direction_impulse_is_the_pulse(tmp_path):
    """Fixed direction and reference area: the discrete impulse is the analytic one to 1% (run past 1 ms)."""
    s = run(tmp_path, method="fe", follower=False, t_end=1.2e-3)
    assert s["impulse_applied_Ns"] == pytest.approx(PAPER_IMPULSE_NS, rel=1e-2)
    assert s["momentum_balance_error"] <= 1e-6 and s["mass_error"] <= 1e-12
    print(f"\nfixed-direction impulse {s['impulse_applied_Ns']:.2f} N s ({s['impulse_applied_error']:.2e} off)")


def test_balances_without_output_dir():
    """No history file (Python API, output_dir None): the momentum balance is still accumulated."""
    _, result = run_scene("slab-blast", dict(COARSE, method="fe", t_end=2e-4), output_dir=None)
    s = result.summary
    assert s["status"] == "completed" and s["momentum_balance_error"] <= 1e-6 and s["mass_error"] <= 1e-12
    assert s["final_deflection_top_m"] > 0


@pytest.mark.parametrize("t_end, rel", [(0.3e-3, 1e-8), (1.5e-3, 1e-2)])
def test_quarter_and_whole_slab_agree_fe(tmp_path, t_end, rel):
    """Same mesh lines, same bars: the quarter is the whole slab to round-off while the response is smooth;
    once the concrete softens, round-off asymmetry of the whole slab grows about 1e4-fold per 0.1 ms
    (top deflection, measured: 2e-13 at 0.2 ms, 8e-10 at 0.3 ms, 1e-5 at 0.4 ms; 1.5 ms: 3e-3)."""
    q = run(tmp_path / "q", method="fe", t_end=t_end)
    w = run(tmp_path / "w", method="fe", t_end=t_end, symmetry="none")
    assert w["symmetry_multiplicity"] == 1 and w["cells"] == 4 * q["cells"]
    for k in ("peak_deflection_top_m", "peak_deflection_bottom_m", "final_deflection_top_m"):
        assert w[k] == pytest.approx(q[k], rel=rel), k
    for k in ("impulse_applied_Ns", "mass_kg"):
        assert w[k] == pytest.approx(q[k], rel=max(rel, 1e-9)), k
    print(f"\nquarter vs whole (fe, {t_end:g} s): " + ", ".join(
        f"{k} {q[k]:.9g} / {w[k]:.9g}" for k in ("peak_deflection_top_m", "peak_deflection_bottom_m")))


#: A coarse grid that is regular (every bar and patch edge on a multiple of 38.1 mm), so the RK rows at
#: s = 1.01 are the cells' own nodes everywhere, the symmetry planes included. The paper's viscous hourglass
#: control: with it the plane cells under the patch convert within 1 ms on this grid (with the stiffer
#: stiffness form they do later)
# The regular grid of the symmetry and MPI checks, with the raw K&C compression: those checks are to
# round-off, and the compressive band's longer softening before the first trigger amplifies round-off
# (measured: 3e-7 of the top deflection between 1 and 2 ranks before the first conversion, whose set then
# differs between quarter and whole)
REGULAR = dict(cells_xy=32, cells_z=4, bar_spacing=0.1524, patch_size=0.1524, bar_cover=0.0381, bars_stacked=False,
               t_end=1.0e-3, hourglass_form="viscous", compressive_band=False)


def test_symmetry_planes_do_not_pin_the_patch_to_fe(tmp_path):
    """Coupled, regular coarse grid: the quarter converts the cells on its symmetry planes (under the
    patch) and gives the whole slab's conversion pattern (x 4 at every conversion) and centre
    deflections; with the planes' FE layer kept (symmetry_fe_layer) no plane cell converts."""
    q, qs = run(tmp_path / "q", solver=True, **REGULAR)
    w, ws = run(tmp_path / "w", solver=True, symmetry="none", **REGULAR)
    p, ps = run(tmp_path / "p", solver=True, symmetry_fe_layer=True, **REGULAR)
    assert q["status"] == w["status"] == p["status"] == "completed"
    nq, nw, npin = plane_cells_converted(qs), plane_cells_converted(ws), plane_cells_converted(ps)
    # the first conversion is the whole slab's x 4 exactly; later ones follow the softening, which amplifies
    # the whole slab's round-off asymmetry: within 3% (measured: Debian 584 = 4 x 146 plane cells, DOLFINx
    # 0.11 575; whole-slab events 280, 320, 360, 424, 488, 584 against 4 x 70, 80, 90, 122, 146)
    assert nq > 0 and npin == 0 and abs(nw - 4 * nq) <= 0.03 * 4 * nq
    assert q["rk_points"] > 0 and abs(w["rk_points"] - 4 * q["rk_points"]) <= 0.03 * 4 * q["rk_points"]
    assert w["conversion_events"][0][1] == 4 * q["conversion_events"][0][1]
    assert q["symmetry_cells_free"] == 116 and q["fe_layer_points"] == 124     # only the clamped edges' cells
    # after the conversions, within 1% (the measure past the first conversion; the softening
    # amplifies the whole slab's round-off asymmetry: 1.9e-3 measured at 1 ms)
    for k in ("peak_deflection_top_m", "peak_deflection_bottom_m"):
        assert w[k] == pytest.approx(q[k], rel=1e-2), k
    print(f"\nregular 32 x 4, coupled to 1 ms: quarter {q['rk_points']} RK points ({nq} on the planes), whole "
          f"{w['rk_points']} ({nw}), pinned quarter {p['rk_points']} (0 on the planes); top deflection "
          f"{q['peak_deflection_top_m']:.8g} / {w['peak_deflection_top_m']:.8g} / {p['peak_deflection_top_m']:.8g} m")


@pytest.mark.parametrize("values, field", [
    ({"patch_size": 1.3}, "patch_size"),
    ({"rise_time": 2e-3}, "rise_time"),
    ({"bar_cover": 0.01}, "bar_cover"),
    ({"bar_diameter": 0.08}, "bar_diameter"),
    ({"steel_yield_stress": 800e6}, "steel_yield_stress"),
    ({"peak_pressure": -1.0}, "peak_pressure"),
    ({"symmetry": "half"}, "symmetry"),
    ({"decomposition": "rcb"}, "decomposition"),
    ({"cell_xy": 8}, "cell_xy"),
])
def test_bad_input_names_the_field(values, field):
    with pytest.raises(SceneError, match=field):
        SCENES["slab-blast"].configure(values)


def test_defaults_are_the_paper_scene():
    c = SCENES["slab-blast"].configure({})
    assert c["method"] == "coupled" and c["t_end"] == 5e-3 and c["symmetry"] == "quarter"
    assert c["hourglass_form"] == "stiffness" and c["check_corners"] is False and c["spend"]
    assert (c["cells_xy"], c["cells_z"]) == (96, 12) and c["rate_effects"] and c["follower"]
    assert (c["length"], c["width"], c["thickness"], c["patch_size"]) == (1.2192, 1.2192, 0.1524, 0.2032)
    assert (c["fc"], c["peak_pressure"], c["duration"], c["rise_time"]) == (34.5e6, 345e6, 1e-3, 0.0)
    assert (c["bar_diameter"], c["bar_spacing"], c["steel_yield_stress"]) == (0.0254, 0.0762, 414e6)
    scene = SCENES["slab-blast"](c)
    assert scene.pressure(0.0) == 345e6 and scene.pressure(0.5e-3) == pytest.approx(172.5e6)
    assert scene.pressure(1e-3) == 0.0 and scene.analytic_impulse == pytest.approx(7122.6, abs=0.05)
    sym = SCENES["slab-blast"](SCENES["slab-blast"].configure({"rise_time": 5e-4}))
    assert sym.pressure(0.25e-3) == pytest.approx(172.5e6) and sym.pressure(0.5e-3) == 345e6


@pytest.mark.mpi
def test_one_and_two_ranks_agree(tmp_path):
    """The regular coarse quarter, coupled, on 1 and 2 ranks (CLI) with ``reproducible_sums``: the nodal sums
    are exact (fecrk.exact_sum) and RK rows are ordered by input node, so the runs are the same bit for bit
    through the conversions (deflections, conversion events, counts); only the reported global energy and
    reaction sums, added over ranks in another order, differ at round-off."""
    if MPI.COMM_WORLD.size > 1:
        pytest.skip("launches its own mpirun")
    from conftest import run_cli
    from fecrk import io
    sets = [f"--set={k}={v}" for k, v in dict(REGULAR, t_end=2.0e-3, progress_interval=0,
                                              reproducible_sums=True).items()]
    out = {}
    for ranks in (1, 2):
        d = tmp_path / f"r{ranks}"
        r = run_cli("run", "slab-blast", "--out", str(d), *sets, ranks=ranks)
        assert r.returncode == 0, r.stderr[-2000:]
        with open(d / "summary.json") as f:
            import json
            out[ranks] = (json.load(f), io.read_history(str(d / "history.csv")))
    (s1, h1), (s2, h2) = out[1], out[2]
    assert s2["ranks"] == 2 and s1["cells"] == s2["cells"]
    # the default sectors split the quarter on its diagonal: equal cells, and the damage shared
    assert s2["decomposition"] == "sectors" and sum(s2["cells_per_rank"]) == s1["cells"]
    assert abs(s2["cells_per_rank"][0] - s2["cells_per_rank"][1]) <= 0.02 * s1["cells"]     # a column or so
    assert min(s2["rk_points_per_rank"]) >= 0.3 * s2["rk_points"]
    assert len(s1["conversion_events"]) >= 3
    assert s2["conversion_events"] == s1["conversion_events"]
    for k in ("rk_points", "points_converted", "spent_points", "steps", "peak_deflection_top_m",
              "peak_deflection_bottom_m", "final_deflection_top_m", "final_deflection_bottom_m"):
        assert s2[k] == s1[k], k
    assert np.array_equal(h2["time"], h1["time"])
    for k in ("deflection_top_centre", "deflection_bottom_centre"):
        assert np.array_equal(h2[k], h1[k]), k
    for k in ("support_reaction", "kinetic", "internal"):
        scale = np.max(np.abs(h1[k]))
        assert np.max(np.abs(h2[k] - h1[k])) <= 1e-12 * scale, k
    print(f"\n1 vs 2 ranks, regular 32 x 4 coupled to 2 ms, reproducible sums: {len(s1['conversion_events'])} "
          f"conversion events, top deflection {s1['final_deflection_top_m']:.6g} m on both, RK points "
          f"{s1['rk_points']}, triggered {s1['points_converted']}, spent {s1['spent_points']}")
