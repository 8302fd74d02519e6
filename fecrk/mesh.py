"""DOLFINx hexahedral mesh + P1 vector space -> the flat arrays the kernels use.

Nodes are the P1 dofs of the vector space (owned first, then ghosts, as DOLFINx orders them);
cells are the locally owned cells (ghost cells are never computed: each rank integrates its own cells
and node forces are completed by a reverse scatter). Cell -> node tables are in the
Flanagan-Belytschko order of :mod:`fecrk.elements.hex_ops`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fecrk import dolfinx_compat as compat

#: DOLFINx tensor-product vertex i sits at ((i & 1), (i >> 1) & 1, (i >> 2) & 1); FB order takes these
DOLFINX_TO_FB = np.array([0, 1, 3, 2, 4, 5, 7, 6])

#: Names of the six faces of the mesh's bounding box, usable as node-set names
BOX_FACES = {"xmin": (0, 0), "xmax": (0, 1), "ymin": (1, 0), "ymax": (1, 1), "zmin": (2, 0), "zmax": (2, 1)}


class MeshError(ValueError):
    """The mesh cannot be used (wrong cell type, unknown tag, ...)."""


@dataclass
class MeshData:
    """Flat arrays of a distributed hexahedral mesh (lengths in m).

    Attributes:
        msh: the DOLFINx mesh; V its P1 vector space.
        X: (num_nodes, 3) reference coordinates of owned + ghost nodes.
        cells: (num_cells, 8) node indices of the owned cells, FB order.
        num_nodes_owned: nodes 0..num_nodes_owned-1 are owned by this rank.
        global_nodes: global index of every local node.
        global_cells: global index of every owned cell.
        input_nodes: input (gmsh) index of every local node, the same on any partition (a key for
            orders that must not depend on the partition, such as the nodes of an RK row).
        facet_tags: DOLFINx MeshTags of facets or None.
        tag_names: optional name -> facet tag id.
    """

    msh: object
    V: object
    X: np.ndarray
    cells: np.ndarray
    num_nodes_owned: int
    global_nodes: np.ndarray
    vertex_to_node: np.ndarray
    global_cells: np.ndarray = None
    input_nodes: np.ndarray = None
    facet_tags: object = None
    cell_tags: object = None
    tag_names: dict = field(default_factory=dict)

    @property
    def comm(self):
        return self.msh.comm

    @property
    def num_nodes(self) -> int:
        return self.X.shape[0]

    @property
    def num_cells(self) -> int:
        return self.cells.shape[0]

    def node_vector(self, name: str, width: int = 3) -> "NodeVector":
        """A (num_nodes, width) array that :meth:`NodeVector.complete` sums across ranks."""
        return NodeVector(self, name, width)

    def global_counts(self):
        """(cells, nodes) summed over ranks."""
        return (self.comm.allreduce(self.num_cells), self.comm.allreduce(self.num_nodes_owned))

    def bounding_box(self):
        """Global (lower, upper) corners of the reference configuration (m)."""
        from mpi4py import MPI
        lo = self.X.min(axis=0) if self.num_nodes else np.full(3, np.inf)
        hi = self.X.max(axis=0) if self.num_nodes else np.full(3, -np.inf)
        glo, ghi = np.empty(3), np.empty(3)
        self.comm.Allreduce(lo, glo, op=MPI.MIN)
        self.comm.Allreduce(hi, ghi, op=MPI.MAX)
        return glo, ghi

    def nodes_on_box_face(self, name: str, tol: float = 1e-9) -> np.ndarray:
        """Local nodes (owned and ghost) on a bounding-box face ``xmin`` ... ``zmax``."""
        if name not in BOX_FACES:
            raise MeshError(f"unknown box face {name!r}; allowed: {sorted(BOX_FACES)}")
        axis, side = BOX_FACES[name]
        lo, hi = self.bounding_box()
        value = (lo, hi)[side][axis]
        scale = tol * max(1.0, float(np.max(hi - lo)))
        return np.flatnonzero(np.abs(self.X[:, axis] - value) <= scale).astype(np.int64)

    def nodes_where(self, predicate) -> np.ndarray:
        """Local nodes whose reference coordinates satisfy ``predicate(X) -> bool array``."""
        return np.flatnonzero(np.asarray(predicate(self.X.T), dtype=bool)).astype(np.int64)

    def facets_of(self, tag) -> np.ndarray:
        """Local facets carrying tag ``tag`` (an int id or a name registered in ``tag_names``)."""
        if isinstance(tag, str):
            if tag not in self.tag_names:
                raise MeshError(f"unknown facet tag name {tag!r}; known: {sorted(self.tag_names)}")
            tag = self.tag_names[tag]
        if self.facet_tags is None:
            raise MeshError("this mesh has no facet tags")
        return self.facet_tags.find(int(tag))

    def facet_node_quads(self, facets: np.ndarray) -> np.ndarray:
        """(n, 4) local node indices of quadrilateral facets, ordered around the face."""
        verts = compat.facet_vertices(self.msh, facets)
        nodes = self.vertex_to_node[verts]
        # DOLFINx quad facets are tensor-product ordered; make them cyclic
        return nodes[:, [0, 1, 3, 2]]

    def nodes_of_tag(self, tag) -> np.ndarray:
        """Local nodes on facets carrying ``tag``."""
        return np.unique(self.facet_node_quads(self.facets_of(tag)).ravel()).astype(np.int64)

    def boundary_facet_quads(self) -> np.ndarray:
        """(n, 4) node quads of all exterior facets owned by this rank's cells."""
        return self.facet_node_quads(compat.boundary_facets(self.msh))


