"""K&C updates of a SIMD batch of FE points: the elastic screen in vector lanes, the return point by point.

:func:`fecrk.materials.kcc.kcc_update` begins with an exact elastic screen (EOS pressure, the three
strength surfaces at r' = 1, psi(p), and q_tr <= psi y: elastic for every Lode angle). Called point by
point inside the FE batches it is scalar, and it is most of the cost of an elastic K&C point. Here the
screen runs over the batch's lanes at once (:func:`_screen_lanes`, compiled as a SIMD loop: each table
lookup and each branch of the surfaces is a chain of selects, so all lanes do the same arithmetic);
lanes that pass it get the elastic result there, and only the others call
:func:`fecrk.materials.kcc.kcc_return` (kcc_update after its screen) with what the screen computed; when
two or more lanes return, their r'(theta, psi) and analytic dy/dp come from vector lanes too
(:func:`_setup_lanes`; the Lode angles and the damage rate's pow before it, lane after lane). The
arithmetic of a lane is that of :func:`kcc_update`, operation for operation, and a lane passes the screen
exactly when :func:`kcc_update`'s screen passes it, so results are the same bit for bit. A lane whose point
has an open or opened crack (history ``crack_opening`` or ``crack_opening_max`` > 0) is not screened: it
takes :func:`kcc_update` from the step's inputs, whose crack closure and re-opening come before its screen
(they change the trial pressure, the bulk modulus and the plastic volume).

The batch works in its own region of the FE scratch, :data:`KCC_ROWS` rows of :data:`LANES` doubles per
lane: the stress (in/out), the strain increment, the cell length, the failed flag, the modulus (out), the
history values the screen needs, the elastic flag and the values the returns need. The FE loop copies its
rows in and out
(:mod:`fecrk.elements.hex_fe`, ``materials_batch``). The SIMD loop reads the parameters as a tuple built
before the loop (values, not memory: loads from an array inside a loop that also stores to an array would be
"unsafe dependent memory operations" to LLVM's vectoriser), and every table lookup is a chain of selects with
constant indices (an inner loop, or a tuple index that is not a constant, keeps it scalar); both are numba
intrinsics (:mod:`fecrk.lanes`), which compile in milliseconds where numba-inlined helpers took minutes. Rate
effects need the DIF at the trial pressure (a power law of the strain rate): such parameter sets take the
point-by-point update (:func:`batch_ready`).
"""
from __future__ import annotations

import math

import numba

from fecrk.jit import simd_batch
from fecrk.lanes import segment_selector, tuple_loader
from fecrk.materials import kcc_params as kp
from fecrk.materials.kcc import (H_CRACK, H_CRACK_MAX, H_DELTA, H_DIF, H_EPS_P, H_EPS_V, H_EPS_V_MIN, H_EPS_V_PL,
                                 H_LAMBDA, H_RATE,
                                 N_DAMAGE, N_EOS, N_PARAMS, P_A0, P_A0Y, P_A1, P_A1F, P_A1Y, P_A2, P_A2F,
                                 P_A2Y, P_ALPHA, P_EOS_EPS, P_EOS_K, P_EOS_P, P_ETA, P_FC, P_FT, P_FYC, P_LAM,
                                 P_FC_3, P_FYC_3, P_LAMBDA_M, P_NU, P_PSI_1, P_PSI_B, P_PSI_P3, P_PSI_P4, P_PSI_PB, P_PSI_S1,
                                 P_PSI_S2, P_PSI_S3, P_PSI_S4, P_RATE_ON, P_YIELD_LIN, _damage_base_pow, _lode_angle_cos,
                                 _return_setup,
                                 kcc_return, kcc_update)

#: lanes of a batch (the FE batch size, checked by hex_fe)
LANES = 8
KB_S = 0                     # 6 rows: stress (rotated, in; updated, out)
KB_E = KB_S + 6              # 6 rows: strain increment (in); the trial deviator (Pa, out of the screen), but a
                             # cracked lane's (KB_CRACKED) strain increment stays, for its kcc_update
KB_LEN = KB_E + 6            # cell length (m)
KB_KFAIL = KB_LEN + 1        # non-zero: the point failed in the kinematics, skip it
KB_MOD = KB_KFAIL + 1        # P-wave modulus (out)
KB_EPS_V = KB_MOD + 1        # history eps_v (in), the new eps_v (out of the screen)
KB_EPS_PL = KB_EPS_V + 1     # history plastic volume strain (in)
KB_EPS_MIN = KB_EPS_PL + 1   # history eps_v_min (in), the trial EOS's eps_v_min (out of the screen)
KB_LAM = KB_EPS_MIN + 1      # history lambda (in)
KB_CRACKED = KB_LAM + 1      # 1.0 when the history has an open or opened crack (crack_opening or crack_opening_max
                             # > 0; in): the screen leaves the lane to kcc_update (its crack closure and re-opening)
