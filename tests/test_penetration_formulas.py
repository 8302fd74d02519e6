"""The empirical formulas of fecrk.penetration_formulas against the same formulas in the units they were
published in (NDRC: lb, in, ft/s, psi), their limits, and Forrestal's check (the demo; the slow test runs it
on the demo's mesh, the default suite on a coarse one)."""
import math
import os
import re
import subprocess
import sys

import pytest

from conftest import ROOT, mpi_env

from fecrk.io import read_history
from fecrk.penetration_formulas import (NDRC_NOSE, ballistic_limit, cavity_expansion_depth,
                                        cavity_expansion_depth_entry, cavity_pressure_factor,
                                        degen_perforation_thickness, forrestal_depth, forrestal_nose_factor,
                                        forrestal_s, ndrc_depth, recht_ipson, truncated_ogive_nose_factor)
from fecrk.run import run_scene

LB, INCH, FT, PSI = 0.45359237, 0.0254, 0.3048, 6894.757


def test_ndrc_si_form_equals_the_us_units_form():
    """Kennedy's G = K N* W / d (V / 1000 d)^1.8, K = 180 / sqrt(f'c) (W lb, d in, V ft/s, f'c psi): the
    SI constant 3.8e-5 gives the same depth to 0.5 % (it is rounded), here for the paper's fragment."""
    m, d, v, fc = 16.0, 0.1016, 1000.0, 41.4e6
    w, di, vi, fci = m / LB, d / INCH, v / FT, fc / PSI
    g_us = 180.0 / math.sqrt(fci) * NDRC_NOSE["flat"] * w / di * (vi / (1000.0 * di)) ** 1.8
    x_us = d * (g_us + 1.0)
    assert ndrc_depth(m, d, v, fc, NDRC_NOSE["flat"]) == pytest.approx(x_us, rel=5e-3)
    # the two branches meet at G = 1 (x/d = 2)
    v1 = d * (1.0 / (3.8e-5 * 0.72 * m / (d * math.sqrt(fc)))) ** (1 / 1.8)
    assert ndrc_depth(m, d, v1, fc) == pytest.approx(2 * d, rel=1e-9)


def test_degen_branches_and_ballistic_limit():
    d = 0.1
    assert degen_perforation_thickness(1.0 * d, d) == pytest.approx(d * (2.2 - 0.3))
    # the two branches meet at x/d = 1.52 (t_p/d = 2.65) to 3e-5
    assert degen_perforation_thickness(1.52 * d * (1 - 1e-12), d) == pytest.approx(
        degen_perforation_thickness(1.52 * d * (1 + 1e-12), d), rel=1e-4)
    assert degen_perforation_thickness(2.0 * d, d) == pytest.approx(d * (0.69 + 1.29 * 2.0))
    v = ballistic_limit(0.1016, 16.0, 0.1016, 41.4e6)
    t = degen_perforation_thickness(ndrc_depth(16.0, 0.1016, v, 41.4e6), 0.1016)
    assert t == pytest.approx(0.1016, rel=1e-9)
    assert recht_ipson(1000.0, v) == pytest.approx(math.sqrt(1000.0 ** 2 - v ** 2))
    assert recht_ipson(v / 2, v) == 0.0
    assert recht_ipson(1000.0, 0.0, 16.0, 16.0) == pytest.approx(500.0)


