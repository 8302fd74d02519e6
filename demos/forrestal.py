# # Forrestal's check: a rigid-like ogive projectile into a thick plain concrete target
#
# The penetration scene run as a depth-of-penetration test (issue #12): a 3.0 CRH ogive-nose steel
# projectile (30.5 mm, 0.478 kg, elastic steel: rigid-like) at normal incidence into a thick plain
# target (58.4 MPa, 300 mm thick, 400 x 400 mm, clamped sides, quarter model, coupled method), modelled
# on Frew et al. (1998), Int. J. Impact Eng. 21, 489-497 (their larger rods; the values are recalled,
# not checked against the paper here: docs/penetration.md). The simulated depth is the tip's depth below the top
# face when the projectile's velocity first reaches zero (or its deepest point if it never stops in
# t_end); it is compared with Forrestal et al. (1994), Int. J. Impact Eng. 15, 395-405:
# P = m / (2 pi a^2 rho N) ln(1 + N rho V1^2 / (S f'c)) + 4a, S = 82.6 f'c^-0.544, N = (8 psi - 1) / (24 psi^2)
# (fecrk.penetration_formulas.forrestal_depth; also with V1 = V, the simpler form of the issue).
#
# Run with `python demos/forrestal.py [--velocity 400] [--quick] [--out DIR] [--set KEY=VALUE ...]`; prints
# one line `forrestal: V = ... m/s  simulated P = ... m  formula P = ... m (V1 = V: ... m)  ratio ...`, with
# the hourglass energy over the internal energy (a depth reached through hourglass modes is not a result:
# docs/penetration.md, "Session 11", measured the depth following the hourglass control, 18-201 mm).

# +
import argparse
import os

import numpy as np

from fecrk import io
from fecrk.penetration_formulas import cavity_expansion_depth, cavity_expansion_depth_entry, forrestal_depth
from fecrk.run import prepare, run_scene

#: the target and projectile (SI); the projectile's flat tip is 0.3 D (a smaller one makes steel cells of
#: a millimetre and the time step 5x smaller)
CASE = dict(obliquity_deg=0.0, symmetry="quarter", rebar=False, length=0.4, width=0.4, thickness=0.3, fc=58.4e6,
            density=2300.0, projectile_mass=0.478, projectile_diameter=0.0305, nose="ogive", nose_crh=3.0,
            tip_diameter=0.3 * 0.0305, projectile_material="elastic", friction=0.0, contact_radius=0.0305 * 2.5,
            cells_xy=40, cells_z=30, circumferential_cells=16, radial_cells=2, body_cells=6, nose_cells=6,
            t_end=1.2e-3, progress_interval=0)
#: the elastic-perfectly plastic check target: the scene's target_* defaults (E 30 GPa, nu 0.45, Y 136 MPa,
#: Hill's cavity pressure 535 MPa against Forrestal's S f'c = 528 MPa); no damage, so the coupled trigger is
#: the plastic strain
J2_CASE = dict(target_material="j2", trigger_variable="eps_p", trigger_threshold=0.1)
#: a cheap version: 20 mm cells, 8 around the projectile (the default suite's test)
QUICK = dict(cells_xy=20, cells_z=15, circumferential_cells=8, radial_cells=1, body_cells=4, nose_cells=4)


