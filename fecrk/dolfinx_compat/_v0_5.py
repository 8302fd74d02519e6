"""DOLFINx 0.5.x (Debian 12's python3-dolfinx 0.5.2): the calls that differ from 0.11."""
from __future__ import annotations

import numpy as np

import dolfinx
import dolfinx.cpp
import dolfinx.fem
import dolfinx.io
import dolfinx.la
import dolfinx.mesh

import fecrk.dolfinx_compat._common as _common
from fecrk.dolfinx_compat._common import *  # noqa: F401,F403

__all__ = _common.__all__ + [
    "mesh_from_gmsh", "vector_p1_space", "cell_dg0_space", "cell_tensor_dg0_space", "dofmap_array",
    "geometry_dofmap_array", "scatter_reverse_add", "elastic_internal_force_form", "create_form_vector",
    "assemble_vector_into", "HAS_VTX", "vtx_writer",
]

#: VTX (ADIOS2) output: Debian's 0.5.2 is built without ADIOS2
HAS_VTX = False


def mesh_from_gmsh(comm, model=None, rank: int = 0, gdim: int = 3, cell_owner=None):
    """DOLFINx mesh, cell tags and facet tags from the current gmsh model (built on ``rank``).

    The model needs physical groups; only its highest-dimensional cells become the mesh (0.5.2's reader
    ghosts facets, which fecrk does not rely on). ``cell_owner(centroids, nparts) -> ranks`` (see
    :func:`fecrk.dolfinx_compat._common.cell_destinations`) replaces DOLFINx's graph partitioner; None keeps it.
    """
    from dolfinx.io import gmshio
    import gmsh
    if model is None:
        model = gmsh.model
    if cell_owner is None or comm.size == 1:
        return gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    # 0.5.2's model_to_mesh takes no partitioner: hand one to the create_mesh it calls, for this call only
    create_mesh = gmshio.create_mesh

    def create_mesh_with_owner(comm_, cells, x, domain):
        dest = _common.cell_destinations(cells, x, cell_owner, comm_.size)
        table = _owner_and_ghost_ranks(np.asarray(cells, dtype=np.int64), dest, comm_.size)

        def partitioner(comm__, nparts, tdim, topology, ghost_mode):
            return table
        return create_mesh(comm_, cells, x, domain, partitioner=partitioner)

    gmshio.create_mesh = create_mesh_with_owner
    try:
        return gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    finally:
        gmshio.create_mesh = create_mesh


def _owner_and_ghost_ranks(cells, dest, nparts):
    """The partition table 0.5.2's create_mesh wants: per cell its owner, then every other rank that owns a
    cell sharing a vertex with it. 0.5.2 finds the vertices two ranks share through these ghosts (also with
    GhostMode.none, which then drops the ghost cells; gmshio's shared_facet mode keeps them, and fecrk
    integrates owned cells only); owners alone leave the ranks' meshes unconnected."""
    n = cells.shape[0]
    vertex_ranks = np.zeros((int(cells.max()) + 1 if n else 0, nparts), dtype=bool)
    for a in range(cells.shape[1]):
        vertex_ranks[cells[:, a], dest] = True
    ghosts = np.zeros((n, nparts), dtype=bool)
    for a in range(cells.shape[1]):
        ghosts |= vertex_ranks[cells[:, a]]
    ghosts[np.arange(n), dest] = False
    offsets = np.zeros(n + 1, dtype=np.int32)
    offsets[1:] = np.cumsum(1 + ghosts.sum(axis=1))
    data = np.empty(offsets[-1], dtype=np.int32)
    data[offsets[:-1]] = dest
    rows, ranks = np.nonzero(ghosts)                 # row-major: each cell's ghost ranks in a run
    data[offsets[rows] + 1 + np.arange(rows.size) - np.searchsorted(rows, rows)] = ranks
    return dolfinx.cpp.graph.AdjacencyList_int32(data, offsets)