class NodeVector:
    """A (num_nodes, 3) array of nodal values backed by a DOLFINx vector of the P1 space.

    Each rank adds to its owned and ghost entries; :meth:`complete` adds the ghost entries into
    their owners (reverse scatter) and copies the sums back to the ghosts (forward scatter), so every
    copy of a node holds the same total. The ghost entries are not zeroed by the scatter.
    """

    def __init__(self, mesh: MeshData, name: str, width: int = 3):
        self._parallel = mesh.comm.size > 1
        if width == 3:
            self._function = compat.function(mesh.V, name)
            self._vector = self._function.x
            self.array = compat.function_array(self._function).reshape(-1, 3)
        else:       # not a field of V: a vector of ``width`` values per node on V's node index map
            self._vector = compat.node_block_vector(mesh.V, width)
            self.array = self._vector.array.reshape(-1, width)

    def complete(self) -> None:
        """Sum every node's entries over the ranks that hold it (reverse add, then forward)."""
        if self._parallel:
            compat.scatter_reverse_add(self._vector)
            compat.scatter_forward(self._vector)

    def add_ghosts_to_owners(self) -> None:
        """The reverse half of :meth:`complete`: owned entries hold the sums, ghosts keep their own terms."""
        if self._parallel:
            compat.scatter_reverse_add(self._vector)

    def copy_owners_to_ghosts(self) -> None:
        """The forward half of :meth:`complete`."""
        if self._parallel:
            compat.scatter_forward(self._vector)


def mesh_data(msh, facet_tags=None, cell_tags=None, tag_names=None) -> MeshData:
    """Flatten a DOLFINx hexahedral mesh for the kernels.

    Raises:
        MeshError: if the mesh is not made of hexahedra.
    """
    ctype = compat.cell_type_name(msh)
    if ctype != "hexahedron":
        raise MeshError(f"fecrk needs a hexahedral mesh (1-point hexahedra); got cell type {ctype!r}")
    if compat.geometry_dim(msh) != 3:
        raise MeshError(f"fecrk needs a 3D mesh; got geometric dimension {compat.geometry_dim(msh)}")
    V = compat.vector_p1_space(msh)
    dofs = compat.dofmap_array(V)
    gdofs = compat.geometry_dofmap_array(msh)
    if gdofs.shape[1] != 8:
        raise MeshError(f"fecrk needs linear (8-node) hexahedra; the geometry has {gdofs.shape[1]} nodes per cell")
    n_owned, n_ghost, global_nodes = compat.node_index_map(V)
    n_nodes = n_owned + n_ghost
    X = np.empty((n_nodes, 3))
    X[dofs.ravel()] = compat.geometry_x(msh)[gdofs.ravel(), :3]     # exact coordinates, not tabulated ones
    n_cells = compat.num_owned_cells(msh)
    cells = np.ascontiguousarray(dofs[:n_cells][:, DOLFINX_TO_FB]).astype(np.int64)
    # Topology vertex -> node, through the cell -> vertex connectivity (same local order as the dofmap)
    cv = compat.cell_vertex_array(msh)
    vertex_to_node = np.full(compat.num_local_vertices(msh), -1, dtype=np.int64)
    vertex_to_node[cv.ravel()] = dofs[: cv.shape[0]].ravel()
    global_cells = compat.global_cell_indices(msh, n_cells)
    input_nodes = np.empty(n_nodes, dtype=np.int64)
    input_nodes[dofs.ravel()] = compat.geometry_input_indices(msh)[gdofs.ravel()]
    return MeshData(msh=msh, V=V, X=X, cells=cells, num_nodes_owned=n_owned,
                    global_nodes=global_nodes, vertex_to_node=vertex_to_node, global_cells=global_cells,
                    input_nodes=input_nodes,
                    facet_tags=facet_tags,
                    cell_tags=cell_tags, tag_names=dict(tag_names or {}))


