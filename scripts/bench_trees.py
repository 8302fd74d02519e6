#!/usr/bin/env python3
"""``fecrk bench kcc`` in two checkouts, alternating fresh processes: the three K&C populations before and after.

    /usr/bin/python3 scripts/bench_trees.py OLD_TREE NEW_TREE [--rounds 3] [--inner 9] [--cells N] [--fe]

Each round runs ``bench_kcc(cells, rounds=inner)`` (what ``fecrk bench kcc --json`` runs, with ``inner``
timed rounds) once with each tree's own ``.venv/bin/python`` (from that tree, so each loads its own
kernels), the order swapped every round so that a change of the machine's load falls on both. The
bench's ratios (each population against the elastic step, measured side by side inside one process:
best of the inner rounds, and the median of the inner rounds' ratios, the steadier figure on a loaded
machine) are printed per run, then their medians over the rounds per tree and new / old.
Both trees need the three-population bench (``fecrk.bench.kcc`` with ``populations``).

``--fe`` runs ``bench_fe(cells, threads=(1,))`` (``fecrk bench fe``, one thread; default 40 cells) instead and
prints the elastic FE step and its internal-force routine (ns per cell, best of its repeats) per run, then
their medians over the rounds per tree and new / old: what the material phase's scratch costs an elastic step.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess

POPULATIONS = ("elastic", "mix", "plastic")


def bench_once(tree: str, cells, inner: int) -> dict:
    """One ``bench_kcc`` in a fresh process of ``tree``'s venv (its JSON as a dict)."""
    code = ("import json; from fecrk.bench.kcc import bench_kcc; "
            f"print(json.dumps(bench_kcc(cells={int(cells or 20)}, rounds={int(inner)})))")
    cmd = [os.path.join(tree, ".venv", "bin", "python"), "-c", code]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_", "PYTHONPATH"))}
    out = subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def bench_fe_once(tree: str, cells) -> dict:
    """One ``bench_fe`` (one thread) in a fresh process of ``tree``'s venv (its JSON as a dict)."""
    code = ("import json; from fecrk.bench.fe import bench_fe; "
            f"print(json.dumps(bench_fe(cells={int(cells or 40)}, threads=(1,))))")
    cmd = [os.path.join(tree, ".venv", "bin", "python"), "-c", code]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_", "PYTHONPATH"))}
    out = subprocess.run(cmd, cwd=tree, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


FE_KEYS = ("fecrk_ns_per_element_cycle", "internal_forces_ns_per_element")


def main_fe(trees: dict, rounds: int, cells) -> int:
    """The ``--fe`` comparison (see the module docstring)."""
    table = {t: {k: [] for k in FE_KEYS} for t in trees}
    for r in range(rounds):
        for t in (("old", "new") if r % 2 == 0 else ("new", "old")):
            res = bench_fe_once(trees[t], cells)
            for k in FE_KEYS:
                table[t][k].append(res[k])
            print(f"round {r} {t}: " + "; ".join(f"{k} {res[k]:.1f}" for k in FE_KEYS), flush=True)
    print("median over the rounds (ns per cell):")
    for k in FE_KEYS:
        old, new = statistics.median(table["old"][k]), statistics.median(table["new"][k])
        print(f"  {k:32s} old {old:.1f}  new {new:.1f}  new/old {new / old:.3f}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--inner", type=int, default=9, help="timed rounds inside each bench process")
    ap.add_argument("--cells", type=int, default=None)
    ap.add_argument("--fe", action="store_true", help="the elastic FE step (fecrk bench fe, one thread) instead")
    args = ap.parse_args(argv)
    trees = {"old": os.path.abspath(args.old), "new": os.path.abspath(args.new)}
    if args.fe:
        return main_fe(trees, args.rounds, args.cells)
    ratios = {t: {p: [] for p in POPULATIONS} for t in trees}
    medians = {t: {p: [] for p in POPULATIONS} for t in trees}
    for r in range(args.rounds):
        for t in (("old", "new") if r % 2 == 0 else ("new", "old")):
            res = bench_once(trees[t], args.cells, args.inner)
            line = []
            for p in POPULATIONS:
                pop = res["populations"][p]
                ratios[t][p].append(pop["ratio"])
                medians[t][p].append(pop["ratio_median_of_rounds"])
                seen = "/".join(f"{pop['seen'][k]:.3f}" for k in ("elastic", "hardening", "softening"))
                line.append(f"{p} {pop['ratio']:.2f} (median {pop['ratio_median_of_rounds']:.2f}; seen e/h/s {seen})")
            print(f"round {r} {t}: elastic step {res['elastic_ns_per_element_cycle']:.1f} ns; " + "; ".join(line),
                  flush=True)
    for label, table in (("best-of ratio", ratios), ("median-of-inner-rounds ratio", medians)):
        print(f"median over the rounds of the {label} (population / elastic step):")
        for p in POPULATIONS:
            old, new = statistics.median(table["old"][p]), statistics.median(table["new"][p])
            print(f"  {p:8s} old {old:.2f}  new {new:.2f}  new/old {new / old:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
