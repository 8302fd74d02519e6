"""The slab and the projectile of Section 4.4 in one gmsh model (two disjoint bodies, one DOLFINx mesh).

gmsh 4.8 crashes when a second builder meshes into a model that already holds a meshed body
(:func:`fecrk.meshes._common.require_empty_model`), so each body is meshed by its own builder in its
own model (:func:`fecrk.meshes.build_slab`, :func:`fecrk.meshes.build_projectile`) and the two meshes
are then copied, nodes, hexahedra and tagged facets, into a third model of *discrete* entities
(``gmsh.model.addDiscreteEntity``), with node and element tags renumbered 1..N (DOLFINx's reader wants
contiguous node tags). The bodies share no node: they meet by contact only.

Placement (m): the slab is :func:`build_slab`'s [-L/2, L/2] x [-W/2, W/2] x [0, t] (x, y >= 0 for the
quarter, y >= 0 for the half); the projectile flies nose first along ``(-sin a, 0, -cos a)`` (a the
obliquity: its axis is tilted by a about y, in the x-z plane), its axis through the top-face centre
(0, 0, t), and its nearest point (the lowest node of the nose: ``x_i cos a - r_i sin a`` over the nose
stations) ``gap`` away from the top face *along the flight direction* (``gap cos a`` above it). At normal
incidence the tip-face centre is at (0, 0, t + gap), nose down.

Physical groups of the merged model (ids of :data:`fecrk.meshes._common.TAGS`): volumes "concrete" (1,
the slab) and "projectile" (2); surfaces "bottom" (11), "top" (12, the slab's whole top face), "edges"
(18), "surface" (20, the projectile's outer skin) and, for the quarter, "sym_x" (15) and "sym_y" (16)
holding the cut planes of both bodies ("sym_y" alone for the half). The rebar stays in the slab's model:
:func:`build_penetration` returns its segments.
"""
from __future__ import annotations

import numpy as np

import math

from ._common import TAGS, check_length, require_empty_model
from .projectile import build_projectile, nose_stations
from .slab import REBAR_SEC44, build_slab, rebar_segments

#: gmsh element types of the copied mesh: 8-node hexahedra and 4-node quadrangles
_HEX, _QUAD = 5, 3


def _read_body(groups: dict) -> dict:
    """Nodes (tags, xyz) of the current model, its hexahedra and the quads of each surface group."""
    import gmsh
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    body = {"tags": np.asarray(tags, dtype=np.int64), "xyz": np.asarray(xyz).reshape(-1, 3), "faces": {}}
    conn = []
    for v in gmsh.model.getEntities(3):
        types, _, nodes = gmsh.model.mesh.getElements(3, v[1])
        for t, n in zip(types, nodes):
            if t != _HEX:
                raise RuntimeError(f"expected only hexahedra, got gmsh element type {t}")
            conn.append(np.asarray(n, dtype=np.int64).reshape(-1, 8))
    body["hexes"] = np.concatenate(conn)
    for name, gid in groups.items():
        dims = [d for d, g in gmsh.model.getPhysicalGroups() if g == gid]
        if dims != [2]:
            continue
        quads = []
        for e in gmsh.model.getEntitiesForPhysicalGroup(2, gid):
            types, _, nodes = gmsh.model.mesh.getElements(2, e)
            quads += [np.asarray(n, dtype=np.int64).reshape(-1, 4) for t, n in zip(types, nodes) if t == _QUAD]
        body["faces"][name] = np.concatenate(quads) if quads else np.zeros((0, 4), dtype=np.int64)
    return body