KB_ELASTIC = KB_CRACKED + 1  # 1.0 when the lane passed the elastic screen (out)
# what the screen computed, for kcc_return of the lanes that did not pass it (out of the screen)
KB_P_TR = KB_ELASTIC + 1     # trial pressure (Pa)
KB_KMOD = KB_P_TR + 1        # unloading bulk modulus (Pa)
KB_J2 = KB_KMOD + 1          # J2 of the trial deviator (Pa^2)
KB_Q_TR = KB_J2 + 1          # sqrt(3 J2) (Pa)
KB_ETA = KB_Q_TR + 1         # eta(lambda) (-)
KB_PSI = KB_ETA + 1          # psi(p_tr) (-)
KB_YM = KB_PSI + 1           # maximum, yield and residual surfaces at r' = 1 (Pa)
KB_YY = KB_YM + 1
KB_YR = KB_YY + 1
KB_COS = KB_YR + 1           # cos(theta) of the trial deviator (-), in of _setup_lanes
KB_WR = KB_COS + 1           # r'(theta, psi) (-), out of _setup_lanes
KB_DYDP = KB_WR + 1          # analytic dy/dp at the trial state (-), out of _setup_lanes
KB_POW = KB_DYDP + 1         # the damage rate's pow at the trial pressure (-), with the Lode angles
#: rows of the batch's scratch region
KCC_ROWS = KB_POW + 1


#: ``_param_tuple(params)``: the N_PARAMS values of the parameter array as a tuple of values (loads where it is
#: called; LLVM drops those of unused values). Why not numba's to_fixed_tuple: it compiles to a function call that
#: fills and returns all N_PARAMS doubles through memory; in an elastic batch that call cost as much as the SIMD
#: screen itself (perf, the bench's elastic population). Why an intrinsic (:mod:`fecrk.lanes`): the same tuple
#: written as a numba-inlined helper took 19 to 26 s of numba's inliner per lane loop.
_param_tuple = tuple_loader(N_PARAMS)

#: (ea, eb, pa, pb, ka, kb): strain, pressure and bulk modulus at the ends of the EOS table segment that
#: :func:`fecrk.materials.kcc._eos` takes for the most compacted strain eps_min: the first segment j whose lower
#: end eps[j + 1] <= eps_min, the last one if none (``_eos_segment(prm, eps_min)``, selects)
_eos_segment = segment_selector(P_EOS_EPS, N_EOS - 1, ">=", (P_EOS_EPS, P_EOS_P, P_EOS_K))

#: (la, lb, ea, eb): lambda and eta at the ends of the damage table's segment holding lambda: the first segment k
#: with lam <= lambda[k + 1] (:func:`fecrk.materials.kcc._eta_of_lambda`), (0, 1, 0, 0) beyond the table
#: (``_damage_segment(prm, lam)``, selects)
_damage_segment = segment_selector(P_LAM, N_DAMAGE - 1, "<=", (P_LAM, P_ETA), default=(0.0, 1.0, 0.0, 0.0))


@numba.njit(cache=True, inline="always")
def _get(kw, row, c):
    return kw[numba.uint64(row * LANES + c)]


@numba.njit(cache=True, inline="always")
def _set(kw, row, c, value):
    kw[numba.uint64(row * LANES + c)] = value


@numba.njit(cache=True, inline="always")
def _eos_lanes(prm, eps, eps_min):
    """:func:`fecrk.materials.kcc._eos` with the segment chosen by selects (same arithmetic)."""
    if eps < eps_min:
        eps_min = eps
    ea, eb, pa, pb, ka, kb = _eos_segment(prm, eps_min)
    t = (eps_min - ea) / (eb - ea)
    p_load = pa + t * (pb - pa)
    t = 1.0 if t > 1.0 else t
    kmod = ka + t * (kb - ka)
    return p_load - kmod * (eps - eps_min), kmod, eps_min


@numba.njit(cache=True, inline="always")
def _eos_first_lanes(prm, eps, eps_min):
    """:func:`_eos_lanes` when the most compacted strain lies in the table's first segment (eps_min >= its
    second strain): the same arithmetic on segment 0, without the selects."""
    if eps < eps_min:
        eps_min = eps
    ea = prm[P_EOS_EPS]
    eb = prm[P_EOS_EPS + 1]
    pa = prm[P_EOS_P]
    pb = prm[P_EOS_P + 1]
    ka = prm[P_EOS_K]
    kb = prm[P_EOS_K + 1]
    t = (eps_min - ea) / (eb - ea)
    p_load = pa + t * (pb - pa)
    t = 1.0 if t > 1.0 else t
    kmod = ka + t * (kb - ka)
    return p_load - kmod * (eps - eps_min), kmod, eps_min


