"""K&C concrete model (Release III): parameter generation, strengths, TXC, EOS, rates, objectivity, CLI.

Reference numbers are computed here independently from the published formulas (the strength
surfaces, the CEB-FIP DIF) and the LS-DYNA values quoted in /work/shared/data/kcc-reference.md.
"""
import json
import math

import numpy as np
import pytest

from fecrk.materials.base import KIND_KCC, MaterialError
from fecrk.materials.kcc import N_HISTORY, KCCConcrete, kcc_update
from fecrk.materials.pointdriver import point_command, run_path, summarize

FC = 45.4e6
MPA = 1.0e6


@pytest.fixture(scope="module")
def mat():
    return KCCConcrete.from_fc(FC)


def max_surface(m, p):
    """Maximum surface above p = f'c/3 straight from Eq. 24."""
    assert p >= m.fc / 3.0
    return m.a0 + p / (m.a1 + m.a2 * p)


def residual_surface(m, p):
    return p / (m.a1f + m.a2f * p)


# --- parameters -----------------------------------------------------------------------------------
def test_generated_parameters_match_lsdyna_values(mat):
    # LS-DYNA automatic generation at f'c = 45.4 MPa, as printed by Yin (2023), to the digits printed
    assert mat.a0 / MPA == pytest.approx(13.42, abs=0.005)
    assert mat.a1 == pytest.approx(0.4463, abs=5e-5)
    assert mat.a2 * MPA == pytest.approx(0.001780, abs=5e-7)
    assert mat.a0y / MPA == pytest.approx(10.13, abs=0.005)
    assert mat.a1y == pytest.approx(0.625, abs=5e-4)
    assert mat.a2y * MPA == pytest.approx(0.005676, abs=5e-7)
    assert mat.a1f == pytest.approx(0.4417, abs=5e-5)
    assert mat.a2f * MPA == pytest.approx(0.002608, abs=5e-7)
    assert mat.ft / MPA == pytest.approx(3.8274, rel=2e-4)
    # fyc is our fixed point of the yield surface; 20.354 vs 20.36 printed (rounded a0y digits)
    assert mat.fyc / MPA == pytest.approx(20.36, rel=5e-4)
    # normalised forms and the R7 (not R6) damage parameters
    assert mat.a0 / FC == pytest.approx(0.2956, abs=5e-5)
    assert mat.a2 * FC == pytest.approx(0.0808, abs=5e-5)
    assert mat.a0y / FC == pytest.approx(0.2231, abs=5e-5)
    assert mat.a2y * FC == pytest.approx(0.2577, abs=5e-5)
    assert mat.a2f * FC == pytest.approx(0.1184, abs=5e-5)
    fc_psi = FC / 6894.757293168361
    assert mat.ft == pytest.approx(1.58 * (fc_psi ** 2) ** (1 / 3) * 6894.757293168361, rel=1e-9)
    assert (mat.b1, mat.b2, mat.b3, mat.omega) == (1.6, 1.35, 1.15, 0.5)
    assert mat.lambda_m == pytest.approx(5.6e-5)
    # the maximum surface passes through uniaxial compression
    assert max_surface(mat, FC / 3) == pytest.approx(FC, rel=1e-4)


def test_contract(mat):
    assert mat.kind == KIND_KCC
    for name in ("lambda", "delta", "eps_v", "eps_p"):
        assert name in mat.history_names
    assert mat.num_history == N_HISTORY == len(mat.initial_history())
    assert mat.params.dtype == np.float64 and mat.params.ndim == 1
    k, g = mat.bulk_modulus, mat.shear_modulus
    assert mat.wave_modulus() == pytest.approx(k + 4 * g / 3)
    s, h = np.zeros(6), mat.initial_history()
    m_wave = kcc_update(mat.params, s, h, np.array([-1e-6, 0, 0, 0, 0, 0.0]), 1e-6, 0.1)
    assert m_wave == pytest.approx(mat.wave_modulus())


def test_bad_overrides_raise_naming_the_field():
    with pytest.raises(MaterialError, match="omega"):
        KCCConcrete.from_fc(FC, omega=1.5)
    with pytest.raises(MaterialError, match="b1"):
        KCCConcrete.from_fc(FC, b1=-1.0)
    with pytest.raises(MaterialError, match="poisson_ratio"):
        KCCConcrete.from_fc(FC, poisson_ratio=0.5)
    with pytest.raises(MaterialError, match="not_a_parameter"):
        KCCConcrete.from_fc(FC, not_a_parameter=1.0)
    with pytest.raises(MaterialError, match="fc"):
        KCCConcrete.from_fc(-45.4e6)
    with pytest.raises(MaterialError, match="damage_eta"):
        KCCConcrete.from_fc(FC, damage_eta=[0.0] * 13)
    with pytest.raises(MaterialError, match="eos_pressure"):
        KCCConcrete.from_fc(FC, eos_pressure=[0.0] * 10)
    ok = KCCConcrete.from_fc(FC, b1=1.2, omega=0.75)
    assert ok.b1 == 1.2 and ok.omega == 0.75


