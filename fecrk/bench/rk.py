"""RK benchmark: ns per RK point-cycle against ns per FE element-cycle on the same mesh, same run."""
from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI


def _block(cells: int, method: str, support: float, steps: int, integration: str = "gauss"):
    from fecrk.materials import LinearElastic
    from fecrk.mesh import box_mesh
    from fecrk.model import Model
    from fecrk.solver import ExplicitSolver, SolverOptions
    mesh = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [cells] * 3)
    model = Model(mesh)
    model.add_part("block", LinearElastic(2400.0, 30e9, 0.2))
    model.initial_velocity = lambda X: 1e-3 * np.sin(3.0 * X)      # a smooth, non-trivial motion
    extra = dict(rk_integration="selective", hourglass=0.0) if integration == "selective" else {}
    options = SolverOptions(t_end=1.0, method=method, rk_support=support, max_steps=steps, progress_interval=None,
                            **extra)
    t0 = time.perf_counter()
    solver = ExplicitSolver(model, options)
    setup = time.perf_counter() - t0
    return solver, setup


def _ns_per_point_cycle(cells, method, support, steps, integration="gauss"):
    solver, setup = _block(cells, method, support, steps, integration)
    result = solver.run()
    return result.summary["wall_s"] / (steps * cells ** 3) * 1e9, setup, solver


def bench_rk(cells: int = 40, support: float = 1.01, steps: int = 10, repeat: int = 2,
             extra_supports=(1.6, 2.0)) -> dict:
    """Full explicit steps of an elastic block: every point RK (no constraints) versus every point FE.

    One untimed round compiles; then ``repeat`` rounds run FE and every support back to back
    (interleaved, so that a change in the machine's load hits all of them) and the best time of each
    counts. Returns rk_ns_per_point_cycle, fe_ns_per_element_cycle, ratio, setup_s (RK tables),
    bytes_per_point, neighbours_per_point, and the same ratio / set-up / bytes for ``extra_supports`` and for
    eight Gauss rows per point at ``support`` (``rk_integration = selective``, keys ``_selective``; with
    ``selective_to_one_point_ratio``, the selective point's cycle over the one-point RK point's).
    """
    supports = (support,) + tuple(x for x in extra_supports if x != support)
    best = {}
    last = {}
    for round_ in range(repeat + 1):                # round 0 compiles
        for key in ("fe",) + supports + ("selective",):
            method, s = ("fe", support) if key == "fe" else ("rk", support if key == "selective" else key)
            ns, setup, solver = _ns_per_point_cycle(cells, method, s, steps,
                                                    "selective" if key == "selective" else "gauss")
            if round_ > 0:
                best[key] = min(best.get(key, np.inf), ns)
            last[key] = (setup, solver)
    fe_ns = best["fe"]
    out = {"cells": cells ** 3, "support": support, "fe_ns_per_element_cycle": fe_ns}
    for s in supports + ("selective",):
        setup, solver = last[s]
        rk = solver.contributor("hex-rk")
        tables = rk.tables
        nbytes = sum(a.nbytes for a in tables)
        key = "" if s == support else ("_selective" if s == "selective" else f"_s{s:g}")
        out["rk_ns_per_point_cycle" + key] = best[s]
        out["ratio" + key] = best[s] / fe_ns
        out["setup_s" + key] = setup
        out["bytes_per_point" + key] = nbytes / rk.points.size
        out["neighbours_per_point" + key] = float(tables[0][-1]) / rk.points.size
    out["selective_to_one_point_ratio"] = best["selective"] / best[support]
    return out
