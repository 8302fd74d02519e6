"""FE kernel benchmark: fecrk's explicit step against DOLFINx's own vector assembly (``fecrk bench fe``).

All timings are per cell and per call, best of ``repeat`` after a warm-up call, in one process so
that the machine's state is shared. DOLFINx is reached through :mod:`fecrk.dolfinx_compat` only.
"""
from __future__ import annotations

import time

import numba
import numpy as np

FLOPS_PER_CELL = 1690     # counted from the scalar FE point (full step, hourglass on; corner loop skipped)
POW_SQRT_DIV_PER_CELL = (2, 3, 4)


def _best(fn, repeat, inner=3):
    fn()
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - t) / inner)
    return best


@numba.njit(cache=True)
def _triad(a, b, c, s):
    for i in range(a.shape[0]):
        a[i] = b[i] + s * c[i]


@numba.njit(cache=True)
def _scalar_flops(n, a, b):
    x0, x1, x2, x3, x4, x5, x6, x7 = 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7
    for _ in range(n):
        x0 = x0 * a + b
        x1 = x1 * a + b
        x2 = x2 * a + b
        x3 = x3 * a + b
        x4 = x4 * a + b
        x5 = x5 * a + b
        x6 = x6 * a + b
        x7 = x7 * a + b
    return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7


@numba.njit(cache=True)
def _axpb(a, s, t):
    for i in range(a.shape[0]):          # its own function: LLVM vectorises it there, not inside a nest
        a[i] = a[i] * s + t


@numba.njit(cache=True)
def _simd_sweep(a, s, t, reps):
    for _ in range(reps):
        _axpb(a, s, t)


def probes(repeat=3, size=20_000_000):
    """Streaming bandwidth (GB/s, triad a = b + s c, 24 B per entry), scalar flop rate and the flop
    rate of a vectorised multiply-add sweep over an L1-resident array (Gflop/s)."""
    a = np.zeros(size)
    b = np.ones(size)
    c = np.ones(size)
    t = _best(lambda: _triad(a, b, c, 0.5), repeat, 1)
    n = 20_000_000
    tf = _best(lambda: _scalar_flops(n, 0.999999, 1e-7), repeat, 1)
    lanes = np.full(512, 1.0)
    reps = 200_000
    tv = _best(lambda: _simd_sweep(lanes, 0.999999, 1e-7, reps), repeat, 1)
    return {"stream_triad_GB_per_s": 24 * size / t / 1e9, "scalar_Gflop_per_s": 16 * n / tf / 1e9,
            "simd_Gflop_per_s": 2 * 512 * reps / tv / 1e9}


def _bytes_per_cell(md, solver):
    """Minimum memory traffic of one FE sweep per cell (B): every array touched once."""
    n_cells, n_nodes = md.num_cells, solver.x.shape[0]
    per_node = 3 * 8 * (1 + 1 + 2)            # x, v read; force read + write
    per_cell = 8 * 8                          # connectivity (int64)
    per_cell += 6 * 8 * 2                     # stress read + write
    per_cell += solver.state.history.shape[1] * 8 * 2 + 8 * 2 + 8 + 8   # history, modulus, volume, part
    return per_cell + per_node * n_nodes / n_cells


