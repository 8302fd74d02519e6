"""K&C concrete model (Release III): parameter generation, strengths, TXC, EOS, rates, objectivity, CLI.

Reference numbers are computed here independently from the published formulas (the strength
surfaces, the CEB-FIP DIF) and the LS-DYNA values quoted in /work/shared/data/kcc-reference.md.
"""
import json
import math

import numpy as np
import pytest

from fecrk.materials.base import KIND_KCC, MaterialError
from fecrk.materials.kcc import H_CRACK, H_CRACK_MAX, H_EPS_V, H_LAMBDA, N_HISTORY, KCCConcrete, kcc_update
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
    raw = summarize(run_path(KCCConcrete.from_fc(FC, regularization=False), "uuc"))
    assert raw["residual_stress_difference"] < 0.02 * FC      # no residual strength unconfined


@pytest.mark.parametrize("path, confinement_mpa", [("uuc", 0.0), ("tension", 0.0), ("biaxial", 0.0),
                                                   ("txc", 0.0), ("txc", 20.7), ("txc", 103.4)])
def test_regularisation_leaves_the_peaks(mat, path, confinement_mpa):
    """The peaks come from the surfaces, not from the damage rate: the default (both crack bands) and
    the raw model peak within 0.5% of each other (the band acts past lambda_m only)."""
    raw = KCCConcrete.from_fc(FC, regularization=False)
    peaks = [summarize(run_path(m, path, confinement=confinement_mpa * MPA))["peak_stress_difference"]
             for m in (mat, raw)]
    assert peaks[0] == pytest.approx(peaks[1], rel=0.005)


def test_confined_softening_keeps_the_raw_rate(mat):
    """The compressive band fades out between p = f'c/3 and 0.4 f'c: a TXC at 20.7 MPa (p > 0.45 f'c
    from the start of shearing) follows the raw Release III softening exactly; the uuc path is banded."""
    raw = KCCConcrete.from_fc(FC, regularization=False)
    a = run_path(mat, "txc", confinement=20.7 * MPA, max_strain=0.05, steps=1500)
    b = run_path(raw, "txc", confinement=20.7 * MPA, max_strain=0.05, steps=1500)
    assert np.array_equal(a["stress_difference"], b["stress_difference"])
    assert summarize(a)["residual_stress_difference"] < 0.9 * summarize(a)["peak_stress_difference"]


def test_tension_peak_equals_ft(mat):
    r = run_path(mat, "tension")
    s = summarize(r)
    assert s["peak_stress_difference"] == pytest.approx(mat.ft, rel=0.02)
    assert s["pressure_at_peak"] == pytest.approx(-mat.ft / 3, rel=0.02)
    assert s["residual_stress_difference"] < 0.02 * mat.ft
    # lateral stresses held at 0 while the point carries load (the last percent of the tail, at the
    # shrinking tensile cut-off, may miss the 1e-9 f'c tolerance by kPa)
    loaded = r["stress_difference"] > 0.05 * mat.ft
    assert np.max(r["control_residual"][loaded]) < 1e-9 * FC * 1.001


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
    # the generated table is the 50 MPa one scaled as a whole to the ACI 318 modulus 4700 sqrt(f'c)
    scale = mat.eos_bulk_unload[0] / 1.237930e10
    assert mat.eos_pressure[1] == pytest.approx(18.56895e6 * scale, rel=1e-12)
    assert mat.youngs_modulus == pytest.approx(4700e6 * math.sqrt(FC / 1e6), rel=1e-12)


# --- rate effects -------------------------------------------------------------------------------------
def ceb_dif(rate, fc):
    """CEB-FIP 1990 compressive DIF, written out again independently of kcc_params."""
    a = 1.0 / (5.0 + 9.0 * fc / 10e6)
    rs = 30e-6
    if rate <= 30.0:
        return (rate / rs) ** (1.026 * a)
    return 10 ** (6.156 * a - 2.0) * (rate / rs) ** (1.0 / 3.0)