# --- strengths --------------------------------------------------------------------------------------
def test_uuc_peak_equals_fc(mat):
    s = summarize(run_path(mat, "uuc"))
    assert s["peak_stress_difference"] == pytest.approx(FC, rel=0.01)
    assert s["delta_at_peak"] == pytest.approx(1.0, abs=0.02)
    assert 1.5e-3 < s["strain_at_peak"] < 4e-3
    assert s["residual_stress_difference"] < 0.02 * FC      # no residual strength unconfined


def test_tension_peak_equals_ft(mat):
    r = run_path(mat, "tension")
    s = summarize(r)
    assert s["peak_stress_difference"] == pytest.approx(mat.ft, rel=0.02)
    assert s["pressure_at_peak"] == pytest.approx(-mat.ft / 3, rel=0.02)
    assert s["residual_stress_difference"] < 0.02 * mat.ft
    assert r["unconverged_steps"] == 0


def test_equal_biaxial_peak(mat):
    s = summarize(run_path(mat, "biaxial"))
    assert s["peak_stress_difference"] == pytest.approx(1.15 * FC, rel=0.03)


# --- triaxial compression ------------------------------------------------------------------------------
@pytest.mark.parametrize("confinement_mpa", [20.7, 34.5, 68.9, 103.4])
def test_txc_peak_on_maximum_surface(mat, confinement_mpa):
    conf = confinement_mpa * MPA
    r = run_path(mat, "txc", confinement=conf)
    s = summarize(r)
    assert r["unconverged_steps"] == 0
    i0 = r["hydro_rows"]
    assert np.max(np.abs(r["lateral_stress"][i0:] + conf)) < 1e-6 * FC
    # the pressure at the peak is the TXC one, conf + dsigma/3
    assert s["pressure_at_peak"] == pytest.approx(conf + s["peak_stress_difference"] / 3, rel=1e-6)
    assert s["peak_stress_difference"] == pytest.approx(max_surface(mat, s["pressure_at_peak"]),
                                                        rel=0.01)
    assert s["delta_at_peak"] == pytest.approx(1.0, abs=0.02)
    # confinement raises strength and ductility
    assert s["peak_stress_difference"] > 2.0 * FC
    assert s["strain_at_peak"] > 5e-3


@pytest.mark.parametrize("confinement_mpa, max_strain", [(20.7, 0.1), (34.5, 0.3)])
def test_txc_residual_on_residual_surface(mat, confinement_mpa, max_strain):
    conf = confinement_mpa * MPA
    r = run_path(mat, "txc", confinement=conf, max_strain=max_strain, steps=3000)
    s = summarize(r)
    p_end = r["pressure"][-1]
    assert s["residual_stress_difference"] == pytest.approx(residual_surface(mat, p_end), rel=0.01)
    delta = r["delta"]
    i_peak = int(np.argmax(r["stress_difference"]))
    assert np.all(np.diff(delta) >= -1e-12)                  # damage never heals
    assert delta[i_peak] == pytest.approx(1.0, abs=0.02)    # delta passes 1 at the peak
    assert delta[-1] > 1.93                                  # and tends to 2 on the residual


def test_txc_hydrostatic_phase_reaches_confinement(mat):
    conf = 34.5 * MPA
    r = run_path(mat, "txc", confinement=conf)
    i = r["hydro_rows"]
    assert r["pressure"][i] == pytest.approx(conf, rel=1e-8)
    assert r["stress_difference"][i] == pytest.approx(0.0, abs=1e-6 * FC)
    assert r["net_axial_strain"][i] == 0.0