def vector_p1_space(msh):
    """Continuous piecewise-linear vector space (3 components)."""
    return dolfinx.fem.VectorFunctionSpace(msh, ("Lagrange", 1))


def cell_dg0_space(msh, value_size: int):
    """Piecewise-constant space with ``value_size`` components, for per-cell (Gauss point) fields."""
    if value_size == 1:
        return dolfinx.fem.FunctionSpace(msh, ("DG", 0))
    return dolfinx.fem.VectorFunctionSpace(msh, ("DG", 0), dim=value_size)


def cell_tensor_dg0_space(msh):
    """Piecewise-constant 3x3 tensor space (9 components, row-major), for per-cell tensors in XDMF.

    DOLFINx 0.5.2's XDMF writer stores a DG0 *vector* of 6 components as a node-centred
    ``Vector`` of the wrong length; a DG0 tensor is written cell-centred as a 9-component ``Tensor``.
    """
    return dolfinx.fem.TensorFunctionSpace(msh, ("DG", 0))


def dofmap_array(V) -> np.ndarray:
    """Cell -> node (block) dof table as a (num_cells, dofs_per_cell) int32 array."""
    dm = V.dofmap.list
    n = dm.num_nodes
    if n == 0:  # a rank without cells
        return np.zeros((0, V.dofmap.dof_layout.num_dofs), dtype=np.int32)
    return dm.array.reshape(n, -1)


def geometry_dofmap_array(msh) -> np.ndarray:
    """Cell -> geometry node table as a (num_cells, nodes_per_cell) array."""
    dm = msh.geometry.dofmap
    if dm.num_nodes == 0:
        return np.zeros((0, 8), dtype=np.int32)
    return dm.array.reshape(dm.num_nodes, -1)


def scatter_reverse_add(vec) -> None:
    """Add ghost entries of a DOLFINx vector into their owners (does not zero the ghosts)."""
    vec.scatter_reverse(dolfinx.la.ScatterMode.add)


def vtx_writer(comm, path, functions):   # pragma: no cover - HAS_VTX is False
    raise NotImplementedError("DOLFINx 0.5.2 from Debian has no ADIOS2 (VTX) output")


# --- benchmarking (fecrk.bench) ----------------------------------------------------------------------

def elastic_internal_force_form(msh, lam: float, mu: float, displacement=None, quadrature_degree: int = 1):
    """Compiled linear-elastic internal-force form ``inner(sigma(u), eps(v)) dx`` and its ``u``.

    ``displacement`` (callable x -> (3, n) array) initialises u; the form is integrated at
    ``quadrature_degree`` (1 = one point per hexahedron, as fecrk's kernel).
    """
    import ufl
    V = vector_p1_space(msh)
    u = dolfinx.fem.Function(V)
    if displacement is not None:
        u.interpolate(displacement)
    w = ufl.TestFunction(V)
    eps = lambda a: ufl.sym(ufl.grad(a))  # noqa: E731
    sig = 2.0 * mu * eps(u) + lam * ufl.tr(eps(u)) * ufl.Identity(3)
    form = dolfinx.fem.form(ufl.inner(sig, eps(w)) * ufl.dx(metadata={"quadrature_degree": quadrature_degree}))
    return form, u


def create_form_vector(form):
    """PETSc vector for assembling ``form``."""
    from dolfinx.fem import petsc
    return petsc.create_vector(form)


def assemble_vector_into(vector, form) -> None:
    """Zero ``vector`` (a PETSc Vec from :func:`create_form_vector`, or a numpy array) and assemble
    ``form`` into it (no ghost update)."""
    if isinstance(vector, np.ndarray):
        vector[:] = 0.0
        dolfinx.fem.assemble_vector(vector, form)
        return
    from dolfinx.fem import petsc
    with vector.localForm() as local:
        local.set(0.0)
    petsc.assemble_vector(vector, form)
