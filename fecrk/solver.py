"""Central-difference explicit solver (Fig. 4 of the paper): it integrates nodes and asks its contributors.

One step n -> n+1 (lumped mass M, variable dt):
``v^{n+1/2} = v^{n-1/2} + dt_avg M^-1 (f_ext^n - f_int^n)``, velocity constraints imposed on
``v^{n+1/2}`` (their reactions recorded), ``x^{n+1} = x^n + dt v^{n+1/2}``; then every force
contributor (:mod:`fecrk.contributors`: element families, loads, contact) adds its forces for
``x^{n+1}, v^{n+1/2}``, its energy increments and its stable time step; the node forces are completed
across ranks by one reverse (add) and one forward scatter, so owned and ghost copies update
identically; one collective per step gives the global stable dt and any failure; then each
contributor may act after the step (conversion, contact search).

Energies (J) are all taken at integer times (:mod:`fecrk.energy`): kinetic as ``v^{n-1/2} . M
v^{n+1/2} / 2`` (the form that central differences conserve exactly together with the strain energy
in linear elasticity), the contributors' terms, and the work of external loads and of constraint
reactions (trapezoidal in force).
"""
from __future__ import annotations

import math
import os
import signal
import time
from dataclasses import asdict, dataclass

import numba
import numpy as np
from mpi4py import MPI

from fecrk import exact_sum, registry
from fecrk.contributors import ForceContributor, Nodes
from fecrk.energy import EnergyLedger
from fecrk.loads import evaluate
from fecrk.model import Model
from fecrk.options import METHODS, OptionError, SolverOptions, restart_problem  # noqa: F401  (declared once)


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
def total_force(f_ext, force):
    """force <- f_ext - f_int in place; the input ``force`` holds f_int (plain accumulators, or exact
    ones bin by bin: the bins' grids make each difference exact)."""
    for n in range(force.shape[0]):
        for i in range(force.shape[1]):
            force[n, i] = f_ext[n, i] - force[n, i]


@numba.njit(cache=True)
def power(f, v):
    """``f . v`` over all local entries (W): the trapezoidal work of a step, ``0.5 (f^n + f^{n+1}) .
    v^{n+1/2} dt``, is two such sums with the same mid-step velocity, so f^n need not be kept."""
    p = 0.0
    for n in range(v.shape[0]):
        for i in range(3):
            p += f[n, i] * v[n, i]
    return p



#: Version of the checkpoint layout (arrays named by contributor); older checkpoints are refused.
#: 3: the K&C history gained ``crack_opening`` (its point state is 9 values wide)
CHECKPOINT_LAYOUT = 3


#: How a run that returns ended: it reached t_end, the step cap stopped it first, or SIGINT/SIGTERM stopped it
#: at the end of a step (a failed run raises SolverFailure after writing its summary with status "failed")
RUN_STATUSES = ("completed", "max_steps", "interrupted")

#: Signals that stop a run cleanly at the end of the current step (checkpoint, summary "interrupted")
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: Hourglass energy above this share of the internal energy is flagged in the summary's ``warnings``
#: (the rule of thumb LS-DYNA users apply to glstat: hourglass energy under 10 % of the internal energy)
HOURGLASS_WARNING_RATIO = 0.1


#: The hourglass share's peak is followed once the internal energy passes this fraction of the run's energy
#: scale (before that the ratio of two small numbers is noise)
HOURGLASS_PEAK_FLOOR = 0.01
#: Energies that cannot be negative: the internal energy of a material that starts unstressed, and the
#: bulk viscosity's and friction's dissipation (q opposes the volume rate, friction the slip)
NON_NEGATIVE_ENERGIES = ("internal", "bulk_viscosity", "friction")


