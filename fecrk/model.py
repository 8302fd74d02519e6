"""The user-facing problem description: mesh, parts, constraints, loads and initial conditions."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fecrk.loads import PressureLoad, VelocityBC, orient_outward
from fecrk.materials.base import Material
from fecrk.mesh import MeshData


@dataclass
class Part:
    """A set of owned cells sharing one material."""

    name: str
    material: Material
    cells: np.ndarray


@dataclass
class Model:
    """Everything the solver needs to know about the physical problem (SI units).

    Build it from a :class:`fecrk.mesh.MeshData`, then add parts, constraints and loads::

        model = Model(mesh)
        model.add_part("bar", LinearElastic(2400.0, 30e9, 0.2))
        model.add_bc(fixed(mesh.nodes_on_box_face("zmin")))
    """

    mesh: MeshData
    parts: list = field(default_factory=list)
    bcs: list = field(default_factory=list)
    pressures: list = field(default_factory=list)
    body_force: tuple = (0.0, 0.0, 0.0)          # acceleration (m/s^2), e.g. gravity
    initial_velocity: object = None              # (3,) m/s, or callable X (n, 3) -> (n, 3)
    contributors: list = field(default_factory=list)   # extra force contributors (fecrk.contributors)
    bars: list = field(default_factory=list)           # truss bar sets (fecrk.elements.truss.BarSet)
    contacts: list = field(default_factory=list)       # contact pairs (fecrk.contact.ContactSpec)
    # local cells integrated selectively (fecrk.elements.hex_sri), e.g. under a penetrator's nose; the
    # option integration = selective makes it every cell
    selective_cells: object = None

    def add_part(self, name: str, material: Material, cells=None) -> Part:
        """Assign ``material`` to ``cells`` (all owned cells by default)."""
        if cells is None:
            cells = np.arange(self.mesh.num_cells)
        part = Part(name, material, np.asarray(cells, dtype=np.int64))
        self.parts.append(part)
        return part

    def add_contributor(self, contributor):
        """Add a force contributor (:class:`fecrk.contributors.ForceContributor`) to this model's run."""
        self.contributors.append(contributor)
        return contributor

    def add_bars(self, material, diameter=None, area=None, points=None, nodes=None, overlap="subtract",
                 concrete=None, name="rebar"):
        """Steel truss bars on mesh nodes (rebar); see :func:`fecrk.elements.truss.bar_set` for the fields.

        ``points`` (n, 2, 3) endpoint coordinates (m) or ``nodes`` (n, 2) global node indices; the same
        on every rank. Declaring bars switches on the "truss" contributor.
        """
        from fecrk.elements.truss import bar_set
        bs = bar_set(material, diameter, area, points, nodes, overlap, concrete, name)
        self.bars.append(bs)
        return bs

    def add_contact(self, slave_nodes, master_quads, **fields):
        """Penalty contact of slave nodes against master facets; see :func:`fecrk.contact.contact_spec`.

        ``slave_nodes`` local node indices, ``master_quads`` (n, 4) local node quads (e.g.
        ``mesh.boundary_facet_quads()`` of the other body); the fields (friction, slave_thickness (m),
        soft, sofscl, symmetric with slave_quads, ...) are validated here. Declaring a pair switches on a
        "contact" contributor of that ``name``, asked first in every step (it communicates).
        """
        from fecrk.contact import contact_spec
        spec = contact_spec(slave_nodes, master_quads, **fields)
        if any(c.name == spec.name for c in self.contacts):
            raise ValueError(f"contact: name = {spec.name!r} is already used by another pair; give each pair a "
                             "unique name")
        self.contacts.append(spec)
        return spec

    def add_bc(self, bc: VelocityBC) -> VelocityBC:
        self.bcs.append(bc)
        return bc

    def add_pressure(self, quads: np.ndarray, pressure, follower: bool = True, name: str = "pressure"):
        """Pressure (Pa, positive into the body) on facet node quads; see :class:`PressureLoad`."""
        quads, sign = orient_outward(np.asarray(quads, dtype=np.int64).reshape(-1, 4), self.mesh.cells,
                                     self.mesh.X)
        load = PressureLoad(quads, pressure, follower, name, sign)
        self.pressures.append(load)
        return load

    def constrained_nodes(self, fe_layer=None) -> np.ndarray:
        """Nodes carrying a velocity constraint: any (``fe_layer`` None), or only those of constraints
        whose cells stay FE (True) or of symmetry planes whose cells may convert (False)."""
        bcs = [bc for bc in self.bcs if fe_layer is None or bc.fe_layer == fe_layer]
        if not bcs:
            return np.zeros(0, dtype=np.int64)
        return np.unique(np.concatenate([bc.nodes for bc in bcs]))
