"""Empirical penetration and perforation formulas of hard projectiles in concrete (SI units throughout).

Used by docs/penetration.md (the paper case against the formulas) and ``demos/forrestal.py``. Each
function states the formula, its source and the range of the data it was fitted to; outside that range
a value is an extrapolation, and the functions do not refuse it (they are for comparison).

* :func:`ndrc_depth` -- the modified NDRC formula (Kennedy 1976), as given in DOE-STD-3014 App. C
  (Eqs. C 6-2 to C 6-4) and, in SI, in Terranova et al. / the 123dok thesis chapter cited in the doc:
  ``G = 3.8e-5 N* M / (d sqrt(f'c)) (V / d)^1.8`` (M kg, d m, V m/s, f'c Pa), ``x/d = 2 sqrt(G)`` for
  G <= 1, ``x/d = G + 1`` for G > 1; nose factor N* 0.72 flat, 0.84 blunt, 1.0 spherical, 1.14 sharp.
* :func:`degen_perforation_thickness` -- Degen (1980) on the NDRC depth (DOE-STD-3014 Eqs. C 6-13, C 6-14):
  ``t_p/d = 2.2 (x/d) - 0.3 (x/d)^2`` for x/d <= 1.52, ``0.69 + 1.29 (x/d)`` for 2.65 <= t_p/d <= 18.
* :func:`ballistic_limit` -- the speed at which a perforation formula's thickness equals the slab's.
* :func:`recht_ipson` -- residual speed ``m / (m + m_plug) sqrt(v^2 - v_bl^2)`` (Recht & Ipson 1963; the
  rigid, plug-free form with ``m_plug = 0``).
* :func:`forrestal_depth` -- Forrestal et al. (1994), ogive-nose rigid projectiles:
  ``P = m / (2 pi a^2 rho N) ln(1 + N rho V1^2 / (S f'c)) + 4a``, ``S = 82.6 f'c^-0.544`` (f'c in MPa),
  ``N = (8 psi - 1) / (24 psi^2)`` for an ogive of caliber-radius-head psi, and the tunnel-entry speed
  ``V1^2 = (m V^2 - 4 pi a^3 S f'c) / (m + 4 pi a^3 N rho)`` (the crater region 4a has a resisting
  force linear in depth); ``use_entry_speed = False`` takes V1 = V (the simpler form of issue #12).
* :func:`cavity_expansion_depth` -- not empirical: a rigid ogive into an elastic-perfectly plastic (von
  Mises) target by spherical cavity expansion, the theory Forrestal's concrete formula was built on.
  Normal stress on the nose ``sigma_n = A Y + B rho V_n^2``: ``A = 2/3 (1 + ln(E / (3 (1 - nu) Y)))``,
  Hill's (1950) quasi-static cavity pressure of a compressible elastic-perfectly plastic solid (for nu =
  1/2 his exact incompressible ``2/3 (1 + ln(2 E / 3 Y))``), and ``B = 3/2``, the inertia of the
  incompressible dynamic expansion (Hopkins 1960; used for ogive rods into aluminium by Forrestal et al.
  1991-1995). A frictionless ogive then feels ``F = pi a^2 (A Y + N B rho V^2)`` with Forrestal's N, and
  ``m V dV/dP = -F`` from the striking speed, the whole nose loaded from the start, gives
  ``P = m / (2 pi a^2 rho N B) ln(1 + N B rho V^2 / (A Y))`` (tip depth; the nose-entry phase and
  compressibility in B are neglected, both small for P several nose lengths deep and nu near 1/2).
"""
from __future__ import annotations

import math

#: nose shape factors N* of the NDRC formula
NDRC_NOSE = {"flat": 0.72, "blunt": 0.84, "spherical": 1.0, "sharp": 1.14}


