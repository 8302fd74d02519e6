"""The paper's series of triaxial tests (Section 4.2, Fig. 10): one txc run per confinement.

:func:`run_txc_series` runs the :class:`fecrk.scenes.txc.TXC` scene at each confining pressure and
writes one CSV and one PNG with all the curves; from the shell:
``python -m fecrk.scenes.txc_series --out DIR [--confinements 0,20.7e6,...] [--set key=value ...]``.
(Kept apart from the scene so that the scene registry never imports the runner.)
"""
from __future__ import annotations

import os

from fecrk.scenes.base import SceneError
from fecrk.scenes.txc import DEFAULT_CONFINEMENTS, TXC


def run_txc_series(confinements=DEFAULT_CONFINEMENTS, values: dict = None, output_dir: str = "out/txc_series",
                   comm=None) -> list:
    """Run the txc scene at each confinement (Pa); write one CSV and one PNG with all curves.

    Each run goes to ``output_dir/p<MPa>`` (its own history, summary, plots). Then
    ``output_dir/txc_series.csv`` holds every curve in long format (columns: curve = model or
    single_point, confinement [Pa], net_axial_strain [-], stress_difference [Pa]),
    ``txc_series_peaks.csv`` one row of peaks per confinement and ``txc_series.png`` all curves.

    Args:
        confinements: confining pressures (Pa), each >= 0.
        values: other scene fields (strings allowed), applied to every run.

    Returns:
        one dict per confinement: confinement, peak_stress_difference, net_strain_at_peak,
        single_point_peak, peak_vs_single_point, kinetic_to_internal_max, wall_s, status, output_dir.
    """
    from mpi4py import MPI

    from fecrk import io
    from fecrk.run import run_scene
    comm = MPI.COMM_WORLD if comm is None else comm
    values = dict(values or {})
    if "confinement" in values:
        raise SceneError("confinement: set the series' confinements with the confinements argument")
    scenes = []
    for P in confinements:        # validate everything before the first step
        v = dict(values, confinement=P)
        scenes.append(TXC(TXC.configure(v)))
    rows, curves = [], []
    for scene in scenes:
        P = scene.config["confinement"]
        out = os.path.join(output_dir, f"p{P / 1e6:g}")
        _, result = run_scene(scene, output_dir=out, comm=comm)
        s = result.summary
        rows.append(dict(confinement=P, peak_stress_difference=s["peak_stress_difference"],
                         net_strain_at_peak=s["net_strain_at_peak"], single_point_peak=s["single_point_peak"],
                         single_point_net_strain_at_peak=s["single_point_net_strain_at_peak"],
                         peak_vs_single_point=s["peak_vs_single_point"],
                         kinetic_to_internal_max=s["kinetic_to_internal_max"], wall_s=s["wall_s"],
                         status=s["status"], output_dir=out))
        h = io.read_history(os.path.join(out, "history.csv"))
        ref = scene.reference()
        push = h["time"] >= scene.push_start
        hr = ref["hydro_rows"]
        keep = ref["net_strain_eng"][hr:] <= h["net_axial_strain"][-1] * 1.001
        curves.append((P, h["net_axial_strain"][push], h["stress_difference"][push],
                       ref["net_strain_eng"][hr:][keep], ref["point"]["stress_difference"][hr:][keep]))
    if comm.rank == 0:
        os.makedirs(output_dir, exist_ok=True)
        _write_series(rows, curves, output_dir, scenes[0].config if scenes else {})
    return rows


def _write_series(rows, curves, output_dir, config) -> None:
    import csv

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    with open(os.path.join(output_dir, "txc_series.csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["curve", "confinement [Pa]", "net_axial_strain [-]", "stress_difference [Pa]"])
        for P, e, s, pe, ps in curves:
            w.writerows(("model", repr(P), repr(float(a)), repr(float(b))) for a, b in zip(e, s))
            w.writerows(("single_point", repr(P), repr(float(a)), repr(float(b))) for a, b in zip(pe, ps))
    keys = ["confinement", "peak_stress_difference", "net_strain_at_peak", "single_point_peak",
            "single_point_net_strain_at_peak", "peak_vs_single_point", "kinetic_to_internal_max", "wall_s",
            "status"]
    with open(os.path.join(output_dir, "txc_series_peaks.csv"), "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        w.writerows([r[k] for k in keys] for r in rows)
    fig = Figure(figsize=(7.5, 5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for k, (P, e, s, pe, ps) in enumerate(curves):
        color = f"C{k}"
        ax.plot(e * 100, s * 1e-6, color=color, label=f"{P / 1e6:g} MPa")
        ax.plot(pe * 100, ps * 1e-6, ":", color=color, lw=1)
    ax.plot([], [], ":", color="gray", label="single point")
    ax.set_xlabel("net axial strain [%]")
    ax.set_ylabel("axial stress difference [MPa]")
    if config:
        ax.set_title(f"txc series: f'c = {config['fc'] / 1e6:g} MPa, {config['method']}, {config['ends']} ends")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, title="confinement")
    fig.tight_layout()
    fig.savefig(os.path.join(output_dir, "txc_series.png"), dpi=120)


def main(argv=None) -> int:
    """``python -m fecrk.scenes.txc_series --out DIR [--confinements P1,P2,...] [--set key=value ...]``."""
    import argparse
    import sys
    p = argparse.ArgumentParser(prog="python -m fecrk.scenes.txc_series", description="the txc series of confinements")
    p.add_argument("--out", default="out/txc_series")
    p.add_argument("--confinements", default=",".join(f"{c:g}" for c in DEFAULT_CONFINEMENTS),
                   help="comma-separated confining pressures (Pa)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="another scene field (repeatable)")
    args = p.parse_args(argv)
    try:
        conf = [float(x) for x in args.confinements.split(",") if x.strip()]
    except ValueError:
        print(f"txc: confinements = {args.confinements!r}: expected comma-separated numbers (Pa)", file=sys.stderr)
        return 2
    values = {}
    for item in args.set or []:
        if "=" not in item:
            print(f"txc: --set {item!r}: expected key=value", file=sys.stderr)
            return 2
        key, value = item.split("=", 1)
        values[key.strip()] = value.strip()
    try:
        rows = run_txc_series(conf, values, args.out)
    except SceneError as exc:
        print(f"txc: {exc}", file=sys.stderr)
        return 2
    for r in rows:
        print(f"confinement {r['confinement'] / 1e6:7.2f} MPa: peak {r['peak_stress_difference'] / 1e6:8.2f} MPa at "
              f"net strain {r['net_strain_at_peak']:.4f}; single point {r['single_point_peak'] / 1e6:8.2f} MPa "
              f"(ratio {r['peak_vs_single_point']:.4f}); KE/IE max {r['kinetic_to_internal_max']:.2g}; "
              f"{r['wall_s']:.1f} s")
    print(f"series outputs in {args.out}/ (txc_series.csv, txc_series_peaks.csv, txc_series.png)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
