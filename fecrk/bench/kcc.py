"""Cost of the K&C concrete model: per point update, and in a full FE force cycle against linear elasticity.

``bench_kcc(cells)`` builds the ``uuc`` cube (whole cube, ``cells``^3 hexahedra, the paper's fixed
ends), pushes it fast (2 m/s) into the plastic range so that the Gauss points are a mix of elastic,
hardening and softening states, slows the velocity field to a tenth (so the timed cycles barely move
the state), then times the solver's internal-force routine
(``ExplicitSolver.internal_forces(dt)``: kinematics, stress rotation, material update, bulk
viscosity, hourglass control, scatter and the stable time step of every point; the node update is
O(nodes) and left out) over ``steps`` calls. The elastic reference times the same routine on the same
mesh, geometry and velocities with :class:`LinearElastic` (E and nu of the K&C material). After a
warm-up call of each, timed rounds alternate the two, each from the same saved state, so that a change
in the machine's load hits both; the best of each counts. Serial (threads = 1), one rank.

Run ``python -m fecrk.bench.kcc [cells]``; it prints the result as JSON.
"""
from __future__ import annotations

import json
import sys
import time

import numba
import numpy as np
from mpi4py import MPI

from fecrk.materials import LinearElastic
from fecrk.materials.kcc import KCCConcrete, kcc_update
from fecrk.materials.pointdriver import run_path
from fecrk.model import Model
from fecrk.run import prepare
from fecrk.solver import ExplicitSolver

FC = 39.9e6



@numba.njit(cache=True)
def _bench_loop(params, stress, history, deps, dt, h):
    acc = 0.0
    for i in range(stress.shape[0]):
        acc += kcc_update(params, stress[i], history[i], deps[i], dt, h)
    return acc


