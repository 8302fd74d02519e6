"""DOLFINx 0.11.x (PyPI's dolfinx-solver-real): the calls that differ from 0.5.2.

Checked on 0.11.0.post0 itself: ``fem.functionspace(mesh, (family, degree, shape))`` replaces
Vector/TensorFunctionSpace; dofmaps are (num_cells, dofs) numpy arrays (``geometry.dofmaps[0]``,
``geometry.dofmap`` is deprecated); ``la.InsertMode`` replaces ``la.ScatterMode``;
``dolfinx.io.gmsh.model_to_mesh`` returns a ``MeshData`` named tuple (mesh, cell_tags, facet_tags,
ridge_tags, peak_tags, physical_groups); ``fem.petsc.create_vector`` takes function spaces, not forms;
``io.VTXWriter`` (ADIOS2) exists, and its documentation asks all functions of one writer to share one
element, so fecrk opens one writer per element.
"""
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

#: VTX (ADIOS2) output: the PyPI wheel is built with ADIOS2
HAS_VTX = bool(getattr(dolfinx, "has_adios2", False))


def mesh_from_gmsh(comm, model=None, rank: int = 0, gdim: int = 3, cell_owner=None):
    """DOLFINx mesh, cell tags and facet tags from the current gmsh model (built on ``rank``).

    The model needs physical groups; only its highest-dimensional cells become the mesh.
    ``cell_owner(centroids, nparts) -> ranks`` (see :func:`fecrk.dolfinx_compat._common.cell_destinations`)
    replaces DOLFINx's graph partitioner; None keeps it.
    """
    import dolfinx.io.gmsh
    import gmsh
    if model is None:
        model = gmsh.model
    partitioner = None
    if cell_owner is not None and comm.size > 1:
        # the partitioner sees the cells as flat node indices into the reader's own geometry array
        x = dolfinx.io.gmsh.extract_geometry(model) if comm.rank == rank else np.zeros((0, 3))

        def partitioner(comm_, nparts, cell_types, topology):
            cells = np.asarray(topology[0], dtype=np.int64).reshape(-1, 8)
            dest = _common.cell_destinations(cells, x, cell_owner, nparts)
            return dolfinx.cpp.graph.AdjacencyList_int32(dest.reshape(-1, 1))
    data = dolfinx.io.gmsh.model_to_mesh(model, comm, rank, gdim=gdim, partitioner=partitioner)
    return data.mesh, data.cell_tags, data.facet_tags


def vector_p1_space(msh):
    """Continuous piecewise-linear vector space (3 components)."""
    return dolfinx.fem.functionspace(msh, ("Lagrange", 1, (3,)))


def cell_dg0_space(msh, value_size: int):
    """Piecewise-constant space with ``value_size`` components, for per-cell (Gauss point) fields."""
    if value_size == 1:
        return dolfinx.fem.functionspace(msh, ("DG", 0))
    return dolfinx.fem.functionspace(msh, ("DG", 0, (int(value_size),)))


def cell_tensor_dg0_space(msh):
    """Piecewise-constant 3x3 tensor space (9 components, row-major), written cell-centred as a
    ``Tensor`` by XDMF (kept for 6-component Voigt fields, as on 0.5.2, so both stacks write alike)."""
    return dolfinx.fem.functionspace(msh, ("DG", 0, (3, 3)))


def dofmap_array(V) -> np.ndarray:
    """Cell -> node (block) dof table as a (num_cells, dofs_per_cell) int32 array."""
    return np.asarray(V.dofmap.list)


def geometry_dofmap_array(msh) -> np.ndarray:
    """Cell -> geometry node table as a (num_cells, nodes_per_cell) array."""
    return np.asarray(msh.geometry.dofmaps[0])


def scatter_reverse_add(vec) -> None:
    """Add ghost entries of a DOLFINx vector into their owners (does not zero the ghosts)."""
    vec.scatter_reverse(dolfinx.la.InsertMode.add)


def vtx_writer(comm, path, functions):
    """An open ADIOS2 ``VTXWriter`` on ``path`` (a ``.bp`` folder) for ``functions`` of one element."""
    return dolfinx.io.VTXWriter(comm, str(path), list(functions), engine="BP4")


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
    """PETSc vector for assembling ``form`` (0.11 makes it from the form's test space)."""
    from dolfinx.fem import petsc
    return petsc.create_vector(form.function_spaces[0])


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