@numba.njit(cache=True, inline="always")
def _eta_lanes(prm, lam):
    """:func:`fecrk.materials.kcc._eta_of_lambda` with the segment chosen by selects (same arithmetic)."""
    la, lb, ea, eb = _damage_segment(prm, lam)
    inside = lam <= prm[P_LAM + N_DAMAGE - 1]
    eta = ea + (eb - ea) * (lam - la) / (lb - la) if inside else prm[P_ETA + N_DAMAGE - 1]
    return prm[P_ETA] if lam <= prm[P_LAM] else eta


@numba.njit(cache=True, inline="always")
def _psi_lanes(prm, ps):
    """:func:`fecrk.materials.kcc._psi` by selects (same arithmetic)."""
    fc = prm[P_FC]
    psi_1 = prm[P_PSI_1]
    psi_b = prm[P_PSI_B]
    p1 = fc / 3.0
    pb = 2.0 * prm[P_ALPHA] * fc / 3.0
    p3 = 3.0 * fc
    p4 = kp.PSI_ONE_AT_P_PER_FC * fc
    v1 = 0.5 + (psi_1 - 0.5) * ps / p1
    v2 = psi_1 + (psi_b - psi_1) * (ps - p1) / (pb - p1)
    v3 = psi_b + (kp.PSI_AT_3FC - psi_b) * (ps - pb) / (p3 - pb)
    v4 = kp.PSI_AT_3FC + (1.0 - kp.PSI_AT_3FC) * (ps - p3) / (p4 - p3)
    out = 1.0 if not ps < p4 else v4
    out = v3 if ps <= p3 else out
    out = v2 if ps <= pb else out
    out = v1 if ps <= p1 else out
    return 0.5 if ps <= 0.0 else out


@numba.njit(cache=True, inline="always")
def _pos(x):
    """max(0.0, x) as :func:`fecrk.materials.kcc` evaluates it."""
    return max(0.0, x)


@numba.njit(cache=True, inline="always")
def _surfaces_lanes(prm, ps, psi):
    """(ym, yy, yr): :func:`fecrk.materials.kcc._max_surface`, ``_yield_surface``, ``_residual_surface`` at
    rf = 1, by selects (same arithmetic)."""
    fc = prm[P_FC]
    ft = prm[P_FT]
    fyc = prm[P_FYC]
    m_hi = prm[P_A0] + ps / (prm[P_A1] + prm[P_A2] * ps)
    m_mid = 1.5 * (ps + ft) / psi
    m_lo = _pos(3.0 * (ps + ft))
    ym = m_hi if ps >= fc / 3.0 else (m_mid if ps >= 0.0 else m_lo)
    y_hi = prm[P_A0Y] + ps / (prm[P_A1Y] + prm[P_A2Y] * ps)
    y_mid = 1.35 * ft + 3.0 * ps * (1.0 - 1.35 * ft / fyc)
    y_lo = _pos(1.35 * (ps + ft))
    yy = y_hi if ps >= fyc / 3.0 else (y_mid if ps >= 0.0 else y_lo)
    r_hi = ps / (prm[P_A1F] + prm[P_A2F] * ps)
    yr = 0.0 if ps <= 0.0 else r_hi
    return ym, yy, yr


@numba.njit(cache=True, inline="always")
def _surfaces_my_lanes(prm, ps, psi):
    """(ym, yy) of :func:`_surfaces_lanes` (same arithmetic), without the residual surface."""
    fc = prm[P_FC]
    ft = prm[P_FT]
    fyc = prm[P_FYC]
    m_hi = prm[P_A0] + ps / (prm[P_A1] + prm[P_A2] * ps)
    m_mid = 1.5 * (ps + ft) / psi
    m_lo = _pos(3.0 * (ps + ft))
    ym = m_hi if ps >= fc / 3.0 else (m_mid if ps >= 0.0 else m_lo)
    y_hi = prm[P_A0Y] + ps / (prm[P_A1Y] + prm[P_A2Y] * ps)
    y_mid = 1.35 * ft + 3.0 * ps * (1.0 - 1.35 * ft / fyc)
    y_lo = _pos(1.35 * (ps + ft))
    yy = y_hi if ps >= fyc / 3.0 else (y_mid if ps >= 0.0 else y_lo)
    return ym, yy