def test_forrestal_closed_form():
    m, d, psi, rho, fc, v = 0.478, 0.0305, 3.0, 2300.0, 58.4e6, 400.0
    a, n, s = d / 2, forrestal_nose_factor(psi), forrestal_s(fc)
    assert n == pytest.approx(23.0 / 216.0, rel=1e-12)                # (8 * 3 - 1) / (24 * 9)
    assert s == pytest.approx(82.6 * 58.4 ** -0.544, rel=1e-12)
    simple = m / (2 * math.pi * a * a * rho * n) * math.log(1 + n * rho * v * v / (s * fc)) + 4 * a
    assert forrestal_depth(m, d, psi, rho, fc, v, use_entry_speed=False) == pytest.approx(simple, rel=1e-12)
    # the entry speed V1 < V: a shallower tunnel
    assert 4 * a < forrestal_depth(m, d, psi, rho, fc, v) < simple
    # continuous where V1 reaches 0 (it stops in the crater region, 4a deep)
    v0 = math.sqrt(4 * math.pi * a ** 3 * s * fc / m)
    assert forrestal_depth(m, d, psi, rho, fc, v0 * (1 + 1e-9)) == pytest.approx(4 * a, rel=1e-6)
    assert forrestal_depth(m, d, psi, rho, fc, v0 * (1 - 1e-9)) == pytest.approx(4 * a, rel=1e-6)


def test_cavity_expansion_depth_integrates_the_cavity_force():
    """Hill's A reduces to his incompressible 2/3 (1 + ln(2E/3Y)) at nu = 1/2, and the closed-form depth is the
    distance a rigid rod of mass m travels under F = pi a^2 (A Y + N B rho V^2) (integrated here by RK4 in
    time until it stops)."""
    E, Y = 30.0e9, 136.0e6
    assert cavity_pressure_factor(E, 0.5, Y) == pytest.approx(2 / 3 * (1 + math.log(2 * E / (3 * Y))), rel=1e-14)
    m, d, psi, rho, nu, v0 = 0.478, 0.0305, 3.0, 2300.0, 0.45, 400.0
    a, nb = d / 2, forrestal_nose_factor(psi) * 1.5
    ay = cavity_pressure_factor(E, nu, Y) * Y

    def accel(v):
        return -math.pi * a * a * (ay + nb * rho * v * v) / m

    x, v, dt = 0.0, v0, 1e-8
    while v > 0.0:
        k1v, k1x = accel(v), v
        k2v, k2x = accel(v + 0.5 * dt * k1v), v + 0.5 * dt * k1v
        k3v, k3x = accel(v + 0.5 * dt * k2v), v + 0.5 * dt * k2v
        k4v, k4x = accel(v + dt * k3v), v + dt * k3v
        step_v = dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if v + step_v <= 0.0:                    # the last fraction of a step: v is linear in t near v = 0
            x += v * (v / -step_v) * dt / 2
            break
        x += dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v += step_v
    assert cavity_expansion_depth(m, d, psi, rho, E, nu, Y, v0) == pytest.approx(x, rel=1e-6)
    assert x == pytest.approx(0.0929, rel=1e-3)


def test_nose_entry_depth_adds_a_constant_to_the_deep_formula():
    """The nose-entry integral: the whole sharp ogive's I / (pi a^2) is Forrestal's N; the depth with the entry
    phase exceeds the deep formula's by a constant (the nose is partly loaded while it enters), whatever the
    mass, and does not depend on the integration steps; the demo's flat tip (0.3 D) raises the inertial
    resistance (N 0.106 -> 0.174) and the reference depth of the J2 check is 104 mm (deep formula 92.9)."""
    d, psi, rho, E, nu, Y, v0 = 0.0305, 3.0, 2300.0, 30.0e9, 0.45, 136.0e6, 400.0
    assert truncated_ogive_nose_factor(d, psi, 0.0) == pytest.approx(forrestal_nose_factor(psi), rel=1e-7)
    offsets = [cavity_expansion_depth_entry(m, d, psi, 0.0, rho, E, nu, Y, v0) - cavity_expansion_depth(
        m, d, psi, rho, E, nu, Y, v0) for m in (0.478, 5.0, 50.0)]
    assert 0.0 < offsets[0] < math.sqrt((psi * d) ** 2 - (psi * d - d / 2) ** 2)      # less than the nose length
    assert offsets[1] == pytest.approx(offsets[0], rel=5e-3) and offsets[2] == pytest.approx(offsets[1], rel=1e-3)
    tip = 0.3 * d
    p = cavity_expansion_depth_entry(0.478, d, psi, tip, rho, E, nu, Y, v0)
    assert p == pytest.approx(cavity_expansion_depth_entry(0.478, d, psi, tip, rho, E, nu, Y, v0, steps=300),
                              rel=1e-9)
    assert truncated_ogive_nose_factor(d, psi, tip) == pytest.approx(0.174, rel=1e-2)
    assert p == pytest.approx(0.104, rel=5e-3)
    with pytest.raises(ValueError, match="tip_diameter"):
        cavity_expansion_depth_entry(0.478, d, psi, d, rho, E, nu, Y, v0)


