"""Structured hexahedral mesh of one octant of a thick spherical shell (the cavity-expansion check).

The shell a <= r <= b in the octant x, y, z >= 0. Its angular mesh is the equiangular "cubed sphere":
the three faces x = 1, y = 1, z = 1 of the unit cube's positive corner, each an ``cells`` x ``cells``
grid uniform in angle (u = tan(pi/4 s)), projected radially onto the sphere. The three patches share
their edges and cover the octant exactly, with no degenerate cell. Radially the layers grow
geometrically from ``a`` so that the first layer's cells are about cubes; ``growth`` sets the ratio.

The nodes on the planes x = 0, y = 0 and z = 0 lie on them to round-off (the symmetry planes). Nodes
and cells are added to the current gmsh model as a discrete volume (physical group "concrete", id 1):
no geometry kernel is used, so every node sits exactly on its sphere.
"""
from __future__ import annotations

import math

import numpy as np

from ._common import TAGS, add_group, check_count, check_length, require_empty_model


def _patch_directions(cells: int) -> tuple:
    """(unique unit directions (m, 3), quads (3 cells^2, 4) into them) of the octant's three patches."""
    s = np.tan(0.25 * math.pi * np.linspace(0.0, 1.0, cells + 1))      # equiangular
    points, quads = {}, []

    def index(p):
        key = tuple(np.round(p / np.linalg.norm(p), 12))
        return points.setdefault(key, len(points))

    for axis in range(3):
        a, b = [d for d in range(3) if d != axis]
        grid = np.empty((cells + 1, cells + 1), dtype=np.int64)
        for i in range(cells + 1):
            for j in range(cells + 1):
                p = np.zeros(3)
                p[axis], p[a], p[b] = 1.0, s[i], s[j]
                grid[i, j] = index(p)
        for i in range(cells):
            for j in range(cells):
                quads.append((grid[i, j], grid[i + 1, j], grid[i + 1, j + 1], grid[i, j + 1]))
    directions = np.array(sorted(points, key=points.get))
    return directions / np.linalg.norm(directions, axis=1)[:, None], np.array(quads, dtype=np.int64)


def shell_radii(radius: float, outer_radius: float, cells: int, growth: float | None = None) -> np.ndarray:
    """Radii of the layers (m): geometric from ``radius`` to ``outer_radius``; the first step is the
    patch cells' arc length (pi a / (4 cells)) unless ``growth`` (ratio of successive layers) is given."""
    if growth is None:
        growth = 1.0 + math.pi / (4 * cells)       # radial step = arc step at every radius
    layers = max(1, int(math.ceil(math.log(outer_radius / radius) / math.log(growth))))
    return radius * (outer_radius / radius) ** (np.arange(layers + 1) / layers)


def build_cavity(radius: float = 0.01, outer_radius: float = 0.2, cells: int = 6, growth: float | None = None) -> dict:
    """Mesh the octant a <= r <= b of a spherical shell in the current gmsh model (rank 0 only).

    Args:
        radius: cavity radius a (m), > 0.
        outer_radius: outer radius b (m), > a.
        cells: cells along each edge of each of the three patches (>= 1); 2 cells span 90 degrees.
        growth: ratio of successive layer radii (> 1); None: about cubic cells at every radius.

    Returns:
        {"concrete": 1}: the volume's physical group.

    Raises:
        ValueError: naming the bad argument and its allowed range.
    """
    import gmsh
    a = check_length("radius", radius)
    b = check_length("outer_radius", outer_radius)
    if b <= a:
        raise ValueError(f"outer_radius = {b} must exceed radius = {a} (m)")
    n = check_count("cells", cells, 1)
    if growth is not None and not (math.isfinite(growth) and growth > 1.0):
        raise ValueError(f"growth = {growth!r} must be a finite ratio > 1 (or None)")
    require_empty_model("build_cavity")
    directions, quads = _patch_directions(n)
    radii = shell_radii(a, b, n, growth)
    m = directions.shape[0]
    coords = (radii[:, None, None] * directions[None, :, :]).reshape(-1, 3)
    layers = radii.size - 1
    bottom = (np.arange(layers)[:, None, None] * m + quads[None, :, :]).reshape(-1, 4)
    hexes = np.concatenate([bottom, bottom + m], axis=1)
    # right-handed: (x1 - x0) x (x3 - x0) . (x4 - x0) > 0, else swap the quads' orientation
    x = coords[hexes]
    vol = np.einsum("ij,ij->i", np.cross(x[:, 1] - x[:, 0], x[:, 3] - x[:, 0]), x[:, 4] - x[:, 0])
    flip = vol < 0
    hexes[flip] = hexes[flip][:, [0, 3, 2, 1, 4, 7, 6, 5]]
    gmsh.model.addDiscreteEntity(3, 1)
    gmsh.model.mesh.addNodes(3, 1, np.arange(1, coords.shape[0] + 1), coords.ravel())
    gmsh.model.mesh.addElementsByType(1, 5, np.arange(1, hexes.shape[0] + 1), (hexes + 1).ravel())
    groups = {"concrete": add_group(3, [1], "concrete")}
    assert groups["concrete"] == TAGS["concrete"]
    return groups