# --- equation of state -----------------------------------------------------------------------------------
def test_hydrostatic_follows_eos_and_unloads_with_bulk_modulus(mat):
    r = run_path(mat, "hydrostatic", max_strain=0.1, steps=500)
    ln_v = -r["volumetric_strain"]                          # ln(V/V0), negative in compaction
    p = r["pressure"]
    i = int(np.argmax(p))
    expected = np.interp(ln_v[: i + 1], mat.eos_strain[::-1], mat.eos_pressure[::-1])
    assert np.max(np.abs(p[: i + 1] - expected)) < 1e-6 * p[i]
    assert r["stress_difference"][i] == pytest.approx(0.0, abs=1e-3)
    k_unload = np.interp(ln_v[i], mat.eos_strain[::-1], mat.eos_bulk_unload[::-1])
    slope = np.diff(p[i:]) / np.diff(-ln_v[i:])
    assert np.allclose(slope, k_unload, rtol=1e-6)
    assert p[-1] == pytest.approx(0.0, abs=1e-3 * p[i])
    # permanent compaction: the unloaded volume stays below V0
    assert ln_v[-1] < -0.05
    # the generated table is the 50 MPa one scaled by (f'c/50 MPa)^0.638
    assert mat.eos_pressure[1] == pytest.approx(18.56895e6 * (FC / 50e6) ** 0.638, rel=1e-9)


# --- rate effects -------------------------------------------------------------------------------------
def ceb_dif(rate, fc):
    """CEB-FIP 1990 compressive DIF, written out again independently of kcc_params."""
    a = 1.0 / (5.0 + 9.0 * fc / 10e6)
    rs = 30e-6
    if rate <= 30.0:
        return (rate / rs) ** (1.026 * a)
    return 10 ** (6.156 * a - 2.0) * (rate / rs) ** (1.0 / 3.0)


def test_rate_effects_uuc_peak_at_100_per_s():
    m = KCCConcrete.from_fc(FC, rate_effects=True)
    s = summarize(run_path(m, "uuc", strain_rate=100.0))
    assert s["peak_stress_difference"] == pytest.approx(ceb_dif(100.0, FC) * FC, rel=0.02)
    # quasi-static rates give no enhancement, and rates off means off
    s0 = summarize(run_path(m, "uuc", strain_rate=1e-5))
    assert s0["peak_stress_difference"] == pytest.approx(FC, rel=0.01)
    s_off = summarize(run_path(KCCConcrete.from_fc(FC), "uuc", strain_rate=100.0))
    assert s_off["peak_stress_difference"] == pytest.approx(FC, rel=0.01)


def test_dif_values_match_reference():
    from fecrk.materials import kcc_params as kp
    # kcc-reference.md [derived] numbers at f'c = 45.6 MPa
    assert kp.dif_compression(1.0, 45.6e6) == pytest.approx(1.261, abs=1e-3)
    assert kp.dif_compression(100.0, 45.6e6) == pytest.approx(2.032, abs=1e-3)
    assert kp.dif_tension(1.0, 45.6e6) == pytest.approx(1.446, abs=1e-3)
    assert kp.dif_tension(100.0, 45.6e6) == pytest.approx(6.710, abs=1e-3)


# --- objectivity / isotropy ------------------------------------------------------------------------------
def _invariants(s):
    t = np.array([[s[0], s[3], s[5]], [s[3], s[1], s[4]], [s[5], s[4], s[2]]])
    p = -np.trace(t) / 3
    dev = t + p * np.eye(3)
    return np.array([p, 0.5 * np.sum(dev * dev), np.linalg.det(dev)])


def _to_voigt(t):
    return np.array([t[0, 0], t[1, 1], t[2, 2], t[0, 1], t[1, 2], t[0, 2]])


def _to_tensor(v):
    return np.array([[v[0], v[3], v[5]], [v[3], v[1], v[4]], [v[5], v[4], v[2]]])


def test_rotated_strain_path_gives_same_invariants():
    m = KCCConcrete.from_fc(FC, rate_effects=True)
    angle = 0.7
    axis = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    q = np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx
    base = _to_tensor(np.array([-1.0, 0.3, 0.25, 0.1, -0.05, 0.2]) * 1e-5)
    s_a, h_a = np.zeros(6), m.initial_history()
    s_b, h_b = np.zeros(6), m.initial_history()
    checked_plastic = False
    for k in range(600):
        d = base if k < 450 else -0.5 * base                 # load into softening, then unload
        kcc_update(m.params, s_a, h_a, _to_voigt(d), 1e-6, 0.1)
        kcc_update(m.params, s_b, h_b, _to_voigt(q @ d @ q.T), 1e-6, 0.1)
        inv_a, inv_b = _invariants(s_a), _invariants(s_b)
        scale = np.array([FC, FC ** 2, FC ** 3])
        assert np.all(np.abs(inv_a - inv_b) <= 1e-9 * np.maximum(np.abs(inv_a), 1e-6 * scale))
        assert np.allclose(h_a, h_b, rtol=1e-9, atol=1e-15)
        checked_plastic |= h_a[1] > 1.0
        # the rotated frame's stress is the rotated stress
    assert checked_plastic
    assert np.allclose(q @ _to_tensor(s_a) @ q.T, _to_tensor(s_b), rtol=0, atol=1e-8 * FC)


