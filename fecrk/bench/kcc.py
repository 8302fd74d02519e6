"""Cost of the K&C concrete model: per point update, and in a full FE force cycle against linear elasticity.

``bench_kcc(cells)`` builds the ``uuc`` cube (whole cube, ``cells``^3 hexahedra, the paper's fixed
ends), pushes it fast (2 m/s) into the plastic range, slows the velocity field to a tenth (a hundredth for the elastic population; so the timed
cycles barely move the state), then times the solver's internal-force routine
(``ExplicitSolver.internal_forces(dt)``: kinematics, stress rotation, material update, bulk
viscosity, hourglass control, scatter and the stable time step of every point; the node update is
O(nodes) and left out) over ``steps`` calls, for three populations of K&C states on that mesh and
geometry: ``elastic`` (every point set to one elastic state well inside the yield surface), ``mix``
(the preload's end state: elastic, hardening and softening points as the uuc test has them) and
``plastic`` (point-driver states on the yield surface, half hardening, half softening). The elastic
reference times the same routine on the same mesh, geometry and velocities with :class:`LinearElastic`
(E and nu of the K&C material). After a warm-up call of each, timed rounds alternate the three
populations and the reference, each from its saved state, so that a change in the machine's load hits
all; the best of each counts. Serial (threads = 1), one rank. An untimed pass repeats each
population's calls and counts what its point updates were (``seen``: elastic, hardening, softening).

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


def _time_forces(solver, dt, steps, state=None):
    """ns per element cycle of ``steps`` calls of the internal-force routine, from ``state`` (default: the
    solver's state now; a ``velocity`` entry replaces the solver's velocities), which is restored afterwards
    (so every call of this function does the same work)."""
    saved = {k: v.copy() for k, v in solver.state.arrays().items()} if state is None else state
    if state is not None:
        solver.state.restore(state)
        if "velocity" in state:
            solver.v[:] = state["velocity"]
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


def _count_calls(solver, dt, steps, state, lambda_m):
    """Fractions of the point updates of ``steps`` force calls from ``state`` (the calls the timed rounds make):
    elastic (no plastic strain in the call), hardening (plastic, lambda < lambda_m before the call),
    softening (plastic, lambda >= lambda_m before it). Untimed; the state is restored afterwards."""
    solver.state.restore(state)
    solver.v[:] = state["velocity"]
    counts = np.zeros(3)
    for _ in range(steps):
        lam0 = solver.state.history_column("lambda")
        eps_p0 = solver.state.history_column("eps_p")
        solver.internal_forces(dt)
        plastic = solver.state.history_column("eps_p") != eps_p0
        counts += (np.sum(~plastic), np.sum(plastic & (lam0 < lambda_m)), np.sum(plastic & (lam0 >= lambda_m)))
    solver.state.restore(state)
    total = counts.sum()
    return {"elastic": counts[0] / total, "hardening": counts[1] / total, "softening": counts[2] / total}


def _elastic_states(material, state, n):
    """Population (a): every point from the same elastic state well inside the yield surface (lambda = 0):
    p = 0.15 f'c and a deviator q = 0.05 f'c on the compressive meridian (the screen's bound psi y(p) is
    about 0.55 x 15 MPa = 8 MPa at f'c = 39.9 MPa, against q = 2 MPa). Timed at a hundredth of the preload's
    velocities (see ``_VELOCITY_SCALE``)."""
    stress = np.zeros((1, 6))
    history = material.initial_history()[None, :].copy()
    # one step from rest: volumetric part from the first EOS segment, axial deviator (Hooke)
    k0, g0 = material.bulk_modulus, material.shear_modulus
    p0, q0 = 0.15 * material.fc, 0.05 * material.fc
    deps = np.full((1, 6), 0.0)
    deps[0, :3] = -p0 / (3.0 * k0)
    deps[0, 2] += -q0 / (3.0 * g0)
    deps[0, :2] += q0 / (6.0 * g0)
    _bench_loop(material.params, stress, history, deps, 1.0e-6, 0.0)
    if history[0, 0] != 0.0:
        raise RuntimeError("bench kcc: the elastic population's state is not elastic")
    out = {k: v.copy() for k, v in state.items()}
    out["stress"][:n] = stress[0]
    out["history"][:n, :history.shape[1]] = history[0]
    return out


def _plastic_states(material, state, n):
    """Population (c): states of the point driver's uuc path on the yield surface, half hardening
    (0 < lambda < lambda_m), half softening (lambda >= lambda_m), drawn at random per point (as
    :func:`bench_kcc_update` picks them)."""
    res = run_path(material, "uuc", steps=600, return_states=True)
    lam = res["lambda"]
    groups = (np.nonzero((lam > 0) & (lam < material.lambda_m))[0], np.nonzero(lam >= material.lambda_m)[0])
    rng = np.random.default_rng(1)
    picks = np.concatenate([rng.choice(g, size=n // 2 + 1) for g in groups])[:n]
    rng.shuffle(picks)
    out = {k: v.copy() for k, v in state.items()}
    out["stress"][:n] = res["_stress"][picks]
    out["history"][:n, :res["_history"].shape[1]] = res["_history"][picks]
    return out


#: the three populations of bench_kcc, in the order they are timed in every round
POPULATIONS = ("elastic", "mix", "plastic")
#: velocities of each population's timed calls, as a fraction of the preload's end velocities. Why the
#: elastic one is slower: at a tenth the corner cells of the fixed ends strain so fast that a third of the
#: points yielded within 50 calls even from this state
_VELOCITY_SCALE = {"elastic": 0.01, "mix": 0.1, "plastic": 0.1}


def bench_kcc(cells: int = 20, steps: int = 50, preload_strain: float = 0.0035, n_points: int = 100000,
              rounds: int = 5) -> dict:
    """Benchmark the K&C model alone and inside a full FE internal-force cycle, for three populations.

    The populations share the mesh, geometry and velocities of the preloaded cube: ``elastic`` (every
    point at rest from an elastic state well inside the yield surface, :func:`_elastic_states`), ``mix``
    (the preload's own end state: the realistic uuc mix), ``plastic`` (point-driver states on the yield
    surface, half hardening, half softening, :func:`_plastic_states`). Each round times the three and
    the elastic reference (LinearElastic on the same mesh) one after another, each from its saved state.

    Args:
        cells: cells per side of the cube (cells^3 hexahedra); even.
        steps: force cycles per timed run.
        preload_strain: nominal axial strain of the fast preload that makes the population mixed.
        n_points: points of the single-point benchmark.
        rounds: timed rounds, the populations and the elastic reference alternating; the best of each counts.

    Returns:
        dict with ``kcc_ns_per_point_update``, ``populations`` (per population: ``ratio`` (best / best of
        the elastic runs), ``ratio_median_of_rounds``, ``ns_per_element_cycle`` (best), ``runs``, and
        ``seen``: the fractions elastic / hardening / softening of the point updates in the timed calls),
        ``elastic_ns_per_element_cycle``; ``fe_kcc_ns_per_element_cycle``, ``ratio`` and
        ``ratio_median_of_rounds`` are those of ``mix`` (the figures of earlier versions); and the set-up details.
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
    v_end = solver.v.copy()
    solver.v[:] = _VELOCITY_SCALE["mix"] * v_end
    dt = solver.dt_prev
    material = model.parts[0].material
    population = _population(solver, material.lambda_m)
    mix = {k: v.copy() for k, v in solver.state.arrays().items()}
    n = model.mesh.num_cells
    states = {"elastic": _elastic_states(material, mix, n), "mix": mix, "plastic": _plastic_states(material, mix, n)}
    for name in POPULATIONS:
        states[name]["velocity"] = _VELOCITY_SCALE[name] * v_end

    # Elastic reference: same mesh, options, geometry and velocities
    elastic = LinearElastic(material.density, material.youngs_modulus, material.poisson_ratio)
    emodel = Model(model.mesh, bcs=model.bcs)
    emodel.add_part("elastic", elastic)
    esolver = ExplicitSolver(emodel, options, scene="bench-elastic")
    esolver.x[:] = solver.x
    esolver.v[:] = solver.v
    esolver.internal_forces(0.0)                   # volumes of the current geometry
    esolver.state.volume0[:] = solver.state.volume0
    # warm-up calls (compilation is cached on disk), then rounds alternating the populations and elastic
    for name in POPULATIONS:
        _time_forces(solver, dt, 1, states[name])
    _time_forces(esolver, dt, 1)
    runs = {name: [] for name in POPULATIONS}
    fe_el_runs = []
    for _ in range(rounds):
        for name in POPULATIONS:
            runs[name].append(_time_forces(solver, dt, steps, states[name]))
        fe_el_runs.append(_time_forces(esolver, dt, steps))
    fe_el = min(fe_el_runs)
    populations = {}
    for name in POPULATIONS:
        populations[name] = {
            "ratio": min(runs[name]) / fe_el,
            "ratio_median_of_rounds": float(np.median([k / e for k, e in zip(runs[name], fe_el_runs)])),
            "ns_per_element_cycle": min(runs[name]),
            "runs": runs[name],
            "seen": _count_calls(solver, dt, steps, states[name], material.lambda_m),
        }
    solver.state.restore(mix)
    solver.v[:] = mix["velocity"]

    return {
        "kcc_ns_per_point_update": kcc_ns,
        "populations": populations,
        "elastic_ns_per_element_cycle": fe_el,
        "elastic_runs": fe_el_runs,
        "fe_kcc_ns_per_element_cycle": populations["mix"]["ns_per_element_cycle"],
        "ratio": populations["mix"]["ratio"],
        "ratio_median_of_rounds": populations["mix"]["ratio_median_of_rounds"],
        "fe_kcc_runs": runs["mix"],
        "cells": int(n),
        "steps": int(steps),
        "timed": ("ExplicitSolver.internal_forces(dt) per step (serial, 1 rank); the populations elastic, mix, "
                  "plastic and the elastic reference alternating, best of the rounds each"),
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