def simulated_depth(history: dict, top: float) -> tuple:
    """(depth (m), time (s)): the tip's depth below ``top`` when the COM velocity first reaches zero, or the
    deepest point and its time if it never does."""
    vz, tip, t = history["projectile_com_vz"], history["projectile_tip_z"], history["time"]
    stopped = np.flatnonzero((vz >= 0.0) & (t > t[0]))
    k = int(stopped[0]) if stopped.size else int(np.argmin(tip))
    return top - float(tip[k]), float(t[k]), bool(stopped.size)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--velocity", type=float, default=400.0, help="striking speed (m/s)")
    parser.add_argument("--quick", action="store_true", help="the coarse mesh")
    parser.add_argument("--out", default="out_forrestal", help="output folder")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scene field")
    parser.add_argument("--target", choices=("kcc", "j2"), default="kcc",
                        help="kcc: the concrete target against Forrestal's formula; j2: an elastic-perfectly "
                             "plastic target (the scene's target_* fields) against cavity-expansion theory")
    args = parser.parse_args(argv)
    values = dict(CASE, velocity=args.velocity, **(QUICK if args.quick else {}))
    if args.target == "j2":
        values.update(J2_CASE)
    values.update(item.split("=", 1) for item in args.set)
    if any(item.startswith("velocity=") for item in args.set):
        parser.error("give the striking speed with --velocity (the formula uses it too)")
    values = {k: (float(v) if k in ("thickness", "projectile_mass", "projectile_diameter", "nose_crh", "density", "fc")
                  else v) for k, v in values.items()}
    scene = prepare("penetration", values)
    _, result = run_scene(scene, output_dir=args.out)
    s = result.summary
    h = io.read_history(os.path.join(args.out, "history.csv"))
    depth, when, stopped = simulated_depth(h, values["thickness"])
    if args.target == "j2":
        c = scene.config                      # the target_* fields as the scene took them (defaults included)
        formula = cavity_expansion_depth(
            c["projectile_mass"], c["projectile_diameter"], c["nose_crh"], c["density"], c["target_youngs_modulus"],
            c["target_poissons_ratio"], c["target_yield_stress"], args.velocity)
        # the same theory with this rod's nose entering (flat tip included): the reference for this geometry
        simple = cavity_expansion_depth_entry(
            c["projectile_mass"], c["projectile_diameter"], c["nose_crh"], c["tip_diameter"], c["density"],
            c["target_youngs_modulus"], c["target_poissons_ratio"], c["target_yield_stress"], args.velocity)
    else:
        formula = forrestal_depth(values["projectile_mass"], values["projectile_diameter"], values["nose_crh"],
                                  values["density"], values["fc"], args.velocity)
        simple = forrestal_depth(values["projectile_mass"], values["projectile_diameter"], values["nose_crh"],
                                 values["density"], values["fc"], args.velocity, use_entry_speed=False)
    e = s["energies"]
    hourglass_share = e["hourglass"] / e["internal"] if e["internal"] > 0 else float("nan")
    print(f"forrestal: V = {args.velocity:g} m/s  simulated P = {depth:.4f} m at t = {when * 1e3:.3f} ms "
          f"({'stopped' if stopped else 'still moving'})  "
          + (f"cavity expansion P = {formula:.4f} m (with nose entry: {simple:.4f} m, ratio {depth / simple:.3f})  "
             if args.target == "j2" else
             f"formula P = {formula:.4f} m (V1 = V: {simple:.4f} m)  ") +
          f"ratio {depth / formula:.3f}  cells {s['cells']}  steps {s['steps']}  wall {s['wall_s']:.0f} s  "
          f"energy error {s['energy_error']:.2e}  hourglass / internal {hourglass_share:.2f}  status {s['status']}")
    if args.target == "j2" and s.get("nose_normal_stress"):
        print_nose_stress(s["nose_normal_stress"], scene.config)
    return depth, formula


def print_nose_stress(profile: dict, c: dict) -> None:
    """The slab's normal stress on each ring of the nose at t_end against cavity expansion's
    sigma_n = A Y + B rho (V sin alpha)^2 (B = 3/2; sin alpha = u / S on the ogive, u the distance from the
    shoulder; 1 on the flat tip face): ``--set t_end=...`` picks the moment."""
    from fecrk.penetration_formulas import _truncated_ogive, cavity_pressure_factor
    ay = cavity_pressure_factor(c["target_youngs_modulus"], c["target_poissons_ratio"],
                                c["target_yield_stress"]) * c["target_yield_stress"]
    S, u_t, _ = _truncated_ogive(c["projectile_diameter"], c["nose_crh"], c["tip_diameter"])
    V = profile["speed_m_s"]
    print(f"nose normal stress at t = {profile['time_s'] * 1e3:.3f} ms, V = {V:.1f} m/s (A Y = {ay / 1e6:.0f} MPa):")
    for at, sigma, force in zip(profile["from_tip_m"], profile["normal_stress_Pa"], profile["axial_force_N"]):
        if at == "shank":
            print(f"  shank            simulated {sigma / 1e6:7.1f} MPa  theory     0.0 MPa  axial force {force / 1e3:7.1f} kN")
            continue
        sin_a = 1.0 if at == 0.0 else max(u_t - at, 0.0) / S
        theory = ay + 1.5 * c["density"] * (V * sin_a) ** 2
        print(f"  {at * 1e3:5.1f} mm behind  simulated {sigma / 1e6:7.1f} MPa  theory {theory / 1e6:7.1f} MPa  "
              f"ratio {sigma / theory:5.2f}  axial force {force / 1e3:7.1f} kN")


if __name__ == "__main__":
    main()
