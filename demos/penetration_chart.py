# # The honest chart: residual velocity against wall time, fe with erosion against coupled (issue #12)
#
# The penetration scene (quarter model, normal incidence, 16 kg at 1000 m/s) on two meshes, to a t_end at
# which the projectile has left the slab:
#
# * `fe` with element erosion (fecrk.erosion), two criteria: the largest principal log strain and its von
#   Mises equivalent (Autodyn's "geometric strain"), with eroding contact;
# * `coupled` (FE converted to RK on K&C damage) at the paper's support s = 1.01 and at a wider s = 1.6, and
#   with the cells within 0.2 m of the shot line integrated selectively as FE cells and as the RK points they
#   convert into (no hourglass modes there);
# * `fe` without erosion, for the record (it stops where a cell inverts).
#
# Each point is labelled with the mass that no longer carries stress (summary key `stressless_mass_kg`,
# whole model: eroded FE cells, spent RK points; their nodes keep their mass and momentum in both methods).
# Wall time is the solver's time loop (`wall_s`) after a warm-up run that compiles the kernels.
# Writes `OUT/penetration_chart.{csv,png}` (default `out/penetration_chart`).
#
# Run with `python demos/penetration_chart.py [--quick] [--out DIR]` (`--quick`: the coarse mesh only).

# +
import argparse
import csv
import json
import os
import shutil

from fecrk.run import run_scene
from fecrk.solver import SolverFailure

MESHES = {
    "coarse": dict(cells_xy=32, cells_z=4, circumferential_cells=8, radial_cells=1, body_cells=4, nose_cells=2),
    "paper": dict(cells_xy=48, cells_z=8, circumferential_cells=16, radial_cells=2, body_cells=10, nose_cells=5),
}
#: one-point cells everywhere (LS-DYNA's ELFORM 1 with hourglass control), the scene's default before session 14
ONE_POINT = dict(selective_calibres=0.0)
METHODS = [
    ("fe, erosion: principal strain 0.5", dict(method="fe", erosion="principal_strain", erosion_limit=0.5,
                                                **ONE_POINT)),
    ("fe, erosion: effective strain 1.0", dict(method="fe", erosion="effective_strain", erosion_limit=1.0,
                                                **ONE_POINT)),
    ("coupled, s = 1.01", dict(method="coupled", rk_support=1.01, rk_integration="gauss", **ONE_POINT)),
    ("coupled, s = 1.6", dict(method="coupled", rk_support=1.6, rk_integration="gauss", **ONE_POINT)),
    ("coupled, s = 1.01, selective cells within 0.2 m", dict(method="coupled", rk_support=1.01, selective_radius=0.2,
                                                            rk_integration="gauss")),
    # the scene's default since session 14 (0.2 m = 2 projectile diameters)
    ("coupled, s = 1.01, selective FE and RK within 0.2 m", dict(method="coupled", rk_support=1.01, selective_radius=0.2,
                                                               rk_integration="selective")),
    ("fe, no erosion", dict(method="fe", **ONE_POINT)),
]
NUMERIC = ("wall_s", "residual_velocity_m_s", "stressless_mass_kg", "t_end_s")
T_END = 1.0e-3          # s: every run that goes on has perforated by then (the projectile's centre below the slab)