@simd_batch
def _screen_lanes(kw, nb, params):
    """SIMD: the elastic screen of :func:`fecrk.materials.kcc.kcc_update` (rate effects off: rf = 1) in every
    lane; a lane that passes gets the elastic stress and modulus, the others keep them. Every lane gets the
    screen's values (new eps_v and eps_v_min, trial deviator in the KB_E rows, KB_P_TR ... KB_YR).

    ``params`` is the part's parameter array; its values are read into a tuple before the lane loop (see the
    module docstring: values, not memory, in the loop; built here rather than by the caller, whose tuple of
    N_PARAMS doubles was passed as as many arguments, on the stack; by :func:`_param_tuple`)."""
    prm = _param_tuple(params)
    nu = prm[P_NU]
    ft = prm[P_FT]
    lam_m = prm[P_LAMBDA_M]
    for c in range(nb):
        d0 = _get(kw, KB_E, c)
        d1 = _get(kw, KB_E + 1, c)
        d2 = _get(kw, KB_E + 2, c)
        d3 = _get(kw, KB_E + 3, c)
        d4 = _get(kw, KB_E + 4, c)
        d5 = _get(kw, KB_E + 5, c)
        r0 = _get(kw, KB_S, c)
        r1 = _get(kw, KB_S + 1, c)
        r2 = _get(kw, KB_S + 2, c)
        r3 = _get(kw, KB_S + 3, c)
        r4 = _get(kw, KB_S + 4, c)
        r5 = _get(kw, KB_S + 5, c)
        eps_v_old = _get(kw, KB_EPS_V, c)
        eps_min_old = _get(kw, KB_EPS_MIN, c)
        mod_old = _get(kw, KB_MOD, c)
        lam = _get(kw, KB_LAM, c)
        # kcc_update up to its screen, with rf = 1 (p / 1 and 1 * y are exact)
        tr = d0 + d1 + d2
        eps_v = eps_v_old + tr
        p_tr, kmod, eps_min = _eos_lanes(prm, eps_v - _get(kw, KB_EPS_PL, c), eps_min_old)
        g = 1.5 * kmod * (1.0 - 2.0 * nu) / (1.0 + nu)
        two_g = 2.0 * g
        p_old = -(r0 + r1 + r2) / 3.0
        m = tr / 3.0
        s0 = r0 + p_old + two_g * (d0 - m)
        s1 = r1 + p_old + two_g * (d1 - m)
        s2 = r2 + p_old + two_g * (d2 - m)
        s3 = r3 + two_g * d3
        s4 = r4 + two_g * d4
        s5 = r5 + two_g * d5
        j2 = 0.5 * (s0 * s0 + s1 * s1 + s2 * s2) + s3 * s3 + s4 * s4 + s5 * s5
        q_tr = math.sqrt(3.0 * j2)
        eta0 = _eta_lanes(prm, lam)
        hardening = lam < lam_m
        p_cut = -(ft if hardening else eta0 * ft)
        psi = _psi_lanes(prm, p_tr)
        ym, yy, yr = _surfaces_lanes(prm, p_tr, psi)
        y_soft = (_pos(3.0 * (p_tr + eta0 * ft)) if p_tr < 0.0 else yr + eta0 * (ym - yr))
        y1 = yy + eta0 * (ym - yy) if hardening else y_soft
        r_min = 1.0 if psi >= 1.0 else psi * (1.0 - 1e-12)
        # a failed lane keeps its inputs, as the point-by-point loop skips it; a cracked one too, for kcc_update
        cracked = _get(kw, KB_CRACKED, c) != 0.0
        elastic = p_tr >= p_cut and q_tr <= r_min * y1 and _get(kw, KB_KFAIL, c) == 0.0 and not cracked
        # the elastic result (scale 1, p = p_tr), or the inputs kept for the point-by-point update
        _set(kw, KB_S, c, s0 - p_tr if elastic else r0)
        _set(kw, KB_S + 1, c, s1 - p_tr if elastic else r1)
        _set(kw, KB_S + 2, c, s2 - p_tr if elastic else r2)
        _set(kw, KB_S + 3, c, s3 if elastic else r3)
        _set(kw, KB_S + 4, c, s4 if elastic else r4)
        _set(kw, KB_S + 5, c, s5 if elastic else r5)
        _set(kw, KB_MOD, c, kmod + 4.0 * g / 3.0 if elastic else mod_old)
        _set(kw, KB_EPS_V, c, eps_v)
        _set(kw, KB_EPS_MIN, c, eps_min)
        _set(kw, KB_ELASTIC, c, 1.0 if elastic else 0.0)
        _set(kw, KB_E, c, d0 if cracked else s0)
        _set(kw, KB_E + 1, c, d1 if cracked else s1)
        _set(kw, KB_E + 2, c, d2 if cracked else s2)
        _set(kw, KB_E + 3, c, d3 if cracked else s3)
        _set(kw, KB_E + 4, c, d4 if cracked else s4)
        _set(kw, KB_E + 5, c, d5 if cracked else s5)
        _set(kw, KB_P_TR, c, p_tr)
        _set(kw, KB_KMOD, c, kmod)
        _set(kw, KB_J2, c, j2)
        _set(kw, KB_Q_TR, c, q_tr)
        _set(kw, KB_ETA, c, eta0)
        _set(kw, KB_PSI, c, psi)
        _set(kw, KB_YM, c, ym)
        _set(kw, KB_YY, c, yy)
        _set(kw, KB_YR, c, yr)


