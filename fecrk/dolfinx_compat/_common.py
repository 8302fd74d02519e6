"""DOLFINx calls that are the same in 0.5.2 and 0.11 (imported by each version module)."""
from __future__ import annotations

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.io
import dolfinx.mesh

GhostMode = dolfinx.mesh.GhostMode

__all__ = [
    "GhostMode", "create_box", "cell_type_name", "geometry_dim", "geometry_x", "num_owned_cells",
    "node_index_map", "cell_vertex_array", "num_local_vertices", "global_cell_indices", "function",
    "function_array", "function_space_of", "scatter_forward", "boundary_facets", "facet_vertices",
    "xdmf_file", "xdmf_write_mesh", "xdmf_write_function", "node_block_vector", "geometry_input_indices",
]


def cell_destinations(cells, x, cell_owner, nparts: int) -> np.ndarray:
    """Rank of every cell of this rank's input ``cells`` (rows of node indices into ``x``), as ``cell_owner``
    chooses from the cell centroids: ``cell_owner(centroids (n, 3) m, nparts) -> (n,) ranks``. The reader
    gives all cells to one rank, so ``cell_owner`` sees the whole mesh there and nothing elsewhere."""
    cells = np.asarray(cells, dtype=np.int64)
    centroids = np.asarray(x, dtype=float)[cells].mean(axis=1) if cells.size else np.zeros((0, 3))
    dest = np.asarray(cell_owner(centroids, int(nparts)), dtype=np.int32).reshape(-1)
    if dest.shape[0] != cells.shape[0] or (dest.size and (dest.min() < 0 or dest.max() >= nparts)):
        raise ValueError(f"cell_owner gave {dest.shape[0]} ranks for {cells.shape[0]} cells, or a rank outside "
                         f"0 .. {nparts - 1}")
    return dest


def create_box(comm, lower, upper, cells, ghost_mode=GhostMode.none):
    """Hexahedral box mesh from ``lower`` to ``upper`` (m) with ``cells = (nx, ny, nz)``."""
    return dolfinx.mesh.create_box(comm, [np.asarray(lower, float), np.asarray(upper, float)], list(cells),
                                   dolfinx.mesh.CellType.hexahedron, ghost_mode=ghost_mode)


def cell_type_name(msh) -> str:
    """Name of the mesh's cell type ("hexahedron", "tetrahedron", ...)."""
    return msh.topology.cell_type.name


def geometry_dim(msh) -> int:
    return int(msh.geometry.dim)


def geometry_x(msh) -> np.ndarray:
    """(num geometry nodes, 3) coordinates, owned and ghost (a view: writing it moves the mesh)."""
    return msh.geometry.x


def num_owned_cells(msh) -> int:
    return msh.topology.index_map(msh.topology.dim).size_local


def node_index_map(V):
    """(owned, ghost, global index of every local node) of a vector space's (block) node map."""
    imap = V.dofmap.index_map
    n = imap.size_local + imap.num_ghosts
    glob = np.asarray(imap.local_to_global(np.arange(n, dtype=np.int32)), dtype=np.int64)
    return imap.size_local, imap.num_ghosts, glob


def cell_vertex_array(msh) -> np.ndarray:
    """(num local cells, vertices per cell) topology vertices of every local cell (owned, then ghost)."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim, 0)
    c2v = msh.topology.connectivity(tdim, 0)
    n = msh.topology.index_map(tdim).size_local + msh.topology.index_map(tdim).num_ghosts
    return np.asarray(c2v.array).reshape(n, -1) if n else np.zeros((0, 8), dtype=np.int32)


def num_local_vertices(msh) -> int:
    imap = msh.topology.index_map(0)
    return imap.size_local + imap.num_ghosts


def global_cell_indices(msh, n_cells: int) -> np.ndarray:
    """Global index of local cells ``0 .. n_cells - 1``."""
    cell_map = msh.topology.index_map(msh.topology.dim)
    return np.asarray(cell_map.local_to_global(np.arange(n_cells, dtype=np.int32)), dtype=np.int64)


def function(V, name: str | None = None):
    f = dolfinx.fem.Function(V)
    if name:
        f.name = name
    return f


def node_block_vector(V, width: int):
    """A DOLFINx vector of ``width`` values per node of the space ``V`` (its node index map; owned then
    ghost entries, as V's dofs), with ``array`` and the scatters of a Function's ``x``."""
    return dolfinx.la.vector(V.dofmap.index_map, bs=int(width))


def geometry_input_indices(msh) -> np.ndarray:
    """The input (gmsh) index of every local geometry node: the same for a node on any partition."""
    return np.asarray(msh.geometry.input_global_indices, dtype=np.int64)


def function_array(f) -> np.ndarray:
    """The local (owned + ghost) value array of a Function (a view)."""
    return f.x.array


def function_space_of(f):
    return f.function_space


def scatter_forward(vec) -> None:
    """Copy owned entries to the ghost copies on other ranks (``vec``: a Function's ``x``)."""
    vec.scatter_forward()


def boundary_facets(msh) -> np.ndarray:
    """Local indices of exterior facets."""
    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    return dolfinx.mesh.exterior_facet_indices(msh.topology)


def facet_vertices(msh, facets: np.ndarray) -> np.ndarray:
    """(num_facets, 4) vertex indices of quadrilateral facets."""
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, 0)
    conn = msh.topology.connectivity(fdim, 0)
    return np.array([conn.links(f) for f in facets], dtype=np.int32).reshape(-1, 4)


def xdmf_file(comm, path: str, mode: str = "w"):
    """An XDMFFile: "w" new, "a" append to one this module wrote (closed after each write by fecrk.io)."""
    return dolfinx.io.XDMFFile(comm, path, mode)


def xdmf_write_mesh(xdmf, msh) -> None:
    """Write ``msh`` into an open XDMFFile (collective)."""
    xdmf.write_mesh(msh)


def xdmf_write_function(xdmf, f, t: float) -> None:
    """Append function ``f`` at time ``t`` (s) to an open XDMFFile (collective)."""
    xdmf.write_function(f, float(t))
