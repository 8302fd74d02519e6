"""K&C concrete model, Release III (Malvar et al. 1997; LS-DYNA *MAT_072R3), as a numba point update.

Formulation (the paper's Section 3; SI units, tension positive, pressure p = -tr(sigma)/3):

* Three strength surfaces on the compressive meridian, ``dsigma_i = a0i + p/(a1i + a2i p)`` for the
  maximum (m), yield (y) and residual (r, a0f = 0) surfaces, with the Release III low-pressure and
  tensile branches: ``dsigma_m = 1.5 (p + ft)/psi(p)`` for 0 <= p < f'c/3 and ``3 (p + ft)`` for p < 0;
  ``dsigma_y = 1.35 ft + 3 p (1 - 1.35 ft/fyc)`` for 0 <= p < fyc/3 and ``1.35 (p + ft)`` for p < 0;
  ``dsigma_r = 0`` for p < 0. Negative values are clipped to 0.
* Failure surface (Eq. 23): ``eta (dsigma_m - dsigma_y) + dsigma_y`` for lambda < lambda_m and
  ``eta (dsigma_m - dsigma_r) + dsigma_r`` beyond; in tension (p < 0) the softening branch is
  ``eta dsigma_m(p/eta) = 3 (p + eta ft)``, so the tensile pressure cut-off shrinks with eta.
* Lode dependence: Willam-Warnke ``r'(theta, psi)`` with r' = psi on the tensile meridian and 1 on the
  compressive one, and the pressure-dependent meridian ratio psi(p) of Release III (piecewise linear:
  0.5 for p <= 0, 0.5 + 1.5 ft/f'c at f'c/3, the equal-biaxial point at 2 alpha f'c/3, 0.753 at 3 f'c,
  1 at 8.45 f'c). With it uniaxial tension gives ft and equal biaxial compression gives 1.15 f'c.
* Damage (Eqs. 27-28): ``dlambda = deps_p / (r_f (1 + p/(r_f ft))^b)``, b = b1 for p >= 0 and b2 for
  p < 0; volumetric damage ``b3 f_d k_d deps_v`` when the point sits on the tensile pressure cut-off
  (near hydrostatic tension, ``f_d = 1 - (sqrt(3 J2)/|p|)/0.1``). ``delta = 2 lambda/(lambda +
  lambda_m)`` (Eq. 30).
* Flow (Eq. 26): ``g = sqrt(3 J2) - omega y``; the deviatoric flow is radial, the volumetric plastic
  strain is ``omega dmu dy/dp`` (dilatant), fed to the EOS as a plastic volume change.
* Pressure: tabulated compaction EOS on ln(V/V0) (loading curve, unloading/reloading with the bulk
  modulus tabulated at the point of maximum compaction, linear in tension); shear modulus
  ``G = 3 K (1 - 2 nu)/(2 (1 + nu))`` from the current unloading bulk modulus K.
* Rate effects: the surfaces become ``r_f dsigma(p/r_f)``; r_f is the DIF at the current strain rate,
  the CEB-FIP compressive curve for p >= f'c/3, Malvar-Ross tensile curve for p <= -ft/3, linearly
  interpolated in p between. The strain rate is the largest absolute principal value of deps/dt
  (so that uniaxial tests see exactly their axial rate). Beyond the strain rates their data cover
  (``dif_compression_max_rate``, ``dif_tension_max_rate``; kcc_params) each curve is held, not
  extrapolated: the tensile branch grows as rate^(1/3) and would reach DIF 10 and more in a blast.
* Crack-band regularisation (on by default in tension and compression, as LS-DYNA regularises its
  generated parameters; see :mod:`fecrk.materials.kcc_params`): on the softening branch (lambda_m <= lambda < lambda_z, eta falling from 1 to 0) the damage rate is
  multiplied by g_post h / (G - g_pre h), h the cell length (cube root of its volume, FE and RK
  points alike), g_pre and g_post the raw model's plastic work per unit volume before and after the
  peak of uniaxial tension (p < 0) or compression (p >= 0), G the fracture energy
  (``tensile_fracture_energy``, ``compressive_fracture_energy``; defaults and sources in
  :mod:`fecrk.materials.kcc_params`). A uniaxial cell of length h then dissipates G per unit area,
  whatever h: sigma(lambda) is unchanged, only the strain at which each lambda is reached moves.
  In tension (p < 0) lambda follows the work-equivalent plastic strain dW / (r_f eta ft) on the
  softening branch, at the uniaxial-tension rate of the same eta (``_tensile_band_rate``), and at the
  pressure cut-off that strain is the volume opening: every tensile path, not only the uniaxial
  one, then dissipates (G - g_pre h) / h per unit volume after the peak (a laterally held crack band
  at the cut-off dissipated 0.5-0.75 Gf with Release III's rate (1 + p/ft)^-b2, which grows without
  bound towards the cut-off, and the volumetric b3 term, which the band did not scale). Uniaxial
  tension follows the same path as with the strain-driven rate.
  Beyond lambda_z (the residual surface) lambda grows at the raw rate, so the normalised damage
  delta = 2 lambda/(lambda + lambda_m) that triggers the FE -> RK conversion keeps its raw meaning
  there. In compression the factor fades linearly back to 1 (the raw rate) between the uuc pressure
  f'c/3 and ``compressive_band_fade_ratio`` f'c (0.4): a band calibrated on the uuc path made the
  already slow confined softening nearly perfectly plastic, and the fixed-end cube hardened.
  ``regularization = False`` (and no energies given) gives the raw Release III rates.

Return mapping (our choice): radial return in the deviatoric plane (the Lode angle of the trial
deviator is kept), made *consistent* in two respects. (1) lambda is updated inside the return, not
lagged a step: lambda grows linearly with the plastic multiplier dmu (damage rate at the trial
pressure). (2) The dilatant plastic volume ``omega dmu dy/dp`` (dy/dp frozen at the trial state) is fed
to the EOS inside the return, so the surface is met at the pressure the EOS gives *after* dilatancy.
Why (2): returning at the trial pressure and adding the dilatancy afterwards (the staggered variant)
makes the lateral stress of a uniaxial test non-monotone in the lateral strain already in hardening,
and a stress-controlled driver (or a free surface) then has no solution. The scalar equation
``q_trial - 3 G dmu = y(p(dmu), lambda(dmu))`` is piecewise smooth and nearly linear between the
nodes of the eta table. A Newton step from the trial state (slope: 3G, the dilatant pressure rise
times the analytic dy/dp, the damage growth times dy/deta) and secant steps find the root in one or
two evaluations of y when they stay in the first segment of the table, as the small increments of an
explicit step nearly always do (the last secant point is taken unevaluated when its superlinear error
estimate is below a tenth of the tolerance and no kink of the surfaces, psi or the EOS lies on the way:
the point a confirming evaluation would have accepted; 1.1 evaluations per return on the bench's
plastic population instead of 2.0); otherwise the first root is bracketed by walking the table's nodes
and refined by Illinois regula falsi (no failure mode: f(0) > 0 and f(q_trial/3G) <= 0 always).
Beyond the tensile pressure cut-off (p below -r_f ft, or -r_f eta ft when softening) the pressure is
set to the cut-off by a plastic volume opening and the deviator is removed. That opening is an open
crack (``crack_opening``): it is part of the plastic volume fed to the EOS, but when the volume comes
back and the EOS would compress the solid (p > 0) the crack closes first, at zero pressure, and the
solid is compressed only once it is shut (our choice, as a hydrocode's failed cell closes its voids
before it carries compression; without it a crack still 4 % open carried 89 MPa, and debris of the
penetration scene GPa, with negative internal energy). Pulled again, a closed crack re-opens at zero
pressure, without new damage, up to its widest opening (``crack_opening_max``); only beyond it does the
solid load to the cut-off and open new crack, which damages (why: a crack's fracture energy is spent once;
re-opened at the cut-off, every flexural cycle damaged the same crack again; on the default slab-blast
that was 1.8 % more RK points).
Between the cut-off and p = 0 a crack at its widest unloads elastically (the solid around it); dilatancy
is not recovered.

Raw-model property, uuc softening: without the crack band (``regularization = False``), the generic
damage table (eta = 0 at lambda_z = 5.7e-4), b1 = 1.6 and omega = 0.5 make the unconfined post-peak
branch *snap back* at a single point. Along uniaxial stress (p = sigma/3) the consistency condition
gives d sigma = H dmu/(1 - y_p/3) with H = (dsigma_m - dsigma_r) eta'(lambda) c(p) and d eps_a =
d sigma/E + (1 - omega y_p/3) dmu, so d eps_a/dmu < 0 once |H|/(E (1 - y_p/3)) > 1 - omega y_p/3:
the surface slope y_p ~ 2 is close to the uuc path slope 3 and the damage rate c = (1 + p/ft)^-b1
grows as p falls. :func:`uniaxial_path` traces the branch by lambda; an axial-strain-controlled
point must drop where it turns back (the driver flags that step in ``unconverged_steps``; an explicit
code drops dynamically). The default compressive crack band slows the post-peak damage by
g_post h/(Gc - g_pre h) (0.027 for a 25 mm cell at 40 MPa with Nakamura & Higai's Gc), which removes
the snap-back of the single point (it needs a factor below about 0.1-0.2 at 20-80 MPa).

The effective plastic strain that drives the damage is the norm of the whole plastic strain
increment, sqrt(2/3 deps_p : deps_p) = dmu sqrt(1 + 2 dil^2 / 9) (Malvar et al. 1997; the paper's
Eq. 27): the radial deviatoric flow and the dilatant volume dil dmu. Beyond the tensile pressure
cut-off the volume opening drives the volumetric (b3) term of the damage instead (raw model; with the
tensile crack band the opening is the work-equivalent strain on the softening branch).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from fecrk.materials import kcc_params as kp
from fecrk.materials.base import KIND_KCC, Material, MaterialError, require_range

# --- parameter layout (indices into the flat params array) ------------------------------------------
P_FC = 0            # unconfined compressive strength f'c (Pa)
P_FT = 1            # tensile strength ft (Pa)
P_A0 = 2            # maximum surface a0 (Pa)
P_A1 = 3            # maximum surface a1 (-)
P_A2 = 4            # maximum surface a2 (1/Pa)
P_A0Y = 5           # yield surface a0y (Pa)
P_A1Y = 6           # yield surface a1y (-)
P_A2Y = 7           # yield surface a2y (1/Pa)
P_A1F = 8           # residual surface a1f (-)
P_A2F = 9           # residual surface a2f (1/Pa)
P_FYC = 10          # uniaxial compressive yield strength fyc (Pa), derived from a0y, a1y, a2y
P_B1 = 11           # compressive damage exponent b1 (-)
P_B2 = 12           # tensile damage exponent b2 (-)
P_B3 = 13           # volumetric (triaxial tension) damage factor b3 (-)
P_OMEGA = 14        # associativity omega (-), 0 non-associative ... 1 associative
P_NU = 15           # Poisson's ratio (-)
P_LAMBDA_M = 16     # lambda where eta = 1 (-)
P_PSI_1 = 17        # psi at p = f'c/3: 0.5 + 1.5 ft/f'c (-)
P_PSI_B = 18        # psi at the equal-biaxial pressure 2 alpha f'c/3 (-)
P_ALPHA = 19        # equal-biaxial to uniaxial strength ratio alpha (-)
P_KD = 20           # volumetric damage multiplier k_d (-)
P_RATE_ON = 21      # 1.0: rate effects on, 0.0: off
P_DIFC_RS = 22      # compressive DIF reference rate (1/s)
P_DIFC_EXP = 23     # compressive DIF low-rate exponent 1.026 a (-)
P_DIFC_MULT = 24    # compressive DIF high-rate multiplier gamma (-)
P_DIFC_TRANS = 25   # compressive DIF transition rate (1/s)
P_DIFT_RS = 26      # tensile DIF reference rate (1/s)
P_DIFT_EXP = 27     # tensile DIF low-rate exponent delta (-)
P_DIFT_MULT = 28    # tensile DIF high-rate multiplier beta (-)
P_DIFT_TRANS = 29   # tensile DIF transition rate (1/s)
P_GF = 30           # tensile fracture energy for regularisation (J/m^2), 0 = off
P_G0 = 31           # unregularised post-peak plastic work of uniaxial tension g0 (J/m^3)
P_LAM = 32          # 13 damage-table lambdas (-)
P_ETA = P_LAM + kp.N_DAMAGE          # 13 damage-table etas (-)
P_EOS_EPS = P_ETA + kp.N_DAMAGE      # 10 EOS ln(V/V0) points (-), 0 then decreasing
P_EOS_P = P_EOS_EPS + kp.N_EOS       # 10 EOS pressures (Pa)
P_EOS_K = P_EOS_P + kp.N_EOS         # 10 EOS unloading bulk moduli (Pa)
# appended after the tables so that the indices above keep their values (why: numba's on-disk cache
# of callers in other modules, e.g. the FE force loops, does not see a change of these constants)
P_GFC = P_EOS_K + kp.N_EOS           # compressive fracture energy for regularisation (J/m^2), 0 = off
P_G0C = P_GFC + 1                    # unregularised post-peak uuc plastic work g0c (J/m^3)
P_LAMBDA_Z = P_G0C + 1               # first lambda past lambda_m with eta = 0 (-): end of softening
P_G0_PRE = P_LAMBDA_Z + 1            # pre-peak plastic work of uniaxial tension (J/m^3)
P_G0C_PRE = P_G0_PRE + 1             # pre-peak plastic work of uniaxial compression (J/m^3)
P_DIFC_RATE_MAX = P_G0C_PRE + 1      # strain rate beyond which the compressive DIF is held (1/s)
P_DIFT_RATE_MAX = P_DIFC_RATE_MAX + 1  # strain rate beyond which the tensile DIF is held (1/s)
P_P_FADE = P_DIFT_RATE_MAX + 1       # pressure (scaled by the DIF) where the compressive band has faded to the raw rate (Pa)
# derived constants: the values the kernels computed from the parameters above on every call (the same
# operations, done once in KCCConcrete._build, so that results do not change by a bit)
P_FC_3 = P_P_FADE + 1                # f'c / 3 (Pa)
P_FYC_3 = P_FC_3 + 1                 # fyc / 3 (Pa)
P_PSI_PB = P_FYC_3 + 1               # psi node at the equal-biaxial pressure 2 alpha f'c / 3 (Pa)
P_PSI_P3 = P_PSI_PB + 1              # psi node 3 f'c (Pa)
P_PSI_P4 = P_PSI_P3 + 1              # psi node 8.45 f'c, where psi reaches 1 (Pa)
P_PSI_D1 = P_PSI_P4 + 1              # psi rise over the four segments (-): psi_1 - 0.5, ...
P_PSI_D2 = P_PSI_D1 + 1
P_PSI_D3 = P_PSI_D2 + 1
P_PSI_D4 = P_PSI_D3 + 1
P_PSI_W2 = P_PSI_D4 + 1              # widths of segments 2-4 (Pa): pb - f'c/3, ...
P_PSI_W3 = P_PSI_W2 + 1
P_PSI_W4 = P_PSI_W3 + 1
P_PSI_S1 = P_PSI_W4 + 1              # slopes d psi/dp of the four segments (1/Pa)
P_PSI_S2 = P_PSI_S1 + 1
P_PSI_S3 = P_PSI_S2 + 1
P_PSI_S4 = P_PSI_S3 + 1
P_YIELD_LIN = P_PSI_S4 + 1           # 1 - 1.35 ft / fyc (-), the low-pressure yield branch
P_FADE_W = P_YIELD_LIN + 1           # P_P_FADE - f'c / 3 (Pa), width of the compressive band's fade
N_PARAMS = P_FADE_W + 1

N_DAMAGE = kp.N_DAMAGE
N_EOS = kp.N_EOS

# --- history layout -----------------------------------------------------------------------------------
HISTORY_NAMES = ("lambda", "delta", "eps_v", "eps_p", "eps_v_min", "eps_v_plastic", "strain_rate",
                 "dif", "crack_opening", "crack_opening_max")
H_LAMBDA = 0        # damage lambda (-)
H_DELTA = 1         # normalised damage 2 lambda/(lambda + lambda_m) (-), Eq. 30
H_EPS_V = 2         # volumetric strain ln(V/V0) (-), tension positive, integrated from tr(deps)
H_EPS_P = 3         # effective plastic strain, sum of sqrt(2/3 deps_p : deps_p) (-)
H_EPS_V_MIN = 4     # most compacted EOS strain reached (-), <= 0
H_EPS_V_PL = 5      # plastic volume strain (-): dilatancy + open crack (H_CRACK), tension positive
H_RATE = 6          # strain rate used for the DIF (1/s)
H_DIF = 7           # current DIF r_f (-)
H_CRACK = 8         # open crack volume (-), >= 0: the part of H_EPS_V_PL opened at the tensile cut-off
                    # and not yet closed again (it closes at zero pressure before the solid compresses)
H_CRACK_MAX = 9     # widest crack opening so far (-): up to it a closed crack re-opens at zero pressure, undamaged
N_HISTORY = 10

_SQRT27_2 = 1.5 * math.sqrt(3.0)
_SQRT3_2 = 0.5 * math.sqrt(3.0)
_ETA_FLOOR = 1.0e-3  # floor of eta in the work-equivalent strain dW / (rf eta ft) (why: eta -> 0 at lambda_z)
_BASE_FLOOR = 0.01   # floor of 1 + p/(r_f ft) in the damage rate (why: it vanishes at the cut-off)


# ====================================================================================================
# numba kernel helpers
# ====================================================================================================
@numba.njit(cache=True)
def _eta_of_lambda(params, lam):
    """eta(lambda) by linear interpolation in the 13-pair table (constant beyond its ends)."""
    if lam <= params[P_LAM]:
        return params[P_ETA]
    for k in range(N_DAMAGE - 1):
        la = params[P_LAM + k]
        lb = params[P_LAM + k + 1]
        if lam <= lb:
            ea = params[P_ETA + k]
            return ea + (params[P_ETA + k + 1] - ea) * (lam - la) / (lb - la)
    return params[P_ETA + N_DAMAGE - 1]


@numba.njit(cache=True)
def _eta_slope(params, lam):
    """d eta/d lambda of the 13-pair table at lambda (the slope of the segment holding it; 0 beyond its ends)."""
    if lam < params[P_LAM]:
        return 0.0
    for k in range(N_DAMAGE - 1):
        la = params[P_LAM + k]
        lb = params[P_LAM + k + 1]
        if lam < lb:
            return (params[P_ETA + k + 1] - params[P_ETA + k]) / (lb - la)
    return 0.0


@numba.njit(cache=True)
def _eos(params, eps, eps_min):
    """Tabulated compaction EOS.

    Args:
        eps: elastic/compaction volumetric strain ln(V/V0) (-), tension positive.
        eps_min: most compacted strain reached so far (-).

    Returns:
        (p, K, eps_min_new): pressure (Pa), unloading bulk modulus at eps_min_new (Pa), updated eps_min.
    """
    if eps < eps_min:
        eps_min = eps
    # locate eps_min in the (decreasing) strain table
    k = 0
    for j in range(N_EOS - 1):
        k = j
        if eps_min >= params[P_EOS_EPS + j + 1]:
            break
    ea = params[P_EOS_EPS + k]
    eb = params[P_EOS_EPS + k + 1]
    t = (eps_min - ea) / (eb - ea)           # may exceed 1 beyond the table: linear extrapolation
    pa = params[P_EOS_P + k]
    p_load = pa + t * (params[P_EOS_P + k + 1] - pa)
    if t > 1.0:
        t = 1.0
    ka = params[P_EOS_K + k]
    kmod = ka + t * (params[P_EOS_K + k + 1] - ka)
    p = p_load - kmod * (eps - eps_min)
    return p, kmod, eps_min


@numba.njit(cache=True)
def _eos_loading_modulus(params, eps_min):
    """-dp/d eps (Pa) of the EOS loading curve at the most compacted strain eps_min (its segment's slope)."""
    k = 0
    for j in range(N_EOS - 1):
        k = j
        if eps_min >= params[P_EOS_EPS + j + 1]:
            break
    return ((params[P_EOS_P + k + 1] - params[P_EOS_P + k])
            / (params[P_EOS_EPS + k] - params[P_EOS_EPS + k + 1]))


@numba.njit(cache=True)
def _dif_branch(rate, rs, expo, mult, trans):
    if rate <= rs:
        return 1.0
    if rate <= trans:
        return (rate / rs) ** expo
    return mult * (rate / rs) ** (1.0 / 3.0)


@numba.njit(cache=True)
def _dif(params, rate, p):
    """DIF r_f at strain rate ``rate`` (1/s): tensile curve for p <= -ft/3, compressive for p >= f'c/3."""
    p_t = -params[P_FT] / 3.0
    p_c = params[P_FC] / 3.0
    rate_c = min(rate, params[P_DIFC_RATE_MAX])    # each curve held at the end of its data
    rate_t = min(rate, params[P_DIFT_RATE_MAX])
    if p >= p_c:
        return _dif_branch(rate_c, params[P_DIFC_RS], params[P_DIFC_EXP], params[P_DIFC_MULT],
                           params[P_DIFC_TRANS])
    d_t = _dif_branch(rate_t, params[P_DIFT_RS], params[P_DIFT_EXP], params[P_DIFT_MULT],
                      params[P_DIFT_TRANS])
    if p <= p_t:
        return d_t
    d_c = _dif_branch(rate_c, params[P_DIFC_RS], params[P_DIFC_EXP], params[P_DIFC_MULT],
                      params[P_DIFC_TRANS])
    return d_t + (d_c - d_t) * (p - p_t) / (p_c - p_t)


@numba.njit(cache=True)
def _max_abs_principal(d0, d1, d2, d3, d4, d5):
    """Largest absolute eigenvalue of the symmetric tensor [[d0,d3,d5],[d3,d1,d4],[d5,d4,d2]].

    Components below 1e-50 or above 1e50 are scaled to 1 first (eigenvalues scale linearly): the
    round-off precursor of a wave front reaches a cell as a strain increment of ~1e-109, whose pp^3 and
    det underflow to 0 (0 / 0 raised ZeroDivisionError in the penetration scene); the rate is then
    the exact, negligible one. Inside that range the arithmetic is unchanged, bit for bit.
    """
    big = max(max(max(abs(d0), abs(d1)), max(abs(d2), abs(d3))), max(abs(d4), abs(d5)))
    if big == 0.0:
        return 0.0
    if big < 1e-50 or big > 1e50:
        inv = 1.0 / big
        return big * _max_abs_principal_unscaled(d0 * inv, d1 * inv, d2 * inv, d3 * inv, d4 * inv, d5 * inv)
    return _max_abs_principal_unscaled(d0, d1, d2, d3, d4, d5)


@numba.njit(cache=True)
def _max_abs_principal_unscaled(d0, d1, d2, d3, d4, d5):
    """:func:`_max_abs_principal` for components of moderate size (pp^3 must not underflow)."""
    off = d3 * d3 + d4 * d4 + d5 * d5
    if off <= 1e-30 * (d0 * d0 + d1 * d1 + d2 * d2) + 1e-300:
        return max(abs(d0), max(abs(d1), abs(d2)))
    m = (d0 + d1 + d2) / 3.0
    a0 = d0 - m
    a1 = d1 - m
    a2 = d2 - m
    pp = math.sqrt((a0 * a0 + a1 * a1 + a2 * a2 + 2.0 * off) / 6.0)
    det = (a0 * (a1 * a2 - d4 * d4) - d3 * (d3 * a2 - d4 * d5) + d5 * (d3 * d4 - a1 * d5))
    r = det / (2.0 * pp * pp * pp)
    r = min(1.0, max(-1.0, r))
    c = cos_third_angle(r)                 # cos(phi), phi = acos(r) / 3 in [0, pi/3]
    # cos(phi + 2 pi/3) = -c/2 - (sqrt3/2) sin(phi): one sqrt instead of a second cos
    c3 = -0.5 * c - _SQRT3_2 * math.sqrt(max(0.0, 1.0 - c * c))
    e1 = m + 2.0 * pp * c
    e3 = m + 2.0 * pp * c3
    return max(abs(e1), abs(e3))


@numba.njit(cache=True)
def _lode_angle_cos(s0, s1, s2, s3, s4, s5, j2, p, ft):
    """cos(theta) of a deviator (Voigt order, J2 = j2), theta = 0 on the tensile meridian:
    cos(3 theta) = (3 sqrt3 / 2) J3 / J2^1.5; 0.5 (the compressive meridian) for a deviator that vanishes
    against the pressure p and the tensile strength ft."""
    if not j2 > 1e-30 * (p * p + ft * ft):
        return 0.5
    j3 = (s0 * (s1 * s2 - s4 * s4) - s3 * (s3 * s2 - s4 * s5) + s5 * (s3 * s4 - s1 * s5))
    c3 = _SQRT27_2 * j3 / (j2 * math.sqrt(j2))
    c3 = min(1.0, max(-1.0, c3))
    return cos_third_angle(c3)


#: phi(s) = w / s of :func:`cos_third_angle` to 2.3e-5 relative on s in [0, 1] (least squares, degree 4)
_W_FIT = (1.1546741, -0.22137193, 0.10028311, -0.04451623, 0.01095057)


@numba.njit(cache=True)
def cos_third_angle(x):
    """cos(acos(x) / 3) for x in [-1, 1] without acos or cos (so that it vectorises; within 2 ulp of them).

    c = cos(theta) solves 4 c^3 - 3 c = x; with w = 2 c - 1 >= 0 that is w^2 (3 + w) = 2 (1 + x), whose root
    is w = s phi(s), s = sqrt((1 + x) / 2), phi smooth on [0, 1]. A polynomial for phi and two Newton steps
    (quadratic in the relative error even at the double root x = -1, c = 1/2, the compressive meridian)."""
    y = 0.5 * (1.0 + x)
    s = math.sqrt(y)
    w = s * (_W_FIT[0] + s * (_W_FIT[1] + s * (_W_FIT[2] + s * (_W_FIT[3] + s * _W_FIT[4]))))
    four_y = 4.0 * y
    for _ in range(2):
        w = w - (w * w * (3.0 + w) - four_y) / (3.0 * w * (w + 2.0) + 1e-300)
    return 0.5 * (1.0 + w)


@numba.njit(cache=True)
def _max_surface(params, ps, psi):
    ft = params[P_FT]
    if ps >= params[P_FC_3]:
        return params[P_A0] + ps / (params[P_A1] + params[P_A2] * ps)
    if ps >= 0.0:
        return 1.5 * (ps + ft) / psi
    return max(0.0, 3.0 * (ps + ft))


@numba.njit(cache=True)
def _yield_surface(params, ps):
    ft = params[P_FT]
    if ps >= params[P_FYC_3]:
        return params[P_A0Y] + ps / (params[P_A1Y] + params[P_A2Y] * ps)
    if ps >= 0.0:
        return 1.35 * ft + 3.0 * ps * params[P_YIELD_LIN]
    return max(0.0, 1.35 * (ps + ft))


@numba.njit(cache=True)
def _residual_surface(params, ps):
    if ps <= 0.0:
        return 0.0
    return ps / (params[P_A1F] + params[P_A2F] * ps)


@numba.njit(cache=True)
def _psi(params, ps):
    """Release III tensile-to-compressive meridian ratio psi(p), piecewise linear in p."""
    if ps <= 0.0:
        return 0.5
    p1 = params[P_FC_3]
    if ps <= p1:
        return 0.5 + params[P_PSI_D1] * ps / p1
    pb = params[P_PSI_PB]
    if ps <= pb:
        return params[P_PSI_1] + params[P_PSI_D2] * (ps - p1) / params[P_PSI_W2]
    p3 = params[P_PSI_P3]
    if ps <= p3:
        return params[P_PSI_B] + params[P_PSI_D3] * (ps - pb) / params[P_PSI_W3]
    if ps < params[P_PSI_P4]:
        return kp.PSI_AT_3FC + params[P_PSI_D4] * (ps - p3) / params[P_PSI_W4]
    return 1.0


@numba.njit(cache=True)
def _willam_warnke(cos_t, psi):
    """Willam-Warnke r'(theta, psi): psi at theta = 0 (tensile meridian), 1 at 60 deg (compressive)."""
    if psi >= 1.0:
        return 1.0
    c2 = cos_t * cos_t
    a = 1.0 - psi * psi
    disc = 4.0 * a * c2 + 5.0 * psi * psi - 4.0 * psi
    if disc < 0.0:
        disc = 0.0
    num = 2.0 * a * cos_t + (2.0 * psi - 1.0) * math.sqrt(disc)
    den = 4.0 * a * c2 + (1.0 - 2.0 * psi) ** 2
    return num / den


@numba.njit(cache=True)
def _surface_set(params, p, cos_t, rf):
    """Strength surfaces at pressure p, Lode cos(theta) and DIF rf, Lode factor included.

    Returns:
        (ym, yy, yr, wr, ps): r' rf dsigma_i(p/rf) for i = m, y, r (Pa); the factor wr = r' rf;
        the scaled pressure ps = p/rf.
    """
    ps = p / rf
    psi = _psi(params, ps)
    wr = _willam_warnke(cos_t, psi) * rf
    return (wr * _max_surface(params, ps, psi), wr * _yield_surface(params, ps),
            wr * _residual_surface(params, ps), wr, ps)


@numba.njit(cache=True)
def _y_of_eta(params, eta, hardening, ym, yy, yr, wr, ps):
    """Failure surface (Pa) from eta at fixed pressure, interpolated as in Eq. 23."""
    if hardening:
        return yy + eta * (ym - yy)
    if ps < 0.0:
        # Release III tension softening: eta dsigma_m(p/eta) = 3 (p + eta ft)
        return wr * max(0.0, 3.0 * (ps + eta * params[P_FT]))
    return yr + eta * (ym - yr)


@numba.njit(cache=True)
def _failure(params, p, lam, cos_t, rf):
    """Failure surface sqrt(3 J2) limit y(p, lambda, theta) (Pa).

    The arithmetic of ``_y_of_eta(..., _surface_set(...))``, evaluating only the surfaces the branch uses
    (the return map calls it two to six times per plastic point): the same result bit for bit.
    """
    ps = p if rf == 1.0 else p / rf       # p / 1 is p exactly: the division is skipped, not changed
    psi = _psi(params, ps)
    wr = _willam_warnke(cos_t, psi) * rf
    eta = _eta_of_lambda(params, lam)
    if lam < params[P_LAMBDA_M]:
        yy = wr * _yield_surface(params, ps)
        return yy + eta * (wr * _max_surface(params, ps, psi) - yy)
    if ps < 0.0:
        # Release III tension softening: eta dsigma_m(p/eta) = 3 (p + eta ft)
        return wr * max(0.0, 3.0 * (ps + eta * params[P_FT]))
    yr = wr * _residual_surface(params, ps)
    return yr + eta * (wr * _max_surface(params, ps, psi) - yr)


@numba.njit(cache=True)
def _psi_slope(params, ps):
    """d psi/d p of :func:`_psi` (the slope of the segment holding ps)."""
    if ps <= 0.0:
        return 0.0
    if ps <= params[P_FC_3]:
        return params[P_PSI_S1]
    if ps <= params[P_PSI_PB]:
        return params[P_PSI_S2]
    if ps <= params[P_PSI_P3]:
        return params[P_PSI_S3]
    if ps < params[P_PSI_P4]:
        return params[P_PSI_S4]
    return 0.0


@numba.njit(cache=True)
def _willam_warnke_slope(cos_t, psi):
    """d r'/d psi of :func:`_willam_warnke` at fixed Lode angle."""
    if psi >= 1.0:
        return 0.0
    c2 = cos_t * cos_t
    a = 1.0 - psi * psi
    da = -2.0 * psi
    disc = 4.0 * a * c2 + 5.0 * psi * psi - 4.0 * psi
    root = 0.0
    droot = 0.0
    if disc > 0.0:
        root = math.sqrt(disc)
        droot = (4.0 * c2 * da + 10.0 * psi - 4.0) / (2.0 * root)
    num = 2.0 * a * cos_t + (2.0 * psi - 1.0) * root
    dnum = 2.0 * da * cos_t + 2.0 * root + (2.0 * psi - 1.0) * droot
    den = 4.0 * a * c2 + (1.0 - 2.0 * psi) ** 2
    dden = 4.0 * c2 * da - 4.0 * (1.0 - 2.0 * psi)
    return (dnum * den - num * dden) / (den * den)


@numba.njit(cache=True)
def _failure_slope_at(params, ps, psi, eta, hardening, cos_t, b_value, wr):
    """dy/dp of the failure surface at fixed lambda, Lode angle and DIF (analytic).

    Args: the scaled pressure ps = p/rf, psi(ps), eta(lambda), lambda < lambda_m, cos(theta),
    b_value = y/(r' rf), the Lode-free unscaled surface at ps, and wr = r'(cos(theta), psi). At the
    surfaces' kinks the slope is the one on the side the branches assign ps to.
    """
    ft = params[P_FT]
    psi_slope = _psi_slope(params, ps)
    # slopes d/dps of the Lode-free maximum, yield and residual surfaces
    if ps >= params[P_FC_3]:
        den = params[P_A1] + params[P_A2] * ps
        d_max = params[P_A1] / (den * den)
    elif ps >= 0.0:
        d_max = 1.5 / psi - 1.5 * (ps + ft) / (psi * psi) * psi_slope
    else:
        d_max = 3.0 if ps + ft > 0.0 else 0.0
    if ps >= params[P_FYC_3]:
        den = params[P_A1Y] + params[P_A2Y] * ps
        d_yield = params[P_A1Y] / (den * den)
    elif ps >= 0.0:
        d_yield = 3.0 * params[P_YIELD_LIN]
    else:
        d_yield = 1.35 if ps + ft > 0.0 else 0.0
    d_res = 0.0
    if ps > 0.0:
        den = params[P_A1F] + params[P_A2F] * ps
        d_res = params[P_A1F] / (den * den)
    if hardening:
        d_b = d_yield + eta * (d_max - d_yield)
    elif ps < 0.0:
        d_b = 3.0 if ps + eta * ft > 0.0 else 0.0
    else:
        d_b = d_res + eta * (d_max - d_res)
    # y = rf r'(psi(ps)) B(ps), ps = p/rf
    if psi_slope == 0.0:
        # the second term would be a signed zero (finite factors), and wr d_b >= +0 plus it is wr d_b
        return wr * d_b
    return wr * d_b + _willam_warnke_slope(cos_t, psi) * psi_slope * b_value


@numba.njit(cache=True)
def _near_kink(params, ps, width, eta):
    """True if a kink of the surfaces or of psi(p) lies within ``width`` of the scaled pressure ps."""
    ft = params[P_FT]
    return (abs(ps) < width or abs(ps - params[P_FC_3]) < width or abs(ps - params[P_FYC_3]) < width
            or abs(ps - params[P_PSI_PB]) < width or abs(ps - params[P_PSI_P3]) < width
            or abs(ps - params[P_PSI_P4]) < width or abs(ps + ft) < width
            or abs(ps + eta * ft) < width)


@numba.njit(cache=True)
def _failure_slope(params, p, lam, cos_t, rf):
    """dy/dp (-) of :func:`_failure` at fixed lambda, Lode angle and DIF."""
    ym, yy, yr, wr, ps = _surface_set(params, p, cos_t, rf)
    eta = _eta_of_lambda(params, lam)
    hardening = lam < params[P_LAMBDA_M]
    psi = _psi(params, ps)
    return _failure_slope_at(params, ps, psi, eta, hardening, cos_t,
                             _y_of_eta(params, eta, hardening, ym, yy, yr, wr, ps) / wr, _willam_warnke(cos_t, psi))


@numba.njit(cache=True)
def _damage_rate(params, ps, rf, soft_t, soft_c, softening):
    """dlambda/deps_p = 1/(rf (1 + p/(rf ft))^b) (Eq. 28), times the optional crack-band factor.

    soft_t (tension, p < 0) and soft_c (compression, p >= 0) multiply the rate on the softening
    branch only (lambda >= lambda_m); both are 1 when the regularisation is off.
    """
    c = 1.0 / (rf * _damage_base_pow(params, ps))
    if softening:
        c *= soft_c if ps >= 0.0 else soft_t
    return c


@numba.njit(cache=True)
def _damage_base_pow(params, ps):
    """(1 + p/(rf ft))^b of Eq. 28 (b1 for ps >= 0, b2 below; the base floored at _BASE_FLOOR): the pow of
    :func:`_damage_rate`, apart so that a batch computes it for all its returning lanes at once."""
    base = 1.0 + ps / params[P_FT]
    if base < _BASE_FLOOR:
        base = _BASE_FLOOR
    return base ** (params[P_B1] if ps >= 0.0 else params[P_B2])


@numba.njit(cache=True)
def _lambda_of_dmu(lam0, dmu, lam_m, lam_z, c_h, c_s, c_r):
    """lambda after a plastic multiplier dmu: rate c_h below lambda_m, c_s on the softening branch
    [lambda_m, lambda_z), c_r beyond lambda_z (eta = 0: the residual surface)."""
    lam = lam0
    left = dmu
    if lam < lam_m:
        need = (lam_m - lam) / c_h
        if left <= need:
            return lam + c_h * left
        left -= need
        lam = lam_m
    if lam < lam_z:
        need = (lam_z - lam) / c_s
        if left <= need:
            return lam + c_s * left
        left -= need
        lam = lam_z
    return lam + c_r * left


@numba.njit(cache=True)
def _crack_fill(eps_e, crack, eps_zero):
    """Elastic volume strain once an open crack (volume ``crack`` >= 0) has taken up the compression past
    ``eps_zero``, the strain of zero pressure: the crack closes before the solid is compressed."""
    if crack > 0.0 and eps_e < eps_zero:
        return eps_e + min(crack, eps_zero - eps_e)
    return eps_e


@numba.njit(cache=True)
def _residual(params, dmu, q_tr, three_g, lam0, rates, eps_e, eps_min, dil, cos_t, rf, crack, eps_zero):
    """f(dmu) = q_tr - 3 G dmu - y(p(dmu), lambda(dmu)) with p from the EOS after dilatancy (which fills an
    open crack before it compresses the solid)."""
    lam = _lambda_of_dmu(lam0, dmu, params[P_LAMBDA_M], params[P_LAMBDA_Z], rates[0], rates[1], rates[2])
    p, kmod, em = _eos(params, _crack_fill(eps_e - dil * dmu, crack, eps_zero), eps_min)
    return q_tr - three_g * dmu - _failure(params, p, lam, cos_t, rf)


@numba.njit(cache=True)
def _dmu_to_lambda(lam0, lam_k, lam_m, lam_z, c_h, c_s, c_r):
    """The plastic multiplier that takes lambda from lam0 to lam_k > lam0 (inverse of _lambda_of_dmu)."""
    dmu = 0.0
    lam = lam0
    if lam < lam_m:
        top = min(lam_k, lam_m)
        dmu += (top - lam) / c_h
        lam = top
    if lam < lam_k and lam < lam_z:
        top = min(lam_k, lam_z)
        dmu += (top - lam) / c_s
        lam = top
    if lam < lam_k:
        dmu += (lam_k - lam) / c_r
    return dmu


@numba.njit(cache=True)
def _smooth_return(params, ps, dps, eps_hi, eps_lo, eps_min, crack):
    """True when the residual of :func:`_return_map` has no kink between dmu = 0 and a trial root: the scaled
    pressure stays positive and crosses no kink of the surfaces or of psi in [ps, ps + dps] (dps >= 0), the
    EOS strain eps_hi -> eps_lo (<= eps_hi) neither reaches the loading curve from the unloading line nor
    passes a node of the loading curve, and no crack is open (its filling is a kink too). The damage table's
    kinks are the caller's (``segment_end``). And the pressure rises by at most 1e-3 of ps + ft: a larger rise
    curves the residual enough that the secant's error estimate fails (measured: a rise of 0.32 left 5x the
    tolerance)."""
    if crack > 0.0 or ps <= 0.0 or dps > 1e-3 * (ps + params[P_FT]):
        return False
    half = 0.5 * dps
    if _near_kink(params, ps + half, half + 1e-12 * (ps + params[P_FT]), 1.0):
        return False
    if eps_lo < eps_min < eps_hi:
        return False
    top = min(eps_hi, eps_min)
    for j in range(N_EOS):
        e = params[P_EOS_EPS + j]
        if eps_lo <= e <= top:
            return False
    return True


@numba.njit(cache=True)
def _return_map(params, q_tr, three_g, lam0, eps_e, eps_min, dil, cos_t, rf, rates, f0, slope0, crack, eps_zero,
                ps_tr, k_p):
    """First root dmu of q_tr - 3 G dmu = y(p(dmu), lambda(dmu)) (radial in the deviatoric plane).

    The pressure follows the EOS with the dilatant volume ``dil * dmu`` (dil = omega dy/dp at the trial
    state; it fills an open crack, ``crack`` with zero pressure at ``eps_zero``, before it compresses the
    solid), so the return is consistent with the flow rule of Eq. 26; lambda grows with dmu at the
    damage rate of the trial pressure (``rates``: hardening, softening, residual; see _lambda_of_dmu). f is piecewise smooth and
    nearly linear between the eta-table nodes. ``f0`` = f(0) > 0 and ``slope0`` ~ -f'(0) (<= 0: unknown) come from the caller's trial
    state: a Newton step from 0 and secant steps (at most four evaluations) land on the root when they
    stay in the first segment of the table, as an explicit step's small increment nearly always does; the
    last secant point is taken without evaluating it when its error estimate is below a tenth of the
    tolerance and no kink of the residual lies between 0 and it (see the loop and :func:`_smooth_return`).
    ``ps_tr`` is the trial's scaled pressure p/rf and ``k_p`` the EOS modulus of the dilatant pressure rise
    dp/ddmu = k_p dil (both only for that check).
    Otherwise we bracket the first sign change by walking the table's nodes; then Illinois regula falsi.

    Returns:
        (dmu, lambda_new).
    """
    lam_m = params[P_LAMBDA_M]
    lam_z = params[P_LAMBDA_Z]
    c_h, c_s, c_r = rates
    dmu_max = q_tr / three_g               # deviator fully removed: f(dmu_max) = -y <= 0
    tol = 1e-9 * (q_tr + params[P_FT])
    a = 0.0
    fa = f0
    if fa <= 0.0:
        return 0.0, lam0
    b = dmu_max
    fb = 0.0
    have_fb = False
    if slope0 > 0.0:
        # Newton from 0, then secant steps, while they stay inside the first segment of the table
        segment_end = dmu_max
        for k in range(N_DAMAGE):
            lam_k = params[P_LAM + k]
            if lam_k > lam0:
                segment_end = min(segment_end, _dmu_to_lambda(lam0, lam_k, lam_m, lam_z, c_h, c_s, c_r))
                break
        x_prev = 0.0
        f_prev = f0
        x = f0 / slope0
        for _ in range(4):
            if not (a < x < segment_end) or (have_fb and x >= b):
                break
            fx = _residual(params, x, q_tr, three_g, lam0, rates, eps_e, eps_min, dil, cos_t, rf, crack, eps_zero)
            if abs(fx) <= tol:
                return x, _lambda_of_dmu(lam0, x, lam_m, lam_z, c_h, c_s, c_r)
            if fx > 0.0:
                a = x
                fa = fx
            else:
                b = x
                fb = fx
                have_fb = True
            if fx == f_prev:
                break
            x_next = x - fx * (x - x_prev) / (fx - f_prev)
            # accept the secant point unevaluated when its a-posteriori error is far below tol: where the
            # residual is smooth the error after a Newton or secant step from (x_prev, x) is about
            # dx^2 / |x - x_prev| (superlinear; dx the step just taken), so 3G times it bounds |f(x_next)|.
            # Not across a kink (there convergence is linear: the uuc path sits on the kink at p = f'c/3),
            # which _smooth_return excludes. Saves the confirming evaluation (2.0 -> 1.1 residuals per return
            # on the bench's plastic population) and gives the point the confirming evaluation would accept
            dx = x_next - x
            if (abs(dx) <= 1e-3 * abs(x) and three_g * dx * dx <= 0.1 * tol * abs(x - x_prev)
                    and a < x_next < segment_end and not (have_fb and x_next >= b)
                    and _smooth_return(params, ps_tr, k_p * dil * x_next / rf, eps_e, eps_e - dil * x_next,
                                       eps_min, crack)):
                return x_next, _lambda_of_dmu(lam0, x_next, lam_m, lam_z, c_h, c_s, c_r)
            x_prev = x
            f_prev = fx
            x = x_next
    if not have_fb:
        for k in range(N_DAMAGE):
            lam_k = params[P_LAM + k]
            if lam_k <= lam0:
                continue
            dmu_k = _dmu_to_lambda(lam0, lam_k, lam_m, lam_z, c_h, c_s, c_r)
            if dmu_k <= a:
                continue
            if dmu_k >= dmu_max:
                break
            fk = _residual(params, dmu_k, q_tr, three_g, lam0, rates, eps_e, eps_min, dil, cos_t, rf, crack, eps_zero)
            if fk <= 0.0:
                b = dmu_k
                fb = fk
                have_fb = True
                break
            a = dmu_k
            fa = fk
        if not have_fb:
            fb = _residual(params, b, q_tr, three_g, lam0, rates, eps_e, eps_min, dil, cos_t, rf, crack, eps_zero)
        # seed: the perfectly plastic estimate a + f(a)/3G tightens a wide bracket in one evaluation
        x1 = a + fa / three_g
        if a < x1 < b:
            f1 = _residual(params, x1, q_tr, three_g, lam0, rates, eps_e, eps_min, dil, cos_t, rf, crack, eps_zero)
            if f1 > 0.0:
                a = x1
                fa = f1
            else:
                b = x1
                fb = f1
    side = 0
    x = b
    for _ in range(60):
        if fb >= 0.0:          # the upper end already satisfies (only when y(b) = q_tr - 3G b)
            x = b
            break
        x = b - fb * (b - a) / (fb - fa)
        fx = _residual(params, x, q_tr, three_g, lam0, rates, eps_e, eps_min, dil, cos_t, rf, crack, eps_zero)
        if abs(fx) <= tol or (b - a) <= 1e-15 * dmu_max:
            break
        if fx > 0.0:
            a = x
            fa = fx
            if side == 1:
                fb *= 0.5
            side = 1
        else:
            b = x
            fb = fx
            if side == -1:
                fa *= 0.5
            side = -1
    return x, _lambda_of_dmu(lam0, x, lam_m, lam_z, c_h, c_s, c_r)


@numba.njit(cache=True)
def _crack_band(gf, g_post, g_pre, elem_length):
    """Factor on the post-peak damage rate that makes a cell of length h dissipate gf per unit area.

    The plastic work of a uniaxial path is g_pre before the peak and g_post / factor after it, so
    h (g_pre + g_post / factor) = gf gives factor = g_post h / (gf - g_pre h). A cell so large that
    its pre-peak work alone exceeds 95% of gf (h > 0.95 gf / g_pre: metres for concrete) softens at
    the steepest factor of that bound instead.
    """
    room = gf - g_pre * elem_length
    if room < 0.05 * gf:
        room = 0.05 * gf
    return g_post * elem_length / room


@numba.njit(cache=True)
def _soft_scale(params, elem_length):
    """Crack-band factor of the post-peak tensile damage rate (1 when regularisation is off)."""
    if params[P_GF] > 0.0 and elem_length > 0.0:
        return _crack_band(params[P_GF], params[P_G0], params[P_G0_PRE], elem_length)
    return 1.0


@numba.njit(cache=True)
def _soft_scale_c(params, elem_length):
    """Crack-band factor of the post-peak compressive damage rate (1 when regularisation is off)."""
    if params[P_GFC] > 0.0 and elem_length > 0.0:
        return _crack_band(params[P_GFC], params[P_G0C], params[P_G0C_PRE], elem_length)
    return 1.0


@numba.njit(cache=True)
def _von_mises(d0, d1, d2, d3, d4, d5):
    """sqrt(3 J2) of a deviator in Voigt order (Pa)."""
    return math.sqrt(1.5 * (d0 * d0 + d1 * d1 + d2 * d2) + 3.0 * (d3 * d3 + d4 * d4 + d5 * d5))


@numba.njit(cache=True)
def _tensile_band_rate(params, eta, rf, soft):
    """dlambda per unit work-equivalent plastic strain dW / (rf eta ft) on the tensile softening branch.

    It is the uniaxial-tension rate at the same eta, soft c(p_u) norm_u / (1 + dil_u / 3), with
    p_u = -rf eta ft / 3 the uniaxial pressure, dil_u = 1.5 omega its dilatancy and (1 + dil_u / 3) dmu
    its axial plastic strain. Why: then d lambda / dW is a function of lambda alone, so every path
    (uniaxial, a laterally held crack at the pressure cut-off, hydrostatic tension) dissipates the same
    g_post / soft per unit volume after the peak as the uniaxial calibration, and uniaxial tension is
    the calibrated path exactly. Release III's own rate (1 + p/ft)^-b2 grows without bound towards the
    cut-off p = -eta ft: a laterally held band cell dissipated 0.5-0.75 Gf.
    """
    dil_u = 1.5 * params[P_OMEGA]
    base = 1.0 - eta / 3.0
    return (soft * math.sqrt(1.0 + (2.0 / 9.0) * dil_u * dil_u)
            / ((1.0 + dil_u / 3.0) * rf * base ** params[P_B2]))


@numba.njit(cache=True)
def _confined_fade(params, ps, soft_c):
    """Compressive crack-band factor at scaled pressure ps: soft_c up to the uuc pressure f'c/3, then
    linearly back to 1 (the raw rate) at P_P_FADE. Why: a band calibrated on the uuc path slows the
    already slow confined softening of Release III (rate (1 + p/ft)^-b1) so much that a confined
    cube hardens instead of softening (kcc_params, "compression")."""
    p_u = params[P_FC_3]
    if ps <= p_u or soft_c >= 1.0:
        return soft_c
    w = (ps - p_u) / params[P_FADE_W]
    if w >= 1.0:
        return 1.0
    return soft_c + (1.0 - soft_c) * w


@numba.njit(cache=True)
def _store_state(stress, history, scale, s0, s1, s2, s3, s4, s5, p, lam, lam_m, eps_v, eff_dmu, eps_min,
                 eps_pl, crack, crack_max, rate, rf, kmod, nu):
    """Write the updated stress (deviator ``scale * s`` minus the pressure p) and history; returns K + 4G/3 (Pa)."""
    stress[0] = scale * s0 - p
    stress[1] = scale * s1 - p
    stress[2] = scale * s2 - p
    stress[3] = scale * s3
    stress[4] = scale * s4
    stress[5] = scale * s5
    history[H_LAMBDA] = lam
    history[H_DELTA] = 2.0 * lam / (lam + lam_m)
    history[H_EPS_V] = eps_v
    history[H_EPS_P] += eff_dmu
    history[H_EPS_V_MIN] = eps_min
    history[H_EPS_V_PL] = eps_pl
    history[H_CRACK] = crack
    history[H_CRACK_MAX] = crack_max
    history[H_RATE] = rate
    history[H_DIF] = rf
    g = 1.5 * kmod * (1.0 - 2.0 * nu) / (1.0 + nu)
    return kmod + 4.0 * g / 3.0


@numba.njit(cache=True)
def kcc_update(params, stress, history, deps, dt, elem_length):
    """K&C Release III stress update of one integration point (see the module docstring).

    The elastic screen here, then :func:`kcc_return` for a point that does not pass it.

    Args:
        params: float64[N_PARAMS] parameter array (layout P_*).
        stress: float64[6] Cauchy stress (Pa), Voigt [xx, yy, zz, xy, yz, zx], in/out.
        history: float64[N_HISTORY] history (layout H_*), in/out.
        deps: float64[6] tensor strain increment (-).
        dt: time step (s), for the strain rate.
        elem_length: cell length (m), used only by the optional tensile regularisation.

    Returns:
        K + 4G/3 (Pa) with the current unloading bulk modulus.
    """
    tr = deps[0] + deps[1] + deps[2]
    eps_v = history[H_EPS_V] + tr
    eps_pl = history[H_EPS_V_PL]
    crack = history[H_CRACK]
    crack_max = history[H_CRACK_MAX]
    p_tr, kmod, eps_min = _eos(params, eps_v - eps_pl, history[H_EPS_V_MIN])
    eps_zero = 0.0      # elastic volume strain of zero pressure (used only once a crack has opened)
    if crack_max > 0.0:
        # the crack is a gap between zero and its widest opening: it closes at zero pressure before the solid
        # is compressed, and re-opens at zero pressure (no new damage) before the solid is pulled; p = 0 on
        # the unloading line of the most compacted state
        eps_min0 = history[H_EPS_V_MIN]
        p_min, k_min, _ = _eos(params, eps_min0, eps_min0)
        eps_zero = eps_min0 + p_min / k_min
        if p_tr > 0.0 and crack > 0.0:
            close = eps_zero - (eps_v - eps_pl)
            if close < crack:
                crack -= close
                eps_pl -= close
                p_tr, kmod, eps_min = 0.0, k_min, eps_min0      # exactly zero: no cut-off by round-off
            else:
                eps_pl -= crack
                crack = 0.0
                p_tr, kmod, eps_min = _eos(params, eps_v - eps_pl, eps_min0)
        elif p_tr < 0.0 and crack < crack_max:
            reopen = (eps_v - eps_pl) - eps_zero
            if reopen < crack_max - crack:
                crack += reopen
                eps_pl += reopen
                p_tr, kmod, eps_min = 0.0, k_min, eps_min0
            else:
                eps_pl += crack_max - crack
                crack = crack_max
                p_tr, kmod, eps_min = _eos(params, eps_v - eps_pl, eps_min0)
    nu = params[P_NU]
    g = 1.5 * kmod * (1.0 - 2.0 * nu) / (1.0 + nu)
    two_g = 2.0 * g

    # deviatoric trial (the old deviator is whatever the rotated stress carries)
    p_old = -(stress[0] + stress[1] + stress[2]) / 3.0
    m = tr / 3.0
    s0 = stress[0] + p_old + two_g * (deps[0] - m)
    s1 = stress[1] + p_old + two_g * (deps[1] - m)
    s2 = stress[2] + p_old + two_g * (deps[2] - m)
    s3 = stress[3] + two_g * deps[3]
    s4 = stress[4] + two_g * deps[4]
    s5 = stress[5] + two_g * deps[5]
    j2 = 0.5 * (s0 * s0 + s1 * s1 + s2 * s2) + s3 * s3 + s4 * s4 + s5 * s5
    q_tr = math.sqrt(3.0 * j2)

    # strain rate and DIF (skipped entirely when rate effects are off)
    rate = 0.0
    rf = 1.0
    if params[P_RATE_ON] > 0.5 and dt > 0.0:
        rate = _max_abs_principal(deps[0], deps[1], deps[2], deps[3], deps[4], deps[5]) / dt
        rf = _dif(params, rate, p_tr)

    lam = history[H_LAMBDA]
    lam_m = params[P_LAMBDA_M]
    eta0 = _eta_of_lambda(params, lam)
    ft_cut = params[P_FT] if lam < lam_m else eta0 * params[P_FT]
    p_cut = -rf * ft_cut

    # Elastic screen (exact, skips the Lode angle): every surface is r'(theta) times a Lode-free
    # value and r' >= psi, so q_tr <= psi * y(r' = 1) means q_tr <= y(theta) for every theta.
    psi = 1.0
    ym1 = yy1 = yr1 = 0.0
    if p_tr >= p_cut:
        ps = p_tr / rf
        psi = _psi(params, ps)
        ym1 = rf * _max_surface(params, ps, psi)
        yy1 = rf * _yield_surface(params, ps)
        yr1 = rf * _residual_surface(params, ps)
        y1 = _y_of_eta(params, eta0, lam < lam_m, ym1, yy1, yr1, rf, ps)
        r_min = 1.0 if psi >= 1.0 else psi * (1.0 - 1e-12)   # margin: rounding of r'(theta)
        if q_tr <= r_min * y1:
            return _store_state(stress, history, 1.0, s0, s1, s2, s3, s4, s5, p_tr, lam, lam_m, eps_v, 0.0,
                                eps_min, eps_pl, crack, crack_max, rate, rf, kmod, nu)
    cos_t = 0.5
    wr1 = 1.0
    dy_dp = 0.0
    damage_pow = 1.0
    if p_tr >= p_cut:
        cos_t, wr1, dy_dp, damage_pow = _return_setup(params, s0, s1, s2, s3, s4, s5, j2, p_tr, rf, eta0, lam < lam_m, psi,
                                          ym1, yy1, yr1)
    return kcc_return(params, stress, history, elem_length, eps_v, eps_min, p_tr, kmod, s0, s1, s2, s3, s4, s5,
                      q_tr, rate, rf, eta0, psi, ym1, yy1, yr1, cos_t, wr1, dy_dp, eps_pl, crack, crack_max, eps_zero,
                      damage_pow)


@numba.njit(cache=True)
def _return_setup(params, s0, s1, s2, s3, s4, s5, j2, p_tr, rf, eta0, hardening, psi, ym1, yy1, yr1):
    """(cos_t, wr1, dy_dp, damage_pow) for :func:`kcc_return` (inside the tensile pressure cut-off): cos(theta)
    of the trial deviator, r'(theta, psi), the analytic dy/dp of the failure surface at the trial state and
    the damage rate's pow at the trial pressure (:func:`_damage_base_pow`)."""
    ps = p_tr / rf
    y1 = _y_of_eta(params, eta0, hardening, ym1, yy1, yr1, rf, ps)
    cos_t = _lode_angle_cos(s0, s1, s2, s3, s4, s5, j2, p_tr, params[P_FT])
    wr1 = _willam_warnke(cos_t, psi)
    return (cos_t, wr1, _failure_slope_at(params, ps, psi, eta0, hardening, cos_t, y1 / rf, wr1),
            _damage_base_pow(params, ps))


@numba.njit(cache=True)
def kcc_return(params, stress, history, elem_length, eps_v, eps_min, p_tr, kmod, s0, s1, s2, s3, s4, s5, q_tr,
               rate, rf, eta0, psi, ym1, yy1, yr1, cos_t, wr1, dy_dp_smooth, eps_pl, crack, crack_max, eps_zero,
               damage_pow):
    """The part of :func:`kcc_update` after its elastic screen, for a point that did not pass it.

    Takes what the screen computed (so that a caller that screens a batch of points at once, e.g.
    :mod:`fecrk.materials.kcc_batch`, does not compute it again): the result is that of
    :func:`kcc_update`, bit for bit.

    Args:
        params: float64[N_PARAMS] parameter array (layout P_*).
        stress: float64[6] the rotated stress the step starts from (Pa), in; the updated stress, out.
        history: float64[N_HISTORY] history (layout H_*) before the step, in/out.
        elem_length: cell length (m).
        eps_v: the new volumetric strain history + tr(deps) (-).
        eps_min, p_tr, kmod: the trial EOS state at eps_v minus the plastic volume strain: most compacted
            strain (-), pressure (Pa), unloading bulk modulus (Pa).
        s0 ... s5: the trial deviator (Pa), Voigt order; q_tr = sqrt(3 J2) (Pa).
        rate, rf: strain rate (1/s) and DIF (-) (0 and 1 with rate effects off).
        eta0: eta(lambda) of the history's lambda (-).
        psi, ym1, yy1, yr1: psi(p_tr / rf) and rf dsigma_i(p_tr / rf) of the maximum, yield and residual
            surfaces (Pa), the screen's values;
        cos_t, wr1, dy_dp_smooth, damage_pow: cos(theta) of the trial deviator, r'(theta, psi), the analytic
            dy/dp at the trial state and the damage rate's pow there (:func:`_return_setup`); psi ...
            damage_pow are ignored (any value) beyond the tensile pressure cut-off.
        eps_pl, crack, crack_max, eps_zero: the plastic volume strain, open crack and widest crack (-) after
            :func:`kcc_update`'s crack closure / re-opening of the trial state (the history's values when
            crack_max = 0), and the elastic volume strain of zero pressure (0 when crack_max = 0).

    Returns:
        K + 4G/3 (Pa) with the current unloading bulk modulus.
    """
    nu = params[P_NU]
    g = 1.5 * kmod * (1.0 - 2.0 * nu) / (1.0 + nu)
    p_old = -(stress[0] + stress[1] + stress[2]) / 3.0
    lam = history[H_LAMBDA]
    lam_m = params[P_LAMBDA_M]
    ft_cut = params[P_FT] if lam < lam_m else eta0 * params[P_FT]
    p_cut = -rf * ft_cut
    dmu = 0.0
    eff_dmu = 0.0       # effective plastic strain increment (full plastic strain norm)
    scale = 1.0
    p = p_tr
    ps = p_tr / rf

    if p_tr < p_cut:
        # beyond the tensile pressure cut-off: open volume plastically, deviator to zero
        soft_scale = _soft_scale(params, elem_length)
        d_open = (p_cut - p_tr) / kmod
        eps_pl += d_open
        crack += d_open
        crack_max = max(crack_max, crack)
        p = p_cut
        dmu = q_tr / (3.0 * g)
        # the opening drives the volumetric (b3) damage below; it still counts as plastic strain
        eff_dmu = math.sqrt(dmu * dmu + (2.0 / 9.0) * d_open * d_open)
        scale = 0.0
        ps = p / rf
        ratio = q_tr / abs(p_tr) if p_tr != 0.0 else 1.0
        f_d = 1.0 - ratio / 0.1 if ratio < 0.1 else 0.0
        if params[P_GF] > 0.0 and elem_length > 0.0 and lam_m <= lam < params[P_LAMBDA_Z]:
            # tensile crack band: the opening is the work-equivalent strain (work rf eta ft d_open)
            lam += _tensile_band_rate(params, eta0, rf, soft_scale) * d_open
        else:
            lam += (dmu * _damage_rate(params, ps, rf, soft_scale, 1.0, lam_m <= lam < params[P_LAMBDA_Z])
                    + params[P_B3] * f_d * params[P_KD] * d_open)
        p, kmod, eps_min = _eos(params, eps_v - eps_pl, eps_min)
    else:
        y1 = _y_of_eta(params, eta0, lam < lam_m, ym1, yy1, yr1, rf, ps)
        # y1 (from the screen) is the surface at r' = 1; every surface is linear in r'
        f0 = q_tr - wr1 * y1
        if f0 > 0.0:
            dil = 0.0
            slope0 = 3.0 * g       # -df/ddmu at the trial state, for the return map's first step
            k_p = 0.0
            if params[P_OMEGA] > 0.0:
                # dilatancy from g = sqrt(3 J2) - omega y: d eps_v^p = omega dmu dy/dp (trial state)
                # analytic, but the central difference over +-hp within hp of a kink: it averages the
                # two one-sided slopes, and a one-sided slope at p = 0 of a softened point made the
                # stress-controlled uniaxial-tension path miss a step (lateral residual 9 kPa)
                hp = 1e-4 * (abs(p_tr) + params[P_FT])
                if _near_kink(params, ps, hp / rf, eta0):
                    dy_dp = (_failure(params, p_tr + hp, lam, cos_t, rf)
                             - _failure(params, p_tr - hp, lam, cos_t, rf)) / (2.0 * hp)
                else:
                    dy_dp = dy_dp_smooth
                if dy_dp > 0.0:
                    dil = params[P_OMEGA] * dy_dp
                    # the dilatant volume raises p: dp/ddmu = K dil, on the loading curve if at eps_min
                    k_p = _eos_loading_modulus(params, eps_min) if eps_v - eps_pl <= eps_min else kmod
                    if crack > 0.0 and p_tr >= 0.0:
                        k_p = 0.0          # the dilatant volume first fills the open crack
                    slope0 += dy_dp * k_p * dil
            # Effective plastic strain increment sqrt(2/3 deps_p : deps_p) of the whole plastic strain
            # (Malvar et al. 1997; the paper's Eq. 27): the radial deviatoric flow gives dmu, the dilatant
            # volume dil dmu adds (2/9) (dil dmu)^2 under the root.
            norm = math.sqrt(1.0 + (2.0 / 9.0) * dil * dil)
            # damage rates of the trial pressure: hardening, softening (crack-band factor), residual
            c_h = norm * (1.0 / (rf * damage_pow))        # _damage_rate(params, ps, rf, 1, 1, False)
            if ps >= 0.0:
                c_s = c_h * _confined_fade(params, ps, _soft_scale_c(params, elem_length))
            elif params[P_GF] > 0.0 and elem_length > 0.0:
                # tensile crack band: lambda follows the work-equivalent strain dW / (rf eta ft), the
                # plastic work per dmu being q + |p| dil (radial flow and dilatant opening) at the stress
                # the step starts from (on the surface when already plastic: smoother than the trial
                # stress near the cut-off), at least q_tr / 2 (a return to the apex, q = 0, dissipates
                # the trial deviator's energy q_tr dmu / 2; without it an apex point never damages
                # further); eta = 1 when the step starts before the peak
                eta_s = eta0 if lam >= lam_m else 1.0
                q_old = _von_mises(stress[0] + p_old, stress[1] + p_old, stress[2] + p_old,
                                   stress[3], stress[4], stress[5])
                work_rate = max(q_old, 0.5 * q_tr) + max(-p_old, 0.0) * dil
                c_s = (_tensile_band_rate(params, eta_s, rf, _soft_scale(params, elem_length)) * work_rate
                       / (rf * params[P_FT] * max(eta_s, _ETA_FLOOR)))
            else:
                c_s = c_h * _soft_scale(params, elem_length)
            rates = (c_h, c_s, c_h)
            hardening = lam < lam_m
            softening = lam < params[P_LAMBDA_Z]
            if hardening:
                dy_deta = ym1 - yy1
            elif ps < 0.0:
                dy_deta = 3.0 * rf * params[P_FT] if ps + eta0 * params[P_FT] > 0.0 else 0.0
            else:
                dy_deta = ym1 - yr1
            slope0 += (wr1 * dy_deta * _eta_slope(params, lam)
                       * (c_h if hardening or not softening else c_s))
            eps_e = eps_v - eps_pl
            dmu, lam = _return_map(params, q_tr, 3.0 * g, lam, eps_e, eps_min, dil, cos_t, rf, rates,
                                   f0, slope0, crack, eps_zero, ps, k_p)
            eff_dmu = norm * dmu
            q_new = max(0.0, q_tr - 3.0 * g * dmu)
            scale = q_new / q_tr
            if dil > 0.0:
                eps_pl += dil * dmu
                if crack > 0.0 and eps_v - eps_pl < eps_zero:
                    fill = min(crack, eps_zero - (eps_v - eps_pl))
                    crack -= fill
                    eps_pl -= fill
                p, kmod, eps_min = _eos(params, eps_v - eps_pl, eps_min)

    return _store_state(stress, history, scale, s0, s1, s2, s3, s4, s5, p, lam, lam_m, eps_v, eff_dmu, eps_min,
                        eps_pl, crack, crack_max, rate, rf, kmod, nu)


def _derived_constants(prm: np.ndarray) -> None:
    """Fill P_FC_3 ... P_FADE_W from the other parameters, by the operations the kernels used to do on every
    call (Python floats round as the kernels do: the values are the same to the bit)."""
    fc = float(prm[P_FC])
    fyc = float(prm[P_FYC])
    ft = float(prm[P_FT])
    psi_1 = float(prm[P_PSI_1])
    psi_b = float(prm[P_PSI_B])
    p1 = fc / 3.0
    pb = 2.0 * float(prm[P_ALPHA]) * fc / 3.0
    p3 = 3.0 * fc
    p4 = kp.PSI_ONE_AT_P_PER_FC * fc
    prm[P_FC_3] = p1
    prm[P_FYC_3] = fyc / 3.0
    prm[P_PSI_PB] = pb
    prm[P_PSI_P3] = p3
    prm[P_PSI_P4] = p4
    prm[P_PSI_D1] = psi_1 - 0.5
    prm[P_PSI_D2] = psi_b - psi_1
    prm[P_PSI_D3] = kp.PSI_AT_3FC - psi_b
    prm[P_PSI_D4] = 1.0 - kp.PSI_AT_3FC
    prm[P_PSI_W2] = pb - p1
    prm[P_PSI_W3] = p3 - pb
    prm[P_PSI_W4] = p4 - p3
    prm[P_PSI_S1] = (psi_1 - 0.5) / p1
    prm[P_PSI_S2] = (psi_b - psi_1) / (pb - p1)
    prm[P_PSI_S3] = (kp.PSI_AT_3FC - psi_b) / (p3 - pb)
    prm[P_PSI_S4] = (1.0 - kp.PSI_AT_3FC) / (p4 - p3)
    prm[P_YIELD_LIN] = 1.0 - 1.35 * ft / fyc
    prm[P_FADE_W] = float(prm[P_P_FADE]) - p1


def _lambda_z(params) -> float:
    """First lambda of the damage table past lambda_m with eta = 0 (the last lambda if none)."""
    lam_m = params[P_LAMBDA_M]
    for k in range(N_DAMAGE):
        if params[P_LAM + k] > lam_m and params[P_ETA + k] <= 0.0:
            return float(params[P_LAM + k])
    return float(params[P_LAM + N_DAMAGE - 1])


def uniaxial_path(params: np.ndarray, load: str = "uuc", elem_length: float = 0.0, n: int = 400,
                  lam_start: float | None = None, lam_end: float | None = None) -> dict:
    """Continuum path of uniaxial compression (``uuc``) or tension, parametrised by lambda.

    Why: the single-point softening can snap back (the axial strain *decreases* along the
    equilibrium path), which no axial-strain-controlled driver can follow; parametrising by lambda
    traces the whole branch. Each lambda in [lam_start, lambda_z] gives sigma from the failure surface
    (compressive meridian, p = sigma/3, for uuc; tensile meridian, p = -sigma/3, for tension); the
    flow rule gives the axial plastic strain (1 -+ dil/3) dmu with dil = omega dy/dp and dmu =
    dlambda / (c(p) norm), c the damage rate with the crack-band factor of ``elem_length`` on the
    softening branch (none when ``elem_length`` = 0 or regularisation is off), norm =
    sqrt(1 + 2 dil^2/9) the full plastic-strain norm of the kernel. E is that of the first EOS modulus.

    Args:
        params: KCC parameter array.
        load: ``uuc`` or ``tension``.
        elem_length: cell length h (m) for the crack band; 0 = raw damage rates.
        n: points of the lambda grid.
        lam_start: first lambda (default lambda_m: the post-peak branch only; 0 includes hardening).
        lam_end: last lambda (default lambda_z, where the softening ends).

    Returns:
        dict: lambda, stress (Pa, load direction positive), axial_strain (from the first point,
        load direction positive, -), plastic_work (J/m^3 of the path: sum of sigma d eps_a^p), snap_back
        (True if eps_a decreases somewhere), max_axial_strain (-).
    """
    if load not in ("uuc", "tension"):
        raise ValueError(f"load = {load!r}: 'uuc' or 'tension'")
    lam_m = params[P_LAMBDA_M]
    lam_z = _lambda_z(params)
    lam_lo = lam_m if lam_start is None else float(lam_start)
    sign = 1.0 if load == "uuc" else -1.0           # p = sign sigma / 3
    cos_t = 0.5 if load == "uuc" else 1.0           # compressive / tensile meridian
    hi0 = 3.0 * params[P_FC] if load == "uuc" else 3.0 * params[P_FT]
    nu = params[P_NU]
    kmod = params[P_EOS_K]
    g = 1.5 * kmod * (1.0 - 2.0 * nu) / (1.0 + nu)
    e_mod = 9.0 * kmod * g / (3.0 * kmod + g)
    if elem_length > 0.0:
        soft = float(_soft_scale_c(params, elem_length) if load == "uuc" else _soft_scale(params, elem_length))
    else:
        soft = 1.0
    lam_hi = lam_z if lam_end is None else float(lam_end)
    lams = np.linspace(lam_lo, lam_lo + (1.0 - 1e-6) * (lam_hi - lam_lo), n)

    def stress(lam):
        lo, hi = 0.0, hi0
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            if mid - _failure(params, sign * mid / 3.0, lam, cos_t, 1.0) > 0.0:
                hi = mid
            else:
                lo = mid
        return 0.5 * (lo + hi)

    sig = np.array([stress(lam) for lam in lams])
    eps = np.zeros(n)
    work = 0.0
    omega = params[P_OMEGA]
    for i in range(1, n):
        s_mid = 0.5 * (sig[i] + sig[i - 1])
        l_mid = 0.5 * (lams[i] + lams[i - 1])
        p = sign * s_mid / 3.0
        hp = 1e-4 * (abs(p) + params[P_FT])
        y_p = (_failure(params, p + hp, l_mid, cos_t, 1.0)
               - _failure(params, p - hp, l_mid, cos_t, 1.0)) / (2.0 * hp)
        dil = omega * max(y_p, 0.0)
        norm = math.sqrt(1.0 + (2.0 / 9.0) * dil * dil)
        rate = norm * _damage_rate(params, p, 1.0, 1.0, 1.0, False)
        if lam_m <= l_mid < lam_z:
            rate *= float(_confined_fade(params, p, soft)) if load == "uuc" else soft
        dmu = (lams[i] - lams[i - 1]) / rate
        dep = (1.0 - sign * dil / 3.0) * dmu
        eps[i] = eps[i - 1] + (sig[i] - sig[i - 1]) / e_mod + dep
        work += s_mid * dep
    return {"lambda": lams, "stress": sig, "axial_strain": eps, "plastic_work": work,
            "snap_back": bool(np.any(np.diff(eps) < 0.0)), "max_axial_strain": float(eps.max())}


def uuc_softening_path(params: np.ndarray, n: int = 400, elem_length: float = 0.0) -> dict:
    """Post-peak branch of unconfined compression (:func:`uniaxial_path` from lambda_m); ``g0c`` is its
    plastic work (J/m^3)."""
    path = uniaxial_path(params, "uuc", elem_length, n)
    path["g0c"] = path["plastic_work"]
    return path


def _plastic_works(params: np.ndarray) -> tuple:
    """((pre, post) tension, (pre, post) compression): plastic work (J/m^3) of the raw uniaxial paths
    before the peak (lambda 0 to lambda_m) and after it (lambda_m to lambda_z), the g_pre and g_post
    of the crack band (see _crack_band)."""
    lam_m = params[P_LAMBDA_M]
    out = []
    for load in ("tension", "uuc"):
        pre = uniaxial_path(params, load, 0.0, 200, lam_start=0.0, lam_end=lam_m)["plastic_work"] if lam_m > 0 else 0.0
        post = uniaxial_path(params, load, 0.0, 400)["plastic_work"]
        out.append((pre, post))
    return tuple(out)


def _scalar_ranges(fc: float) -> dict:
    """Allowed (low, high, low_open, high_open) ranges of the scalar overrides."""
    big = np.inf
    return {
        "ft": (0.0, fc, True, True),
        "a0": (0.0, fc, True, False),
        "a1": (0.0, 10.0, True, False),
        "a2": (0.0, 10.0 / fc, False, False),
        "a0y": (0.0, fc, True, False),
        "a1y": (0.0, 10.0, True, False),
        "a2y": (0.0, 10.0 / fc, False, False),
        "a1f": (0.0, 10.0, True, False),
        "a2f": (0.0, 10.0 / fc, False, False),
        "b1": (0.0, 10.0, False, False),
        "b2": (0.0, 10.0, False, False),
        "b3": (0.0, 10.0, False, False),
        "omega": (0.0, 1.0, False, False),
        "poisson_ratio": (0.0, 0.5, False, True),
        "biaxial_ratio": (1.0, 1.5, False, False),
        "volumetric_damage_multiplier": (0.0, 1.0e4, False, False),
        "tensile_fracture_energy": (0.0, 1.0e4, False, False),
        "compressive_fracture_energy": (0.0, 1.0e6, False, False),
        "max_aggregate_size": (8.0e-3, 32.0e-3, False, False),
        "compressive_band_fade_ratio": (1.0 / 3.0, 1.0e3, True, False),
        "dif_compression_max_rate": (1.0, 1.0e6, False, False),
        "dif_tension_max_rate": (1.0, 1.0e6, False, False),
        "eos_scale": (0.0, 100.0, True, False),
    }


_TABLE_NAMES = ("damage_lambda", "damage_eta", "eos_strain", "eos_pressure", "eos_bulk_unload")


class KCCConcrete(Material):
    """K&C concrete (Release III) with LS-DYNA-style automatic parameters from f'c.

    Build with :meth:`from_fc`. Attributes hold every parameter by name (SI units); :attr:`params`
    is the flat array for :func:`kcc_update` (layout by the ``P_*`` constants of this module).
    """

    kind = KIND_KCC
    name = "kcc"
    history_names = HISTORY_NAMES

    def __init__(self, fc: float, density: float = 2300.0, rate_effects: bool = False, **values):
        super().__init__(density)
        require_range("fc", fc, 5.0e6, 200.0e6)
        self.fc = float(fc)
        self.rate_effects = bool(rate_effects)
        self.values = dict(values)
        self._validate()
        self._params = self._build()

    @classmethod
    def from_fc(cls, fc: float, density: float = 2300.0, rate_effects: bool = False,
                regularization: bool = True, **overrides):
        """Parameters by the Schwer & Malvar 2005 automatic generation (LS-DYNA R7), then overrides.

        Args:
            fc: unconfined compressive strength f'c (Pa), in [5, 200] MPa.
            density: mass density (kg/m^3).
            rate_effects: enable the DIF curves (CEB-FIP compression, Malvar-Ross tension).
            regularization: crack-band scaling of the post-peak damage rates with the cell length
                (default, as LS-DYNA does for generated parameters): tension to the CEB-FIP MC90 Gf of
                ``max_aggregate_size``, compression to Nakamura & Higai's Gfc, faded back to the raw
                rate between the uuc pressure f'c/3 and ``compressive_band_fade_ratio`` f'c (default
                0.4). False gives the raw Release III rates unless ``tensile_fracture_energy`` /
                ``compressive_fracture_energy`` are given.
            **overrides: any of :meth:`parameter_names` (scalars in SI units; tables as sequences of
                13 (damage) or 10 (EOS) numbers).

        Raises:
            MaterialError: unknown name or value out of its range (the message names the field).
        """
        require_range("fc", fc, 5.0e6, 200.0e6)
        values = kp.surface_coefficients(fc)
        values.update(b1=kp.B1, b2=kp.B2, b3=kp.B3, omega=kp.OMEGA, poisson_ratio=kp.POISSON,
                      biaxial_ratio=kp.BIAXIAL_RATIO,
                      volumetric_damage_multiplier=kp.VOLUMETRIC_DAMAGE_MULTIPLIER,
                      max_aggregate_size=kp.MAX_AGGREGATE_SIZE,
                      dif_compression_max_rate=kp.DIF_C_MAX_RATE, dif_tension_max_rate=kp.DIF_T_MAX_RATE,
                      compressive_band_fade_ratio=kp.COMPRESSIVE_BAND_FADE_RATIO,
                      damage_lambda=kp.DAMAGE_LAMBDA, damage_eta=kp.DAMAGE_ETA)
        known = set(values) | set(_TABLE_NAMES) | {"tensile_fracture_energy",
                                                   "compressive_fracture_energy", "eos_scale"}
        for name in overrides:
            if name not in known:
                raise MaterialError(f"unknown KCC parameter {name!r}; known: {sorted(known)}")
        values.update(overrides)
        # defaults that follow other parameters: the fracture energies and the EOS stiffness
        try:
            d_max = float(values["max_aggregate_size"])
            nu = float(values["poisson_ratio"])
        except (TypeError, ValueError):
            d_max = nu = float("nan")      # reported by _validate, naming the field
        # both bands on by default; the compressive one fades out above the uuc pressure (kcc_params)
        values.setdefault("tensile_fracture_energy", kp.ceb_fracture_energy(fc, d_max) if regularization else 0.0)
        values.setdefault("compressive_fracture_energy", kp.compressive_fracture_energy(fc) if regularization else 0.0)
        if "eos_scale" not in values and 0.0 <= nu < 0.5:
            values["eos_scale"] = kp.eos_scale_for_modulus(kp.aci_youngs_modulus(fc), nu)
        values.setdefault("eos_scale", 1.0)
        return cls(fc, density=density, rate_effects=rate_effects, **values)

    @staticmethod
    def parameter_names() -> tuple:
        """Names accepted as overrides by :meth:`from_fc`."""
        return tuple(_scalar_ranges(1.0e7)) + _TABLE_NAMES

    # ------------------------------------------------------------------------------------------------
    def _validate(self):
        v = self.values
        fc = self.fc
        for name, (lo, hi, lo_open, hi_open) in _scalar_ranges(fc).items():
            if name not in v:
                raise MaterialError(f"KCC parameter {name!r} is missing")
            try:
                val = float(v[name])
            except (TypeError, ValueError):
                raise MaterialError(f"{name} = {v[name]!r} is not a number") from None
            require_range(name, val, lo, hi, low_open=lo_open, high_open=hi_open)
            v[name] = val
        lam = self._table("damage_lambda", kp.N_DAMAGE)
        eta = self._table("damage_eta", kp.N_DAMAGE)
        if lam[0] != 0.0 or np.any(np.diff(lam) <= 0.0):
            raise MaterialError("damage_lambda must start at 0 and increase strictly "
                                f"(13 values), got {lam.tolist()}")
        for e in eta:
            require_range("damage_eta", float(e), 0.0, 1.0)
        if abs(eta.max() - 1.0) > 1e-12:
            raise MaterialError(f"damage_eta must reach 1.0 (at lambda_m); its maximum is {eta.max()}")
        v["damage_lambda"], v["damage_eta"] = lam, eta
        eos_eps, eos_p, eos_k = kp.eos_tables(fc, v["eos_scale"])
        for name, default in (("eos_strain", eos_eps), ("eos_pressure", eos_p),
                              ("eos_bulk_unload", eos_k)):
            v[name] = self._table(name, kp.N_EOS) if name in v else default
        e_, p_, k_ = v["eos_strain"], v["eos_pressure"], v["eos_bulk_unload"]
        if e_[0] != 0.0 or np.any(np.diff(e_) >= 0.0):
            raise MaterialError("eos_strain must start at 0 and decrease strictly (ln(V/V0), 10 values)")
        if p_[0] != 0.0 or np.any(np.diff(p_) <= 0.0):
            raise MaterialError("eos_pressure must start at 0 and increase strictly (Pa, 10 values)")
        for kval in k_:
            require_range("eos_bulk_unload", float(kval), 1.0e8, 1.0e13)
        fyc = kp.uniaxial_yield_strength(v["a0y"], v["a1y"], v["a2y"])
        if not np.isfinite(fyc):
            raise MaterialError("yield surface (a0y, a1y, a2y) has no uniaxial yield point")
        require_range("fyc (uniaxial yield strength from a0y, a1y, a2y)", fyc, 1.35 * v["ft"], fc,
                      low_open=True, high_open=True)
        self.fyc = fyc

    def _table(self, name, n):
        try:
            arr = np.asarray(self.values[name], dtype=float).ravel()
        except (TypeError, ValueError):
            raise MaterialError(f"{name} must be a sequence of {n} numbers") from None
        if arr.size != n or not np.all(np.isfinite(arr)):
            raise MaterialError(f"{name} must hold exactly {n} finite numbers, got {arr.size}")
        return arr

    def _build(self) -> np.ndarray:
        v = self.values
        fc, ft = self.fc, v["ft"]
        prm = np.zeros(N_PARAMS)
        prm[P_FC] = fc
        prm[P_FT] = ft
        for idx, name in ((P_A0, "a0"), (P_A1, "a1"), (P_A2, "a2"), (P_A0Y, "a0y"), (P_A1Y, "a1y"),
                          (P_A2Y, "a2y"), (P_A1F, "a1f"), (P_A2F, "a2f"), (P_B1, "b1"), (P_B2, "b2"),
                          (P_B3, "b3"), (P_OMEGA, "omega"), (P_NU, "poisson_ratio"),
                          (P_ALPHA, "biaxial_ratio"), (P_KD, "volumetric_damage_multiplier"),
                          (P_GF, "tensile_fracture_energy")):
            prm[idx] = v[name]
        prm[P_FYC] = self.fyc
        prm[P_LAMBDA_M] = kp.lambda_m(v["damage_lambda"], v["damage_eta"])
        prm[P_PSI_1] = 0.5 + 1.5 * ft / fc
        alpha = v["biaxial_ratio"]
        pb = 2.0 * alpha * fc / 3.0
        prm[P_PSI_B] = alpha * fc / (v["a0"] + pb / (v["a1"] + v["a2"] * pb))
        prm[P_RATE_ON] = 1.0 if self.rate_effects else 0.0
        prm[P_DIFC_RS:P_DIFT_TRANS + 1] = kp.dif_constants(fc)
        prm[P_DIFC_RATE_MAX] = v["dif_compression_max_rate"]
        prm[P_DIFT_RATE_MAX] = v["dif_tension_max_rate"]
        prm[P_P_FADE] = v["compressive_band_fade_ratio"] * fc
        prm[P_GFC] = v["compressive_fracture_energy"]
        prm[P_LAM:P_LAM + N_DAMAGE] = v["damage_lambda"]
        prm[P_ETA:P_ETA + N_DAMAGE] = v["damage_eta"]
        prm[P_EOS_EPS:P_EOS_EPS + N_EOS] = v["eos_strain"]
        prm[P_EOS_P:P_EOS_P + N_EOS] = v["eos_pressure"]
        prm[P_EOS_K:P_EOS_K + N_EOS] = v["eos_bulk_unload"]
        _derived_constants(prm)
        prm[P_LAMBDA_Z] = _lambda_z(prm)
        (prm[P_G0_PRE], prm[P_G0]), (prm[P_G0C_PRE], prm[P_G0C]) = _plastic_works(prm)
        return prm

    # ------------------------------------------------------------------------------------------------
    def __getattr__(self, name):
        values = self.__dict__.get("values")
        if values is not None and name in values:
            return values[name]
        raise AttributeError(name)

    @property
    def params(self) -> np.ndarray:
        return self._params

    @property
    def ft(self) -> float:
        return float(self.values["ft"])

    @property
    def lambda_m(self) -> float:
        return float(self._params[P_LAMBDA_M])

    @property
    def bulk_modulus(self) -> float:
        """Initial (first-point) unloading bulk modulus (Pa)."""
        return float(self._params[P_EOS_K])

    @property
    def shear_modulus(self) -> float:
        nu = self.values["poisson_ratio"]
        return 1.5 * self.bulk_modulus * (1.0 - 2.0 * nu) / (1.0 + nu)

    @property
    def youngs_modulus(self) -> float:
        k, g = self.bulk_modulus, self.shear_modulus
        return 9.0 * k * g / (3.0 * k + g)

    def initial_history(self) -> np.ndarray:
        return np.zeros(N_HISTORY)

    def wave_modulus(self) -> float:
        return self.bulk_modulus + 4.0 * self.shear_modulus / 3.0

    # convenience evaluations of the static surfaces (Pa), for plots and tests --------------------
    def maximum_surface(self, p: float) -> float:
        """Static maximum surface dsigma_m(p) on the compressive meridian (Pa)."""
        return float(_max_surface(self._params, float(p), float(_psi(self._params, float(p)))))

    def yield_surface(self, p: float) -> float:
        return float(_yield_surface(self._params, float(p)))

    def residual_surface(self, p: float) -> float:
        return float(_residual_surface(self._params, float(p)))

    def dif(self, rate: float, p: float) -> float:
        """DIF at strain rate (1/s) and pressure (Pa), as the kernel uses it (1 if rate effects off)."""
        if not self.rate_effects:
            return 1.0
        return float(_dif(self._params, float(rate), float(p)))


# ====================================================================================================
# benchmark helper
# ====================================================================================================