@pytest.fixture(scope="module")
def j2_soft_quick(tmp_path_factory):
    """The cavity-expansion check on the coarse mesh with Y = 34 MPa, one-point cells everywhere, to 0.3 ms."""
    demo = load_demo()
    values = dict(demo.CASE, **demo.QUICK, **demo.J2_CASE, velocity=400.0, target_yield_stress=34.0e6, t_end=0.3e-3,
                  selective_calibres=0.0, rk_integration="gauss")     # one-point cells: the warning's case
    out = tmp_path_factory.mktemp("j2")
    _, result = run_scene("penetration", values, output_dir=str(out))
    history = read_history(os.path.join(out, "history.csv"))
    return result.summary, history, demo


def test_j2_target_reports_and_warns_on_the_peak_hourglass_share(j2_soft_quick):
    """The stiffness-form hourglass energy of the cells under the nose passes the internal energy on the way
    in and is given back (its end share is small): the summary's peak share, its time and a warning say so,
    where the end value alone would pass the 10 % rule (docs/penetration.md, "Session 12")."""
    s, _, _ = j2_soft_quick
    assert s["status"] == "completed"
    assert s["hourglass_ratio_peak"] > 1.0 > 0.2 > s["hourglass_ratio"]
    assert 0.0 < s["hourglass_ratio_peak_time_s"] < 0.3e-3
    assert any("peaked at" in w for w in s["warnings"]), s["warnings"]


@pytest.fixture(scope="module")
def j2_selective_quick(tmp_path_factory):
    """The cavity-expansion check (Y = 136 MPa) on the coarse mesh, every hexahedron integrated selectively: FE
    cells (integration = selective) and the RK points they convert into (rk_integration = selective), so that
    no cell has hourglass modes; run until the rod has stopped (0.54 ms)."""
    demo = load_demo()
    values = dict(demo.CASE, **demo.QUICK, **demo.J2_CASE, velocity=400.0, integration="selective",
                  rk_integration="selective", t_end=0.7e-3)
    out = tmp_path_factory.mktemp("j2sel")
    _, result = run_scene("penetration", values, output_dir=str(out))
    return result.summary, read_history(os.path.join(out, "history.csv")), demo


def test_selective_rk_points_carry_the_nose_without_hourglass_energy(j2_selective_quick):
    """With no hourglass mode left in any cell the rod is stopped by the target's plastic flow: no hourglass
    energy, the converted points have eight Gauss rows, and the rod goes 8 times deeper than with one-point
    cells (20 mm mesh: 90.6 mm against 11.2 mm; the theory for this rod, nose entry included, 104 mm). The
    coarse mesh is not the verification (its contact lets the nodes 15 mm into the nose): the 5 mm graded
    mesh is, below."""
    s, history, demo = j2_selective_quick
    reference = cavity_expansion_depth_entry(0.478, 0.0305, 3.0, 0.3 * 0.0305, 2300.0, 30.0e9, 0.45, 136.0e6, 400.0)
    depth, when, stopped = demo.simulated_depth(history, demo.CASE["thickness"])
    print(f"J2 target, selective FE and RK, 20 mm: depth {depth * 1e3:.1f} mm of {reference * 1e3:.1f} mm at "
          f"{when * 1e3:.3f} ms; energy error {s['energy_error']:.2e}, RK points {s['rk_points']}")
    assert stopped and 0.5 * reference < depth < 1.5 * reference
    assert s["energies"]["hourglass"] == 0.0 and s["rk_rows_per_point"] == 8 and s["rk_points"] > 0
    assert s["energy_error"] <= 0.02