def bench_kcc_update(n_points: int = 100000, fc: float = 45.4e6, rate_effects: bool = True) -> float:
    """Time one KCC update per point over a mixed elastic / hardening / softening population.

    The population is taken from a uniaxial-compression run (states before yield, on the hardening
    branch and on the softening branch, in equal thirds), each given a compressive increment plus a
    small random shear. The second call is timed (the first compiles).

    Returns:
        nanoseconds per point update.
    """
    mat = KCCConcrete.from_fc(fc, rate_effects=rate_effects)
    res = run_path(mat, "uuc", steps=600, return_states=True)
    states_s, states_h = res["_stress"], res["_history"]
    lam = res["lambda"]
    groups = (np.nonzero(lam <= 0.0)[0], np.nonzero((lam > 0) & (lam < mat.lambda_m))[0],
              np.nonzero(lam >= mat.lambda_m)[0])
    rng = np.random.default_rng(0)
    picks = np.concatenate([rng.choice(g, size=n_points // 3 + 1) for g in groups if g.size])[:n_points]
    stress0 = np.ascontiguousarray(states_s[picks])
    hist0 = np.ascontiguousarray(states_h[picks])
    deps = np.zeros((n_points, 6))
    deps[:, 2] = -1.0e-5
    deps[:, 0:2] = 0.2e-5
    deps[:, 3:] = 1e-6 * rng.standard_normal((n_points, 3))
    dt = 1.0e-6
    best = np.inf
    for _ in range(2):
        s, hst = stress0.copy(), hist0.copy()
        t0 = time.perf_counter()
        _bench_loop(mat.params, s, hst, deps, dt, 0.05)
        best = time.perf_counter() - t0   # the last (second) call is the one reported
    return best / n_points * 1e9


def _time_forces(solver, dt, steps):
    """ns per element cycle of ``steps`` calls of the internal-force routine, from the solver's state, which
    is restored afterwards (so every call of this function does the same work)."""
    saved = {k: v.copy() for k, v in solver.state.arrays().items()}
    n = solver.mesh.num_cells
    t0 = time.perf_counter()
    for _ in range(steps):
        solver.internal_forces(dt)
    elapsed = time.perf_counter() - t0
    solver.state.restore(saved)
    return elapsed * 1e9 / (steps * n)


def _population(solver, lambda_m):
    lam = solver.state.history_column("lambda")
    return {"elastic": float(np.mean(lam <= 0.0)),
            "hardening": float(np.mean((lam > 0.0) & (lam < lambda_m))),
            "softening": float(np.mean(lam >= lambda_m))}


def bench_kcc(cells: int = 20, steps: int = 50, preload_strain: float = 0.0035, n_points: int = 100000,
              rounds: int = 5) -> dict:
    """Benchmark the K&C model alone and inside a full FE internal-force cycle.

    Args:
        cells: cells per side of the cube (cells^3 hexahedra); even.
        steps: force cycles per timed run.
        preload_strain: nominal axial strain of the fast preload that makes the population mixed.
        n_points: points of the single-point benchmark.
        rounds: timed rounds, KCC and elastic alternating; the best of each counts.

    Returns:
        dict with ``kcc_ns_per_point_update``, ``fe_kcc_ns_per_element_cycle``,
        ``elastic_ns_per_element_cycle``, ``ratio`` (fe_kcc / elastic, best of the rounds each),
        ``ratio_median_of_rounds`` and the set-up details.
    """
    comm = MPI.COMM_SELF
    kcc_ns = bench_kcc_update(n_points=n_points, fc=FC, rate_effects=False)

    # Preload: push at 2 m/s (fast, but only the state mix matters here), no output
    scene = prepare("uuc", dict(cells=cells, method="fe", symmetry="none", loading_rate=2.0, ramp_time=50e-6,
                                final_strain=preload_strain, progress_interval=0, energy_error_limit=1.0))
    model, options, _ = scene.build(comm, None)
    solver = ExplicitSolver(model, options, scene="bench-kcc")
    t0 = time.perf_counter()
    solver.run()
    preload_wall = time.perf_counter() - t0
    # Time at a tenth of the preload speed (0.2 m/s, the uuc scene's rate), so the timed cycles add
    # little strain and the elastic / hardening / softening mix stays what it is here
    solver.v[:] *= 0.1
    dt = solver.dt_prev
    material = model.parts[0].material
    population = _population(solver, material.lambda_m)

    # Elastic reference: same mesh, options, geometry and velocities
    elastic = LinearElastic(material.density, material.youngs_modulus, material.poisson_ratio)
    emodel = Model(model.mesh, bcs=model.bcs)
    emodel.add_part("elastic", elastic)
    esolver = ExplicitSolver(emodel, options, scene="bench-elastic")
    esolver.x[:] = solver.x
    esolver.v[:] = solver.v
    esolver.internal_forces(0.0)                   # volumes of the current geometry
    esolver.state.volume0[:] = solver.state.volume0
    # warm-up calls (compilation is cached on disk), then rounds alternating KCC and elastic
    _time_forces(solver, dt, 1)
    _time_forces(esolver, dt, 1)
    fe_kcc_runs, fe_el_runs = [], []
    for _ in range(rounds):
        fe_kcc_runs.append(_time_forces(solver, dt, steps))
        fe_el_runs.append(_time_forces(esolver, dt, steps))
    fe_kcc, fe_el = min(fe_kcc_runs), min(fe_el_runs)
    ratios = [k / e for k, e in zip(fe_kcc_runs, fe_el_runs)]

    return {
        "kcc_ns_per_point_update": kcc_ns,
        "fe_kcc_ns_per_element_cycle": fe_kcc,
        "elastic_ns_per_element_cycle": fe_el,
        "ratio": fe_kcc / fe_el,
        "ratio_median_of_rounds": float(np.median(ratios)),
        "fe_kcc_runs": fe_kcc_runs,
        "elastic_runs": fe_el_runs,
        "cells": int(model.mesh.num_cells),
        "steps": int(steps),
        "timed": ("ExplicitSolver.internal_forces(dt) per step (serial, 1 rank); KCC and elastic alternating, "
                  "best of the rounds each"),
        "population": population,
        "preload": {"strain": preload_strain, "steps": solver.step, "wall_s": preload_wall,
                    "mean_delta": float(np.mean(solver.state.history_column("delta")))},
        "single_point": {"fc": FC, "rate_effects": False, "points": n_points},
    }


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    cells = int(argv[0]) if argv else 20
    print(json.dumps(bench_kcc(cells), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
