#!/usr/bin/env python3
"""Vector-instruction counts of the FE batch kernel as the installed numba compiles it.

    .venv/bin/python scripts/vector_report.py [--full] [--remarks] [--dump DIR] [--json FILE]

Compiles (into a throw-away numba cache, so the tree's cache is left alone) the SIMD phases of
:mod:`fecrk.elements.hex_fe` (``_kinematics``, ``elastic_batch``, ``_forces_batch``; with ``--rk`` those of
:mod:`fecrk.elements.hex_rk` too, with ``--kcc`` the K&C batch's screen, its return set-up lanes and its row copies) for the types the production loop passes them, and with ``--full`` the production entry ``fe_forces`` itself (through a
2 x 2 x 2 elastic run; it takes the material dispatch along, so a few minutes). Prints per function the
numba / llvmlite / LLVM versions, the CPU and features numba targets, and counts of the machine code:
packed double instructions on ymm (4 lanes) and xmm (2 lanes), scalar double instructions, FMAs,
gathers, stack spills and reloads, calls, and in the optimised LLVM IR the ``<4 x double>`` values and
the loops LLVM marked vectorised. ``--remarks`` prints LLVM's loop-vectorize remarks (passed, missed,
analysis) of the compile; ``--dump DIR`` writes each function's assembly and IR there.
Run it once with each stack's interpreter and compare.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_PATTERNS = {
    "ymm_packed_double": re.compile(r"^\s*v\w*pd\s.*%ymm"),
    "xmm_packed_double": re.compile(r"^\s*v\w*pd\s(?!.*%ymm).*%xmm"),
    "scalar_double": re.compile(r"^\s*v\w*sd\s"),
    "ymm_fma": re.compile(r"^\s*vfn?m(add|sub)\d+pd\s.*%ymm"),
    "scalar_fma": re.compile(r"^\s*vfn?m(add|sub)\d+sd\s"),
    "ymm_mul": re.compile(r"^\s*vmulpd\s.*%ymm"),
    "ymm_div": re.compile(r"^\s*vdivpd\s.*%ymm"),
    "scalar_div": re.compile(r"^\s*vdivsd\s"),
    "ymm_sqrt": re.compile(r"^\s*vsqrtpd\s.*%ymm"),
    "scalar_sqrt": re.compile(r"^\s*vsqrtsd\s"),
    "gather": re.compile(r"^\s*vgather"),
    "shuffle_permute": re.compile(r"^\s*v(perm|shuf|unpck|blend|insertf|extractf|broadcast|movddup)"),
    "spill_store": re.compile(r"^\s*vmov\w*\s+%[xy]mm\d+,\s*-?\d*\(%rsp\)"),
    "spill_reload": re.compile(r"^\s*v\w+\s+-?\d*\(%rsp\),"),
    "call": re.compile(r"^\s*call"),
}


def _functions(asm: str) -> dict:
    """Assembly text split by function (symbol -> its instruction lines)."""
    out, name = {}, None
    for line in asm.splitlines():
        m = re.match(r"^([\w.$]+):", line)
        if m and not m.group(1).startswith(".L"):
            name = m.group(1)
            out.setdefault(name, [])
        elif name and line.startswith("\t") and not line.lstrip().startswith((".", "#")):
            out[name].append(line)
    return out


def count_asm(lines) -> dict:
    counts = {k: sum(1 for ln in lines if p.search(ln)) for k, p in _PATTERNS.items()}
    counts["instructions"] = len(lines)
    return counts


def count_ir(ir: str) -> dict:
    return {"ir_4xdouble_values": len(re.findall(r"= \w+ (?:fast |reassoc |contract |nnan |ninf |nsz |arcp |afn )*"
                                                 r"<4 x double>", ir)),
            "ir_loops_vectorized": len(re.findall(r'"llvm.loop.isvectorized", i32 1', ir))}


def _short(symbol: str) -> str:
    m = re.search(r"(_kinematics|elastic_batch|_forces_batch|_fe_range|fe_forces|_gather\w*|materials_batch"
                  r"|hourglass_forces_batch|_screen_lanes|_setup_lanes|_kcc_rows_in|_kcc_rows_out|_rows8_kinematics|_rows8_forces|material_update|\w+_update)", symbol)
    return m.group(1) if m else symbol[:40]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="also compile the production entry fe_forces")
    ap.add_argument("--rk", action="store_true", help="also the RK family's SIMD phases (fecrk.elements.hex_rk)")
    ap.add_argument("--kcc", action="store_true",
                    help="also the K&C batch's SIMD phases (its elastic screen, fecrk.materials.kcc_batch)")
    ap.add_argument("--remarks", action="store_true", help="print LLVM's loop-vectorize remarks")
    ap.add_argument("--dump", default=None, help="write each function's .s and .ll into this folder")
    ap.add_argument("--json", default=None, help="also write the counts to this file")
    args = ap.parse_args(argv)
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="fecrk_vector_report_")
    sys.path.insert(0, ROOT)
    import llvmlite
    import llvmlite.binding as ll
    if args.remarks:
        for kind in ("", "-missed", "-analysis"):
            ll.set_option("", f"-pass-remarks{kind}=loop-vectorize")
    import numba
    import numpy as np
    from numba.core import config
    from fecrk.elements import hex_fe

    host = {"numba": numba.__version__, "llvmlite": llvmlite.__version__,
            "llvm": ".".join(map(str, ll.llvm_version_info)), "numpy": np.__version__,
            "cpu": config.CPU_NAME or ll.get_host_cpu_name(), "opt": str(config.OPT),
            "loop_vectorize": int(config.LOOP_VECTORIZE), "slp_vectorize": int(config.SLP_VECTORIZE),
            "avx2_fma": [f for f in ll.get_host_cpu_features().flatten().split(",") if f in ("+avx2", "+fma")]}
    print(" ".join(f"{k}={v}" for k, v in host.items()))

    w = np.zeros(hex_fe.SCRATCH_SIZE)
    w[hex_fe.ROW_RHO * hex_fe.BATCH:(hex_fe.ROW_RHO + 1) * hex_fe.BATCH] = 1.0
    nb = hex_fe.BATCH
    phases = {"_kinematics": (hex_fe._kinematics, (w, nb, 1e-6)),
              "elastic_batch": (hex_fe.elastic_batch, (w, nb)),
              "_forces_batch": (hex_fe._forces_batch, (w, nb, 1e-6, 0.1, 1.5, 0.06))}
    if args.rk:
        from fecrk.elements import hex_rk
        wr = np.zeros(hex_rk.RK_WORK_SIZE)
        wr[hex_fe.ROW_RHO * nb:(hex_fe.ROW_RHO + 1) * nb] = 1.0
        phases["_rows8_kinematics"] = (hex_rk._rows8_kinematics, (wr, nb, 1e-6))
        phases["_rows8_forces"] = (hex_rk._rows8_forces, (wr, nb, 1e-6, 1.5, 0.06))
    if args.kcc:
        from fecrk.materials import kcc_batch
        from fecrk.materials.kcc import KCCConcrete
        kw = np.zeros(kcc_batch.KCC_ROWS * nb)
        prm = KCCConcrete.from_fc(39.9e6).params     # the parameter array, as the batch passes it
        phases["_screen_lanes"] = (kcc_batch._screen_lanes, (kw, nb, prm))
        phases["_setup_lanes"] = (kcc_batch._setup_lanes, (kw, nb, prm))
        phases["_kcc_rows_in"] = (hex_fe._kcc_rows_in, (w, nb))
        phases["_kcc_rows_out"] = (hex_fe._kcc_rows_out, (w, nb))
    if args.full:
        from mpi4py import MPI
        from fecrk.materials import LinearElastic
        from fecrk.mesh import box_mesh
        from fecrk.model import Model
        from fecrk.solver import ExplicitSolver, SolverOptions
        md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [2, 2, 2])
        model = Model(md)
        model.add_part("block", LinearElastic(2400.0, 30e9, 0.2))
        ExplicitSolver(model, SolverOptions(t_end=1.0, max_steps=2, progress_interval=None)).run()
        phases["fe_forces"] = (hex_fe.fe_forces, None)
    record = {"host": host, "functions": {}}
    header = ["instructions", "ymm_packed_double", "xmm_packed_double", "scalar_double", "ymm_fma", "scalar_fma",
              "gather", "shuffle_permute", "spill_store", "spill_reload", "call", "ir_4xdouble_values",
              "ir_loops_vectorized"]
    print(f"{'function (symbol)':24s} " + " ".join(f"{h[:11]:>11s}" for h in header))
    for label, (disp, call_args) in phases.items():
        if call_args is not None:
            disp(*call_args)
        sig = disp.signatures[0]
        asm = disp.inspect_asm(sig)
        ir = disp.inspect_llvm(sig)
        if args.dump:
            os.makedirs(args.dump, exist_ok=True)
            with open(os.path.join(args.dump, f"{label}.s"), "w") as fh:
                fh.write(asm)
            with open(os.path.join(args.dump, f"{label}.ll"), "w") as fh:
                fh.write(ir)
        irc = count_ir(ir)
        for symbol, lines in _functions(asm).items():
            if len(lines) < 20 or symbol.startswith(("_ZN7cpython", "cfunc.")):   # the Python / C wrappers
                continue
            counts = count_asm(lines)
            name = f"{label}/{_short(symbol)}" if _short(symbol) != label else label
            counts.update(irc if name == label else {})
            record["functions"][name] = counts
            print(f"{name[:24]:24s} " + " ".join(f"{counts.get(h, ''):>11}" for h in header))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(record, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