#: the 5 mm graded mesh of the slow depth checks (26,604 cells), selective FE and RK points near the axis
GRADED_5MM = dict(cells_xy=80, cells_z=60, grading_ratio=1.15, fine_radius=0.045, selective_radius=0.04,
                  blend_size="local", rk_integration="selective")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured (docs/penetration.md, Session 14): with selective FE and RK "
                   "points the 5 mm graded mesh gives 146.7 mm, 1.41 times the 104 mm of cavity-expansion theory "
                   "for this rod (one-point cells: 0.33, the rod thrown back), 3 mm 142.9 mm (1.37): converged in the "
                   "mesh, off the theory; 10 mm: 1.45 but an energy error of 0.14 from the contact. Session 16, with the edge "
                   "contact: 5 mm 144.6 mm (1.39, energy error 7.5e-5); 10 mm 174.7 mm (2.6e-4). Session 15: the cells "
                   "meet Hill's cavity curve to 1-3 % (scene cavity) and the middle of the ogive carries the theory's "
                   "stress; the tip carries 0.15-0.46 of it (the flight line's nodes ride ahead of it) and the rear "
                   "0.5-0.7 (crater, shoulder)")
def test_j2_target_depth_within_20_percent_of_cavity_expansion(tmp_path):
    """An elastic-perfectly plastic target, where theory has no fitted constant: on the 5 mm graded mesh
    (26,604 cells, about 4 minutes) the depth within 20 % of the theory with this rod's nose entry."""
    demo = load_demo()
    values = dict(demo.CASE, **demo.J2_CASE, **GRADED_5MM, velocity=400.0, t_end=0.9e-3)
    _, result = run_scene("penetration", values, output_dir=str(tmp_path))
    depth, _, stopped = demo.simulated_depth(read_history(os.path.join(tmp_path, "history.csv")),
                                             demo.CASE["thickness"])
    reference = cavity_expansion_depth_entry(0.478, 0.0305, 3.0, 0.3 * 0.0305, 2300.0, 30.0e9, 0.45, 136.0e6, 400.0)
    assert result.summary["energy_error"] <= 0.02 and stopped
    assert depth == pytest.approx(reference, rel=0.2)


@pytest.mark.slow
def test_nose_stress_meets_cavity_expansion_where_the_target_flows_as_assumed(tmp_path):
    """The 5 mm graded J2 run to 0.4 ms (tip 105 mm deep, 241 m/s): the summary's nose_normal_stress on the
    middle rings of the ogive (14.3 and 21.4 mm behind the tip) is cavity expansion's A Y + B rho (V sin
    alpha)^2 to 10 % (measured 1.00, 0.94), and its bands' axial forces add up to the contact force on the
    projectile (the reversed pair carries nothing here). The tip ring carries 0.15 of the theory and the
    shoulder 0.53, docs/penetration.md, session 15, says why."""
    demo = load_demo()
    values = dict(demo.CASE, **demo.J2_CASE, **GRADED_5MM, velocity=400.0, t_end=0.4e-3)
    _, result = run_scene("penetration", values, output_dir=str(tmp_path))
    profile = result.summary["nose_normal_stress"]
    c = result.summary["config"]
    ay = cavity_pressure_factor(30.0e9, 0.45, 136.0e6) * 136.0e6
    S = c["nose_crh"] * c["projectile_diameter"]
    u_t = profile["from_tip_m"][-2]
    for k in (2, 3):
        theory = ay + 1.5 * c["density"] * (profile["speed_m_s"] * (u_t - profile["from_tip_m"][k]) / S) ** 2
        assert profile["normal_stress_Pa"][k] == pytest.approx(theory, rel=0.1)
    force = read_history(os.path.join(tmp_path, "history.csv"))["contact_force_z_on_projectile"][-1]
    assert sum(profile["axial_force_N"]) == pytest.approx(force, rel=0.02)