def ndrc_depth(mass: float, diameter: float, velocity: float, fc: float, nose_factor: float = 0.72) -> float:
    """Penetration depth x (m) of the modified NDRC formula into a semi-infinite concrete target.

    mass (kg), diameter (m), velocity (m/s), fc = f'c (Pa), nose_factor N* (-).
    """
    g = 3.8e-5 * nose_factor * mass / (diameter * math.sqrt(fc)) * (velocity / diameter) ** 1.8
    return diameter * (2.0 * math.sqrt(g) if g <= 1.0 else g + 1.0)


def degen_perforation_thickness(depth: float, diameter: float) -> float:
    """Degen's perforation thickness t_p (m) from the NDRC depth ``depth`` (m) of a projectile of ``diameter``."""
    x = depth / diameter
    return diameter * (2.2 * x - 0.3 * x * x if x <= 1.52 else 0.69 + 1.29 * x)


def ballistic_limit(thickness: float, mass: float, diameter: float, fc: float, nose_factor: float = 0.72) -> float:
    """The speed (m/s) at which Degen's perforation thickness on the NDRC depth equals ``thickness`` (m):
    bisection on the monotone t_p(V)."""
    lo, hi = 0.0, 1.0
    while degen_perforation_thickness(ndrc_depth(mass, diameter, hi, fc, nose_factor), diameter) < thickness:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        t = degen_perforation_thickness(ndrc_depth(mass, diameter, mid, fc, nose_factor), diameter)
        lo, hi = (mid, hi) if t < thickness else (lo, mid)
    return 0.5 * (lo + hi)


def recht_ipson(velocity: float, ballistic: float, mass: float = 1.0, plug_mass: float = 0.0) -> float:
    """Residual speed (m/s): ``m / (m + m_plug) sqrt(v^2 - v_bl^2)``, 0 below the ballistic limit."""
    if velocity <= ballistic:
        return 0.0
    return mass / (mass + plug_mass) * math.sqrt(velocity * velocity - ballistic * ballistic)


def forrestal_nose_factor(crh: float) -> float:
    """N = (8 psi - 1) / (24 psi^2) of a tangent ogive of caliber-radius-head psi."""
    return (8.0 * crh - 1.0) / (24.0 * crh * crh)


def forrestal_s(fc: float) -> float:
    """Forrestal's empirical S = 82.6 f'c^-0.544 (f'c in MPa; ``fc`` given in Pa)."""
    return 82.6 * (fc / 1.0e6) ** -0.544


def forrestal_depth(mass: float, diameter: float, crh: float, density: float, fc: float, velocity: float,
                    use_entry_speed: bool = True) -> float:
    """Forrestal et al. (1994) penetration depth P (m) of a rigid ogive-nose projectile.

    mass (kg), diameter (m), crh psi (-), density rho of the target (kg/m^3), fc = f'c (Pa), velocity (m/s).
    """
    a = diameter / 2
    n = forrestal_nose_factor(crh)
    s = forrestal_s(fc)
    v2 = velocity * velocity
    if use_entry_speed:
        v2 = (mass * v2 - 4.0 * math.pi * a ** 3 * s * fc) / (mass + 4.0 * math.pi * a ** 3 * n * density)
        if v2 <= 0.0:   # stops in the crater region: P = 4a sqrt(m V^2 / (4 pi a^3 S fc)) (force linear in depth)
            return 4.0 * a * math.sqrt(mass * velocity * velocity / (4.0 * math.pi * a ** 3 * s * fc))
    return mass / (2.0 * math.pi * a * a * density * n) * math.log(1.0 + n * density * v2 / (s * fc)) + 4.0 * a


def cavity_pressure_factor(youngs_modulus: float, poissons_ratio: float, yield_stress: float) -> float:
    """Hill's quasi-static spherical cavity pressure over Y, A = 2/3 (1 + ln(E / (3 (1 - nu) Y))) (-)."""
    return 2.0 / 3.0 * (1.0 + math.log(youngs_modulus / (3.0 * (1.0 - poissons_ratio) * yield_stress)))