def energy_warnings(energies: dict, peak: tuple = None) -> tuple:
    """(hourglass energy / internal energy or None, list of warnings) for a run's final energies (J): the
    hourglass share above :data:`HOURGLASS_WARNING_RATIO` at the end, or at its ``peak`` = (ratio, time (s))
    during the run when only that passed it, and any of :data:`NON_NEGATIVE_ENERGIES` below -1e-6 of the
    largest term (cells that tangled without stopping the run)."""
    warnings = []
    scale = max([abs(v) for k, v in energies.items() if k != "energy_error"] or [0.0])
    for name in NON_NEGATIVE_ENERGIES:
        value = energies.get(name, 0.0)
        if value < -1e-6 * scale:
            warnings.append(f"{name} energy is negative ({value:.4g} J), which the mechanics cannot give: cells "
                            "tangled or inverted between checks; the result is not to be trusted")
    internal, hourglass = energies.get("internal", 0.0), energies.get("hourglass", 0.0)
    if not internal > 0.0:
        return None, warnings
    ratio = hourglass / internal
    if ratio > HOURGLASS_WARNING_RATIO:
        warnings.append(f"hourglass energy {hourglass:.4g} J is {ratio:.0%} of the internal energy (above "
                        f"{HOURGLASS_WARNING_RATIO:.0%}): the deformation leans on the hourglass control; refine "
                        "the mesh, or check the result against another hourglass_form or coefficient")
    elif peak is not None and peak[0] > HOURGLASS_WARNING_RATIO:
        warnings.append(f"hourglass energy peaked at {peak[0]:.0%} of the internal energy at t = {peak[1]:.4g} s "
                        f"(above {HOURGLASS_WARNING_RATIO:.0%}; {ratio:.0%} at the end: the stiffness form gave "
                        "it back): the deformation leaned on the hourglass control then; refine the mesh, or "
                        "check the result against another hourglass_form or coefficient")
    return ratio, warnings


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


@dataclass
class RunResult:
    summary: dict
    output_dir: str = None
    status: str = "completed"


