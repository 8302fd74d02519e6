"""Tests of the gmsh builders in ``fecrk.meshes``: hexahedra only, volumes, quality, tags, areas, rebar.

Each case builds a coarse mesh on rank 0, loads it with ``fecrk.dolfinx_compat.mesh_from_gmsh`` on
MPI.COMM_WORLD and checks, with sums reduced over the ranks:

* every cell is a hexahedron and its scaled Jacobian (det J / product of the edge lengths, at all 8
  corners) is above a bound: 0.99 for boxes, 0.70 (= sqrt(2)/2 less rounding) for O-grids, 0.6 for
  the projectile's nose, so no cell is inverted or badly skewed;
* the volume (assembled 1*dx) matches the analytic one -- exactly the inscribed-polygon prism for the
  O-grids, which is within 1 % of the cylinder at 32 cells around and converges as N^-2;
* the facet tags hold exactly the builder's ids and each group's area (assembled 1*ds) is analytic;
* the slab's rebar segments end on mesh nodes (1e-9 m), run along grid lines and add up to the layout.
"""
from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np
import pytest

gmsh = pytest.importorskip("gmsh")
dolfinx = pytest.importorskip("dolfinx")
import dolfinx.fem  # noqa: E402
import dolfinx.mesh  # noqa: E402
import ufl  # noqa: E402
from mpi4py import MPI  # noqa: E402

from fecrk import dolfinx_compat  # noqa: E402
from fecrk import meshes  # noqa: E402
from fecrk.meshes import TAGS  # noqa: E402

COMM = MPI.COMM_WORLD


@contextmanager
def gmsh_session(name="test"):
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add(name)
        yield
    finally:
        gmsh.finalize()


def build_and_load(builder, **kwargs):
    """Build on rank 0, load on all ranks; return (mesh, cell_tags, facet_tags, groups, extra)."""
    with gmsh_session():
        groups = builder(**kwargs) if COMM.rank == 0 else None
        extra = meshes.rebar_segments() if COMM.rank == 0 else None
        groups = COMM.bcast(groups, root=0)
        msh, ct, ft = dolfinx_compat.mesh_from_gmsh(COMM, gmsh.model, rank=0, gdim=3)
    return msh, ct, ft, groups, extra


def total(value):
    return COMM.allreduce(value, op=MPI.SUM)


def volume(msh):
    return total(dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * ufl.dx(domain=msh))))


def area(msh, ft, tag):
    """Area of the facets tagged ``tag``: re-tag them as 1 so one compiled form serves every group."""
    facets = np.sort(ft.indices[ft.values == tag]).astype(np.int32)
    one = dolfinx.mesh.meshtags(msh, msh.topology.dim - 1, facets, np.ones_like(facets))
    ds = ufl.Measure("ds", domain=msh, subdomain_data=one)
    return total(dolfinx.fem.assemble_scalar(dolfinx.fem.form(1.0 * ds(1))))


def min_scaled_jacobian(msh):
    """Smallest det J / (|J e1| |J e2| |J e3|) over the 8 corners of every cell (DOLFINx tensor order)."""
    X = msh.geometry.x[dolfinx_compat.geometry_dofmap_array(msh)]
    worst = np.inf
    for i in range(8):
        e = [X[:, i | b] - X[:, i & ~b] for b in (1, 2, 4)]
        det = np.einsum("ij,ij->i", e[0], np.cross(e[1], e[2]))
        scale = np.prod([np.linalg.norm(v, axis=1) for v in e], axis=0)
        worst = min(worst, float(np.min(det / scale)) if len(det) else np.inf)
    return COMM.allreduce(worst, op=MPI.MIN)


def check_common(msh, ct, ft, groups, volume_name):
    assert msh.topology.cell_type == dolfinx.mesh.CellType.hexahedron
    assert dolfinx_compat.cell_type_name(msh) == "hexahedron"
    assert all(TAGS[name] == tag for name, tag in groups.items())
    assert set(COMM.allreduce(set(np.unique(ct.values).tolist()), op=MPI.BOR)) == {groups[volume_name]}
    surface_ids = {t for n, t in groups.items() if 11 <= t <= 29}
    assert set(COMM.allreduce(set(np.unique(ft.values).tolist()), op=MPI.BOR)) == surface_ids


