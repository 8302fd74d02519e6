"""Central-difference explicit solver (Fig. 4 of the paper) with energy accounting and checkpoints.

One step n -> n+1 (lumped mass M, variable dt):
``v^{n+1/2} = v^{n-1/2} + dt_avg M^-1 (f_ext^n - f_int^n)``, velocity constraints imposed on
``v^{n+1/2}`` (their reactions recorded), ``x^{n+1} = x^n + dt v^{n+1/2}``, then every Gauss point
updates its stress from the mid-step velocity gradient and returns ``f_int^{n+1}``, its energy
increments and its stable time step. Node forces are completed across ranks by one reverse (add)
and one forward scatter, so owned and ghost copies update identically.

Energies (J) are all taken at integer times: kinetic as ``v^{n-1/2} . M v^{n+1/2} / 2`` (the form that
central differences conserve exactly together with the strain energy in linear elasticity), internal
from the stress power (trapezoidal in stress), hourglass and bulk-viscosity dissipation, and the work
of external loads and of constraint reactions (trapezoidal in force). The energy error is
``|KE + IE + HG + BV - W| / max(KE, IE + HG + BV, |W|)``, the maximum taken over the run so far
(so that the start, where every term is near zero, is measured against the energies that follow).
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass

import numba
import numpy as np
from mpi4py import MPI

from fecrk import dolfinx_compat as compat
from fecrk.elements import hex_fe
from fecrk.elements.hex_rk import FAIL_MESSAGES_RK as FAIL_MESSAGES
from fecrk.loads import add_pressure_forces, evaluate
from fecrk.model import Model
from fecrk.options import METHODS, OptionError, SolverOptions  # noqa: F401  (declared once, in fecrk.options)
from fecrk.state import PointState


class SolverFailure(RuntimeError):
    """The run stopped because the discretisation or the time integration failed."""


@numba.njit(cache=True)
def update_nodes(x, v, force, mass, dt, dt_avg, dt_prev, bc_mask, bc_value, reaction, num_owned):
    """Velocity and position update of all local nodes; constraints, reactions and energies.

    Returns (kinetic energy v^{n-1/2} . M v^{n+1/2} / 2 over owned nodes (J), constraint work increment over
    [n-1, n] (J)). ``reaction`` holds R^{n-1} on entry and R^n on exit (N).
    """
    ke = 0.0
    w_bc = 0.0
    for n in range(x.shape[0]):
        m = mass[n]
        for i in range(3):
            v_old = v[n, i]
            v_new = v_old + dt_avg * force[n, i] / m
            r_new = 0.0
            if bc_mask[n, i]:
                r_new = m * (bc_value[n, i] - v_new) / dt_avg
                v_new = bc_value[n, i]
            if n < num_owned:
                ke += 0.5 * m * v_old * v_new
                w_bc += 0.5 * (reaction[n, i] + r_new) * dt_prev * v_old
            reaction[n, i] = r_new
            v[n, i] = v_new
            x[n, i] += dt * v_new
    return ke, w_bc


@numba.njit(cache=True)
def lumped_mass(cells, points, volume, point_part, density, mass):
    """Add rho V / 8 of every point to its eight nodes (kg)."""
    for k in range(points.shape[0]):
        p = points[k]
        share = density[point_part[p]] * volume[p] / 8.0
        for node in range(8):
            mass[cells[p, node]] += share


@numba.njit(cache=True)
def total_force(f_ext, force):
    """force <- f_ext - f_int in place; the input ``force`` holds f_int."""
    for n in range(force.shape[0]):
        for i in range(3):
            force[n, i] = f_ext[n, i] - force[n, i]


@numba.njit(cache=True)
def work_increment(f_old, f_new, v, dt):
    """Trapezoidal work 0.5 (f_old + f_new) . v dt over all local entries (J)."""
    w = 0.0
    for n in range(v.shape[0]):
        for i in range(3):
            w += 0.5 * (f_old[n, i] + f_new[n, i]) * v[n, i] * dt
    return w


ENERGY_COLUMNS = [("time", "s"), ("dt", "s"), ("kinetic", "J"), ("internal", "J"), ("hourglass", "J"),
                  ("bulk_viscosity", "J"), ("external_work", "J"), ("energy_error", "-"), ("rk_points", "-"),
                  ("points_converted", "-")]


@dataclass
class RunResult:
    summary: dict
    output_dir: str = None
    status: str = "completed"


class ExplicitSolver:
    """Explicit dynamics of a :class:`fecrk.model.Model`.

    Args:
        model: mesh, parts, constraints and loads.
        options: :class:`SolverOptions` (validated here).
        scene: name written to the outputs.
        probes: extra history columns as (name, unit, callable(solver) -> float); the callable is
            called on every rank and must return the global value (use ``solver.comm``).
    """

    def __init__(self, model: Model, options: SolverOptions, scene: str = "custom", probes=()):
        options.validate()
        if not model.parts:
            raise OptionError("the model has no parts: add_part(name, material) first")
        self.model = model
        self.options = options
        self.scene = scene
        self.probes = list(probes)
        self.mesh = model.mesh
        self.comm = self.mesh.comm
        md = self.mesh
        n_nodes, n_cells = md.num_nodes, md.num_cells
        self.state = PointState(n_cells, model.parts)
        self.kinds = np.array([p.material.kind for p in model.parts], dtype=np.int64)
        width = max(p.material.params.size for p in model.parts)
        self.params = np.zeros((len(model.parts), width))
        for k, p in enumerate(model.parts):
            self.params[k, : p.material.params.size] = p.material.params
        self.density = np.array([p.material.density for p in model.parts])
        # DOLFINx vectors carry the forces and masses so that ghost exchange goes through DOLFINx
        self._force_fn = compat.function(md.V, "force")
        self._mass_fn = compat.function(md.V, "mass")
        self.force = self._force_fn.x.array.reshape(-1, 3)
        self.x = md.X.copy()
        self.v = np.zeros((n_nodes, 3))
        self.f_ext = np.zeros((n_nodes, 3))
        self.f_ext_prev = np.zeros((n_nodes, 3))
        self.reaction = np.zeros((n_nodes, 3))
        self.bc_mask = np.zeros((n_nodes, 3), dtype=np.bool_)
        self.bc_value = np.zeros((n_nodes, 3))
        for bc in model.bcs:
            for c in bc.components:
                self.bc_mask[bc.nodes, c] = True
        self.fe_points = np.arange(n_cells, dtype=np.int64)
        self.rk = None                      # RK / coupled point sets, installed by the method
        self._rk_events = []                # (time, RK point count) after each conversion
        self.t = 0.0
        self.step = 0
        self.dt_prev = 0.0
        self.energy = dict(internal=0.0, hourglass=0.0, bulk_viscosity=0.0, external_work=0.0, kinetic=0.0)
        self._parallel_csr = None
        self._fe_scratch = np.empty(hex_fe.SCRATCH_SIZE)   # SIMD batch scratch of the FE kernel
        self._set_initial_conditions()
        self._install_method()

    # ---- set-up -----------------------------------------------------------------------------
    def _set_initial_conditions(self):
        iv = self.model.initial_velocity
        if iv is not None:
            self.v[:] = iv(self.mesh.X) if callable(iv) else np.asarray(iv, float)[None, :]
        # Constrained dofs start at their prescribed value (an initial velocity may not violate a BC)
        self._apply_bc_values(0.0)
        self.v[self.bc_mask] = self.bc_value[self.bc_mask]

    def _install_method(self):
        """Choose which points are FE and which are RK / coupled (see fecrk.meshfree.coupling)."""
        self._rk_count = 0
        if self.options.method == "fe":
            return
        from fecrk.meshfree import coupling
        self.rk = coupling.install(self)
        self._rk_count = self.rk.global_count(self)

    def _materials(self):
        return (self.state.part, self.kinds, self.params, self.density)

    def _controls(self, dt):
        o = self.options
        return (dt, o.hourglass, o.bulk_quadratic, o.bulk_linear, o.check_corners)

    def _scatter(self, fn):
        if self.comm.size > 1:
            compat.scatter_reverse_add(fn.x)
            compat.scatter_forward(fn.x)

    def _internal_forces(self, dt):
        """f_int into self.force for all points; returns the 7-tuple of the kernels (global dt)."""
        geometry = (self.mesh.cells, self.x, self.v)
        state = self.state.kernel_tuple()
        mats = self._materials()
        ctrl = self._controls(dt)
        self.force[:] = 0.0
        if self.options.threads > 1:
            if self._parallel_csr is None:
                numba.set_num_threads(self.options.threads)
                self._parallel_csr = hex_fe.node_point_csr(self.mesh.cells, self.fe_points, self.mesh.num_nodes)
                self._blocks = np.zeros((self.mesh.num_cells, 8, 3))
                chunks = 4 * self.options.threads
                self._chunk_scratch = (np.empty((chunks, hex_fe.SCRATCH_SIZE)), np.empty((chunks, 7)))
            off, ent = self._parallel_csr
            scratch, chunk_out = self._chunk_scratch
            out = hex_fe.fe_forces_parallel(self.fe_points, geometry, state, mats, ctrl, self.force,
                                            self._blocks, off, ent, scratch.shape[0], scratch, chunk_out)
        else:
            o = self.options
            out = hex_fe.fe_forces_flat(self.fe_points, self.mesh.cells, self.x, self.v, *state, *mats, float(dt),
                                        float(o.hourglass), float(o.bulk_quadratic), float(o.bulk_linear),
                                        bool(o.check_corners), self.force, self._fe_scratch)
        if self.rk is not None and out[6] == hex_fe.FAIL_NONE:
            out = self.rk.add_forces(self, out, geometry, state, mats, ctrl)
        return out

    def _external_forces(self, t):
        self.f_ext[:] = 0.0
        g = np.asarray(self.model.body_force, float)
        if np.any(g != 0.0):
            self.f_ext += self._local_mass[:, None] * g[None, :]
        for load in self.model.pressures:
            xref = self.x if load.follower else self.mesh.X
            add_pressure_forces(load.quads, load.outward, xref, evaluate(load.pressure, t), self.f_ext)

    def _apply_bc_values(self, t):
        for bc in self.model.bcs:
            value = evaluate(bc.value, t)
            for c in bc.components:
                self.bc_value[bc.nodes, c] = value

    # ---- failure ------------------------------------------------------------------------------
    def _describe_point(self, p):
        imap = self.mesh.msh.topology.index_map(3)
        gid = int(imap.local_to_global(np.array([p], dtype=np.int32))[0])
        centre = self.x[self.mesh.cells[p]].mean(axis=0)
        return gid, centre

    def _global_check(self, dt_min, dt_point, fail_point, fail_code, dt_used=None):
        """One collective per step: the global stable dt and whether any rank failed."""
        local = np.array([-dt_min, float(fail_code)])
        if self.comm.size > 1:
            glob = np.empty(2)
            self.comm.Allreduce(local, glob, op=MPI.MAX)
        else:
            glob = local
        if glob[1] > 0:
            msg = None
            if fail_code:
                gid, c = self._describe_point(fail_point)
                msg = (f"cell {gid} at ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) m, t = {self.t:.6g} s: "
                       f"{FAIL_MESSAGES.get(fail_code, 'failure code %d' % fail_code)}")
            msgs = [m for m in self.comm.allgather(msg) if m]
            self._fail("; ".join(msgs))
        return -glob[0]

    def _fail(self, message):
        self._failure = message
        raise SolverFailure(message)

    # ---- energies and output -------------------------------------------------------------------
    def _global_energies(self, ke_local):
        e = self.energy
        local = np.array([ke_local, e["internal"], e["hourglass"], e["bulk_viscosity"], e["external_work"]])
        glob = np.empty_like(local)
        self.comm.Allreduce(local, glob, op=MPI.SUM)
        ke, ie, hg, bv, w = glob
        residual = ke + ie + hg + bv - w - self._e0
        # Normalise by the largest energy term seen so far, so start-up (all terms ~ 0) is not an alarm
        self._energy_scale = max(getattr(self, "_energy_scale", 0.0), ke, ie + hg + bv, abs(w))
        scale = self._energy_scale
        return dict(kinetic=ke, internal=ie, hourglass=hg, bulk_viscosity=bv, external_work=w,
                    energy_error=abs(residual) / scale if scale > 0.0 else 0.0)

    def run(self, restart_from: str = None) -> RunResult:
        """Integrate to ``t_end``; outputs are written as the run goes. Raises SolverFailure."""
        o = self.options
        if o.output_dir or o.progress_interval:
            from fecrk import io
        md = self.mesh
        comm = self.comm
        out = o.output_dir
        rank0 = comm.rank == 0
        if out and rank0:
            os.makedirs(out, exist_ok=True)
        comm.Barrier()
        # Mass (complete on owned and ghost copies) and the initial internal force
        self.state.volume0[:] = 0.0
        f0 = self._internal_forces(0.0)
        self.state.volume0[:] = self.state.volume
        mass = self._mass_fn.x.array.reshape(-1, 3)
        mass[:] = 0.0
        m_local = np.zeros(md.num_nodes)
        lumped_mass(md.cells, np.arange(md.num_cells, dtype=np.int64), self.state.volume, self.state.part,
                    self.density, m_local)
        self._local_mass = m_local
        mass[:, 0] = m_local
        self._scatter(self._mass_fn)
        self.mass = mass[:, 0].copy()
        if np.any(self.mass[: md.num_nodes_owned] <= 0):
            raise OptionError("some nodes have no mass (nodes not attached to any cell)")
        self._external_forces(0.0)
        loaded = bool(self.model.pressures) or bool(np.any(np.asarray(self.model.body_force, float) != 0.0))
        total_force(self.f_ext, self.force)
        self._scatter(self._force_fn)
        dt_stable = self._global_check(*f0[3:7])
        self._dt_stable = dt_stable
        self._dt_point = f0[4]
        own = slice(0, md.num_nodes_owned)
        self._e0 = comm.allreduce(0.5 * float(np.sum(self.mass[own, None] * self.v[own] ** 2)))  # initial KE
        columns = ENERGY_COLUMNS + [(name, unit) for name, unit, _ in self.probes]
        resume_time = None
        if restart_from:
            resume_time = self._restore(restart_from)
            dt_stable = self._dt_stable_restart
        history = io.History(os.path.join(out, "history.csv"), columns, comm, resume_time=resume_time) if out else None
        fields = None
        field_dt = o.t_end / 10 if o.field_interval is None else o.field_interval
        self._particles = None
        if out:
            fields = io.FieldOutput(md, os.path.join(out, "fields.xdmf"), self._cell_field_sizes())
            if self.rk is not None:
                self._particles = io.ParticleOutput(os.path.join(out, "particles.pvd"), comm)
        progress = io.Progress(comm, every_s=o.progress_interval) if o.progress_interval else None
        hist_dt = o.history_interval if o.history_interval is not None else o.t_end / 400
        next_hist = self.t
        next_field = self.t
        next_ckpt = self.t + o.checkpoint_interval if o.checkpoint_interval else np.inf
        dt_first = None
        wall0 = time.perf_counter()
        steps0 = self.step
        status = "completed"
        last = None
        try:
            while self.t < o.t_end * (1 - 1e-12) and self.step < o.max_steps:
                dt = o.dt_safety * dt_stable
                if o.dt_fixed is not None:
                    if o.dt_fixed > dt_stable:
                        self._fail(f"t = {self.t:.6g} s: dt_fixed = {o.dt_fixed:.4g} s exceeds the stable time step "
                                   f"{dt_stable:.4g} s (cell {self._dt_cell_text()}); lower dt_fixed")
                    dt = o.dt_fixed
                # No truncation of the last step: a constant dt keeps the energy balance exact (the run
                # ends at the first step at or past t_end, as LS-DYNA does)
                if dt_first is None:
                    dt_first = dt
                elif dt < o.dt_floor_ratio * dt_first:
                    self._fail(f"t = {self.t:.6g} s: time step collapsed to {dt:.3g} s (below {o.dt_floor_ratio:g} x "
                               f"the first step {dt_first:.3g} s) at cell {self._dt_cell_text()}")
                ke_n, dw_bc = self._advance_nodes(dt, self.x, self.v, self.reaction)
                self.energy["external_work"] += dw_bc
                # Energies are complete at time t^n here
                if self.t >= next_hist - 1e-15:
                    # The energy check runs whether or not a history file is written
                    last = self._write_history(history, ke_n, dt) if history is not None \
                        else self._global_energies(ke_n)
                    next_hist = self.t + hist_dt
                    self._check_energy(last)
                self.t += dt
                self.step += 1
                self.dt_prev = dt
                res = self._internal_forces(dt)
                self.energy["internal"] += res[0]
                self.energy["hourglass"] += res[1]
                self.energy["bulk_viscosity"] += res[2]
                self._dt_point = res[4]
                if loaded:          # else f_ext stays zero: skip three passes over the nodes
                    self.f_ext_prev[:] = self.f_ext
                    self._external_forces(self.t)
                    self.energy["external_work"] += work_increment(self.f_ext_prev, self.f_ext, self.v, dt)
                total_force(self.f_ext, self.force)
                self._scatter(self._force_fn)
                dt_stable = self._global_check(*res[3:7])
                self._dt_stable = dt_stable
                if self.rk is not None and self.rk.after_step(self):
                    self._rk_count = self.rk.global_count(self)
                    self._rk_events.append((self.t, self._rk_count))
                if fields is not None and self.t >= next_field - 1e-15:
                    self._write_fields(fields)
                    next_field = self.t + (field_dt if field_dt > 0 else np.inf)
                if self.t >= next_ckpt:
                    self._checkpoint()
                    next_ckpt = self.t + o.checkpoint_interval
                if progress is not None:
                    err = last["energy_error"] if last and self.step > 20 else None
                    progress.update(self.step, self.t, dt, o.t_end, err)
        except SolverFailure as exc:
            status = "failed"
            failure = str(exc)
        else:
            failure = None
        wall = time.perf_counter() - wall0
        # Final energies at t^N need v^{N+1/2}: take one node update on copies (state unchanged)
        ke_local, dw_bc = 0.0, 0.0
        if self.dt_prev > 0.0:
            ke_local, dw_bc = self._advance_nodes(self.dt_prev, self.x.copy(), self.v.copy(), self.reaction.copy())
        self.energy["external_work"] += dw_bc
        final = self._global_energies(ke_local)
        self.energy["external_work"] -= dw_bc
        if history is not None:
            self._write_history(history, ke_local, self.dt_prev, energies=final)
            history.close()
        if fields is not None:
            self._write_fields(fields)
            fields.close()
            if self._particles is not None:
                self._particles.close()
        if out and status == "completed":
            self._checkpoint()
        n_cells, n_nodes = md.global_counts()
        steps = self.step - steps0
        summary = dict(scene=self.scene, method=o.method, status=status, failure=failure, cells=n_cells,
                       nodes=n_nodes, ranks=comm.size, threads=o.threads, steps=self.step, wall_s=wall,
                       ns_per_element_cycle=(wall * 1e9 * comm.size / max(steps * n_cells, 1)),
                       energy_error=final["energy_error"], t_end=self.t, energies=final,
                       rk_points=0,
                       options={k: v for k, v in asdict(o).items()})
        summary.update(self._extra_summary())
        if out:
            io.write_summary(os.path.join(out, "summary.json"), summary, comm)
        if status == "failed":
            if rank0:
                print(f"fecrk: run stopped: {failure}", flush=True)
            raise SolverFailure(failure)
        return RunResult(summary=summary, output_dir=out, status=status)

    def _advance_nodes(self, dt, x, v, reaction):
        """v^{n+1/2}, x^{n+1} and reactions R^n in the given arrays; returns (KE^n, constraint work)."""
        # The first step treats the initial velocity as v^{-1/2}: a start from rest then balances exactly
        dt_avg = 0.5 * (self.dt_prev + dt) if self.step > 0 else dt
        self._apply_bc_values(self.t + 0.5 * dt)
        return update_nodes(x, v, self.force, self.mass, dt, dt_avg, self.dt_prev, self.bc_mask, self.bc_value,
                            reaction, self.mesh.num_nodes_owned)

    def _dt_cell_text(self):
        p = getattr(self, "_dt_point", -1)
        if p is None or p < 0:
            return "?"
        gid, c = self._describe_point(p)
        return f"{gid} at ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) m"

    def _check_energy(self, row):
        o = self.options
        if self.step > 20 and row["energy_error"] > o.energy_error_limit:
            self._fail(f"t = {self.t:.6g} s: energy error {row['energy_error']:.3g} exceeds energy_error_limit = "
                       f"{o.energy_error_limit:g} (unstable time integration? dt_safety = {o.dt_safety:g})")
        if not np.isfinite(row["kinetic"]):
            self._fail(f"t = {self.t:.6g} s: non-finite kinetic energy (the solution diverged)")

    def _write_history(self, history, ke_local, dt, energies=None):
        e = energies or self._global_energies(ke_local)
        row = [self.t, dt, e["kinetic"], e["internal"], e["hourglass"], e["bulk_viscosity"],
               e["external_work"], e["energy_error"], self._rk_count,
               self.rk.conversions if self.rk is not None else 0]
        row += [float(fn(self)) for _, _, fn in self.probes]
        history.write(row)
        return e

    def _cell_field_sizes(self):
        sizes = {"stress": 6, "coupling": 1, "triggered": 1}
        for name in self._history_names():
            sizes[name] = 1
        return sizes

    def _history_names(self):
        names = []
        for p in self.model.parts:
            for n in p.material.history_names:
                if n not in names:
                    names.append(n)
        return names

    def _write_fields(self, fields):
        if getattr(self, "_last_field_time", None) == self.t:
            return                      # XDMF refuses two writes at one time
        self._last_field_time = self.t
        cell_values = {"stress": self.state.stress, "coupling": self.state.coupling[:, None],
                       "triggered": self.state.triggered[:, None]}
        for name in self._history_names():
            cell_values[name] = self.state.history_column(name)[:, None]
        fields.write(self.t, {"displacement": self.x - self.mesh.X, "velocity": self.v}, cell_values)
        if self.rk is not None and self._particles is not None:
            md = self.mesh
            own = slice(0, md.num_nodes_owned)
            cls = self.rk.node_classes(self)[own]
            keep = cls > 0
            if self.comm.allreduce(int(keep.sum())) > 0:
                self._particles.write(self.t, self.x[own][keep], md.global_nodes[own][keep],
                                      {"velocity": self.v[own][keep], "displacement": (self.x - md.X)[own][keep],
                                       "node_class": cls[keep].astype(np.float64)})

    def _extra_summary(self):
        if self.rk is None:
            return {}
        out = self.rk.summary(self)
        out["conversion_events"] = self._rk_events
        return out

    # ---- checkpoints ----------------------------------------------------------------------------
    def _checkpoint_arrays(self):
        arrays = dict(x=self.x, v=self.v, reaction=self.reaction, f_ext=self.f_ext, force=self.force)
        arrays.update({"state_" + k: v for k, v in self.state.arrays().items()})
        return arrays

    def _checkpoint(self):
        from fecrk import io
        if not self.options.output_dir:
            return
        meta = dict(dt_prev=self.dt_prev, energy=self.energy, e0=self._e0, scene=self.scene,
                    dt_stable=self._dt_stable)
        io.save_checkpoint(os.path.join(self.options.output_dir, "checkpoint"), self.comm, self.step, self.t,
                           self._checkpoint_arrays(), meta)

    def _restore(self, directory):
        from fecrk import io
        step, t, arrays, meta = io.load_checkpoint(directory, self.comm)
        self.x[:] = arrays["x"]
        self.v[:] = arrays["v"]
        self.reaction[:] = arrays["reaction"]
        self.f_ext[:] = arrays["f_ext"]
        self.force[:] = arrays["force"]
        self._dt_stable_restart = float(meta["dt_stable"])
        self.state.restore({k[6:]: v for k, v in arrays.items() if k.startswith("state_")})
        self.step, self.t = int(step), float(t)
        self.dt_prev = float(meta["dt_prev"])
        self.energy.update(meta["energy"])
        self._e0 = float(meta["e0"])
        if self.rk is not None:
            self.rk.after_restore(self)
        return self.t