def angular_sectors(centre_xy):
    """Cell owner for :func:`fecrk.dolfinx_compat.mesh_from_gmsh`: ``nparts`` sectors of (nearly) equal cell
    count about the vertical axis through ``centre_xy`` (m), cut at the angles of the cell centroids.

    For a load centred on that axis the damage, and so the RK points, spread alike in every direction, so
    each sector gets its share of them; a graph partition cuts the mesh in straight slabs and gives the loaded
    corner of a quarter model to one rank (LS-DYNA's MPP users ask the same of its decomposition with a
    cylindrical transformation). Cells are ordered by angle, then by distance from the axis; a cut never
    separates cells of one vertical column (same centroid x, y: an RK row may reach the cells above and
    below its own on a mesh graded through the thickness), so the counts differ by at most a column.
    """
    x0, y0 = (float(v) for v in centre_xy)

    def owner(centroids, nparts):
        n = centroids.shape[0]
        dx, dy = centroids[:, 0] - x0, centroids[:, 1] - y0
        radius = np.hypot(dx, dy)
        scale = float(radius.max()) if n else 1.0
        # keys rounded so that a column's cells, whose centroids share x and y, compare equal
        angle = np.round(np.arctan2(dy, dx), 12)
        radius = np.round(radius / (scale if scale > 0.0 else 1.0), 12)
        order = np.lexsort((radius, angle))
        same = np.zeros(n + 1, dtype=bool)          # same[k]: sorted cells k - 1 and k share a column
        same[1:n] = (angle[order][1:] == angle[order][:-1]) & (radius[order][1:] == radius[order][:-1])
        dest = np.empty(n, dtype=np.int32)
        start = 0
        for part in range(nparts):
            stop = n if part == nparts - 1 else max(start, (n * (part + 1)) // nparts)
            while 0 < stop < n and same[stop]:
                stop += 1
            dest[order[start:stop]] = part
            start = stop
        return dest
    return owner


def box_mesh(comm, lower, upper, cells) -> MeshData:
    """Regular hexahedral box from ``lower`` to ``upper`` (m) with ``cells = (nx, ny, nz)``."""
    return mesh_data(compat.create_box(comm, lower, upper, cells))


#: physical-volume id of box 0 of :func:`boxes_mesh` (box k: BOX_TAG + k; above the ids of fecrk.meshes.TAGS)
BOX_TAG = 101


def boxes_mesh(comm, boxes):
    """One mesh of several disjoint boxes, each a regular hexahedral block (bodies that meet by contact).

    ``boxes`` = [(lower (3,), upper (3,), cells (3,)), ...] (m). gmsh (OpenCASCADE boxes) meshes every box as
    its own transfinite block on rank 0 (no node is shared between boxes) and DOLFINx distributes the mesh over
    ``comm``. Box k is the physical volume ``box{k}`` with id ``BOX_TAG + k`` (the mesh's cell tags).

    Returns:
        (MeshData, cells_of): ``cells_of[k]`` the local (owned) cells of box k, sorted.

    Raises:
        ValueError: no box, a box with upper <= lower in some direction, or a cell count below 1.
    """
    import gmsh

    from fecrk.meshes._common import check_count, check_length, generate_hex_mesh
    boxes = [tuple(b) for b in boxes]
    if not boxes:
        raise ValueError("boxes must hold at least one (lower, upper, cells) triple")
    checked = []
    for k, (lower, upper, cells) in enumerate(boxes):
        lower = [float(a) for a in lower]
        upper = [float(a) for a in upper]
        for d in range(3):
            check_length(f"box {k}: upper[{d}] - lower[{d}]", upper[d] - lower[d])
        checked.append((lower, upper, [check_count(f"box {k}: cells[{d}]", c) for d, c in enumerate(cells)]))
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("boxes")
        if comm.rank == 0:
            occ = gmsh.model.occ
            vols = [occ.addBox(*lo, *(b - a for a, b in zip(lo, hi))) for lo, hi, _ in checked]
            occ.synchronize()                     # once: later synchronisations would drop mesh constraints
            for k, (vol, (lo, hi, n)) in enumerate(zip(vols, checked)):
                faces = [f for _, f in gmsh.model.getBoundary([(3, vol)], oriented=False)]
                curves = {abs(c) for _, c in gmsh.model.getBoundary([(2, f) for f in faces], combined=False,
                                                                    oriented=False)}
                for c in curves:
                    bb = np.array(gmsh.model.getBoundingBox(1, c))
                    axis = int(np.argmax(bb[3:] - bb[:3]))
                    gmsh.model.mesh.setTransfiniteCurve(c, n[axis] + 1)
                for f in faces:
                    gmsh.model.mesh.setTransfiniteSurface(f)
                    gmsh.model.mesh.setRecombine(2, f)
                gmsh.model.mesh.setTransfiniteVolume(vol)
                gmsh.model.addPhysicalGroup(3, [vol], BOX_TAG + k)
                gmsh.model.setPhysicalName(3, BOX_TAG + k, f"box{k}")
            generate_hex_mesh()
        msh, cell_tags, facet_tags = compat.mesh_from_gmsh(comm, gmsh.model, rank=0, gdim=3)
    finally:
        gmsh.finalize()
    md = mesh_data(msh, facet_tags, cell_tags)
    n = md.num_cells
    cells_of = []
    for k in range(len(checked)):
        c = np.sort(cell_tags.indices[cell_tags.values == BOX_TAG + k]).astype(np.int64)
        cells_of.append(c[c < n])
    return md, cells_of
