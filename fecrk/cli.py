"""Command line: ``fecrk list | run | point | bench`` (argparse only; the physics lives elsewhere)."""
from __future__ import annotations

import argparse
import fnmatch
import json
import os
import re
import shutil
import sys
import warnings

from fecrk.bench import BENCHMARKS

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 3
EXIT_STOPPED_EARLY = 4      # max_steps reached before t_end
EXIT_SIGINT = 130           # interrupted (Ctrl-C): 128 + SIGINT, checkpoint written
EXIT_SIGTERM = 143          # interrupted (kill, a batch system): 128 + SIGTERM, checkpoint written

#: What `fecrk bench --cells N` means for each benchmark, and its range
BENCH_CELLS = {
    "fe": (2, 100, "cells per side of the cells^3 elastic block"),
    "kcc": (2, 60, "cells per side of the whole uuc cube (cells^3 K&C hexahedra)"),
    "rk": (2, 50, "cells per side of the cells^3 block of RK points"),
    "coupled": (2, 40, "cells per side of the uuc quarter model (even)"),
    "truss": (4, 80, "cells per side of the cells x cells x cells/2 block with bars on its edges"),
    "contact": (8, 60, "cells per side of the cells x cells x cells/2 slab whose nodes are all slaves"),
}

#: Entries of an output folder that fecrk writes (a new run removes them; anything else is foreign)
OUTPUT_NAMES = ("history.csv", "summary.json", "fields.xdmf", "fields.h5", "checkpoint", "particles.pvd",
                "conversion_snapshots.npz",
                "particles_vtu", "mesh.msh")
OUTPUT_PATTERNS = ("*.png", "*.csv", "*.pvd", "*_vtu", "rebar_*.vtu", "fields.part*.xdmf", "fields.part*.h5",
                   ".*.tmp", "fields_*.bp", "fields.part*_*.bp")   # .bp: VTX (ADIOS2) fields where DOLFINx has it


class InputError(ValueError):
    """A command-line argument is not allowed (one line, exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):        # one line instead of usage + exit
        raise InputError(message)


_NUMBER = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def _join_negative_numbers(argv):
    """``--fc -45e6`` -> ``--fc=-45e6``: argparse takes a negative number after a space for an option."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("--") and "=" not in a and i + 1 < len(argv) and _NUMBER.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _out_problem(out: str, create_check: bool = True):
    """None if ``out`` can be an output folder, else one line; nothing is left behind."""
    path = os.path.abspath(out)
    if os.path.exists(path) and not os.path.isdir(path):
        return f"--out {out}: is an existing file, not a folder"
    if os.path.isdir(path):
        if not os.access(path, os.W_OK | os.X_OK):
            return f"--out {out}: the folder is not writable"
        return None
    if not create_check:
        return None
    made = []
    try:
        head = path
        missing = []
        while not os.path.exists(head):
            missing.append(head)
            head = os.path.dirname(head)
        if not os.path.isdir(head):
            return f"--out {out}: {head} is a file, not a folder"
        for d in reversed(missing):
            os.mkdir(d)
            made.append(d)
    except OSError as exc:
        return f"--out {out}: cannot create the folder ({exc.strerror or exc})"
    finally:
        for d in reversed(made):
            try:
                os.rmdir(d)
            except OSError:
                pass
    return None


def _fecrk_entry(name: str) -> bool:
    return name in OUTPUT_NAMES or any(fnmatch.fnmatch(name, p) for p in OUTPUT_PATTERNS)


def _reuse_plan(out: str, restart, overwrite: bool):
    """(problem or None, entries to remove) for a run into ``out``; a restart into its own folder keeps it."""
    path = os.path.abspath(out)
    if not os.path.isdir(path):
        return None, []
    if restart and os.path.dirname(os.path.abspath(restart).rstrip(os.sep)) == path:
        return None, []                 # --restart OUT/checkpoint continues the run in OUT
    entries = sorted(os.listdir(path))
    ours = [e for e in entries if _fecrk_entry(e)]
    foreign = [e for e in entries if not _fecrk_entry(e)]
    if foreign and not overwrite:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        return (f"--out {out}: the folder holds files fecrk did not write ({shown}); choose another folder "
                "or add --overwrite (fecrk then removes only its own outputs)"), []
    return None, ours