def bench_fe(cells: int = 40, threads=(1, 2), repeat: int = 5) -> dict:
    """Time fecrk's FE step on a cells^3 elastic block against DOLFINx's assembly of the same mesh.

    Returns a dict: ns per cell of the full solver step per thread count (``fecrk_ns_per_element_cycle``
    for one thread, ``two_thread_ns_per_element_cycle``), its components (internal forces, node
    update), ``dolfinx_ns_per_element``, ``ratio`` (fecrk one thread / DOLFINx), bytes and flops per
    cell and the bandwidth / flop-rate probes with the resulting bound.
    """
    from mpi4py import MPI

    from fecrk import dolfinx_compat as compat
    from fecrk.elements import hex_fe
    from fecrk.materials import LinearElastic
    from fecrk.mesh import box_mesh
    from fecrk.model import Model
    from fecrk.solver import ExplicitSolver, SolverOptions, update_nodes

    md = box_mesh(MPI.COMM_SELF, [0, 0, 0], [1, 1, 1], [cells, cells, cells])
    n_cells = md.num_cells
    mat = LinearElastic(2400.0, 30e9, 0.2)
    out = {"cells": n_cells, "numba_threads_available": numba.config.NUMBA_NUM_THREADS}

    def model():
        m = Model(md)
        m.add_part("block", mat)
        m.initial_velocity = lambda X: 1e-3 * np.sin(7 * X)
        return m

    def run(n_steps, nt):
        s = ExplicitSolver(model(), SolverOptions(t_end=1.0, max_steps=n_steps, progress_interval=None,
                                                  threads=nt))
        t = time.perf_counter()
        s.run()
        return time.perf_counter() - t

    # DOLFINx: linear-elastic internal force at quadrature degree 1 on the same mesh
    form, _ = compat.elastic_internal_force_form(md.msh, 1.0, 1.0, lambda X: np.vstack(
        [1e-3 * np.sin(7 * X[0]), 0 * X[1], 0 * X[2]]))
    vec = compat.create_form_vector(form)
    arr = np.zeros(3 * md.num_nodes)                  # the P1 vector space: 3 dofs per node (owned + ghost)

    # Rounds alternate fecrk and DOLFINx, so that both see the same machine (it is shared and noisy).
    # fecrk's step = difference of a long and a short run (removes run() set-up and the first force call).
    n1, n2 = 5, 45
    for nt in threads:
        run(2, nt)                                       # compile / warm
    step = {nt: [] for nt in threads}
    assembly = []
    for _ in range(max(1, repeat)):
        for nt in threads:
            step[nt].append((run(n2, nt) - run(n1, nt)) / (n2 - n1) / n_cells * 1e9)
        # the faster of DOLFINx's two entry points (conservative for fecrk)
        assembly.append(min(_best(lambda: compat.assemble_vector_into(vec, form), 3),
                            _best(lambda: compat.assemble_vector_into(arr, form), 3)) / n_cells * 1e9)
    for nt in threads:
        key = "fecrk_ns_per_element_cycle" if nt == 1 else f"{'two' if nt == 2 else nt}_thread_ns_per_element_cycle"
        out[key] = min(step[nt])
    out["dolfinx_ns_per_element"] = min(assembly)
    out["ratio"] = out["fecrk_ns_per_element_cycle"] / out["dolfinx_ns_per_element"]
    out["ratio_median_of_rounds"] = float(np.median(np.array(step[threads[0]]) / np.array(assembly)))
    out["two_thread_ratio"] = out.get("two_thread_ns_per_element_cycle", np.nan) / out["dolfinx_ns_per_element"]
    out["rounds"] = len(assembly)
    numba.set_num_threads(1)

    # Components, one thread
    s = ExplicitSolver(model(), SolverOptions(t_end=1.0, max_steps=3, progress_interval=None))
    s.run()
    geometry = (md.cells, s.x, s.v)
    st = s.state.kernel_tuple()
    mats = s.state.materials()
    scratch = np.empty(hex_fe.SCRATCH_SIZE)
    dt = s.dt_prev
    o = s.options
    controls = (dt, o.hourglass, o.bulk_quadratic, o.bulk_linear, o.check_corners)
    for label, ctrl in (("internal_forces", controls),
                        ("internal_forces_no_strain", (0.0,) + controls[1:]),
                        ("internal_forces_no_strain_no_hourglass", (0.0, 0.0) + controls[2:])):
        stress0 = st[0].copy()

        def call():
            s.force[:] = 0.0
            hex_fe.fe_forces(s.state.fe_points, geometry, st, mats, ctrl, s.force, scratch)
        out[label + "_ns_per_element"] = _best(call, repeat) / n_cells * 1e9
        st[0][:] = stress0
    # The selectively reduced cell (integration = selective) on the same state, alternating with the one-point
    # batch so that both see the same machine
    from fecrk.elements import hex_sri
    from fecrk.state import GaussState
    gauss = GaussState(s.state)
    gauss.add(np.arange(n_cells))
    sri_scratch = np.empty(hex_sri.SCRATCH_SIZE)
    sri_controls = (dt, o.bulk_quadratic, o.bulk_linear)
    stress0, history0, memory0 = st[0].copy(), st[1].copy(), st[5].copy()

    def sri_call():
        s.force[:] = 0.0
        hex_sri.selective_forces(s.state.fe_points, geometry, st, gauss.kernel_arrays() + (hex_sri.SHAPE_DERIVATIVES,), mats, sri_controls, s.force,
                                 sri_scratch)

    def one_call():
        s.force[:] = 0.0
        hex_fe.fe_forces(s.state.fe_points, geometry, st, mats, controls, s.force, scratch)
    pairs = [(_best(one_call, 1), _best(sri_call, 1)) for _ in range(max(repeat, 3))]
    st[0][:], st[1][:], st[5][:] = stress0, history0, memory0
    out["selective_internal_forces_ns_per_element"] = min(p[1] for p in pairs) / n_cells * 1e9
    out["selective_to_one_point_ratio"] = float(np.median([b / a for a, b in pairs]))
    x0, v0 = s.x.copy(), s.v.copy()

    def nodes():
        update_nodes(s.x, s.v, s.force, s.mass, 0.0, dt, dt, s.bc_mask, s.bc_value, s.reaction,
                     md.num_nodes_owned)
    out["node_update_ns_per_element"] = _best(nodes, repeat) / n_cells * 1e9
    s.x[:], s.v[:] = x0, v0

    # What limits the kernel
    pr = probes()
    out.update(pr)
    out["bytes_per_cell"] = _bytes_per_cell(md, s)
    out["flops_per_cell"] = FLOPS_PER_CELL
    t_mem = out["bytes_per_cell"] / pr["stream_triad_GB_per_s"]          # ns
    t_flop = FLOPS_PER_CELL / pr["scalar_Gflop_per_s"]                    # ns
    t_simd = FLOPS_PER_CELL / pr["simd_Gflop_per_s"]                       # ns
    out["memory_bound_ns_per_element"] = t_mem
    out["scalar_compute_bound_ns_per_element"] = t_flop
    out["simd_compute_bound_ns_per_element"] = t_simd
    # The arithmetic runs in SIMD batches; gathers, the scatter and the material dispatch stay scalar
    out["limit"] = ("compute (SIMD arithmetic plus scalar gather/scatter)" if t_simd > t_mem
                    else "memory bandwidth")
    return out


if __name__ == "__main__":
    import json
    import sys
    print(json.dumps(bench_fe(int(sys.argv[1]) if len(sys.argv) > 1 else 40), indent=1))