@simd_batch
def _screen_lanes_lean(kw, nb, params):
    """:func:`_screen_lanes` of a batch whose lanes are all undamaged (lambda <= the damage table's first lambda,
    below lambda_m) and whose trial EOS states lie in the table's first segment (:func:`kcc_batch_update` checks
    it with the screen's own arithmetic): eta is the table's first eta, every lane hardens, the EOS is segment
    0's, and the residual surface is not needed (a hardening point's return does not read it: KB_YR is 0). The
    same arithmetic without the selects that cannot be chosen, so the same bits."""
    prm = _param_tuple(params)
    nu = prm[P_NU]
    ft = prm[P_FT]
    for c in range(nb):
        d0 = _get(kw, KB_E, c)
        d1 = _get(kw, KB_E + 1, c)
        d2 = _get(kw, KB_E + 2, c)
        d3 = _get(kw, KB_E + 3, c)
        d4 = _get(kw, KB_E + 4, c)
        d5 = _get(kw, KB_E + 5, c)
        r0 = _get(kw, KB_S, c)
        r1 = _get(kw, KB_S + 1, c)
        r2 = _get(kw, KB_S + 2, c)
        r3 = _get(kw, KB_S + 3, c)
        r4 = _get(kw, KB_S + 4, c)
        r5 = _get(kw, KB_S + 5, c)
        eps_v_old = _get(kw, KB_EPS_V, c)
        eps_min_old = _get(kw, KB_EPS_MIN, c)
        mod_old = _get(kw, KB_MOD, c)
        # kcc_update up to its screen, with rf = 1 (p / 1 and 1 * y are exact)
        tr = d0 + d1 + d2
        eps_v = eps_v_old + tr
        p_tr, kmod, eps_min = _eos_first_lanes(prm, eps_v - _get(kw, KB_EPS_PL, c), eps_min_old)
        g = 1.5 * kmod * (1.0 - 2.0 * nu) / (1.0 + nu)
        two_g = 2.0 * g
        p_old = -(r0 + r1 + r2) / 3.0
        m = tr / 3.0
        s0 = r0 + p_old + two_g * (d0 - m)
        s1 = r1 + p_old + two_g * (d1 - m)
        s2 = r2 + p_old + two_g * (d2 - m)
        s3 = r3 + two_g * d3
        s4 = r4 + two_g * d4
        s5 = r5 + two_g * d5
        j2 = 0.5 * (s0 * s0 + s1 * s1 + s2 * s2) + s3 * s3 + s4 * s4 + s5 * s5
        q_tr = math.sqrt(3.0 * j2)
        eta0 = prm[P_ETA]
        p_cut = -ft
        psi = _psi_lanes(prm, p_tr)
        ym, yy = _surfaces_my_lanes(prm, p_tr, psi)
        y1 = yy + eta0 * (ym - yy)
        r_min = 1.0 if psi >= 1.0 else psi * (1.0 - 1e-12)
        # a failed lane keeps its inputs, as the point-by-point loop skips it; a cracked one too, for kcc_update
        cracked = _get(kw, KB_CRACKED, c) != 0.0
        elastic = p_tr >= p_cut and q_tr <= r_min * y1 and _get(kw, KB_KFAIL, c) == 0.0 and not cracked
        # the elastic result (scale 1, p = p_tr), or the inputs kept for the point-by-point update
        _set(kw, KB_S, c, s0 - p_tr if elastic else r0)
        _set(kw, KB_S + 1, c, s1 - p_tr if elastic else r1)
        _set(kw, KB_S + 2, c, s2 - p_tr if elastic else r2)
        _set(kw, KB_S + 3, c, s3 if elastic else r3)
        _set(kw, KB_S + 4, c, s4 if elastic else r4)
        _set(kw, KB_S + 5, c, s5 if elastic else r5)
        _set(kw, KB_MOD, c, kmod + 4.0 * g / 3.0 if elastic else mod_old)
        _set(kw, KB_EPS_V, c, eps_v)
        _set(kw, KB_EPS_MIN, c, eps_min)
        _set(kw, KB_ELASTIC, c, 1.0 if elastic else 0.0)
        _set(kw, KB_E, c, d0 if cracked else s0)
        _set(kw, KB_E + 1, c, d1 if cracked else s1)
        _set(kw, KB_E + 2, c, d2 if cracked else s2)
        _set(kw, KB_E + 3, c, d3 if cracked else s3)
        _set(kw, KB_E + 4, c, d4 if cracked else s4)
        _set(kw, KB_E + 5, c, d5 if cracked else s5)
        _set(kw, KB_P_TR, c, p_tr)
        _set(kw, KB_KMOD, c, kmod)
        _set(kw, KB_J2, c, j2)
        _set(kw, KB_Q_TR, c, q_tr)
        _set(kw, KB_ETA, c, eta0)
        _set(kw, KB_PSI, c, psi)
        _set(kw, KB_YM, c, ym)
        _set(kw, KB_YY, c, yy)
        _set(kw, KB_YR, c, 0.0)