def run_forrestal(tmp_path, *args):
    cmd = [sys.executable, os.path.join(ROOT, "demos", "forrestal.py"), "--out", str(tmp_path / "out"), *args]
    out = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=3600,
                         env=mpi_env(PYTHONPATH=ROOT))
    assert out.returncode == 0, out.stderr[-3000:]
    m = re.search(r"simulated P = ([0-9.]+) m .*?\((stopped|still moving)\)\s+formula P = ([0-9.]+) m.*?"
                  r"energy error ([0-9.e+-]+)", out.stdout)
    assert m, out.stdout
    return float(m.group(1)), m.group(2), float(m.group(3)), float(m.group(4))


def load_demo():
    import importlib.util
    spec = importlib.util.spec_from_file_location("forrestal_demo", os.path.join(ROOT, "demos", "forrestal.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_forrestal_case_coarse_conserves(tmp_path):
    """The demo's ogive case on its coarse mesh, to 0.25 ms (through the impact): the quarter ogive projectile
    weighs 0.478 kg / 4 exactly, mass and momentum balance, and the contact's impulse on the projectile (the
    history's force, trapezoidal) is its momentum change. (The depth itself is the slow test's.)"""
    from mpi4py import MPI

    from fecrk.run import run_scene
    demo = load_demo()
    values = dict(demo.CASE, **demo.QUICK, velocity=400.0, t_end=2.5e-4)
    _, result = run_scene("penetration", values, output_dir=str(tmp_path), comm=MPI.COMM_WORLD)
    s = result.summary
    assert s["status"] == "completed" and s["symmetry"] == "quarter"
    assert s["projectile_mass_kg"] == pytest.approx(0.478, rel=1e-12) and s["mass_error"] <= 1e-12
    assert s["momentum_balance_error"] <= 1e-6
    change = 0.478 * (s["residual_velocity_m_s"] + 400.0)
    assert change > 0.5 * 0.478 * 400.0                     # the target took most of the momentum
    assert s["contact_impulse_on_projectile_Ns"] == pytest.approx(change, rel=0.02)
    assert s["energy_error"] <= 0.01


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="measured (docs/penetration.md, Session 14): on the 5 mm graded mesh, with "
                   "selective FE and RK points, 85.5 mm against Forrestal's 126.5 mm (0.68), energy error 6e-3 "
                   "(one-point cells: 18 mm, thrown back); the uniform 10 mm mesh reached 144 mm (1.14) only with "
                   "an energy error of 2.8e-2 from its contact, and 90.4 mm (0.715, 2.1e-4) with the edge contact "
                   "of session 16. Session 15: K&C of this f'c resists quasi-static cavity "
                   "expansion about 1.35 times Forrestal's S f'c (scene cavity, rate effects off), the rate effects "
                   "add to that, and the flat tip's deficit works the other way")
def test_forrestal_depth_within_20_percent(tmp_path):
    """demos/forrestal.py at 400 m/s on the 5 mm graded mesh (26,604 cells; about 7 minutes): the depth within
    20 % of Forrestal et al. (1994), with the energy kept to the issue's 2 % (a depth bought with created
    energy is not a result). Covered cheaply by test_forrestal_case_coarse_conserves."""
    depth, _, formula, energy_error = run_forrestal(
        tmp_path, "--set", "cells_xy=80", "--set", "cells_z=60", "--set", "grading_ratio=1.15", "--set",
        "fine_radius=0.045", "--set", "selective_radius=0.04", "--set", "blend_size=local")
    assert energy_error <= 0.02
    assert depth == pytest.approx(formula, rel=0.2)