# --- return map -------------------------------------------------------------------------------------
def test_failure_slope_matches_central_difference(mat):
    """The analytic dy/dp that sets the dilatancy equals a central difference of the failure surface
    (away from the surfaces' kinks, where the one-sided slopes differ), in tension, on every branch of
    psi(p), hardening and softening, with and without a DIF."""
    from fecrk.materials import kcc
    P = mat.params
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(4000):
        p = rng.uniform(-mat.ft, 12.0 * mat.fc)
        lam = rng.choice([0.0, rng.uniform(0.0, mat.lambda_m), rng.uniform(mat.lambda_m, 3.0 * P[kcc.P_LAM + 12])])
        cos_t = rng.uniform(0.5, 1.0)
        rf = rng.choice([1.0, rng.uniform(1.0, 3.0)])
        h = 1e-6 * (abs(p) + mat.ft)
        y0, yl, yr = (kcc._failure(P, q, lam, cos_t, rf) for q in (p, p - h, p + h))
        left, right = (y0 - yl) / h, (yr - y0) / h
        if abs(left - right) > 1e-4 * (abs(left) + abs(right) + 1e-3):
            continue
        checked += 1
        assert kcc._failure_slope(P, p, lam, cos_t, rf) == pytest.approx((yr - yl) / (2 * h), rel=1e-7, abs=1e-9)
    assert checked > 3000


@pytest.mark.parametrize("size", [1e-5, 3e-4, 3e-3])
def test_plastic_states_lie_on_the_failure_surface(mat, size):
    """After a plastic update sqrt(3 J2) = y(p, lambda, theta) to the return map's tolerance, for explicit-size
    increments (one Newton and one secant step) and for large ones that cross nodes of the damage table
    (the bracketing walk); lambda never decreases."""
    from fecrk.materials import kcc
    P = mat.params
    rng = np.random.default_rng(2)
    r = run_path(mat, "uuc", steps=300, return_states=True)
    states = rng.choice(len(r["lambda"]), 300)
    plastic = 0
    for i in states:
        s, h = r["_stress"][i].copy(), r["_history"][i].copy()
        lam0 = h[0]
        d = size * np.array([0.2, 0.2, -1.0, 0, 0, 0]) + 0.1 * size * rng.standard_normal(6)
        kcc_update(P, s, h, d, 1e-6, 0.05)
        assert h[0] >= lam0
        if h[3] == r["_history"][i][3]:
            continue                                    # elastic step
        plastic += 1
        dev = s.copy()
        pressure = -(s[0] + s[1] + s[2]) / 3.0
        dev[:3] += pressure
        j2 = 0.5 * (dev[0] ** 2 + dev[1] ** 2 + dev[2] ** 2) + dev[3] ** 2 + dev[4] ** 2 + dev[5] ** 2
        q = math.sqrt(3.0 * j2)
        if q == 0.0:
            continue
        j3 = np.linalg.det(_to_tensor(dev))
        cos_t = math.cos(math.acos(min(1.0, max(-1.0, 1.5 * math.sqrt(3.0) * j3 / j2 ** 1.5))) / 3.0)
        y = kcc._failure(P, pressure, h[0], cos_t, 1.0)
        assert q == pytest.approx(y, rel=1e-6, abs=1e-6 * mat.ft)
    assert plastic > 150


# --- optional regularisation ----------------------------------------------------------------------------
@pytest.mark.parametrize("h", [0.02, 0.05])
def test_fracture_energy_regularisation(h):
    gf = 100.0
    m = KCCConcrete.from_fc(FC, tensile_fracture_energy=gf, omega=0.0)
    r = run_path(m, "tension", elem_length=h, max_strain=3 * gf / (h * m.ft) + 2e-4, steps=3000)
    lam, sd, ep = r["lambda"], r["stress_difference"], r["eps_p"]
    soft = lam >= m.lambda_m
    work = np.sum(0.5 * (sd[1:] + sd[:-1]) * np.diff(ep) * soft[1:])
    assert work == pytest.approx(gf / h, rel=0.03)


