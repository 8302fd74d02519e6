"""Pictures of a slab's damage and mesh advance on a vertical section (paper Fig. 12 and 14).

Reads a run's ``fields.h5`` (the XDMF companion the solver writes every ``field_interval``): the mesh,
the nodal displacement and the cell fields ``coupling`` (R), ``spent`` and a damage variable. The
section is the plane ``y = 0`` (the symmetry plane of a quarter or half model, the centre plane of a
whole slab): each cell with a face on it is drawn by that face at its current position.

* FE cells (R = 0): filled quadrilaterals coloured by damage;
* RK / coupled nodes on the plane (a node of a cell with R > 0): dots coloured by the largest damage of
  the plane cells they belong to;
* spent nodes (every plane cell they belong to is spent): black crosses.

Serial post-processing (rank 0 reads the file after the run); no solver objects needed.
"""
from __future__ import annotations

import numpy as np


def _times(group) -> list:
    """(time (s), dataset name) of one h5 function group, sorted by time."""
    out = []
    for key in group:
        try:
            out.append((float(key.replace("_", ".")), key))
        except ValueError:
            continue
    return sorted(out)


def read_section(path: str, times, damage: str = "delta", plane_y: float = 0.0, tol: float = 1e-9) -> list:
    """Section data at the stored field times nearest to ``times`` (s).

    Returns one dict per time: ``t`` (s), ``faces`` (m, 4, 2) current (x, z) of the plane faces (m),
    ``face_damage`` (m,), ``face_fe`` (m,) bool, ``nodes_xz`` (k, 2) current (x, z) of the plane nodes,
    ``node_damage`` (k,), ``node_rk`` (k,) bool, ``node_spent`` (k,) bool.
    """
    import h5py
    out = []
    with h5py.File(path, "r") as f:
        geometry = f["Mesh/mesh/geometry"]
        topology = f["Mesh/mesh/topology"]
        func = f["Function"]
        on_plane = np.abs(geometry[:, 1] - plane_y) < tol
        # the plane cells, found block by block: only the plane's rows are kept (post-processing runs after
        # the solve with the solver still alive, so a whole-mesh copy here would set the run's peak memory)
        block = 1 << 13
        plane_cells, faces = [], []
        for start in range(0, topology.shape[0], block):
            rows = np.asarray(topology[start:start + block], dtype=np.int64)
            hits = np.flatnonzero(on_plane[rows].sum(axis=1) == 4)
            plane_cells.append(start + hits)
            faces += [c[on_plane[c]] for c in rows[hits]]
        plane_cells = np.concatenate(plane_cells)
        if plane_cells.size == 0:
            raise ValueError(f"{path}: no cell has a face on the plane y = {plane_y} m")
        faces = np.array(faces)                                                  # (m, 4) node ids
        plane_nodes = np.unique(faces)
        X = geometry[plane_nodes]                # the plane nodes only (h5py reads increasing indices)
        faces = np.searchsorted(plane_nodes, faces)                              # into plane_nodes
        # order each face's nodes around its centre in the reference (x, z) plane
        centre = X[faces][:, :, [0, 2]].mean(axis=1)
        ang = np.arctan2(X[faces][:, :, 2] - centre[:, None, 1], X[faces][:, :, 0] - centre[:, None, 0])
        faces = np.take_along_axis(faces, np.argsort(ang, axis=1), axis=1)
        available = _times(func["displacement"])

        def plane_values(name, key):
            return func[name][key][plane_cells][:, 0] if name in func else np.zeros(plane_cells.size)
        for t_want in times:
            t, key = min(available, key=lambda tk: abs(tk[0] - t_want))
            x = X + func["displacement"][key][plane_nodes]
            # cells of a part without the damage variable (a projectile) have NaN: drawn as undamaged
            Rp, sp = plane_values("coupling", key), plane_values("spent", key) != 0.0
            dp = np.nan_to_num(plane_values(damage, key))
            node_damage = np.zeros(plane_nodes.size)
            node_rk = np.zeros(plane_nodes.size, dtype=bool)
            node_live = np.zeros(plane_nodes.size, dtype=bool)
            for k in range(4):
                np.maximum.at(node_damage, faces[:, k], dp)
                node_rk[faces[Rp > 0.0, k]] = True
                node_live[faces[~sp, k]] = True
            out.append(dict(t=t, faces=x[faces][:, :, [0, 2]], face_damage=dp, face_fe=(Rp == 0.0) & ~sp,
                            nodes_xz=x[:, [0, 2]], node_damage=node_damage, node_rk=node_rk & node_live,
                            node_spent=~node_live))
    return out