def _remove_entries(out: str, entries) -> None:
    for e in entries:
        p = os.path.join(out, e)
        if os.path.isdir(p) and not os.path.islink(p):
            shutil.rmtree(p)
        else:
            os.remove(p)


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
    from fecrk.options import REQUIRED, RESTART_FIELDS, declarations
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
            text = o.help + (" [restart]" if o.restart else "")
            print(_field_line(o.name, default, o.allowed(unit=False), o.unit, text))
        mutable = ", ".join(n for n in RESTART_FIELDS if n != "output_dir")
        print("\n--restart: only the fields marked [restart] (" + mutable + ") may differ from the checkpoint's; every other field (scene fields included) must be equal, "
              "and t_end must be after the checkpoint time.")
    return 0


def cmd_run(args) -> int:
    from mpi4py import MPI
    from fecrk.io import CheckpointError, OutputError
    from fecrk.materials.base import MaterialError
    from fecrk.run import prepare, run_scene
    from fecrk.scenes import SceneError
    from fecrk.solver import OptionError, SolverFailure
    from fecrk.meshfree.coupling import CouplingError
    from fecrk.meshfree.rk import RKSetupError
    comm = MPI.COMM_WORLD
    rank0 = comm.rank == 0

    def refuse(message):
        if rank0:
            text = str(message)
            print(f"fecrk: {text}" if args.scene in text else f"fecrk: {args.scene}: {text}", file=sys.stderr)
        return EXIT_BAD_INPUT

    with warnings.catch_warnings(), np_errstate():
        # overflow and division warnings of extreme inputs: the checks below say what is wrong, in one line
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            scene = prepare(args.scene, _parse_sets(args.set))
        except (SceneError, MaterialError, OptionError, ValueError) as exc:
            return refuse(exc)
        out = args.out or f"out/{scene.name}"
        problem, remove = None, []
        if rank0:
            problem = _out_problem(out)
            if problem is None:
                problem, remove = _reuse_plan(out, args.restart, args.overwrite)
        problem, remove = comm.bcast((problem, remove), root=0)
        if problem:
            return refuse(problem)
        started = []

        def on_start():
            started.append(True)
            if rank0 and remove:
                _remove_entries(out, remove)
                print(f"fecrk: removed the previous run's outputs from {out}/ ({', '.join(remove)})", flush=True)
            comm.Barrier()
        try:
            solver, result = run_scene(scene, output_dir=out, comm=comm, restart=args.restart, on_start=on_start)
        except (SceneError, MaterialError, OptionError, CouplingError, RKSetupError, CheckpointError) as exc:
            if started and isinstance(exc, CheckpointError):
                if rank0:
                    print(f"fecrk: run failed: cannot write a checkpoint: {exc}", file=sys.stderr)
                return EXIT_RUN_FAILED
            return refuse(exc)
        except SolverFailure as exc:
            if rank0:
                print(f"fecrk: run failed: {exc}\nfecrk: outputs written so far are in {out}/", file=sys.stderr)
            return EXIT_RUN_FAILED
        except OutputError as exc:
            if not started:
                return refuse(exc)
            if rank0:
                print(f"fecrk: run failed: output: {exc}", file=sys.stderr)
            return EXIT_RUN_FAILED
        except KeyboardInterrupt:
            if rank0:
                print("fecrk: interrupted before the time stepping started (or by a second signal); "
                      "nothing to resume", file=sys.stderr)
            return EXIT_SIGINT
    s = result.summary
    if rank0:
        keys = [k for k in ("l2_velocity_error", "hourglass_ratio", "hourglass_ratio_peak", "peak_load", "peak_ratio",
                            "peak_stress_difference", "rk_points") if isinstance(s.get(k), (int, float))]
        extra = "".join(f", {k} {s[k]:.4g}" for k in keys)
        done = {"completed": "done", "max_steps": "stopped at max_steps",
                "interrupted": "interrupted"}[result.status]
        print(f"fecrk: {s['scene']} ({s['method']}) {done}: {s['steps']} steps, t = {s['t_end']:.4g} s, "
              f"{s['wall_s']:.2f} s wall, energy error {100 * s['energy_error']:.3f}%{extra}")
        print(f"fecrk: outputs in {out}/ (history.csv, fields.xdmf, summary.json, *.png)")
        sets = "".join(f" --set {item}" for item in (args.set or []))
        resume = f"fecrk run {args.scene} --out {out} --restart {out}/checkpoint{sets}"
        if result.status == "max_steps":
            print(f"fecrk: run stopped early: {s['stop_reason']}; continue with --restart {out}/checkpoint and a "
                  f"larger max_steps", file=sys.stderr)
        elif result.status == "interrupted":
            print(f"fecrk: run interrupted: {s['stop_reason']}; checkpoint written; resume with: {resume}",
                  file=sys.stderr)
    if result.status == "max_steps":
        return EXIT_STOPPED_EARLY
    if result.status == "interrupted":
        return EXIT_SIGTERM if s.get("signal") == "SIGTERM" else EXIT_SIGINT
    return 0