# --- CLI -------------------------------------------------------------------------------------------------
def test_point_command_writes_outputs_and_json(tmp_path, capsys):
    rc = point_command(["--fc", "45.4e6", "--path", "txc", "--confinement", "20.7e6",
                        "--out", str(tmp_path), "--json", "--set", "omega=0.5"])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert summary["confinement"] == 20.7e6
    for key in ("peak_stress_difference", "strain_at_peak", "residual_stress_difference"):
        assert key in summary
    assert (tmp_path / "point_txc.csv").exists() and (tmp_path / "point_txc.png").exists()
    header = (tmp_path / "point_txc.csv").read_text().splitlines()[0]
    assert "stress_difference [Pa]" in header


@pytest.mark.parametrize("argv, field", [
    (["--fc", "-45e6", "--path", "uuc"], "fc"),
    (["--path", "shear"], "path"),
    (["--path", "uuc", "--set", "nonsense=1"], "nonsense"),
    (["--path", "uuc", "--set", "omega=3"], "omega"),
    (["--path", "txc", "--confinement", "-1e6"], "confinement"),
])
def test_point_command_bad_input(argv, field, tmp_path, capsys):
    rc = point_command(argv + ["--out", str(tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]


# --- post-peak uniaxial compression ---------------------------------------------------------------------
def test_uuc_softening_shape_and_snap_back(mat):
    """With the generic damage table (lambda_z = 5.7e-4), b1 = 1.6, omega = 0.5 the continuum uuc branch
    (uuc_softening_path, parametrised by lambda) reaches its largest axial strain only 0.83e-3 past the
    peak (sigma ~ 0.55 f'c there) and then snaps back to sigma = 0 at a smaller strain: under axial
    strain control the stress must drop at that point (the driver flags one step). The driver follows
    the branch up to the snap-back."""
    from fecrk.materials.kcc import uuc_softening_path
    path = uuc_softening_path(mat.params)
    assert path["snap_back"]
    assert 0.7e-3 < path["max_axial_strain"] < 1.0e-3
    i_max = int(np.argmax(path["axial_strain"]))
    assert 0.45 * FC < path["stress"][i_max] < 0.65 * FC
    r = run_path(mat, "uuc")
    s = summarize(r)
    e, sd = r["axial_strain"], r["stress_difference"]
    assert r["unconverged_steps"] == 1
    # driver and continuum branch agree 0.4e-3 past the peak (before the snap-back)
    e_pk = s["strain_at_peak"]
    sig_drv = np.interp(e_pk + 0.4e-3, e, sd)
    sig_path = np.interp(0.4e-3, path["axial_strain"][: i_max + 1], path["stress"][: i_max + 1])
    assert sig_drv == pytest.approx(sig_path, rel=0.03)
    assert np.interp(2.0 * e_pk, e, sd) < 0.02 * FC


def test_compressive_fracture_energy_regularisation():
    """Optional crack band in compression: the post-peak compressive damage rate is multiplied by
    g0c h/Gc, so the post-peak plastic work per unit volume is Gc/h; below g0c h/Gc ~ 0.145 the branch
    no longer snaps back and the single point softens gradually."""
    from fecrk.materials.kcc import P_G0C, uuc_softening_path
    gc, h = 2.0e4, 0.15 / 8
    m = KCCConcrete.from_fc(FC, compressive_fracture_energy=gc)
    assert m.params[P_G0C] * h / gc < 0.145
    path = uuc_softening_path(m.params, elem_length=h)
    assert not path["snap_back"]
    assert path["g0c"] == pytest.approx(gc / h, rel=0.01)
    r = run_path(m, "uuc", elem_length=h, max_strain=0.06, steps=12000)
    # no vertical drop: every step loses < 2% f'c (the driver may flag a step or two in the last
    # MPa of the tail, where the stress reaches the tensile cut-off)
    assert np.max(-np.diff(r["stress_difference"])) < 0.02 * FC
    s = summarize(r)
    assert s["peak_stress_difference"] == pytest.approx(FC, rel=0.01)
    e, sd = r["axial_strain"], r["stress_difference"]
    e_pk = s["strain_at_peak"]
    expect_2x = np.interp(e_pk, path["axial_strain"], path["stress"])   # branch at eps_pk past peak
    assert np.interp(2.0 * e_pk, e, sd) == pytest.approx(expect_2x, rel=0.03)
    assert 0.9 * FC < expect_2x < 0.99 * FC
    # plastic work past the peak, sigma d eps_a^p with eps_a^p = eps_a - sigma/E
    i = int(np.argmax(sd))
    ep = e - sd / m.youngs_modulus
    work = np.sum(0.5 * (sd[i + 1:] + sd[i:-1]) * np.diff(ep[i:]))
    assert work * h == pytest.approx(gc, rel=0.05)
    # regularisation off by default: same curve as before
    assert KCCConcrete.from_fc(FC).params[P_G0C] == 0.0