@numba.njit(cache=True, inline="always")
def _willam_warnke_lanes(cos_t, psi):
    """:func:`fecrk.materials.kcc._willam_warnke` by selects (same arithmetic)."""
    c2 = cos_t * cos_t
    a = 1.0 - psi * psi
    disc = 4.0 * a * c2 + 5.0 * psi * psi - 4.0 * psi
    disc = 0.0 if disc < 0.0 else disc
    num = 2.0 * a * cos_t + (2.0 * psi - 1.0) * math.sqrt(disc)
    q = 1.0 - 2.0 * psi
    den = 4.0 * a * c2 + q * q
    return 1.0 if psi >= 1.0 else num / den


@numba.njit(cache=True, inline="always")
def _psi_slope_lanes(prm, ps):
    """:func:`fecrk.materials.kcc._psi_slope` by selects (same values)."""
    out = prm[P_PSI_S4] if ps < prm[P_PSI_P4] else 0.0
    out = prm[P_PSI_S3] if ps <= prm[P_PSI_P3] else out
    out = prm[P_PSI_S2] if ps <= prm[P_PSI_PB] else out
    out = prm[P_PSI_S1] if ps <= prm[P_FC_3] else out
    return 0.0 if ps <= 0.0 else out


@numba.njit(cache=True, inline="always")
def _willam_warnke_slope_lanes(cos_t, psi):
    """:func:`fecrk.materials.kcc._willam_warnke_slope` by selects (same arithmetic)."""
    c2 = cos_t * cos_t
    a = 1.0 - psi * psi
    da = -2.0 * psi
    disc = 4.0 * a * c2 + 5.0 * psi * psi - 4.0 * psi
    positive = disc > 0.0
    root = math.sqrt(disc) if positive else 0.0
    droot = (4.0 * c2 * da + 10.0 * psi - 4.0) / (2.0 * root) if positive else 0.0
    num = 2.0 * a * cos_t + (2.0 * psi - 1.0) * root
    dnum = 2.0 * da * cos_t + 2.0 * root + (2.0 * psi - 1.0) * droot
    q = 1.0 - 2.0 * psi
    den = 4.0 * a * c2 + q * q
    dden = 4.0 * c2 * da - 4.0 * q
    return 0.0 if psi >= 1.0 else (dnum * den - num * dden) / (den * den)


@numba.njit(cache=True, inline="always")
def _failure_slope_lanes(prm, ps, psi, eta, hardening, cos_t, b_value, wr):
    """:func:`fecrk.materials.kcc._failure_slope_at` by selects (same arithmetic)."""
    ft = prm[P_FT]
    psi_slope = _psi_slope_lanes(prm, ps)
    den_m = prm[P_A1] + prm[P_A2] * ps
    m_hi = prm[P_A1] / (den_m * den_m)
    m_mid = 1.5 / psi - 1.5 * (ps + ft) / (psi * psi) * psi_slope
    m_lo = 3.0 if ps + ft > 0.0 else 0.0
    d_max = m_hi if ps >= prm[P_FC_3] else (m_mid if ps >= 0.0 else m_lo)
    den_y = prm[P_A1Y] + prm[P_A2Y] * ps
    y_hi = prm[P_A1Y] / (den_y * den_y)
    y_mid = 3.0 * prm[P_YIELD_LIN]
    y_lo = 1.35 if ps + ft > 0.0 else 0.0
    d_yield = y_hi if ps >= prm[P_FYC_3] else (y_mid if ps >= 0.0 else y_lo)
    den_r = prm[P_A1F] + prm[P_A2F] * ps
    d_res = prm[P_A1F] / (den_r * den_r) if ps > 0.0 else 0.0
    d_tension = 3.0 if ps + eta * ft > 0.0 else 0.0
    d_soft = d_tension if ps < 0.0 else d_res + eta * (d_max - d_res)
    d_b = d_yield + eta * (d_max - d_yield) if hardening else d_soft
    smooth = wr * d_b
    full = wr * d_b + _willam_warnke_slope_lanes(cos_t, psi) * psi_slope * b_value
    return smooth if psi_slope == 0.0 else full