def hill_cavity_radius_ratio(pressure: float, youngs_modulus: float, poissons_ratio: float,
                             yield_stress: float) -> float:
    """Quasi-static cavity radius over its initial radius, a / a0, at cavity pressure p (Pa) (-).

    Hill's (1950) expansion of a spherical cavity from a0 in an infinite elastic-perfectly plastic (von
    Mises) solid: elastic until p = 2Y/3 (``a / a0 = 1 + p / (4 G)``), then a plastic zone a < r < c with
    ``p = 2Y/3 (1 + ln(beta (1 - (a0 / a)^3)))``, ``beta = E / (3 (1 - nu) Y)`` (volume conserved in the
    plastic zone, its compressibility through the factor 3 (1 - nu); the two branches meet to 1e-3 in a / a0
    for nu near 1/2); the limit is the A Y of
    :func:`cavity_pressure_factor`, where a / a0 grows without bound (returns inf at and above it).
    """
    shear = youngs_modulus / (2.0 * (1.0 + poissons_ratio))
    onset = 2.0 * yield_stress / 3.0
    beta = youngs_modulus / (3.0 * (1.0 - poissons_ratio) * yield_stress)
    if pressure <= onset:
        return 1.0 + pressure / (4.0 * shear)
    share = math.exp(1.5 * pressure / yield_stress - 1.0) / beta
    return math.inf if share >= 1.0 else (1.0 - share) ** (-1.0 / 3.0)


def hill_cavity_pressure(radius_ratio: float, youngs_modulus: float, poissons_ratio: float,
                         yield_stress: float) -> float:
    """Quasi-static cavity pressure (Pa) at a / a0 = ``radius_ratio`` >= 1: the inverse of
    :func:`hill_cavity_radius_ratio` (its elastic branch, then its plastic one)."""
    shear = youngs_modulus / (2.0 * (1.0 + poissons_ratio))
    onset = 2.0 * yield_stress / 3.0
    elastic = 4.0 * shear * (radius_ratio - 1.0)
    if elastic <= onset:
        return elastic
    beta = youngs_modulus / (3.0 * (1.0 - poissons_ratio) * yield_stress)
    return max(onset, onset * (1.0 + math.log(beta * (1.0 - radius_ratio ** -3))))


def cavity_expansion_depth(mass: float, diameter: float, crh: float, density: float, youngs_modulus: float,
                           poissons_ratio: float, yield_stress: float, velocity: float, inertia: float = 1.5) -> float:
    """Tip depth P (m) of a rigid, frictionless ogive rod in an elastic-perfectly plastic target (module docstring).

    mass (kg), diameter (m), crh psi (-), target density (kg/m^3), E (Pa), nu (-), Y (Pa), velocity (m/s);
    ``inertia`` is B (3/2: incompressible spherical expansion).
    """
    a = diameter / 2
    nb = forrestal_nose_factor(crh) * inertia
    ay = cavity_pressure_factor(youngs_modulus, poissons_ratio, yield_stress) * yield_stress
    return mass / (2.0 * math.pi * a * a * density * nb) * math.log(1.0 + nb * density * velocity ** 2 / ay)


def _truncated_ogive(diameter: float, crh: float, tip_diameter: float):
    """(S, u_t, r(u)) of a tangent ogive truncated at radius tip_diameter / 2: S = crh * diameter is the ogive
    radius, u the axial distance from the shank junction towards the tip, u_t the nose length."""
    a = diameter / 2
    s = crh * diameter
    r_tip = tip_diameter / 2
    u_t = math.sqrt(s * s - (s - a + r_tip) ** 2)
    return s, u_t, (lambda u: math.sqrt(s * s - u * u) - (s - a))


