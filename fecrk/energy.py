"""The energy ledger: named energy terms that force contributors and the node update add to.

Every term has a side in the balance. ``kinetic`` is the kinetic energy (computed by the node
update, not accumulated); ``stored`` and ``dissipated`` terms are energies that the solution holds
or has lost (internal, hourglass, bulk viscosity, contact, friction, spent points); ``work`` terms
are work done on the model from outside (loads and constraint reactions). The balance is

    E_error = |KE + sum(stored) + sum(dissipated) - sum(work) - KE_0| / scale,

with ``scale`` the largest of KE, sum(stored + dissipated) and |sum(work)| seen so far in the run,
so that the start, where every term is near zero, is measured against the energies that follow.
For linear elasticity with central differences and the trapezoidal work sums of the kernels the
balance closes to round-off (tested).

Contributors add their increments of one step into :attr:`EnergyLedger.step`; :meth:`commit` adds
the step to the totals, so the totals are summed in the same order whatever the number of
contributors. History columns, ``summary.json`` and the checkpoint are generated from the terms.
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

SIDES = ("kinetic", "stored", "dissipated", "work")

#: Terms every run has, in history-column order; contributors may register more
BASE_TERMS = (("kinetic", "kinetic"), ("internal", "stored"), ("hourglass", "dissipated"),
              ("bulk_viscosity", "dissipated"), ("external_work", "work"))


class EnergyLedger:
    """Named energy terms (J), local to this rank until :meth:`global_values` sums them."""

    def __init__(self):
        self.names = []
        self.sides = []
        self.totals = []          # local running totals (J); index 0 (kinetic) is not accumulated
        self.step = []            # this step's increments (J)
        self.initial_kinetic = 0.0
        self.scale = 0.0
        for name, side in BASE_TERMS:
            self.register(name, side)

    def register(self, name: str, side: str) -> int:
        """Index of term ``name`` (added if new); raises ValueError on a side mismatch."""
        if side not in SIDES:
            raise ValueError(f"energy term {name!r}: side = {side!r}; allowed: {', '.join(SIDES)}")
        if name in self.names:
            k = self.names.index(name)
            if self.sides[k] != side:
                raise ValueError(f"energy term {name!r} is registered as {self.sides[k]}, not {side}")
            return k
        self.names.append(name)
        self.sides.append(side)
        self.totals.append(0.0)
        self.step.append(0.0)
        return len(self.names) - 1

    def index(self, name: str) -> int:
        return self.names.index(name)

    def begin_step(self) -> None:
        step = self.step
        for k in range(len(step)):
            step[k] = 0.0

    def commit(self) -> None:
        """Add this step's increments to the totals."""
        totals, step = self.totals, self.step
        for k in range(1, len(step)):
            totals[k] += step[k]

    def global_values(self, kinetic_local: float, comm) -> dict:
        """Every term summed over ranks, plus ``energy_error`` (collective); updates the scale."""
        local = np.array([kinetic_local] + self.totals[1:])
        glob = np.empty_like(local)
        comm.Allreduce(local, glob, op=MPI.SUM)
        values = dict(zip(self.names, glob.tolist()))
        ke = glob[0]
        residual = ke
        held = 0.0
        work = 0.0
        for value, side in zip(glob[1:], self.sides[1:]):
            if side == "work":
                residual -= value
                work += value
            else:
                residual += value
                held += value
        residual -= self.initial_kinetic
        self.scale = max(self.scale, ke, held, abs(work))
        values["energy_error"] = abs(residual) / self.scale if self.scale > 0.0 else 0.0
        return values

    def columns(self):
        """History columns (name, unit) of the terms, then the error."""
        return [(n, "J") for n in self.names] + [("energy_error", "-")]

    def state(self) -> dict:
        """Checkpoint data (JSON): totals of this rank, the initial kinetic energy and the scale."""
        return dict(names=list(self.names), totals=list(self.totals), initial_kinetic=self.initial_kinetic,
                    scale=self.scale)

    def restore(self, data: dict) -> None:
        for name, value in zip(data["names"], data["totals"]):
            if name in self.names:
                self.totals[self.index(name)] = float(value)
        self.initial_kinetic = float(data["initial_kinetic"])
        self.scale = float(data["scale"])
