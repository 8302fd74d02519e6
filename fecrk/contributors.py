"""The force-contributor contract: every source of nodal force is one object that follows it.

The solver loop only integrates nodes (central differences, lumped mass, velocity constraints), asks
its contributors, and records. A contributor is an element family (hexahedral FE points, RK/coupled
points, trusses), a load (pressure, body force), or an interaction (contact). It

* may add lumped nodal **mass** once, after the initial force evaluation (:meth:`add_mass`);
* adds its nodal **forces** for the step and returns its **stable time step** and **failure**,
  each with the place that sets it (:meth:`forces`): a tuple
  ``(dt_stable, dt_place, fail_code, fail_place)`` with ``dt_stable = inf`` when it does not limit
  the step and ``fail_code = 0`` when it did not fail;
* adds its **energy increments** by name to the ledger (:mod:`fecrk.energy`): it declares its terms
  in :attr:`energy_terms` and adds to ``ledger.step[index]`` inside :meth:`forces`;
* may act **after the step** (:meth:`after_step`: conversion, spending, contact search);
* declares its **history columns**, **cell fields**, extra **outputs**, **checkpoint** arrays and
  **summary** values.

Sides. An ``internal`` contributor adds the forces that resist deformation (and contact forces) to
``nodes.f_int`` and accounts its own energy (stored, dissipated). An ``external`` contributor adds
applied loads at time ``nodes.t`` to ``nodes.f_ext``; the solver computes their work with the
trapezoidal rule ``(f^n + f^{n+1}) / 2 . v^{n+1/2} dt`` into ``external_work``, so a load declares no
energy term. Both see ``nodes.x`` (``x^{n+1}``) and ``nodes.v`` (``v^{n+1/2}``), so a load may depend
on velocity and state.

MPI rule. Each rank computes the contributions of the elements it owns and adds them to the local
(owned and ghost) entries of their nodes; the solver then completes every node with one reverse
scatter (add) and one forward scatter of ``f_ext - f_int``, and the mass with one reverse scatter at
set-up. A body replicated on every rank (a small projectile surface) computes its forces on every
rank and adds them on rank 0 only (or to owned entries only), in a fixed order, so that the scatter
sums each force exactly once. Energies are kept per rank and summed over ranks when a history row is
written. Constraint reactions are not a contributor: the node update computes them and adds their
work to ``external_work`` (the reactions are then part of the work done on the model). With
``reproducible_sums`` the accumulators are bins of fixed grids (:mod:`fecrk.exact_sum`) and every
addition goes through :func:`fecrk.exact_sum.deposit`: the sums are then exact, and the same bits on
any number of ranks.

Adding a contributor is one module plus one line in :mod:`fecrk.registry` (built-in families and
loads), or ``model.add_contributor(obj)`` for one run (see ``docs/contributors.md``).
"""
from __future__ import annotations

import numpy as np

#: ``fail_code`` of a contributor that did not fail
OK = 0

#: The result of a contributor that neither limits the step nor failed
NO_LIMIT = (np.inf, -1, OK, -1)