def plot_section(sections, png: str, title: str = "", damage_max: float = 2.0,
                 damage_label: str = "K&C damage delta", mirror_x: bool = False, dpi: int = 110) -> None:
    """One panel per section (time): FE faces filled, RK/coupled nodes as dots, spent nodes as crosses.

    ``mirror_x``: also draw the mirror image x -> -x (a quarter model's section shown as half the slab).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure
    n = len(sections)
    signs = (1.0, -1.0) if mirror_x else (1.0,)
    lo = np.min([s["nodes_xz"].min(axis=0) for s in sections], axis=0)
    hi = np.max([s["nodes_xz"].max(axis=0) for s in sections], axis=0)
    ref = sections[0]["faces"]
    thickness = float(np.ptp(ref[:, :, 1]))
    zmin = max(lo[1], float(ref[:, :, 1].min()) - 4.0 * thickness)      # particles far away: cut the view
    xlo, xhi = (-hi[0], hi[0]) if mirror_x else (lo[0], hi[0])
    width_in = 7.0
    panel_in = width_in * 0.86 * (hi[1] - zmin + 0.02) / (xhi - xlo + 0.02)
    fig = Figure(figsize=(width_in, n * (panel_in + 0.25) + 0.7))
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.1, right=0.88, top=1 - 0.45 / (n * (panel_in + 0.25) + 0.7), bottom=0.05, hspace=0.25)
    mappable = None
    for i, s in enumerate(sections):
        ax = fig.add_subplot(n, 1, i + 1)
        fe, rk, sp = s["face_fe"], s["node_rk"], s["node_spent"]
        for sign in signs:
            flip = np.array([sign, 1.0])
            if fe.any():
                pc = PolyCollection(s["faces"][fe] * flip, array=s["face_damage"][fe], cmap="viridis",
                                    clim=(0, damage_max), edgecolors="0.35", linewidths=0.15)
                ax.add_collection(pc)
                mappable = pc
            if rk.any():
                sc = ax.scatter(sign * s["nodes_xz"][rk, 0], s["nodes_xz"][rk, 1], c=s["node_damage"][rk],
                                cmap="viridis", vmin=0, vmax=damage_max, s=3, linewidths=0)
                mappable = mappable or sc
            if sp.any():
                ax.scatter(sign * s["nodes_xz"][sp, 0], s["nodes_xz"][sp, 1], marker="x", c="r", s=6,
                           linewidths=0.5)
        ax.set_xlim(xlo - 0.01, xhi + 0.01)
        ax.set_ylim(zmin - 0.01, hi[1] + 0.01)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        ax.set_ylabel("z [m]", fontsize=7)
        ax.set_title(f"t = {s['t'] * 1e3:.2f} ms: {int(fe.sum())} FE faces, {int(rk.sum())} RK/coupled nodes, "
                     f"{int(sp.sum())} spent nodes (x) on the section", fontsize=7, loc="left")
    fig.axes[-1].set_xlabel("x [m] (section y = 0" + (", mirrored to x < 0)" if mirror_x else ")"), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=8)
    if mappable is not None:
        cax = fig.add_axes([0.90, 0.25, 0.015, 0.5])
        cb = fig.colorbar(mappable, cax=cax)
        cb.set_label(damage_label, fontsize=8)
        cb.ax.tick_params(labelsize=7)
    fig.savefig(png, dpi=dpi)