@simd_batch
def _setup_lanes(kw, nb, params):
    """SIMD: the rest of :func:`fecrk.materials.kcc._return_setup` after the Lode angle (in KB_COS): r'(theta,
    psi) and the analytic dy/dp in every lane, same arithmetic by selects (rf = 1); ``params`` as in
    :func:`_screen_lanes`."""
    prm = _param_tuple(params)
    ft = prm[P_FT]
    lam_m = prm[P_LAMBDA_M]
    for c in range(nb):
        p = _get(kw, KB_P_TR, c)
        cos_t = _get(kw, KB_COS, c)
        psi = _get(kw, KB_PSI, c)
        wr = _willam_warnke_lanes(cos_t, psi)
        # y1 as the screen has it (rf = 1: y1 / rf is y1)
        eta0 = _get(kw, KB_ETA, c)
        ym = _get(kw, KB_YM, c)
        yy = _get(kw, KB_YY, c)
        yr = _get(kw, KB_YR, c)
        hardening = _get(kw, KB_LAM, c) < lam_m
        y_soft = (_pos(3.0 * (p + eta0 * ft)) if p < 0.0 else yr + eta0 * (ym - yr))
        y1 = yy + eta0 * (ym - yy) if hardening else y_soft
        _set(kw, KB_WR, c, wr)
        _set(kw, KB_DYDP, c, _failure_slope_lanes(prm, p, psi, eta0, hardening, cos_t, y1, wr))


@numba.njit(cache=True)
def batch_ready(points, k0, nb, point_part, kinds, params, kind_kcc):
    """True when every point of the batch points[k0:k0+nb] is of one K&C part without rate effects."""
    part = point_part[points[k0]]
    if kinds[part] != kind_kcc or params[part, P_RATE_ON] > 0.5:
        return False
    for c in range(1, nb):
        if point_part[points[k0 + c]] != part:
            return False
    return True