class Nodes:
    """The node arrays a contributor reads and adds to (local: owned then ghost entries).

    Attributes:
        X: (n, 3) reference coordinates (m).
        x: (n, 3) current coordinates ``x^{n+1}`` (m).
        v: (n, 3) mid-step velocity ``v^{n+1/2}`` (m/s).
        f_int: internal force accumulator (N), zeroed by the solver before each step: (n, 3), or (n, 9)
            bins with ``reproducible_sums``; add to it with :func:`fecrk.exact_sum.deposit` (``ncomp`` 3),
            which does either.
        f_ext: external force accumulator (N), zeroed before each step; the same two kinds.
        f_ext_total: (n, 3) this rank's external forces once every external contributor has added them
            (N; ``f_ext`` itself when summed plainly).
        mass: (n,) lumped mass, complete on owned and ghost entries (kg; after set-up).
        mass_local: this rank's own contributions to the mass (kg), an accumulator of one component:
            (n, 1), or (n, 3) bins (deposit with ``ncomp`` 1); during :meth:`ForceContributor.add_mass`
            only (None after the solver's set-up).
        t: time of ``x`` (s); dt: the step just taken (s, 0 at the initial evaluation).
        reaction: (n, 3) constraint reactions of the step just taken (N; owned entries count).
        dt_owner: name of the contributor whose stable step set dt (None before the first step).
        num_owned: number of owned nodes (the first entries).
        mesh: the :class:`fecrk.mesh.MeshData` (DOLFINx-free arrays); comm: its communicator.
    """

    def __init__(self, mesh):
        n = mesh.num_nodes
        self.mesh = mesh
        self.comm = mesh.comm
        self.num_owned = mesh.num_nodes_owned
        self.X = mesh.X
        self.x = mesh.X.copy()
        self.v = np.zeros((n, 3))
        self.f_int = None            # the solver sets both to its scatter buffers
        self.f_ext = np.zeros((n, 3))
        self.f_ext_total = self.f_ext
        self.mass = np.zeros(n)
        self.mass_local = np.zeros((n, 1))
        self.t = 0.0
        self.dt = 0.0
        self.reaction = np.zeros((n, 3))     # the solver's own array (it updates it in place)
        self.dt_owner = None


class ForceContributor:
    """Base class: every method has a do-nothing default, so a contributor overrides what it does.

    Attributes:
        name: unique name (prefixes its checkpoint arrays; ``solver.contributor(name)`` finds it).
        side: "internal" (adds to ``nodes.f_int``) or "external" (adds to ``nodes.f_ext``).
        energy_terms: (name, side) pairs it adds to (sides of :mod:`fecrk.energy`).
    """

    name = "contributor"
    side = "internal"
    energy_terms: tuple = ()

    def setup(self, nodes: Nodes, ledger) -> None:
        """Called once when the solver is built: keep ``nodes``, look up ledger indices."""
        self.nodes = nodes
        self.ledger = ledger
        self.energy_index = {name: ledger.register(name, side) for name, side in self.energy_terms}

    def start(self) -> None:
        """Called once before the initial force evaluation (t = 0, dt = 0)."""

    def add_mass(self, mass_local: np.ndarray) -> None:
        """Add lumped nodal mass (kg) to local entries of the accumulator ``mass_local``
        (:func:`fecrk.exact_sum.deposit_at`); called after the initial force evaluation."""

    def forces(self, dt: float) -> tuple:
        """Add this step's forces; return ``(dt_stable, dt_place, fail_code, fail_place)``."""
        return NO_LIMIT

    def after_step(self) -> bool:
        """Act after a completed step (collective); True when the contributor changed its set-up."""
        return False

    def describe(self, place: int) -> str:
        """Where ``place`` (a local index returned by :meth:`forces`) is, for messages."""
        return f"{self.name} item {place}"

    def failure_message(self, code: int) -> str:
        """What failure ``code`` means."""
        return f"{self.name}: failure code {code}"

    def history_columns(self) -> list:
        """Extra history columns: (name, unit, callable() -> global float), evaluated on every rank."""
        return []

    def cell_fields(self) -> dict:
        """Per-cell output fields ``{name: (num_cells, k) array}`` of the hexahedral mesh."""
        return {}

    def open_output(self, directory: str) -> None:
        """Open outputs of its own (particles, bar meshes) in ``directory``."""

    def write_output(self, t: float) -> None:
        """Write its own outputs at time ``t`` (collective), when the fields are written."""

    def close_output(self) -> None:
        """Close its own outputs."""

    def finish(self) -> None:
        """Called once when a run has ended and its summary is taken: drop what only further steps need
        (caches, search trees), so that post-processing runs beside the state alone. A later run of the
        same solver rebuilds them."""

    def checkpoint(self) -> tuple:
        """``(arrays, meta)``: numeric arrays of this rank and JSON data (the same on every rank)."""
        return {}, {}

    def restore(self, arrays: dict, meta: dict) -> None:
        """Continue from :meth:`checkpoint`'s data (after the solver restored the nodes)."""

    def summary(self) -> dict:
        """Values for summary.json (collective; global values)."""
        return {}
