"""Coupled-method overhead: the ``uuc`` scene with method=fe and method=coupled in one process."""
from __future__ import annotations

import os
import time

import numpy as np


def _scratch_root():
    """A RAM-backed directory for the runs' outputs where there is one (Linux /dev/shm), else the default:
    both methods write the same fields, and disk latency would only add noise to the ratio."""
    root = "/dev/shm"
    return root if os.path.isdir(root) and os.access(root, os.W_OK) else None


def bench_coupled(cells: int = 16, repeat: int = 7) -> dict:
    """Wall time of the uuc scene (same mesh) with fe and coupled; overhead = coupled / fe - 1.

    One untimed pass of each method compiles; then ``repeat`` rounds run fe and coupled back to back
    (interleaved, so that a change in the machine's load hits both) and the best wall time of each
    counts; ``overhead_median_of_rounds`` is the median of the rounds' own ratios, a second estimate that
    a single slow round cannot move (``overhead_per_round`` shows the spread). Also returns the per-point
    cost of the FE and RK force kernels on the coupled run's final RK points (:func:`kernel_costs`).
    Outputs (fields, particles, history) are written as in any run, to a RAM-backed directory where
    there is one (:func:`_scratch_root`).
    """
    import tempfile

    from mpi4py import MPI

    from fecrk.run import run_scene
    values = {"progress_interval": 0, "cells": cells or 16}
    best = {}
    info = {}
    rounds = []
    solver = None
    for round_ in range(repeat + 1):                # round 0 compiles
        wall = {}
        for method in ("fe", "coupled"):
            with tempfile.TemporaryDirectory(dir=_scratch_root()) as out:
                solver, result = run_scene("uuc", dict(values, method=method), output_dir=out,
                                           comm=MPI.COMM_WORLD)
            wall[method] = result.summary["wall_s"]
            if round_ > 0:
                best[method] = min(best.get(method, float("inf")), wall[method])
            info[method] = result.summary
        if round_ > 0:
            rounds.append(wall["coupled"] / wall["fe"] - 1.0)
    c = info["coupled"]
    out = {"fe_wall_s": best["fe"], "coupled_wall_s": best["coupled"],
           "overhead": best["coupled"] / best["fe"] - 1.0, "overhead_median_of_rounds": float(np.median(rounds)),
           "overhead_per_round": rounds, "cells": c["cells"], "steps": c["steps"],
           "rk_points_final": c.get("rk_points", 0), "points_converted": c.get("points_converted", 0),
           "peak_ratio_fe": info["fe"].get("peak_ratio"), "peak_ratio_coupled": c.get("peak_ratio")}
    out.update(kernel_costs(solver))
    return out


def kernel_costs(solver, reps: int = 200) -> dict:
    """ns per point of one FE and one RK force pass over the RK points of ``solver`` (same points, state).

    Both kernels run on a copy of the final state, restored before every pass (the restore is timed
    alone and subtracted), with the last step's dt: the material update, hourglass and time-step work
    of a real step. Returns ``fe_kernel_ns_per_point``, ``rk_kernel_ns_per_point`` and their ratio.
    """
    from fecrk.elements import hex_fe
    from fecrk.elements.hex_rk import make_rk_scratch, rk_forces
    rk = solver.contributor("hex-rk")
    points = rk.points
    if points.size == 0:
        return {}
    pristine = [a.copy() for a in solver.state.kernel_tuple()]
    work = tuple(a.copy() for a in pristine)
    geometry = (solver.mesh.cells, solver.x, solver.v)
    force = np.zeros_like(solver.force)
    mats = solver.state.materials()
    o = solver.options
    controls = (float(solver.dt_prev), float(o.hourglass), float(o.bulk_quadratic), float(o.bulk_linear),
                bool(o.check_corners))
    fe_scratch = np.empty(hex_fe.SCRATCH_SIZE)
    rk_scratch = make_rk_scratch()

    def restore():
        for w, p in zip(work, pristine):
            np.copyto(w, p)

    def fe_pass():
        restore()
        hex_fe.fe_forces(points, geometry, work, mats, controls, force, fe_scratch)

    def rk_pass():
        restore()
        rk_forces(points, rk.rows, geometry, rk.tables, work, mats, controls[:4] + (False,), force, rk_scratch)

    def best_of(fn):
        fn()
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            best = min(best, (time.perf_counter() - t0) / reps)
        return best

    t_restore = best_of(restore)
    t_fe = t_rk = np.inf
    for _ in range(2):                      # alternate, as the wall times above
        t_fe = min(t_fe, best_of(fe_pass) - t_restore)
        t_rk = min(t_rk, best_of(rk_pass) - t_restore)
    return {"kernel_points": int(points.size), "fe_kernel_ns_per_point": t_fe / points.size * 1e9,
            "rk_kernel_ns_per_point": t_rk / points.size * 1e9, "rk_over_fe_kernel": t_rk / t_fe}