@numba.njit(cache=True, _nrt=False)
def kcc_batch_update(kw, nb, params, history, points, k0, dt, sbuf, dbuf):
    """K&C update of the batch's lanes: the elastic screen in SIMD, :func:`kcc_return` for the others.

    Compiled without numba's reference counting (it allocates nothing; the history row views it hands to
    kcc_return / kcc_update live within the call): its array arguments cost no atomic incref / decref pair
    per batch (perf of the bench's elastic population: NRT_incref and NRT_decref took 4 % of the step).

    Args:
        kw: the batch's region (:data:`KCC_ROWS` x :data:`LANES` doubles) with the lane rows KB_S, KB_E,
            KB_LEN, KB_KFAIL and KB_MOD filled; on return KB_S holds the updated stress (Pa) and KB_MOD
            the P-wave modulus (Pa) of every lane not failed.
        nb: lanes in use; params: the part's K&C parameters (rate effects off, see :func:`batch_ready`);
        history: (points, N_HISTORY+) history of all points, updated in place for the batch's points;
        points, k0: the batch is points[k0:k0+nb]; dt: time step (s; unused: no rate effects in a batch);
        sbuf: 6 doubles, the stress handed to :func:`kcc_return` (or :func:`kcc_update`); dbuf: 6 doubles, the
        strain increment handed to :func:`kcc_update` (a cracked lane's).
    """
    # lean: every lane undamaged and its trial EOS state in the table's first segment (the screen's own
    # arithmetic of eps_v - eps_pl and its eps_min, so the check is exact): _screen_lanes_lean
    lam_first = params[P_LAM]
    lam_m = params[P_LAMBDA_M]
    eps_second = params[P_EOS_EPS + 1]
    lean = True
    for c in range(nb):
        p = points[k0 + c]
        eps_v_old = history[p, H_EPS_V]
        eps_pl = history[p, H_EPS_V_PL]
        eps_min = history[p, H_EPS_V_MIN]
        lam = history[p, H_LAMBDA]
        _set(kw, KB_EPS_V, c, eps_v_old)
        _set(kw, KB_EPS_PL, c, eps_pl)
        _set(kw, KB_EPS_MIN, c, eps_min)
        _set(kw, KB_LAM, c, lam)
        _set(kw, KB_CRACKED, c, 1.0 if history[p, H_CRACK] > 0.0 or history[p, H_CRACK_MAX] > 0.0 else 0.0)
        eps = (eps_v_old + (_get(kw, KB_E, c) + _get(kw, KB_E + 1, c) + _get(kw, KB_E + 2, c))) - eps_pl
        if eps < eps_min:
            eps_min = eps
        if not (lam <= lam_first and lam < lam_m and eps_min >= eps_second):
            lean = False
    if lean:
        _screen_lanes_lean(kw, nb, params)
    else:
        _screen_lanes(kw, nb, params)
    returns = 0
    for c in range(nb):
        if _get(kw, KB_ELASTIC, c) == 0.0 and _get(kw, KB_KFAIL, c) == 0.0 and _get(kw, KB_CRACKED, c) == 0.0:
            returns += 1
    if returns > 1:
        # half of a return's set-up for all lanes at once (one return alone does it itself): the Lode angles
        # and the damage rate's pow (scalar, but the lanes' chains overlap), then r' and dy/dp in vector lanes
        for c in range(nb):
            if _get(kw, KB_ELASTIC, c) != 0.0 or _get(kw, KB_KFAIL, c) != 0.0 or _get(kw, KB_CRACKED, c) != 0.0:
                _set(kw, KB_COS, c, 0.5)          # unused
                _set(kw, KB_POW, c, 1.0)
                continue
            _set(kw, KB_COS, c, _lode_angle_cos(_get(kw, KB_E, c), _get(kw, KB_E + 1, c), _get(kw, KB_E + 2, c),
                                                _get(kw, KB_E + 3, c), _get(kw, KB_E + 4, c), _get(kw, KB_E + 5, c),
                                                _get(kw, KB_J2, c), _get(kw, KB_P_TR, c), params[P_FT]))
            _set(kw, KB_POW, c, _damage_base_pow(params, _get(kw, KB_P_TR, c)))
        _setup_lanes(kw, nb, params)
    for c in range(nb):
        if _get(kw, KB_KFAIL, c) != 0.0:
            continue
        p = points[k0 + c]
        if _get(kw, KB_ELASTIC, c) != 0.0:
            # kcc_update's history writes for dmu = 0, rf = 1, rate 0 (lambda and the plastic volume unchanged)
            lam = history[p, H_LAMBDA]
            history[p, H_DELTA] = 2.0 * lam / (lam + lam_m)
            history[p, H_EPS_V] = _get(kw, KB_EPS_V, c)
            history[p, H_EPS_P] += 0.0
            history[p, H_EPS_V_MIN] = _get(kw, KB_EPS_MIN, c)
            history[p, H_RATE] = 0.0
            history[p, H_DIF] = 1.0
        elif _get(kw, KB_CRACKED, c) != 0.0:
            # an open or opened crack: kcc_update from the step's inputs (stress kept by the screen, the strain
            # increment in KB_E), with its crack closure / re-opening before the screen
            for i in range(6):
                sbuf[i] = _get(kw, KB_S + i, c)
                dbuf[i] = _get(kw, KB_E + i, c)
            modulus = kcc_update(params, sbuf, history[p], dbuf, dt, _get(kw, KB_LEN, c))
            for i in range(6):
                _set(kw, KB_S + i, c, sbuf[i])
            _set(kw, KB_MOD, c, modulus)
        else:
            for i in range(6):
                sbuf[i] = _get(kw, KB_S + i, c)
            if returns > 1:
                cos_t = _get(kw, KB_COS, c)
                wr1 = _get(kw, KB_WR, c)
                dy_dp = _get(kw, KB_DYDP, c)
                damage_pow = _get(kw, KB_POW, c)
            else:
                cos_t, wr1, dy_dp, damage_pow = _return_setup(params, _get(kw, KB_E, c), _get(kw, KB_E + 1, c),
                                                  _get(kw, KB_E + 2, c), _get(kw, KB_E + 3, c),
                                                  _get(kw, KB_E + 4, c), _get(kw, KB_E + 5, c), _get(kw, KB_J2, c),
                                                  _get(kw, KB_P_TR, c), 1.0, _get(kw, KB_ETA, c),
                                                  history[p, H_LAMBDA] < lam_m, _get(kw, KB_PSI, c),
                                                  _get(kw, KB_YM, c), _get(kw, KB_YY, c), _get(kw, KB_YR, c))
            # rf = 1 and rate 0 (no rate effects in a batch)
            modulus = kcc_return(params, sbuf, history[p], _get(kw, KB_LEN, c), _get(kw, KB_EPS_V, c),
                                 _get(kw, KB_EPS_MIN, c), _get(kw, KB_P_TR, c), _get(kw, KB_KMOD, c),
                                 _get(kw, KB_E, c), _get(kw, KB_E + 1, c), _get(kw, KB_E + 2, c),
                                 _get(kw, KB_E + 3, c), _get(kw, KB_E + 4, c), _get(kw, KB_E + 5, c),
                                 _get(kw, KB_Q_TR, c), 0.0, 1.0, _get(kw, KB_ETA, c), _get(kw, KB_PSI, c),
                                 _get(kw, KB_YM, c), _get(kw, KB_YY, c), _get(kw, KB_YR, c), cos_t, wr1, dy_dp,
                                 history[p, H_EPS_V_PL], history[p, H_CRACK], history[p, H_CRACK_MAX], 0.0,
                                 damage_pow)
            for i in range(6):
                _set(kw, KB_S + i, c, sbuf[i])
            _set(kw, KB_MOD, c, modulus)