def np_errstate():
    import numpy as np
    return np.errstate(over="ignore", divide="ignore", invalid="ignore", under="ignore")


def cmd_point(args, rest) -> int:
    rest = _join_negative_numbers(rest)
    out = None
    for i, a in enumerate(rest):
        if a == "--out" and i + 1 < len(rest):
            out = rest[i + 1]
        elif a.startswith("--out="):
            out = a.split("=", 1)[1]
    if out is not None:
        problem = _out_problem(out)
        if problem:
            print(f"fecrk point: error: {problem}", file=sys.stderr)
            return EXIT_BAD_INPUT
    from fecrk.materials.pointdriver import point_command
    return point_command(rest)


def cmd_bench(args) -> int:
    low, high, meaning = BENCH_CELLS[args.what]
    if args.cells is not None and not low <= args.cells <= high:
        raise InputError(f"--cells = {args.cells} is outside the allowed range [{low}, {high}] for bench "
                         f"{args.what} ({meaning})")
    if args.cells is not None and args.what == "coupled" and args.cells % 2:
        raise InputError(f"--cells = {args.cells} must be even for bench coupled ({meaning})")
    if args.support is not None and not 1.0 <= args.support <= 3.0:
        raise InputError(f"--support = {args.support} is outside the allowed range [1, 3] (normalised RK support)")
    if args.support is not None and args.what != "rk":
        raise InputError(f"--support is used by bench rk only, not bench {args.what}")
    from fecrk import bench
    result = bench.run(args.what, cells=args.cells, support=args.support)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:36s} {value}")
    return 0


def build_parser():
    parser = _Parser(prog="fecrk", description="Explicit FE/RK dynamics of concrete on DOLFINx")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list", help="list the built-in scenes")
    p.add_argument("-v", "--verbose", action="store_true", help="also list every field with its range")
    p = sub.add_parser("run", help="run a scene (name or TOML file)")
    p.add_argument("scene", help="scene name (see `fecrk list`) or path to a .toml file")
    p.add_argument("--out", help="output directory (default out/SCENE)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene field (repeatable)")
    p.add_argument("--restart", metavar="DIR", help="resume from the checkpoint in DIR (e.g. out/SCENE/checkpoint); "
                   "only t_end, max_steps, the limits and the output intervals may change (fecrk list -v)")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder that holds files fecrk did not write (only fecrk's own are removed)")
    sub.add_parser("point", help="single-point KCC driver (fecrk point --help)", add_help=False)
    p = sub.add_parser("bench", help="benchmarks printing side-by-side ratios")
    p.add_argument("what", choices=BENCHMARKS)
    p.add_argument("--cells", type=int, default=None,
                   help="; ".join(f"{k}: {m}, {lo}-{hi}" for k, (lo, hi, m) in BENCH_CELLS.items()))
    p.add_argument("--support", type=float, default=None, help="normalised RK support (rk)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "point":
        return cmd_point(None, argv[1:])
    try:
        args = build_parser().parse_args(_join_negative_numbers(argv))
        return {"list": cmd_list, "run": cmd_run, "bench": cmd_bench}[args.command](args)
    except InputError as exc:
        print(f"fecrk: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
