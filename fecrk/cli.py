"""Command line: ``fecrk list | run | point | bench`` (argparse only; the physics lives elsewhere)."""
from __future__ import annotations

import argparse
import json
import sys

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 3
EXIT_STOPPED_EARLY = 4      # max_steps reached before t_end


def _parse_sets(pairs):
    values = {}
    for item in pairs or []:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected key=value")
        key, value = item.split("=", 1)
        values[key.strip()] = value.strip()
    return values


def _field_line(key, default, allowed, unit, text) -> str:
    return f"    {key:22s} default {default!s:12s} allowed {allowed:28s} unit {unit or '-':10s} {text}"


def cmd_list(args) -> int:
    from fecrk.options import REQUIRED, declarations
    from fecrk.scenes import SCENES
    for name, cls in SCENES.items():
        print(f"{name:16s} {cls.summary}")
        if args.verbose:
            for key, f in cls.fields.items():
                default = "derived" if f.default is None else f.default
                print(_field_line(key, default, f.allowed(unit=False), f.unit, f.help))
            if cls.overrides:
                print("    common-field defaults: " + ", ".join(f"{k} = {v}" for k, v in cls.overrides.items()))
    if args.verbose:
        print("\ncommon fields (every scene; declared in fecrk.options):")
        for o in declarations(scene=True):
            default = "scene" if o.default is REQUIRED else o.default
            print(_field_line(o.name, default, o.allowed(unit=False), o.unit, o.help))
    return 0


def cmd_run(args) -> int:
    from mpi4py import MPI
    from fecrk.materials.base import MaterialError
    from fecrk.run import prepare, run_scene
    from fecrk.scenes import SceneError
    from fecrk.solver import OptionError, SolverFailure
    from fecrk.meshfree.coupling import CouplingError
    from fecrk.meshfree.rk import RKSetupError
    comm = MPI.COMM_WORLD
    try:
        scene = prepare(args.scene, _parse_sets(args.set))
    except (SceneError, MaterialError, OptionError, ValueError) as exc:
        if comm.rank == 0:
            print(f"fecrk: {args.scene}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out = args.out or f"out/{scene.name}"
    try:
        solver, result = run_scene(scene, output_dir=out, comm=comm, restart=args.restart)
    except (SceneError, MaterialError, OptionError, CouplingError, RKSetupError) as exc:
        if comm.rank == 0:
            print(f"fecrk: {args.scene}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SolverFailure as exc:
        if comm.rank == 0:
            print(f"fecrk: run failed: {exc}\nfecrk: outputs written so far are in {out}/", file=sys.stderr)
        return EXIT_RUN_FAILED
    if comm.rank == 0:
        s = result.summary
        keys = [k for k in ("l2_velocity_error", "hourglass_to_internal", "peak_load", "peak_ratio",
                            "peak_stress_difference", "rk_points") if isinstance(s.get(k), (int, float))]
        extra = "".join(f", {k} {s[k]:.4g}" for k in keys)
        done = "done" if result.status == "completed" else "stopped at max_steps"
        print(f"fecrk: {s['scene']} ({s['method']}) {done}: {s['steps']} steps, t = {s['t_end']:.4g} s, "
              f"{s['wall_s']:.2f} s wall, energy error {100 * s['energy_error']:.3f}%{extra}")
        print(f"fecrk: outputs in {out}/ (history.csv, fields.xdmf, summary.json, *.png)")
        if result.status == "max_steps":
            print(f"fecrk: run stopped early: {s['stop_reason']}; continue with --restart {out}/checkpoint and a "
                  f"larger max_steps", file=sys.stderr)
    return EXIT_STOPPED_EARLY if result.status == "max_steps" else 0


def cmd_point(args, rest) -> int:
    from fecrk.materials.pointdriver import point_command
    return point_command(rest)


def cmd_bench(args) -> int:
    from fecrk import bench
    result = bench.run(args.what, cells=args.cells, support=args.support)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:36s} {value}")
    return 0


def build_parser():
    parser = argparse.ArgumentParser(prog="fecrk", description="Explicit FE/RK dynamics of concrete on DOLFINx")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list", help="list the built-in scenes")
    p.add_argument("-v", "--verbose", action="store_true", help="also list every field with its range")
    p = sub.add_parser("run", help="run a scene (name or TOML file)")
    p.add_argument("scene", help="scene name (see `fecrk list`) or path to a .toml file")
    p.add_argument("--out", help="output directory (default out/SCENE)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene field (repeatable)")
    p.add_argument("--restart", metavar="DIR", help="resume from the checkpoint in DIR (e.g. out/SCENE/checkpoint)")
    sub.add_parser("point", help="single-point KCC driver (fecrk point --help)", add_help=False)
    p = sub.add_parser("bench", help="benchmarks printing side-by-side ratios")
    p.add_argument("what", choices=("fe", "kcc", "rk", "coupled"))
    p.add_argument("--cells", type=int, default=None, help="cells per side (fe, rk) or mesh size")
    p.add_argument("--support", type=float, default=None, help="normalised RK support (rk)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "point":
        return cmd_point(None, argv[1:])
    args = build_parser().parse_args(argv)
    return {"list": cmd_list, "run": cmd_run, "bench": cmd_bench}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