def build_penetration(slab: dict = None, projectile: dict = None, gap: float = 0.05, obliquity_deg: float = 0.0,
                      slab_offset=(0.0, 0.0)):
    """Mesh slab and projectile (each by its builder, in its own model) and merge them into the model
    ``"penetration"``, which is left current (pass it to ``fecrk.dolfinx_compat.mesh_from_gmsh``).

    Args:
        slab: keyword arguments of :func:`build_slab` (``quarter`` and ``half`` are passed to both builders;
            default ``rebar = REBAR_SEC44`` and ``load_patch = None``).
        projectile: keyword arguments of :func:`build_projectile` (``tip``, ``tilt_deg``, ``quarter`` and
            ``half`` are set here).
        gap: distance (m) from the projectile's nearest point to the slab's top face along the flight
            direction, > 0.
        slab_offset: (dx, dy) (m) the slab (and its bars) is moved by, so that the flight line through (0, 0)
            can miss the slab's grid lines (whole model only: quarter and half need the slab's centre planes).
        obliquity_deg: angle of the flight direction to the slab normal (degrees), in [0, 90); not 0
            needs the half (``slab["half"]``) or the whole model.

    Returns:
        (groups, segments, info): groups name -> id of the merged model; the rebar segments (n, 2, 3) (m);
        info dict with ``slab_nodes``, ``slab_cells``, ``projectile_nodes``, ``projectile_cells``,
        ``cell_counts`` (the slab's), ``tip_centre`` (m) and ``flight_direction`` (unit vector).

    Raises:
        ValueError: as the builders, or a non-positive gap.
    """
    import gmsh
    slab = dict(slab or {})
    projectile = dict(projectile or {})
    g = check_length("gap", gap)
    slab.setdefault("rebar", REBAR_SEC44)
    slab.setdefault("load_patch", None)
    half = bool(slab.get("half", False))
    quarter = bool(slab.get("quarter", True)) and not half
    slab.update(quarter=quarter, half=half)
    t = float(slab.get("thickness", 0.1524))
    a = float(obliquity_deg)
    if not (math.isfinite(a) and 0.0 <= a < 90.0):
        raise ValueError(f"obliquity_deg must be in [0, 90) degrees, got {obliquity_deg!r}")
    if a and quarter:
        raise ValueError("an oblique impact (obliquity_deg > 0) has one symmetry plane: use half or the whole, "
                         "not quarter")
    offset = np.array([float(slab_offset[0]), float(slab_offset[1]), 0.0])
    if not np.all(np.isfinite(offset)):
        raise ValueError(f"slab_offset = {tuple(slab_offset)!r} must be two finite lengths (m)")
    if np.any(offset != 0.0) and (quarter or half):
        raise ValueError(f"slab_offset = {tuple(slab_offset)!r} needs the whole model: a quarter or half model's "
                         "symmetry planes are the slab's centre planes")
    if any(k in projectile for k in ("tip", "quarter", "half", "tilt_deg")):
        raise ValueError("build_penetration places the projectile itself: do not pass tip, tilt_deg, quarter or half")
    # nearest point: the lowest node of the nose stations after the tilt (the rim on the +x side)
    sa, ca = math.sin(math.radians(a)), math.cos(math.radians(a))
    p = projectile
    diameter = p.get("diameter", 0.1016)
    stations = nose_stations(p.get("nose", "cone"), diameter, p.get("nose_length", 0.1016),
                             diameter if p.get("nose") == "flat" else p.get("tip_diameter", 0.0254),
                             p.get("crh", 3.0), p.get("nose_cells", 5))
    s = g - min(x - r * sa / ca for x, r in stations)       # tip centre to (0, 0, t) along the axis
    tip_centre = (s * sa, 0.0, t + s * ca)
    projectile.update(quarter=quarter, half=half, tip=tip_centre, tilt_deg=a)

    bodies = []
    gmsh.model.add("penetration-slab")
    sg = build_slab(**slab)
    segments = rebar_segments() + offset
    body = _read_body(dict(sg))
    body["xyz"] = body["xyz"] + offset
    bodies.append(("concrete", body))
    gmsh.model.add("penetration-projectile")
    pg = build_projectile(**projectile)
    bodies.append(("projectile", _read_body(pg)))

    gmsh.model.add("penetration")
    require_empty_model("build_penetration")
    groups, faces = {}, {}
    next_node, next_elem = 1, 1
    info = {"cell_counts": tuple(sg.cell_counts), "tip_centre": tuple(float(v) for v in tip_centre),
            "flight_direction": (-sa, 0.0, -ca)}
    for name, body in bodies:
        vol = gmsh.model.addDiscreteEntity(3)
        new = np.arange(next_node, next_node + body["tags"].size, dtype=np.int64)
        lookup = np.zeros(int(body["tags"].max()) + 1, dtype=np.int64)
        lookup[body["tags"]] = new
        gmsh.model.mesh.addNodes(3, vol, new.tolist(), body["xyz"].ravel().tolist())
        hexes = lookup[body["hexes"]]
        gmsh.model.mesh.addElementsByType(vol, _HEX, list(range(next_elem, next_elem + len(hexes))),
                                          hexes.ravel().tolist())
        next_elem += len(hexes)
        next_node += new.size
        groups[name] = TAGS[name]
        gmsh.model.addPhysicalGroup(3, [vol], TAGS[name])
        gmsh.model.setPhysicalName(3, TAGS[name], name)
        key = "slab" if name == "concrete" else "projectile"
        info[f"{key}_nodes"] = int(new.size)
        info[f"{key}_cells"] = int(len(hexes))
        for fname, quads in body["faces"].items():
            faces.setdefault(fname, []).append(lookup[quads])
    for fname, parts in faces.items():
        quads = np.concatenate(parts)
        if not quads.size:
            continue
        ent = gmsh.model.addDiscreteEntity(2)
        gmsh.model.mesh.addElementsByType(ent, _QUAD, list(range(next_elem, next_elem + len(quads))),
                                          quads.ravel().tolist())
        next_elem += len(quads)
        gmsh.model.addPhysicalGroup(2, [ent], TAGS[fname])
        gmsh.model.setPhysicalName(2, TAGS[fname], fname)
        groups[fname] = TAGS[fname]
    return groups, segments, info