# -------------------------------------------------------------------------------------------- cube
@pytest.mark.parametrize("symmetry", [None, "quarter", "eighth"])
def test_cube(symmetry):
    s, n = 0.150, 4
    msh, ct, ft, g, _ = build_and_load(meshes.build_cube, side=s, cells=n, symmetry=symmetry)
    check_common(msh, ct, ft, g, "concrete")
    frac = {None: 1.0, "quarter": 0.25, "eighth": 0.125}[symmetry]
    assert total(dolfinx_compat.num_owned_cells(msh)) == round(n ** 3 * frac)
    assert volume(msh) == pytest.approx(frac * s ** 3, rel=1e-12)
    assert min_scaled_jacobian(msh) > 0.99
    face = s * s * (1.0 if symmetry is None else 0.25)  # horizontal section
    height = s if symmetry != "eighth" else s / 2
    half = s if symmetry is None else s / 2
    expected = {"top": face, "sides": (4 if symmetry is None else 2) * half * height}
    if symmetry == "eighth":
        expected["sym_z"] = face
        assert "bottom" not in g
    else:
        expected["bottom"] = face
    if symmetry:
        expected["sym_x"] = expected["sym_y"] = half * height
    assert set(expected) | {"concrete"} == set(g)
    for name, a in expected.items():
        assert area(msh, ft, g[name]) == pytest.approx(a, rel=1e-12), name


# ---------------------------------------------------------------------------------------- cylinder
@pytest.mark.parametrize("quarter", [False, True])
def test_cylinder(quarter):
    D, H, N = 0.1524, 0.3048, 32
    msh, ct, ft, g, _ = build_and_load(meshes.build_cylinder, diameter=D, height=H, radial_cells=2,
                                       axial_cells=4, circumferential_cells=N, quarter=quarter)
    check_common(msh, ct, ft, g, "concrete")
    frac = 0.25 if quarter else 1.0
    R = D / 2
    polygon = 0.5 * N * R ** 2 * math.sin(2 * math.pi / N)
    v = volume(msh)
    assert v == pytest.approx(frac * polygon * H, rel=1e-12)  # exact: the inscribed-polygon prism
    assert abs(v / (frac * math.pi * R ** 2 * H) - 1) < 0.01  # O-grid discretisation error < 1 %
    assert min_scaled_jacobian(msh) > 0.70
    expected = {"bottom": frac * polygon, "top": frac * polygon,
                "lateral": frac * N * 2 * R * math.sin(math.pi / N) * H}
    if quarter:
        expected["sym_x"] = expected["sym_y"] = R * H
    assert set(expected) | {"concrete"} == set(g)
    for name, a in expected.items():
        assert area(msh, ft, g[name]) == pytest.approx(a, rel=1e-12), name


def test_cylinder_volume_converges():
    """Volume error against pi R^2 H falls like N^-2 (factor ~4 per doubling of the cells around)."""
    D, H = 0.1524, 0.3048
    errors = []
    for N in (16, 32, 64):
        msh, *_ = build_and_load(meshes.build_cylinder, diameter=D, height=H, radial_cells=1, axial_cells=1,
                                 circumferential_cells=N, quarter=True)
        errors.append(1 - volume(msh) / (0.25 * math.pi * (D / 2) ** 2 * H))
    assert errors[0] > errors[1] > errors[2] > 0
    assert errors[0] / errors[1] == pytest.approx(4, rel=0.02)
    assert errors[2] < 0.002


# -------------------------------------------------------------------------------------------- slab
SLAB_CASES = {
    # Section 4.3, coarse quarter: the bars are not on multiples of h, so the grid is non-uniform
    "sec43_quarter": dict(kw=dict(cells_xy=16, cells_z=4), quarter=True, bars=16,
                          levels=(0.03175, 0.05715, 0.09525, 0.12065)),
    # Section 4.3, full slab
    "sec43_full": dict(kw=dict(cells_xy=32, cells_z=6, quarter=False), quarter=False, bars=16,
                       levels=(0.03175, 0.05715, 0.09525, 0.12065)),
    # Section 4.4: 101.6 mm, #6 at 152.4 mm, no load patch
    "sec44_quarter": dict(kw=dict(thickness=0.1016, rebar=meshes.REBAR_SEC44, cells_xy=24, cells_z=4,
                                  load_patch=None), quarter=True, bars=8, levels=(0.0254, 0.0762)),
}