class ExplicitSolver:
    """Explicit dynamics of a :class:`fecrk.model.Model`.

    Args:
        model: mesh, parts, constraints, loads (and any extra contributors).
        options: :class:`SolverOptions` (validated here).
        scene: name written to the outputs.
        probes: extra history columns as (name, unit, callable(solver) -> float); the callable is
            called on every rank and must return the global value (use ``solver.comm``).

    Attributes:
        nodes: the node arrays (:class:`fecrk.contributors.Nodes`); ``x``, ``v`` and ``mass`` are
            short for ``nodes.x``, ``nodes.v``, ``nodes.mass``.
        force: (n, 3) the nodal force ``f_ext - f_int`` of the last step (N), complete on every copy.
        reaction: (n, 3) constraint reactions of the last node update (N).
        contributors: the force contributors, in the order they are asked.
        state: the Gauss-point store of the model's (hexahedral) parts.
        ledger: the energy terms (:class:`fecrk.energy.EnergyLedger`).
    """

    def __init__(self, model: Model, options: SolverOptions, scene: str = "custom", probes=(), config: dict = None):
        options.validate()
        if not model.parts:
            raise OptionError("the model has no parts: add_part(name, material) first")
        self.model = model
        self.options = options
        self.scene = scene
        #: the scene configuration, stored in checkpoints and compared on restart (None: the options only)
        self.config = config
        self.probes = list(probes)
        self.mesh = model.mesh
        self.comm = self.mesh.comm
        n_nodes = self.mesh.num_nodes
        self.nodes = Nodes(self.mesh)
        # f_int accumulates in the scatter buffer, which then holds f_ext - f_int (one scatter a step);
        # with reproducible sums in bins (fecrk.exact_sum), whose completed sums make ``force``
        self._force = self.mesh.node_vector("force")
        self.force = self._force.array
        self._exact = bool(options.reproducible_sums)
        if self._exact:
            self._bins = self.mesh.node_vector("force-bins", 3 * exact_sum.BINS)
            self.nodes.f_int = self._bins.array
            self.nodes.f_ext = exact_sum.accumulator(n_nodes, 3, True)
            self.nodes.f_ext_total = np.zeros((n_nodes, 3))
        else:
            self.nodes.f_int = self.force
            self.nodes.f_ext_total = self.nodes.f_ext
        self.f_ext = self.nodes.f_ext_total
        self.reaction = self.nodes.reaction
        self.bc_mask = np.zeros((n_nodes, 3), dtype=np.bool_)
        self.bc_value = np.zeros((n_nodes, 3))
        for bc in model.bcs:
            for c in bc.components:
                self.bc_mask[bc.nodes, c] = True
        self.ledger = EnergyLedger()
        self.contributors = registry.build(model, options) + list(model.contributors)
        names = [c.name for c in self.contributors]
        if len(set(names)) != len(names):
            raise OptionError(f"contributor names must be unique; got {names}")
        for c in self.contributors:
            c.setup(self.nodes, self.ledger)
        self._internal = [c for c in self.contributors if c.side == "internal"]
        self._external = [c for c in self.contributors if c.side == "external"]
        # only the contributors that act after a step are asked (a call costs a microsecond a step)
        self._acting = [c for c in self.contributors if type(c).after_step is not ForceContributor.after_step]
        self._work = self.ledger.index("external_work")
        self.state = self.contributor("hex-fe").state
        self.step = 0
        self.dt_prev = 0.0
        self._dt_owner, self._dt_place = None, -1
        # the per-step checks: energy balance pieces of this rank at t^n, sent in the per-step collective
        sides = self.ledger.sides
        self._held_idx = [k for k in range(1, len(sides)) if sides[k] != "work"]
        self._work_idx = [k for k in range(1, len(sides)) if sides[k] == "work"]
        self._send = np.zeros(6)
        self._recv = np.zeros((self.comm.size, 6))
        self._check_scale = 0.0
        self._hourglass_peak = (0.0, 0.0)      # largest hourglass / internal energy seen, and its time (s)
        self._energy_error = 0.0
        self._signal = 0
        self._dt_first = None
        self._next = None
        self._next_times = (0.0, 0.0, np.inf)
        self._stop = 0
        self._energy_parts = (0.0, 0.0, 0.0)
        self._set_initial_conditions()

    # ---- the node arrays ------------------------------------------------------------------------
    @property
    def x(self):
        return self.nodes.x

    @property
    def v(self):
        return self.nodes.v

    @property
    def mass(self):
        return self.nodes.mass

    @property
    def t(self):
        return self.nodes.t

    @t.setter
    def t(self, value):
        self.nodes.t = value

    def contributor(self, name: str):
        """The contributor called ``name``, or None."""
        for c in self.contributors:
            if c.name == name:
                return c
        return None

    # ---- set-up -----------------------------------------------------------------------------
    def _set_initial_conditions(self):
        iv = self.model.initial_velocity
        if iv is not None:
            self.v[:] = iv(self.mesh.X) if callable(iv) else np.asarray(iv, float)[None, :]
        # Constrained dofs start at their prescribed value (an initial velocity may not violate a BC)
        self._apply_bc_values(0.0)
        self.v[self.bc_mask] = self.bc_value[self.bc_mask]

    def _apply_bc_values(self, t):
        for bc in self.model.bcs:
            value = evaluate(bc.value, t)
            for c in bc.components:
                self.bc_value[bc.nodes, c] = value

    # ---- one step's forces ------------------------------------------------------------------------
    def internal_forces(self, dt: float) -> tuple:
        """f_int of every internal contributor into ``force`` (zeroed first) for the current x and v.

        Energy increments go to ``ledger.step``. Returns (dt_stable, owner, place, fail_owner,
        fail_code, fail_place) of this rank: the smallest stable step and the contributor and place
        that set it, and the first failure (contributors after a failed one are not asked).
        """
        self.nodes.f_int[:] = 0.0
        self.nodes.dt = dt
        dt_min, owner, place = np.inf, None, -1
        for c in self._internal:
            r = c.forces(dt)
            if r[0] < dt_min:
                dt_min, owner, place = r[0], c, r[1]
            if r[2] != 0:
                return dt_min, owner, place, c, r[2], r[3]
        return dt_min, owner, place, None, 0, -1

    def _external_forces(self):
        """f_ext of every external contributor at time t (zeroed first)."""
        self.nodes.f_ext[:] = 0.0
        for c in self._external:
            c.forces(self.nodes.dt)
        if self._exact:
            exact_sum.combine(self.nodes.f_ext, 3, self.f_ext, self.f_ext.shape[0])

    def _complete_force(self):
        """``force`` <- f_ext - f_int summed over all ranks, on every copy of a node (two scatters)."""
        nodes = self.nodes
        if not self._exact:
            total_force(nodes.f_ext, self.force)
            self._force.complete()
            return
        total_force(nodes.f_ext, nodes.f_int)
        self._bins.add_ghosts_to_owners()
        exact_sum.combine(nodes.f_int, 3, self.force, self.mesh.num_nodes_owned)
        self._force.copy_owners_to_ghosts()

    def _global_check(self, local, energies=(0.0, 0.0, 0.0)) -> float:
        """One collective per step: the global stable dt, whether any rank failed, whether a stop signal
        arrived on any rank (``self._stop``) and the energy balance at t^n (``self._energy_error``), from
        this rank's ``energies`` = (kinetic, stored + dissipated, work) (J). Scalars only; one Allgather
        of six numbers per rank under MPI, summed in rank order (the same answer on every rank)."""
        dt_min, owner, place, fail_owner, fail_code, fail_place = local
        self._dt_owner, self._dt_place = owner, place
        self.nodes.dt_owner = owner.name if owner is not None else None
        send = self._send
        send[0] = dt_min
        send[1] = fail_code
        send[2] = self._signal
        send[3] = energies[0]
        send[4] = energies[1]
        send[5] = energies[2]
        if self.comm.size > 1:
            recv = self._recv
            self.comm.Allgather(send, recv)
            g_dt, g_fail, g_sig, ke, held, work = recv[0]
            for r in range(1, recv.shape[0]):
                row = recv[r]
                g_dt = min(g_dt, row[0])
                g_fail = max(g_fail, row[1])
                g_sig = max(g_sig, row[2])
                ke += row[3]
                held += row[4]
                work += row[5]
        else:
            g_dt, g_fail, g_sig, ke, held, work = send
        self._stop = int(g_sig)
        residual = ke + held - work - self.ledger.initial_kinetic
        self._check_scale = max(self._check_scale, ke, held, abs(work))
        self._energy_error = abs(residual) / self._check_scale if self._check_scale > 0.0 else 0.0
        if not math.isfinite(residual):
            self._energy_error = math.inf
        self._energy_parts = (ke, held, work)
        if g_fail > 0:
            msg = None
            if fail_code:
                msg = (f"{fail_owner.describe(fail_place)}, t = {self.t:.6g} s: "
                       f"{fail_owner.failure_message(fail_code)}")
            msgs = [m for m in self.comm.allgather(msg) if m]
            raise SolverFailure("; ".join(msgs))
        return g_dt

    def _local_energies(self, ke_n):
        """(kinetic, stored + dissipated, work) of this rank at t^n (J), from the ledger totals (scalars)."""
        totals = self.ledger.totals
        held = 0.0
        for k in self._held_idx:
            held += totals[k]
        work = 0.0
        for k in self._work_idx:
            work += totals[k]
        return ke_n, held, work

    def _check_step(self, t_n, step_n):
        """The per-step checks of the energy balance at t^n (after the collective): non-finite values and
        the energy-error limit (after the first 20 steps, whose energy scale is still small; a shorter run
        is checked at its end, in run())."""
        o = self.options
        err = self._energy_error
        if not math.isfinite(err):
            ke, held, work = self._energy_parts
            raise SolverFailure(f"t = {t_n:.6g} s, step {step_n}: non-finite energy (kinetic {ke:.3g} J, "
                                f"stored + dissipated {held:.3g} J, work {work:.3g} J): the solution diverged")
        if step_n > 20 and err > o.energy_error_limit:
            raise SolverFailure(f"t = {t_n:.6g} s, step {step_n}: energy error {err:.3g} exceeds "
                                f"energy_error_limit = {o.energy_error_limit:g} (unstable time integration? "
                                f"dt_safety = {o.dt_safety:g})")

    def _check_dt(self, dt_stable):
        """The stable step must be a positive finite number (zero or infinite wave speeds say so here)."""
        if 0.0 < dt_stable < math.inf:
            return
        if dt_stable == math.inf:
            cause = ("no element limits the time step: the wave speed is zero or below the float range "
                     "(check density and youngs_modulus)")
        elif dt_stable == 0.0:
            cause = (f"it underflowed to 0 at {self._dt_place_text()}: the wave speed overflows the float "
                     "range (check density and youngs_modulus)")
        else:
            cause = f"at {self._dt_place_text()} (check density, youngs_modulus and the geometry)"
        raise SolverFailure(f"t = {self.t:.6g} s, step {self.step}: the stable time step is dt = {dt_stable:g} s; "
                            f"{cause}")

    def _on_signal(self, signum, frame):
        if self._signal:                    # a second signal: stop now (the first one asked nicely)
            raise KeyboardInterrupt
        self._signal = int(signum)

    def _dt_place_text(self):
        if self._dt_owner is None or self._dt_place < 0:
            return "?"
        return self._dt_owner.describe(self._dt_place)

    # ---- the run ----------------------------------------------------------------------------------
    def run(self, restart_from: str = None, on_start=None) -> RunResult:
        """Integrate to ``t_end``; outputs are written as the run goes. Raises SolverFailure.

        ``restart_from``: a checkpoint directory to continue (refused with CheckpointError or OptionError,
        before anything is written, if it does not fit this run). ``on_start``: called on every rank once
        the input is accepted, before the first output is written (the CLI clears a reused folder there).
        SIGINT and SIGTERM stop the run at the end of the current step (status "interrupted", checkpoint
        written); a second signal raises KeyboardInterrupt.
        """
        o = self.options
        if o.output_dir or o.progress_interval:
            from fecrk import io
        md = self.mesh
        comm = self.comm
        out = o.output_dir
        rank0 = comm.rank == 0
        ledger = self.ledger
        # The initial force evaluation (dt = 0: geometry, volumes, stable step), then the mass
        for c in self.contributors:
            c.start()
        ledger.begin_step()
        first = self.internal_forces(0.0)
        # the local contributions live for the set-up only
        mass_local = self.nodes.mass_local = exact_sum.accumulator(md.num_nodes, 1, self._exact)
        for c in self.contributors:
            c.add_mass(mass_local)
        self.nodes.mass_local = None
        mass_vector = md.node_vector("mass", mass_local.shape[1])
        mass_vector.array[:] = mass_local
        del mass_local
        mass_vector.complete()
        self.nodes.mass[:] = exact_sum.totals(mass_vector.array, 1)[:, 0]
        if np.any(self.mass[: md.num_nodes_owned] <= 0):
            raise OptionError("some nodes have no mass (nodes not attached to any cell)")
        self._external_forces()
        self._complete_force()
        dt_stable = self._global_check(first)
        self._dt_stable = dt_stable
        own = slice(0, md.num_nodes_owned)
        ledger.initial_kinetic = comm.allreduce(0.5 * float(np.sum(self.mass[own, None] * self.v[own] ** 2)))
        columns = [("time", "s"), ("dt", "s")] + ledger.columns()
        self._columns = [col for c in self.contributors for col in c.history_columns()]
        columns += [(name, unit) for name, unit, _ in self._columns]
        columns += [(name, unit) for name, unit, _ in self.probes]
        resume_time = None
        if restart_from:
            resume_time, dt_stable = self._restore(restart_from)
        if on_start is not None:
            on_start()
        if out and rank0:
            os.makedirs(out, exist_ok=True)
        comm.Barrier()
        history = io.History(os.path.join(out, "history.csv"), columns, comm, resume_time=resume_time) if out else None
        fields = None
        field_dt = o.t_end / 10 if o.field_interval is None else o.field_interval
        if out:
            fields = io.FieldOutput(md, os.path.join(out, "fields.xdmf"),
                                    {name: a.shape[1] for name, a in self._cell_fields().items()},
                                    resume=resume_time is not None)
            for c in self.contributors:
                c.open_output(out)
        progress = io.Progress(comm, every_s=o.progress_interval) if o.progress_interval else None
        hist_dt = o.history_interval if o.history_interval is not None else o.t_end / 400
        ckpt_dt = o.t_end / 10 if o.checkpoint_interval is None else o.checkpoint_interval
        next_hist = self.t
        next_field = self.t
        next_ckpt = self.t + ckpt_dt if ckpt_dt > 0 else np.inf
        if self._next is not None:          # a restart continues the output time grids of the run
            next_hist, next_field, next_ckpt = self._next
            if ckpt_dt <= 0:
                next_ckpt = np.inf
        self._next_times = (next_hist, next_field, next_ckpt)
        wall0 = time.perf_counter()
        steps0 = self.step
        status = "completed"
        last = None
        loaded = bool(self._external)
        work = self._work
        dt = o.dt_safety * dt_stable
        handlers = {}
        self._signal = 0
        self._stop = 0
        try:
            import threading
            if threading.current_thread() is threading.main_thread():
                for sig in STOP_SIGNALS:
                    handlers[sig] = signal.signal(sig, self._on_signal)
            while self.t < o.t_end * (1 - 1e-12) and self.step < o.max_steps:
                self._check_dt(dt_stable)
                dt = o.dt_safety * dt_stable
                if o.dt_fixed is not None:
                    if o.dt_fixed > dt_stable:
                        raise SolverFailure(f"t = {self.t:.6g} s: dt_fixed = {o.dt_fixed:.4g} s exceeds the stable "
                                            f"time step {dt_stable:.4g} s ({self._dt_place_text()}); lower dt_fixed")
                    dt = o.dt_fixed
                # No truncation of the last step: a constant dt keeps the energy balance exact (the run
                # ends at the first step at or past t_end, as LS-DYNA does)
                if self._dt_first is None:
                    self._dt_first = dt
                elif dt < o.dt_floor_ratio * self._dt_first:
                    raise SolverFailure(f"t = {self.t:.6g} s: time step collapsed to {dt:.3g} s (below "
                                        f"{o.dt_floor_ratio:g} x the first step {self._dt_first:.3g} s) at "
                                        f"{self._dt_place_text()}")
                ke_n, dw_bc = self._advance_nodes(dt, self.x, self.v, self.reaction)
                ledger.totals[work] += dw_bc
                # Energies are complete at time t^n here; they are checked in the step's collective below
                energies = self._local_energies(ke_n)
                t_n, step_n = self.t, self.step
                if self.t >= next_hist - 1e-15:
                    last = self._write_history(history, ke_n, dt) if history is not None \
                        else ledger.global_values(ke_n, comm)
                    self._note_hourglass(last)
                    next_hist = self.t + hist_dt
                self.t += dt
                self.step += 1
                self.dt_prev = dt
                ledger.begin_step()
                res = self.internal_forces(dt)
                if loaded:          # else f_ext stays zero: skip the passes over the nodes
                    power_old = power(self.f_ext, self.v)          # f_ext^n . v^{n+1/2}
                    self._external_forces()
                    ledger.step[work] += 0.5 * (power_old + power(self.f_ext, self.v)) * dt
                ledger.commit()
                self._complete_force()
                dt_stable = self._global_check(res, energies)
                self._dt_stable = dt_stable
                self._check_step(t_n, step_n)
                for c in self._acting:
                    try:
                        c.after_step()
                    except ValueError as exc:    # e.g. RK tables of newly converted points cannot be built
                        raise SolverFailure(f"t = {self.t:.6g} s: {c.name} after step {self.step}: {exc}") from exc
                if fields is not None and self.t >= next_field - 1e-15:
                    self._write_fields(fields)
                    next_field = self.t + (field_dt if field_dt > 0 else np.inf)
                self._next_times = (next_hist, next_field, next_ckpt)
                if self.t >= next_ckpt:
                    next_ckpt = self.t + ckpt_dt
                    self._next_times = (next_hist, next_field, next_ckpt)
                    self._checkpoint()
                if progress is not None:
                    err = last["energy_error"] if last and self.step > 20 else None
                    progress.update(self.step, self.t, dt, o.t_end, err)
                if self._stop:
                    break
        except SolverFailure as exc:
            status = "failed"
            failure = str(exc)
            if o.dt_safety > 1.0 and o.dt_fixed is None:
                failure += (f" (cause: dt_safety = {o.dt_safety:g} > 1: every step is {o.dt_safety:g} x the stable "
                            f"time step {dt_stable:.4g} s set by {self._dt_place_text()}, and central differences "
                            "are unstable above it)")
        else:
            failure = None
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
        stop_reason = failure
        if status == "completed" and self.t < o.t_end * (1 - 1e-12):
            if self._stop:
                status = "interrupted"
                name = _signal_name(self._stop)
                stop_reason = (f"{name} received: stopped at the end of step {self.step}, t = {self.t:.6g} s, "
                               f"before t_end = {o.t_end:.6g} s")
            else:
                # the step cap ended the run (benchmarks do this on purpose): say so, do not raise
                status = "max_steps"
                stop_reason = (f"max_steps = {o.max_steps} reached at t = {self.t:.6g} s, "
                               f"before t_end = {o.t_end:.6g} s")
        wall = time.perf_counter() - wall0
        # Final energies at t^N need v^{N+1/2}: take one node update on copies (state unchanged)
        ke_local, dw_bc = 0.0, 0.0
        if self.dt_prev > 0.0:
            ke_local, dw_bc = self._advance_nodes(self.dt_prev, self.x.copy(), self.v.copy(), self.reaction.copy())
        ledger.totals[work] += dw_bc
        final = ledger.global_values(ke_local, comm)
        if (status == "completed" and self.step <= 20 and math.isfinite(final["energy_error"])
                and final["energy_error"] > o.energy_error_limit):
            # a run too short for the per-step check (it starts after step 20) is checked at its end
            status = "failed"
            failure = (f"t = {self.t:.6g} s, step {self.step}: energy error {final['energy_error']:.3g} exceeds "
                       f"energy_error_limit = {o.energy_error_limit:g} at the end of the run")
            if o.dt_safety > 1.0 and o.dt_fixed is None:
                failure += (f" (cause: dt_safety = {o.dt_safety:g} > 1: every step is {o.dt_safety:g} x the "
                            "stable time step, and central differences are unstable above it)")
            stop_reason = failure
        if history is not None:
            self._write_history(history, ke_local, self.dt_prev, energies=final)
            history.close()
        ledger.totals[work] -= dw_bc
        if fields is not None:
            self._write_fields(fields)
            fields.close()
            for c in self.contributors:
                c.close_output()
        if out and status in ("completed", "max_steps", "interrupted"):
            self._checkpoint()
        n_cells, n_nodes = md.global_counts()
        steps = self.step - steps0
        summary = dict(scene=self.scene, method=o.method, status=status, failure=failure, stop_reason=stop_reason,
                       cells=n_cells,
                       nodes=n_nodes, ranks=comm.size, threads=o.threads, steps=self.step, wall_s=wall,
                       ns_per_element_cycle=(wall * 1e9 * comm.size / max(steps * n_cells, 1)),
                       energy_error=final["energy_error"], t_end=self.t, energies=final,
                       options={k: v for k, v in asdict(o).items()})
        if status == "interrupted":
            summary["signal"] = _signal_name(self._stop)
        self._note_hourglass(final)
        summary["hourglass_ratio"], summary["warnings"] = energy_warnings(final, self._hourglass_peak)
        summary["hourglass_ratio_peak"], summary["hourglass_ratio_peak_time_s"] = self._hourglass_peak
        for c in self.contributors:
            summary.update(c.summary())
        for c in self.contributors:
            c.finish()
        if out:
            io.write_summary(os.path.join(out, "summary.json"), summary, comm)
        if rank0 and o.progress_interval:
            for message in summary["warnings"]:
                print(f"fecrk: warning: {message}", flush=True)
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

    # ---- outputs ----------------------------------------------------------------------------------
    def _write_history(self, history, ke_local, dt, energies=None):
        e = energies or self.ledger.global_values(ke_local, self.comm)
        row = [self.t, dt] + [e[name] for name in self.ledger.names] + [e["energy_error"]]
        row += [float(fn()) for _, _, fn in self._columns]
        row += [float(fn(self)) for _, _, fn in self.probes]
        history.write(row)
        return e

    def _cell_fields(self) -> dict:
        fields = {}
        for c in self.contributors:
            fields.update(c.cell_fields())
        return fields

    def _write_fields(self, fields):
        if getattr(self, "_last_field_time", None) == self.t:
            return                      # XDMF refuses two writes at one time
        self._last_field_time = self.t
        fields.write(self.t, {"displacement": self.x - self.mesh.X, "velocity": self.v}, self._cell_fields())
        for c in self.contributors:
            c.write_output(self.t)

    # ---- checkpoints ----------------------------------------------------------------------------
    def _checkpoint(self):
        from fecrk import io
        if not self.options.output_dir:
            return
        arrays = dict(x=self.x, v=self.v, reaction=self.reaction, f_ext=self.f_ext, force=self.force)
        # the energy totals are this rank's (the JSON metadata is rank 0's only)
        arrays["ledger.totals"] = np.array(self.ledger.totals, dtype=float)
        contributors = {}
        for c in self.contributors:
            c_arrays, c_meta = c.checkpoint()
            arrays.update({f"{c.name}.{k}": a for k, a in c_arrays.items()})
            contributors[c.name] = c_meta
        next_hist, next_field, next_ckpt = self._next_times
        meta = dict(layout=CHECKPOINT_LAYOUT, dt_prev=self.dt_prev, dt_stable=self._dt_stable,
                    scene=self.scene, config=self.config, options=self._restart_options(),
                    ledger=self.ledger.state(), contributors=contributors,
                    next_times=[float(next_hist), float(next_field), float(next_ckpt)],
                    dt_first=self._dt_first, check_scale=self._check_scale,
                    hourglass_peak=[float(v) for v in self._hourglass_peak])
        io.save_checkpoint(os.path.join(self.options.output_dir, "checkpoint"), self.comm, self.step, self.t,
                           arrays, meta)

    def _restart_options(self) -> dict:
        return {k: v for k, v in asdict(self.options).items() if k != "output_dir"}

    def check_restart(self, meta: dict, t: float, directory) -> None:
        """Refuse (one line) a checkpoint that this run cannot continue: another scene, another value of a
        field that may not change on restart, or a t_end not after the checkpoint time."""
        from fecrk import io
        problem = restart_problem(meta, self.scene, self.config, self._restart_options())
        if problem:
            raise io.CheckpointError(f"cannot restart from {directory}: {problem}")
        if self.options.t_end <= t * (1 + 1e-12):
            raise OptionError(f"t_end = {self.options.t_end:.6g} s is not after the time of the checkpoint in "
                              f"{directory} ({t:.6g} s): give a later t_end to continue the run")

    def _restore(self, directory):
        """Continue from a checkpoint; returns (its time, the stable step it recorded)."""
        from fecrk import io
        step, t, arrays, meta = io.load_checkpoint(directory, self.comm)
        if meta.get("layout") != CHECKPOINT_LAYOUT:
            raise io.CheckpointError(f"checkpoint {directory} was written by an older fecrk (layout "
                                     f"{meta.get('layout', 1)}; this fecrk reads layout {CHECKPOINT_LAYOUT}): "
                                     "rerun from the start")
        self.check_restart(meta, t, directory)
        bad = [k for k in ("x", "v", "reaction", "f_ext", "force")
               if k not in arrays or arrays[k].shape != getattr(self, k).shape]
        bad = self.comm.allreduce(len(bad))
        if bad:
            raise io.CheckpointError(f"cannot restart from {directory}: its node arrays do not fit this mesh "
                                     f"({self.x.shape[0]} local nodes on rank {self.comm.rank})")
        self.x[:] = arrays["x"]
        self.v[:] = arrays["v"]
        self.reaction[:] = arrays["reaction"]
        self.f_ext[:] = arrays["f_ext"]
        self.force[:] = arrays["force"]
        self.step, self.t = int(step), float(t)
        self.dt_prev = float(meta["dt_prev"])
        ledger_state = dict(meta["ledger"])
        if "ledger.totals" in arrays:          # this rank's totals (older checkpoints: rank 0's, wrong under MPI)
            ledger_state["totals"] = arrays["ledger.totals"].tolist()
        self.ledger.restore(ledger_state)
        for c in self.contributors:
            prefix = c.name + "."
            c.restore({k[len(prefix):]: a for k, a in arrays.items() if k.startswith(prefix)},
                      meta["contributors"].get(c.name, {}))
        self._dt_stable = float(meta["dt_stable"])
        if meta.get("next_times"):
            self._next = tuple(float(x) for x in meta["next_times"])
        if meta.get("dt_first") is not None:
            self._dt_first = float(meta["dt_first"])
        self._check_scale = float(meta.get("check_scale", 0.0))
        self._hourglass_peak = tuple(float(v) for v in meta.get("hourglass_peak", (0.0, 0.0)))
        return self.t, self._dt_stable

    def _note_hourglass(self, energies: dict) -> None:
        """Follow the peak of hourglass / internal energy over the run (global energies at a history time):
        the stiffness form gives stored hourglass energy back, so the end value can hide a run that leaned on
        it (LS-DYNA users read the glstat curves, not the last row)."""
        internal, hourglass = energies.get("internal", 0.0), energies.get("hourglass", 0.0)
        if internal > 0.0 and internal >= HOURGLASS_PEAK_FLOOR * self._check_scale:
            ratio = hourglass / internal
            if ratio > self._hourglass_peak[0]:
                self._hourglass_peak = (ratio, float(self.t))