def cavity_expansion_depth_entry(mass: float, diameter: float, crh: float, tip_diameter: float, density: float,
                                 youngs_modulus: float, poissons_ratio: float, yield_stress: float, velocity: float,
                                 inertia: float = 1.5, steps: int = 4000) -> float:
    """Tip depth P (m) of :func:`cavity_expansion_depth` with the nose-entry phase and the flat tip: the nose of
    the rod (the tangent ogive truncated at radius ``tip_diameter / 2`` that ``meshes/projectile.py`` builds)
    is loaded only where it is embedded.

    With the tip at depth z the embedded nose runs from the tip to the section ``z`` behind it; each surface
    element carries ``sigma_n = A Y + B rho (V sin alpha)^2`` (alpha: its angle to the axis; sin alpha = u / S
    on the ogive, 1 on the flat tip), so the axial force is ``F = A Y pi r_e^2 + B rho V^2 I(z)`` with r_e the
    radius of the embedded section and ``I = pi r_tip^2 + int 2 pi r sin^2(alpha) |dr|``; then
    ``d(V^2)/dz = -2 F / m`` is integrated (RK4, ``steps`` over the nose) and, once the whole nose is in,
    solved in closed form. The target's free front surface (a crater) is neglected: it lowers the force near
    the surface, so the depth of a real target is, if anything, larger. Arguments as
    :func:`cavity_expansion_depth` plus ``tip_diameter`` (m).
    """
    if not 0.0 <= tip_diameter < diameter:
        raise ValueError(f"tip_diameter = {tip_diameter!r} m must be in [0, diameter = {diameter!r} m)")
    s, u_t, radius = _truncated_ogive(diameter, crh, tip_diameter)
    ay = cavity_pressure_factor(youngs_modulus, poissons_ratio, yield_stress) * yield_stress
    b_rho = inertia * density
    r_tip = tip_diameter / 2

    def dI(u):       # dI/dz at the section u = u_t - z: 2 pi r |dr/du| sin^2 alpha
        return 2.0 * math.pi * radius(u) * (u / math.sqrt(s * s - u * u)) * (u / s) ** 2

    def rate(z, w, I):
        r_e = radius(max(u_t - z, 0.0))
        return -2.0 / mass * (ay * math.pi * r_e * r_e + b_rho * w * I)

    h = u_t / steps
    w = velocity * velocity
    I = math.pi * r_tip * r_tip
    z = 0.0
    for _ in range(steps):
        # I at the stage points by Simpson's rule over the half and the whole step
        d0, d1, d2, d3 = (dI(max(u_t - z - f * h, 0.0)) for f in (0.0, 0.25, 0.5, 1.0))
        I_mid = I + 0.5 * h / 6.0 * (d0 + 4.0 * d1 + d2)
        I_end = I + h / 6.0 * (d0 + 4.0 * d2 + d3)
        k1 = rate(z, w, I)
        k2 = rate(z + 0.5 * h, w + 0.5 * h * k1, I_mid)
        k3 = rate(z + 0.5 * h, w + 0.5 * h * k2, I_mid)
        k4 = rate(z + h, w + h * k3, I_end)
        w_next = w + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if w_next <= 0.0:
            return z + h * w / (w - w_next)            # stops inside the nose-entry phase (linear in the step)
        w, I, z = w_next, I_end, z + h
    a = diameter / 2
    c1 = ay * math.pi * a * a
    c2 = b_rho * I
    return z + mass / (2.0 * c2) * math.log(1.0 + c2 * w / c1)


def truncated_ogive_nose_factor(diameter: float, crh: float, tip_diameter: float, steps: int = 20000) -> float:
    """I / (pi a^2) of the whole truncated nose (:func:`cavity_expansion_depth_entry`): Forrestal's N when the
    tip diameter is 0 (-)."""
    s, u_t, radius = _truncated_ogive(diameter, crh, tip_diameter)
    a = diameter / 2
    h = u_t / steps
    total = 0.0
    for k in range(steps):          # midpoint rule
        u = (k + 0.5) * h
        total += 2.0 * math.pi * radius(u) * (u / math.sqrt(s * s - u * u)) * (u / s) ** 2 * h
    return (total + math.pi * (tip_diameter / 2) ** 2) / (math.pi * a * a)