@pytest.mark.parametrize("case", list(SLAB_CASES))
def test_slab(case):
    spec = SLAB_CASES[case]
    L = W = 1.2192
    t = spec["kw"].get("thickness", 0.1524)
    a = spec["kw"].get("load_patch", 0.2032)
    quarter = spec["quarter"]
    msh, ct, ft, g, segs = build_and_load(meshes.build_slab, **spec["kw"])
    check_common(msh, ct, ft, g, "concrete")
    frac = 0.25 if quarter else 1.0
    assert volume(msh) == pytest.approx(frac * L * W * t, rel=1e-12)
    assert min_scaled_jacobian(msh) > 0.99
    lx = L / 2 if quarter else L
    expected = {"bottom": frac * L * W, "top": frac * (L * W - (a or 0) ** 2),
                "edges": (2 if quarter else 4) * lx * t}
    if a:
        expected["load_patch"] = frac * a * a
    if quarter:
        expected["sym_x"] = expected["sym_y"] = lx * t
    assert set(expected) | {"concrete", "rebar"} == set(g)
    for name, ar in expected.items():
        assert area(msh, ft, g[name]) == pytest.approx(ar, rel=1e-12), name

    # --- rebar (lives on rank 0 only: gather the mesh nodes there)
    nodes = COMM.gather(msh.geometry.x, root=0)
    if COMM.rank != 0:
        return
    from scipy.spatial import cKDTree
    nodes = np.concatenate(nodes)
    assert segs.ndim == 3 and segs.shape[1:] == (2, 3) and len(segs) > 0
    dist, _ = cKDTree(nodes).query(segs.reshape(-1, 3))
    assert dist.max() < 1e-9
    d = segs[:, 1] - segs[:, 0]
    lengths = np.linalg.norm(d, axis=1)
    assert lengths.min() > 0
    assert np.all(np.count_nonzero(np.abs(d) > 1e-12, axis=1) == 1)  # each segment along one axis
    # bars per face and direction (full slab) x 2 faces x 2 directions, each the modelled length
    expected_length = 2 * 2 * (spec["bars"] // (2 if quarter else 1)) * lx
    assert lengths.sum() == pytest.approx(expected_length, rel=1e-12)
    assert lengths.sum() == pytest.approx(meshes.slab_rebar_length(
        L, W, quarter, spec["kw"].get("rebar", meshes.REBAR_SEC43)), rel=1e-12)
    assert np.allclose(sorted(set(np.round(segs[:, :, 2].ravel(), 9))), spec["levels"], atol=1e-12)
    # bar lines: outer (x) bars at the documented spacing, none on the symmetry planes
    spacing = spec["kw"].get("rebar", meshes.REBAR_SEC43).spacing
    ys = np.unique(np.round(segs[np.abs(d[:, 0]) > 1e-12][:, :, 1], 9))
    assert np.allclose(np.diff(ys), spacing) and np.min(np.abs(ys)) == pytest.approx(spacing / 2)


# ------------------------------------------------------------------------------------- slab grading
H43 = 1.2192 / 96  # the default in-plane cell (12.7 mm)


def axis_cells(coords):
    """Cell sizes along one axis from the (gathered) node coordinates of a tensor grid."""
    g = np.unique(np.round(coords, 12))
    return g, np.diff(g)


def test_slab_graded():
    """Section 4.3 quarter, cells_xy = 96, graded at 1.25: h under the patch, growth <= 1.25 outward,
    bars still on nodes, exact volume and areas, the promised cell counts."""
    kw = dict(grading_ratio=1.25)
    msh, ct, ft, g, segs = build_and_load(meshes.build_slab, **kw)
    check_common(msh, ct, ft, g, "concrete")
    L, t, a = 1.2192, 0.1524, 0.2032
    assert g.cell_counts == meshes.slab_cell_counts(**kw) == (6875, 25344)
    assert total(dolfinx_compat.num_owned_cells(msh)) == 6875
    assert volume(msh) == pytest.approx(0.25 * L * L * t, rel=1e-12)
    assert min_scaled_jacobian(msh) > 0.99
    expected = {"bottom": 0.25 * L * L, "top": 0.25 * (L * L - a * a), "load_patch": 0.25 * a * a,
                "edges": 2 * L / 2 * t, "sym_x": L / 2 * t, "sym_y": L / 2 * t}
    for name, ar in expected.items():
        assert area(msh, ft, g[name]) == pytest.approx(ar, rel=1e-12), name
    nodes = COMM.gather(msh.geometry.x, root=0)
    if COMM.rank != 0:
        return
    from scipy.spatial import cKDTree
    nodes = np.concatenate(nodes)
    for axis in (0, 1):
        grid, d = axis_cells(nodes[:, axis])
        fine = grid[1:] <= a / 2 + 1e-12
        assert np.allclose(d[fine], H43, rtol=1e-9, atol=0) and np.count_nonzero(fine) == 8
        assert d.min() == pytest.approx(H43, rel=1e-9)  # the finest cell (sets dt) is h
        assert np.all(np.diff(d) >= -1e-12)  # non-decreasing away from the centre
        assert np.max(d[1:] / d[:-1]) <= 1.25 + 1e-9
        assert d.max() <= 4 * H43 * (1 + 1e-12)
    _, dz = axis_cells(nodes[:, 2])
    assert len(dz) == 11  # through the thickness as without grading
    dist, _ = cKDTree(nodes).query(segs.reshape(-1, 3))
    assert dist.max() < 1e-9
    dvec = segs[:, 1] - segs[:, 0]
    assert np.all(np.count_nonzero(np.abs(dvec) > 1e-12, axis=1) == 1)
    assert np.linalg.norm(dvec, axis=1).sum() == pytest.approx(meshes.slab_rebar_length(), rel=1e-12)
    ys = np.unique(np.round(segs[np.abs(dvec[:, 0]) > 1e-12][:, :, 1], 9))
    assert np.allclose(np.diff(ys), 0.0762) and ys.min() == pytest.approx(0.0381)


def gmsh_grid(**kw):
    """(groups, node coordinates sorted by tag) of build_slab(**kw), gmsh only."""
    with gmsh_session():
        g = meshes.build_slab(**kw)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        return g, xyz.reshape(-1, 3)[np.argsort(tags)]


def test_slab_grading_off_is_uniform():
    """grading_ratio = 1 (with any fine_radius / cap) is today's mesh, node for node, bit for bit."""
    if COMM.rank != 0:
        return
    g0, x0 = gmsh_grid()
    g1, x1 = gmsh_grid(grading_ratio=1.0, fine_radius=0.3, max_cell_ratio=2.0)
    assert np.array_equal(x0, x1) and g0 == g1
    assert g0.cell_counts == g1.cell_counts == meshes.slab_cell_counts() == (25344, 25344)
    for axis in (0, 1):  # the documented uniform 12.7 mm grid
        grid = np.unique(np.round(x0[:, axis], 12))
        assert np.allclose(grid, H43 * np.arange(49), rtol=0, atol=1e-11)


@pytest.mark.parametrize("kw, counts", [
    (dict(grading_ratio=1.25), (6875, 25344)),               # recommended: 72.9 % fewer cells
    (dict(grading_ratio=1.25, quarter=False), (27500, 101376)),  # the whole slab: exactly 4 quarters
    (dict(grading_ratio=1.2), (14256, 25344)),               # 1.2 cannot reach 3h on the 6h bar lattice
    (dict(grading_ratio=1.25, max_cell_ratio=2.0), (14256, 25344)),
    (dict(grading_ratio=1.25, fine_radius=0.2), (10571, 25344)),
    (dict(thickness=0.1016, rebar=meshes.REBAR_SEC44, cells_xy=48, cells_z=8, load_patch=None,
          grading_ratio=1.25, fine_radius=0.1524), (2312, 4608)),
])
def test_slab_cell_counts(kw, counts):
    assert meshes.slab_cell_counts(**kw) == counts


def test_graded_sizes_short_interval():
    """A break closer than the cells (no monotone grading exists): equal cells there, every break a
    node, and growth resumes from the size before the drop (never finer than uniform after it)."""
    from fecrk.meshes._common import graded_cells, grid_nodes, subdivide
    h = 0.0381
    breaks = [0.0, 0.1016, 0.1143, 0.1905, 0.2667, 0.3429, 0.4191, 0.4953, 0.5715, 0.6096]
    coords, counts = graded_cells(breaks, h, 0.1016, 1.25, 4 * h, splits=[0.1016])
    x = grid_nodes(coords, counts)
    assert 0.1016 in coords
    for b in breaks:
        assert np.min(np.abs(x - b)) < 1e-15
    d = np.diff(x)
    fine_last = d[np.flatnonzero(x[1:] <= 0.1016 + 1e-12)[-1]]  # 31.75 mm: 63.5 mm in two cells
    assert d[x[1:] > 0.1144].min() >= fine_last - 1e-12  # not finer after the 12.7 mm cell
    assert len(d) <= sum(subdivide(breaks, h, [0.1016])[1])  # no more cells than the uniform grid


# -------------------------------------------------------------------------------------- projectile
@pytest.mark.parametrize("tilt", [0.0, 15.0])
def test_projectile(tilt):
    kw = dict(mass=16.0, density=7850.0, diameter=0.1016, nose_length=0.1016, tip_diameter=0.0254,
              circumferential_cells=16, radial_cells=2, body_cells=4, nose_cells=3)
    tip = np.array([0.0, 0.0, 0.2])
    msh, ct, ft, g, _ = build_and_load(meshes.build_projectile, tilt_deg=tilt, tip=tuple(tip), **kw)
    check_common(msh, ct, ft, g, "projectile")
    assert g == {"projectile": 2, "surface": 20}
    assert volume(msh) * kw["density"] == pytest.approx(kw["mass"], rel=1e-12)
    assert min_scaled_jacobian(msh) > 0.6
    N, R, r, hn = 16, 0.0508, 0.0127, 0.1016
    body = meshes.projectile_body_length(16.0, 7850.0, 0.1016, hn, 0.0254, N)
    assert 0.15 < body < 0.30
    poly = lambda rad: 0.5 * N * rad ** 2 * math.sin(2 * math.pi / N)  # noqa: E731
    chord = lambda rad: 2 * rad * math.sin(math.pi / N)  # noqa: E731
    slant = math.hypot(hn, (R - r) * math.cos(math.pi / N))
    expected = poly(r) + poly(R) + N * chord(R) * body + N * 0.5 * (chord(R) + chord(r)) * slant
    assert area(msh, ft, g["surface"]) == pytest.approx(expected, rel=1e-12)
    # placement: nodes between the tip plane and the back plane along the tilted axis
    th = math.radians(tilt)
    axis = np.array([math.sin(th), 0.0, math.cos(th)])
    s = (msh.geometry.x - tip) @ axis
    assert COMM.allreduce(s.min(), op=MPI.MIN) == pytest.approx(0.0, abs=1e-12)
    assert COMM.allreduce(s.max(), op=MPI.MAX) == pytest.approx(hn + body, rel=1e-12)


# ---------------------------------------------------------------------------------------- validation
BAD_ARGS = [
    (meshes.build_cube, dict(side=0.0), "side"),
    (meshes.build_cube, dict(side=float("nan")), "side"),
    (meshes.build_cube, dict(cells=0), "cells"),
    (meshes.build_cube, dict(cells=5, symmetry="quarter"), "cells"),
    (meshes.build_cube, dict(symmetry="half"), "symmetry"),
    (meshes.build_cylinder, dict(diameter=-0.1), "diameter"),
    (meshes.build_cylinder, dict(height=0), "height"),
    (meshes.build_cylinder, dict(radial_cells=0), "radial_cells"),
    (meshes.build_cylinder, dict(axial_cells=2.5), "axial_cells"),
    (meshes.build_cylinder, dict(circumferential_cells=12), "circumferential_cells"),
    (meshes.build_cylinder, dict(core_ratio=0.8), "core_ratio"),
    (meshes.build_slab, dict(length=0), "length"),
    (meshes.build_slab, dict(cells_xy=0), "cells_xy"),
    (meshes.build_slab, dict(cells_z=-1), "cells_z"),
    (meshes.build_slab, dict(load_patch=2.0), "load_patch"),
    (meshes.build_slab, dict(thickness=0.1016), "rebar.cover"),  # stacked #8 mats do not fit
    (meshes.build_slab, dict(rebar=meshes.RebarLayout(0.0254, 0.0, 0.03)), "rebar.spacing"),
    (meshes.build_slab, dict(grading_ratio=0.9), "grading_ratio"),
    (meshes.build_slab, dict(grading_ratio=2.5), "grading_ratio"),
    (meshes.build_slab, dict(grading_ratio=1.2, fine_radius=-0.1), "fine_radius"),
    (meshes.build_slab, dict(grading_ratio=1.2, max_cell_ratio=0.5), "max_cell_ratio"),
    (meshes.build_slab, dict(grading_ratio=1.2, load_patch=None), "fine_radius"),
    (meshes.slab_cell_counts, dict(grading_ratio=1.2, load_patch=None), "fine_radius"),
    (meshes.slab_cell_counts, dict(load_patch=2.0), "load_patch"),
    (meshes.build_projectile, dict(mass=0), "mass"),
    (meshes.build_projectile, dict(density=-1), "density"),
    (meshes.build_projectile, dict(diameter=0), "diameter"),
    (meshes.build_projectile, dict(tip_diameter=0.2), "tip_diameter"),
    (meshes.build_projectile, dict(nose_cells=0), "nose_cells"),
    (meshes.build_projectile, dict(mass=1.0), "mass"),  # nose heavier than the whole fragment
]


@pytest.mark.parametrize("builder, kwargs, name", BAD_ARGS,
                         ids=[f"{b.__name__}-{n}-{i}" for i, (b, _, n) in enumerate(BAD_ARGS)])
def test_invalid_arguments(builder, kwargs, name):
    with gmsh_session():
        with pytest.raises(ValueError, match=name.replace(".", r"\.")):
            builder(**kwargs)


def test_write_msh(tmp_path):
    with gmsh_session():
        if COMM.rank == 0:
            meshes.build_cube(cells=2)
            path = meshes.write_msh(tmp_path / "cube.msh")
            assert path.exists() and path.stat().st_size > 0


def test_one_body_per_model():
    """A second builder in a non-empty model is refused (gmsh 4.8 would crash re-meshing it); separate
    models for the Section 4.4 slab and fragment both load."""
    with gmsh_session():
        if COMM.rank == 0:
            meshes.build_slab(thickness=0.1016, rebar=meshes.REBAR_SEC44, cells_xy=8, cells_z=2, load_patch=None)
            with pytest.raises(RuntimeError, match="empty gmsh model"):
                meshes.build_projectile()
            n_bars = len(meshes.rebar_segments())
        slab, *_ = dolfinx_compat.mesh_from_gmsh(COMM, gmsh.model, rank=0, gdim=3)
        gmsh.model.add("fragment")
        if COMM.rank == 0:
            meshes.build_projectile(tilt_deg=15.0, tip=(0.0, 0.0, 0.2))
            assert len(meshes.rebar_segments()) == 0  # the current model is the fragment's
            gmsh.model.setCurrent("test")
            assert len(meshes.rebar_segments()) == n_bars
            gmsh.model.setCurrent("fragment")
        frag, *_ = dolfinx_compat.mesh_from_gmsh(COMM, gmsh.model, rank=0, gdim=3)
    assert volume(slab) == pytest.approx(0.25 * 1.2192 ** 2 * 0.1016, rel=1e-12)
    assert volume(frag) * 7850.0 == pytest.approx(16.0, rel=1e-12)


def test_angular_sectors_split_equal_counts_in_angle_order():
    """Each of n sectors gets n_cells / n cells (to one column), every cell of sector r lies at a smaller or
    equal angle about the centre than every cell of sector r + 1, and no column is cut."""
    from fecrk.mesh import angular_sectors
    rng = np.random.default_rng(7)
    xy = rng.uniform(0.0, 1.0, (300, 2))
    layers = 4
    centroids = np.array([(x, y, z) for x, y in xy for z in (np.arange(layers) + 0.5) / layers * 0.1])
    owner = angular_sectors((0.0, 0.0))
    for n in (1, 2, 3, 7):
        dest = owner(centroids, n)
        counts = np.bincount(dest, minlength=n)
        assert counts.sum() == centroids.shape[0] and counts.max() - counts.min() <= layers
        angle = np.arctan2(centroids[:, 1], centroids[:, 0])
        for r in range(n - 1):
            assert angle[dest == r].max() <= angle[dest == r + 1].min()
        assert np.all(dest.reshape(-1, layers) == dest.reshape(-1, layers)[:, :1])     # columns whole
    # the quarter slab's regular grid on two ranks: the diagonal halves (the diagonal's columns split by
    # distance from the centre), one column of difference at most
    g = (np.arange(8) + 0.5) / 8
    grid = np.array([(x, y, z) for x in g for y in g for z in (0.25, 0.75)])
    dest = angular_sectors((0.0, 0.0))(grid, 2)
    assert np.all(dest[grid[:, 1] < grid[:, 0]] == 0) and np.all(dest[grid[:, 1] > grid[:, 0]] == 1)
    assert np.count_nonzero(dest == 0) == 64