def run_case(label, mesh, values, out, t_end=T_END):
    shutil.rmtree(out, ignore_errors=True)
    values = dict(values, **MESHES[mesh], t_end=t_end, field_interval=0, progress_interval=0, obliquity_deg=0.0,
                  symmetry="quarter")
    row = dict(mesh=mesh, case=label, **{k: values.get(k) for k in ("method", "erosion", "erosion_limit",
                                                                    "rk_support")})
    try:
        _, result = run_scene("penetration", values, output_dir=out)
        s = result.summary
        row.update(status=s["status"], t_end_s=s["t_end"])
    except SolverFailure as exc:
        with open(os.path.join(out, "summary.json")) as f:
            s = json.load(f)
        row.update(status="failed", t_end_s=s.get("t_end"), failure=str(exc)[:160])
        return row
    row.update(wall_s=s["wall_s"], steps=s["steps"], cells=s["cells"], residual_velocity_m_s=s["residual_velocity_m_s"],
               perforated=s["perforated"], stressless_mass_kg=s["stressless_mass_kg"],
               eroded_points=s.get("eroded_points", 0), spent_points=s.get("spent_points", 0),
               rk_points=s.get("rk_points", 0), energy_error=s["energy_error"],
               contact_energy_J=s["contact_energy_J"], depth_m=s["penetration_depth_m"],
               hourglass_ratio=s["hourglass_ratio"], hourglass_ratio_peak=s["hourglass_ratio_peak"],
               fe_layer_spent=s.get("fe_layer_spent", 0), internal_J=s["energies"]["internal"],
               bulk_viscosity_J=s["energies"]["bulk_viscosity"], warnings=len(s["warnings"]))
    return row


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter
    fig, ax = plt.subplots(figsize=(12, 6))
    markers = {"coarse": "o", "paper": "s"}
    colours = {label: f"C{k}" for k, (label, _) in enumerate(METHODS)}
    for label, _ in METHODS:
        pts = [r for r in rows if r["case"] == label and r["status"] == "completed"]
        for r in pts:
            ax.plot(r["wall_s"], -r["residual_velocity_m_s"], markers[r["mesh"]], color=colours[label], ms=8,
                    label=f"{label} ({r['mesh']})")
            ax.annotate(f"{r['stressless_mass_kg']:.1f} kg", (r["wall_s"], -r["residual_velocity_m_s"]),
                        textcoords="offset points", xytext=(6, 4), fontsize=8, color=colours[label])
        if len(pts) > 1:
            pts = sorted(pts, key=lambda r: r["wall_s"])
            ax.plot([r["wall_s"] for r in pts], [-r["residual_velocity_m_s"] for r in pts], "-",
                    color=colours[label], lw=0.8)
    failed = [r for r in rows if r["status"] != "completed"]
    if failed:
        ax.text(0.01, 0.01, "\n".join(f"{r['case']} ({r['mesh']}): stopped at t = {r['t_end_s'] * 1e3:.3f} ms "
                                      "(inverted cell)" for r in failed), transform=ax.transAxes, fontsize=8,
                va="bottom")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if str(round(v, 6))[0] in "25" else ""))
    ax.set_xlabel("wall time of the time loop (s, one rank, shared 2-core machine)")
    ax.set_ylabel("residual speed of the projectile (m/s)")
    ax.set_title(f"penetration, quarter model, 16 kg at 1000 m/s, t_end = {T_END * 1e3:g} ms\n"
                 "labels: mass no longer carrying stress (eroded cells, spent RK points), whole model")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/penetration_chart")
    ap.add_argument("--quick", action="store_true", help="the coarse mesh only")
    ap.add_argument("--replot", action="store_true", help="only redraw the PNG from the CSV of an earlier run")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    if args.replot:
        with open(os.path.join(args.out, "penetration_chart.csv")) as f:
            rows = [{k: (float(v) if k in NUMERIC and v != "" else v) for k, v in r.items()} for r in csv.DictReader(f)]
        plot(rows, os.path.join(args.out, "penetration_chart.png"))
        return
    # warm-up: compile the FE, K&C, erosion, RK and contact kernels before anything is timed
    for values in (dict(method="fe", erosion="principal_strain", erosion_limit=0.5), dict(method="coupled")):
        run_case("warm-up", "coarse", values, os.path.join(args.out, "warm-up"), t_end=2e-4)
    rows = []
    for mesh in (["coarse"] if args.quick else ["coarse", "paper"]):
        for label, values in METHODS:
            row = run_case(label, mesh, values, os.path.join(args.out, mesh, label.replace(" ", "").replace(",", "_")
                                                           .replace(":", "").replace("=", "")))
            print(json.dumps(row), flush=True)
            rows.append(row)
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(os.path.join(args.out, "penetration_chart.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    plot(rows, os.path.join(args.out, "penetration_chart.png"))
    print(f"wrote {args.out}/penetration_chart.csv and .png")


if __name__ == "__main__":
    main()