def test_rate_effects_uuc_peak_at_100_per_s():
    """Where damage reaches lambda_m (eta = 1) the point sits on the maximum surface scaled by the DIF
    of the axial rate. (Past it the dilatant lateral strain rate outgrows the axial one, the largest
    principal rate drives the DIF and the stress can still rise a few percent under a slow, regularised
    softening: a property of the rate measure.)"""
    m = KCCConcrete.from_fc(FC, rate_effects=True)
    r = run_path(m, "uuc", strain_rate=100.0)
    i = int(np.argmax(r["lambda"] >= m.lambda_m))
    assert r["stress_difference"][i] == pytest.approx(ceb_dif(100.0, FC) * FC, rel=0.02)
    # quasi-static rates give no enhancement, and rates off means off
    s0 = summarize(run_path(m, "uuc", strain_rate=1e-5))
    assert s0["peak_stress_difference"] == pytest.approx(FC, rel=0.01)
    s_off = summarize(run_path(KCCConcrete.from_fc(FC), "uuc", strain_rate=100.0))
    assert s_off["peak_stress_difference"] == pytest.approx(FC, rel=0.01)


def test_round_off_strain_at_a_wave_front_gives_the_elastic_update():
    """The penetration scene's fine mesh stopped with ZeroDivisionError in the strain-rate eigenvalue: a
    slab cell ahead of the wave front got the round-off strain increment below (~1e-109, a cell of the
    run of docs/penetration.md, step 75), whose pp^3 and det underflow to 0 (0 / 0). The eigenvalue is now
    taken on the tensor scaled to 1: the update is elastic, the rate exact (scale invariance)."""
    from fecrk.materials.kcc import _max_abs_principal
    m = KCCConcrete.from_fc(41.4e6, density=2300.0, rate_effects=True)
    deps = np.array([3.2942087288219434e-109, 3.2942087288168313e-109, -6.885687802100878e-109,
                     3.2942087288193883e-109, 6.979764741881038e-109, 6.979764741918153e-109])
    s, h = np.zeros(6), m.initial_history()
    modulus = kcc_update(m.params, s, h, deps.copy(), 3.674642150223247e-07, 0.0100799966800111)
    assert modulus == pytest.approx(m.wave_modulus())
    k, g = m.bulk_modulus, m.shear_modulus
    hooke = (k - 2 * g / 3) * deps[:3].sum() + 2 * g * deps[2]
    assert np.all(np.isfinite(s)) and s[2] == pytest.approx(hooke, rel=1e-9)
    unit = deps / 1e-109
    for scale in (1e-109, 1e-60, 1e60):
        assert _max_abs_principal(*(unit * scale)) == pytest.approx(scale * _max_abs_principal(*unit), rel=1e-12)
    assert _max_abs_principal(0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 0.0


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


@pytest.mark.parametrize("size", [3e-6, 3e-5])
def test_returns_meet_the_return_maps_tolerance(mat, size):
    """At the strain increments of explicit steps (3e-6: the uuc scene's) every plastic update ends on the
    failure surface to the return map's tolerance, |sqrt(3 J2) - y| <= 1e-9 (q + ft) (slack 1.2 for q_tr vs
    q), also where the return takes its last secant point without evaluating it. A return that accepted the
    point across the kink at p = f'c/3, where the uuc states sit, missed by 2e-8."""
    from fecrk.materials import kcc
    P = mat.params
    rng = np.random.default_rng(5)
    r = run_path(mat, "uuc", steps=600, return_states=True)
    lam = r["lambda"]
    picks = np.concatenate([rng.choice(np.flatnonzero((lam > 0) & (lam < mat.lambda_m)), 4000),
                            rng.choice(np.flatnonzero(lam >= mat.lambda_m), 4000)])
    worst, plastic = 0.0, 0
    for i in picks:
        s, h = r["_stress"][i].copy(), r["_history"][i].copy()
        d = size * np.array([0.2, 0.2, -1.0, 0.0, 0.0, 0.0]) + 0.1 * size * rng.standard_normal(6)
        kcc_update(P, s, h, d, 1e-6, 0.005)
        if h[3] == r["_history"][i][3]:
            continue
        plastic += 1
        pressure = -(s[0] + s[1] + s[2]) / 3.0
        dev = s.copy()
        dev[:3] += pressure
        j2 = 0.5 * (dev[0] ** 2 + dev[1] ** 2 + dev[2] ** 2) + dev[3] ** 2 + dev[4] ** 2 + dev[5] ** 2
        q = math.sqrt(3.0 * j2)
        j3 = np.linalg.det(_to_tensor(dev))
        cos_t = math.cos(math.acos(min(1.0, max(-1.0, 1.5 * math.sqrt(3.0) * j3 / j2 ** 1.5))) / 3.0)
        worst = max(worst, abs(q - kcc._failure(P, pressure, h[0], cos_t, 1.0)) / (q + mat.ft))
    assert plastic > 7000
    assert worst <= 1.2e-9


def test_cos_third_angle_is_within_two_ulp_of_acos_and_cos():
    from fecrk.materials.kcc import cos_third_angle
    x = np.concatenate([np.linspace(-1.0, 1.0, 200001), -1.0 + np.logspace(-16, -1, 2000),
                        1.0 - np.logspace(-16, -1, 2000), [-1.0, 0.0, 1.0]])
    exact = np.cos(np.arccos(x) / 3.0)
    got = np.array([cos_third_angle(v) for v in x])
    assert np.max(np.abs(got - exact) / np.spacing(exact)) <= 2.0
    assert cos_third_angle(-1.0) == 0.5 and cos_third_angle(1.0) == 1.0


# --- crack-band regularisation (default) ----------------------------------------------------------------
@pytest.mark.parametrize("h", [0.005, 0.01, 0.025])
def test_fracture_energy_regularisation(mat, h):
    """Uniaxial tension of one cell of length h dissipates the fracture energy per unit area (CEB-FIP
    MC90 for 16 mm aggregate by default), whatever h: the whole plastic work, dilatancy included."""
    gf = mat.tensile_fracture_energy
    assert gf == pytest.approx(30.0 * (FC / 10e6) ** 0.7, rel=1e-12)
    r = run_path(mat, "tension", elem_length=h, max_strain=4 * gf / (h * mat.ft) + 2e-4, steps=4000)
    s = summarize(r)
    assert not s["snap_back"]
    assert s["residual_stress_difference"] < 1e-3 * mat.ft
    assert s["dissipated_energy_density_J_m3"] * h == pytest.approx(gf, rel=0.05)


def _held_tension_dissipation(material, h, lateral_ratio, d_axial=4.5e-6):
    """Energy per unit area (J/m^2) of one point pulled axially in strain increments d_axial with the
    lateral strains at lateral_ratio x the axial ones (0: held laterally, 1: hydrostatic tension),
    until the stress is gone: stress work less the recoverable energy at the end, times h."""
    from fecrk.materials.pointdriver import _elastic_energy
    stress, hist = np.zeros(6), material.initial_history()
    deps = np.array([lateral_ratio, lateral_ratio, 1.0, 0.0, 0.0, 0.0]) * d_axial
    work = 0.0
    for _ in range(int((8 * material.tensile_fracture_energy / (h * material.ft) + 3e-4) / d_axial)):
        old = stress.copy()
        kcc_update(material.params, stress, hist, deps, 1e-6, h)
        work += float(np.sum(0.5 * (stress + old)[:3] * deps[:3]))
    assert np.all(np.abs(stress) < 1e-3 * material.ft)
    return (work - _elastic_energy(material.params, stress, hist)) * h


@pytest.mark.parametrize("h", [0.01, 0.025])
@pytest.mark.parametrize("lateral_ratio", [0.0, 1.0])
def test_crack_band_off_the_uniaxial_path(mat, h, lateral_ratio):
    """A cell held laterally (the crack band of a mesh: it reaches the tensile pressure cut-off and
    opens there in hydrostatic tension) and a cell in hydrostatic tension dissipate Gf per unit area
    too: the band's damage follows the work-equivalent strain dW / (rf eta ft). Measured 0.994 / 0.986
    held (h = 10 / 25 mm) and 0.980 / 1.004 hydrostatic; the strain-driven band with Release III's
    rate (1 + p/ft)^-b2 gave 0.31-0.52 held (0.9 x 39.9 MPa, h = 9.4-37.5 mm)."""
    gf = mat.tensile_fracture_energy
    assert _held_tension_dissipation(mat, h, lateral_ratio) == pytest.approx(gf, rel=0.05)


def test_raw_tension_is_not_objective():
    """Without the crack band the dissipation per volume is fixed, so per unit area it grows with h."""
    raw = KCCConcrete.from_fc(FC, regularization=False)
    works = [summarize(run_path(raw, "tension", elem_length=h))["dissipated_energy_density_J_m3"]
             for h in (0.005, 0.025)]
    assert works[0] == pytest.approx(works[1], rel=1e-9)


# --- CLI -------------------------------------------------------------------------------------------------
def test_point_command_writes_outputs_and_json(tmp_path, capsys):
    rc = point_command(["--fc", "45.4e6", "--path", "txc", "--confinement", "20.7e6",
                        "--out", str(tmp_path), "--json", "--set", "omega=0.5"])
    assert rc == 0
    out = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(out[-1])
    assert summary["confinement"] == 20.7e6
    for key in ("peak_stress_difference", "strain_at_peak", "residual_stress_difference",
                "post_peak_strain_at_half_peak", "snap_back", "dissipated_energy_density_J_m3"):
        assert key in summary
    assert summary["elem_length"] == 0.025 and summary["dissipated_energy_density_J_m3"] > 0
    assert (tmp_path / "point_txc.csv").exists() and (tmp_path / "point_txc.png").exists()
    header = (tmp_path / "point_txc.csv").read_text().splitlines()[0]
    assert "stress_difference [Pa]" in header


def test_point_command_reports_snap_back_of_the_raw_model(tmp_path, capsys):
    """The driver's JSON says whether the uuc softening could be followed: raw snaps back; the default
    (with the compressive crack band) does not."""
    out = []
    for extra in (["--raw"], []):
        assert point_command(["--fc", "39.9e6", "--path", "uuc", "--json", "--out", str(tmp_path)] + extra) == 0
        out.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    assert out[0]["snap_back"] and not out[1]["snap_back"]
    assert out[0]["post_peak_strain_at_half_peak"] < 2.0 * out[0]["strain_at_peak"]
    assert out[1]["dissipated_energy_density_J_m3"] > 3.0 * out[0]["dissipated_energy_density_J_m3"]


@pytest.mark.parametrize("argv, field", [
    (["--fc", "-45e6", "--path", "uuc"], "fc"),
    (["--path", "uuc", "--elem-length", "0"], "elem_length"),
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
def test_raw_uuc_softening_snaps_back():
    """Raw rates (regularization = False): with the generic damage table (lambda_z = 5.7e-4), b1 = 1.6
    and omega = 0.5 the continuum uuc branch (uniaxial_path, parametrised by lambda) reaches its
    largest axial strain about 1e-3 past the peak (sigma ~ 0.47 f'c there) and then snaps back to
    sigma = 0 at a smaller strain: under axial strain control the stress must drop there. The driver
    follows the branch up to the snap-back and reports it."""
    from fecrk.materials.kcc import uuc_softening_path
    raw = KCCConcrete.from_fc(FC, regularization=False)
    path = uuc_softening_path(raw.params)
    assert path["snap_back"]
    assert 0.8e-3 < path["max_axial_strain"] < 1.2e-3
    i_max = int(np.argmax(path["axial_strain"]))
    assert 0.4 * FC < path["stress"][i_max] < 0.6 * FC
    r = run_path(raw, "uuc")
    s = summarize(r)
    assert s["snap_back"]
    e, sd = r["axial_strain"], r["stress_difference"]
    e_pk = s["strain_at_peak"]
    sig_drv = np.interp(e_pk + 0.4e-3, e, sd)
    sig_path = np.interp(0.4e-3, path["axial_strain"][: i_max + 1], path["stress"][: i_max + 1])
    assert sig_drv == pytest.approx(sig_path, rel=0.03)
    assert np.interp(2.0 * e_pk, e, sd) < 0.02 * FC


@pytest.mark.parametrize("fc", [20e6, 39.9e6, 80e6])
def test_default_uuc_softens_without_snap_back(fc):
    """The default compressive crack band (Nakamura & Higai's Gfc) at the driver's default 25 mm cell:
    the uuc point softens gradually at 20-80 MPa; the raw model (regularization = False) snaps back."""
    from fecrk.materials.kcc_params import compressive_fracture_energy
    banded = KCCConcrete.from_fc(fc)
    assert banded.compressive_fracture_energy == pytest.approx(compressive_fracture_energy(fc), rel=1e-12)
    s = summarize(run_path(banded, "uuc"))
    assert s["peak_stress_difference"] == pytest.approx(fc, rel=0.01)
    assert not s["snap_back"]
    assert summarize(run_path(KCCConcrete.from_fc(fc, regularization=False), "uuc"))["snap_back"]


def test_compressive_fracture_energy_regularisation():
    """The compressive crack band: the post-peak damage rate is multiplied by g_post h/(Gc - g_pre h),
    so a uniaxial cell of length h dissipates Gc per unit area in all; sigma(lambda) is unchanged."""
    from fecrk.materials.kcc import P_G0C_PRE, uniaxial_path, uuc_softening_path
    from fecrk.materials.kcc_params import compressive_fracture_energy
    h = 0.15 / 8
    gc = compressive_fracture_energy(FC)
    assert gc == pytest.approx(8.8e3 * math.sqrt(FC / 1e6), rel=1e-12)
    mat = KCCConcrete.from_fc(FC)
    assert mat.compressive_fracture_energy == pytest.approx(gc, rel=1e-12)   # on by default
    assert KCCConcrete.from_fc(FC, regularization=False).compressive_fracture_energy == 0.0
    path = uuc_softening_path(mat.params, elem_length=h)
    assert not path["snap_back"]
    assert (path["g0c"] + mat.params[P_G0C_PRE]) * h == pytest.approx(gc, rel=1e-9)
    raw = uniaxial_path(KCCConcrete.from_fc(FC, regularization=False).params, "uuc")
    assert np.allclose(path["stress"], raw["stress"], rtol=1e-12)
    r = run_path(mat, "uuc", elem_length=h, max_strain=0.12, steps=12000)
    # no vertical drop: every step loses < 3% f'c
    assert np.max(-np.diff(r["stress_difference"])) < 0.03 * FC
    s = summarize(r)
    assert s["peak_stress_difference"] == pytest.approx(FC, rel=0.01)
    assert s["residual_stress_difference"] < 0.01 * FC
    assert s["dissipated_energy_density_J_m3"] * h == pytest.approx(gc, rel=0.05)


def test_dif_is_held_beyond_the_data():
    """Each DIF curve stops growing at the end of its data (CEB-FIP compression 300 /s, Malvar & Ross
    tension 160 /s): equal to the formula below, constant above."""
    m = KCCConcrete.from_fc(34.5e6, rate_effects=True)
    p_c, p_t = 34.5e6, -m.ft
    assert m.dif(250.0, p_c) == pytest.approx(ceb_dif(250.0, 34.5e6), rel=1e-12)
    assert m.dif(1e4, p_c) == m.dif(300.0, p_c) == pytest.approx(ceb_dif(300.0, 34.5e6), rel=1e-12)
    d = 1.0 / (1.0 + 8.0 * 3.45)
    assert m.dif(100.0, p_t) == pytest.approx(10 ** (6 * d - 2) * (100.0 / 1e-6) ** (1 / 3), rel=1e-12)
    assert m.dif(1e4, p_t) == m.dif(160.0, p_t) > m.dif(100.0, p_t)
    held = KCCConcrete.from_fc(34.5e6, rate_effects=True, dif_tension_max_rate=1e4)
    assert held.dif(1e4, p_t) > 2.0 * m.dif(1e4, p_t)


def test_a_reclosing_crack_carries_no_compression_while_it_is_open():
    """One point opened hydrostatically to eps_v = 0.05 (past the tensile cut-off: the volume opens at p =
    -ft and the point damages fully), then closed: while the crack is open the pressure stays zero, and
    once the volume is back past the reference the point carries the pressure of a virgin point
    compressed by the same volume (the crack has shut; no dilatancy on this path)."""
    m = KCCConcrete.from_fc(FC, rate_effects=False)
    s, h = np.zeros(6), m.initial_history()
    step = 1e-4
    hydro = np.array([step / 3] * 3 + [0.0, 0.0, 0.0])
    for _ in range(500):
        kcc_update(m.params, s, h, hydro, 1e-6, 0.05)
    assert -s[:3].mean() <= 0.0                                    # at the cut-off, in tension
    assert h[H_CRACK] > 0.049                                      # nearly all of it an open crack
    for _ in range(499):
        kcc_update(m.params, s, h, -hydro, 1e-6, 0.05)
        assert abs(s[:3].mean()) < 1e-6 * FC
    for _ in range(11):
        kcc_update(m.params, s, h, -hydro, 1e-6, 0.05)
    assert h[H_CRACK] == 0.0
    virgin_s, virgin_h = np.zeros(6), m.initial_history()
    for _ in range(10):
        kcc_update(m.params, virgin_s, virgin_h, -hydro, 1e-6, 0.05)
    assert h[H_EPS_V] == pytest.approx(virgin_h[H_EPS_V], abs=1e-15)
    assert s[:3].mean() == pytest.approx(virgin_s[:3].mean(), rel=1e-9)
    assert s[:3].mean() < -0.3 * FC / 3


def test_a_partly_open_crack_unloads_elastically_closes_at_zero_pressure_and_reopens_undamaged():
    """Opened just past the cut-off (crack 2e-4), then closed: the pressure rises from the cut-off with the
    bulk modulus while the crack keeps its opening, holds at zero while the crack shuts, and the crack is shut
    when the volume is back to the elastic strain of p = 0. Pulled again, it re-opens at zero pressure up to
    its widest opening with no new damage, the solid then loads elastically, and only new opening past the
    cut-off damages."""
    m = KCCConcrete.from_fc(FC, rate_effects=False)
    s, h = np.zeros(6), m.initial_history()
    k = m.bulk_modulus
    opened = m.ft / k + 2e-4
    n = 20
    for _ in range(n):
        kcc_update(m.params, s, h, np.array([opened / (3 * n)] * 3 + [0.0] * 3), 1e-6, 0.05)
    p_cut, crack = -s[:3].mean(), h[H_CRACK]        # the cut-off pressure, < 0 (tension)
    assert p_cut < 0.0 and crack == pytest.approx(opened + p_cut / k, rel=1e-6)
    back = 0.5 * (-p_cut) / k                                      # half way back to p = 0, elastic
    kcc_update(m.params, s, h, np.array([-back / 3] * 3 + [0.0] * 3), 1e-6, 0.05)
    assert h[H_CRACK] == crack
    assert -s[:3].mean() == pytest.approx(0.5 * p_cut, rel=1e-6)
    kcc_update(m.params, s, h, np.array([-(back + 0.5 * crack) / 3] * 3 + [0.0] * 3), 1e-6, 0.05)
    assert h[H_CRACK] == pytest.approx(0.5 * crack, rel=1e-6) and abs(s[:3].mean()) < 1e-9 * FC
    kcc_update(m.params, s, h, np.array([-(0.5 * crack + 1e-5) / 3] * 3 + [0.0] * 3), 1e-6, 0.05)
    assert h[H_CRACK] == 0.0 and -s[:3].mean() == pytest.approx(k * 1e-5, rel=1e-6)
    # pulled again: the solid unloads to p = 0, then the crack re-opens at zero pressure without new damage
    lam, crack_max = h[H_LAMBDA], h[H_CRACK_MAX]
    assert crack_max == pytest.approx(crack, rel=1e-12)
    kcc_update(m.params, s, h, np.array([(1e-5 + 0.75 * crack) / 3] * 3 + [0.0] * 3), 1e-6, 0.05)
    assert h[H_CRACK] == pytest.approx(0.75 * crack, rel=1e-6) and abs(s[:3].mean()) < 1e-9 * FC
    assert h[H_LAMBDA] == lam and h[H_CRACK_MAX] == crack_max
    # past the widest opening the solid loads elastically (half way to the cut-off here), still undamaged
    kcc_update(m.params, s, h, np.array([(0.25 * crack + 0.5 * (-p_cut) / k) / 3] * 3 + [0.0] * 3), 1e-6, 0.05)
    assert h[H_CRACK] == pytest.approx(crack, rel=1e-6) and -s[:3].mean() == pytest.approx(0.5 * p_cut, rel=1e-5)
    assert h[H_LAMBDA] == lam
    # and past the cut-off it opens new crack, which damages
    kcc_update(m.params, s, h, np.array([((-p_cut) / k + 1e-5) / 3] * 3 + [0.0] * 3), 1e-6, 0.05)
    assert h[H_CRACK_MAX] > crack_max and h[H_CRACK] == h[H_CRACK_MAX] and h[H_LAMBDA] > lam


def test_the_update_is_continuous_along_cyclic_paths_that_open_and_close_cracks():
    """A 1e-13 relative change of every strain increment changes the stress by round-off only, along random
    cyclic paths (volume swinging through the tensile cut-off, shear, rate effects on) that open cracks and
    close them again: no branch of the update (cut-off, crack closure, the dilatant return that fills an
    open crack) jumps. Why: a closing crack sits at p = 0, where a fully damaged point's cut-off meets the
    residual surface; a dilatant return that compressed the solid there, while the cut-off branch did not,
    made a 1e-13 change move the stress by 30 % (found while building the closure)."""
    m = KCCConcrete.from_fc(41.4e6, rate_effects=True)
    rng = np.random.default_rng(1)
    closed = 0
    for trial in range(50):
        path = rng.standard_normal((120, 6)) * 1.5e-5
        path[:, :3] += 4e-5 * np.sin(np.arange(120)[:, None] / 10.0 + trial)
        runs = []
        for scale in (1.0, 1.0 + 1e-13):
            s, h = np.zeros(6), m.initial_history()
            out, cracks = [], []
            for d in path:
                kcc_update(m.params, s, h, d * scale, 1e-6, 0.03)
                out.append(s.copy())
                cracks.append(h[H_CRACK])
            runs.append(np.array(out))
        cracks = np.array(cracks)
        closed += bool(np.any(np.diff(cracks) < 0.0))
        assert np.abs(runs[0] - runs[1]).max() <= 1e-9 * np.abs(runs[0]).max(), trial
    assert closed >= 10          # the paths do close cracks
