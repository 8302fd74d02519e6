"""Variationally consistent integration (fecrk.meshfree.vci): the integration constraint, in numbers.

For every node I, sum over all Gauss points of V0_p dPsi_I/dX(X_p) must equal the boundary integral
b_I = oint Psi_I N dGamma. Checked on the irregular gmsh O-grid cylinder and a randomly distorted box,
RK rows at s = 1.01 and 1.6 in all cells or in the interior cells only (boundary-touching cells FE):
before (printed) and after the correction; a uniform stress through the real force kernels gives
zero interior forces and sigma . b_I at the boundary, also in an affinely deformed configuration
(the patch test in the Galerkin sense); the corrected rows keep linear reproduction; on a regular
grid at s = 1.01 the correction is zero.
"""
import numpy as np
import pytest

from fecrk.elements import hex_fe
from fecrk.meshfree import rk
from fecrk.meshfree import vci
from fecrk.elements import hex_rk
from fecrk.materials import LinearElastic

D2FB = np.array([0, 1, 3, 2, 4, 5, 7, 6])
MAT = LinearElastic(density=2400.0, youngs_modulus=30e9, poissons_ratio=0.2)
SIGMA = np.array([3.0, -2.0, 1.5, 0.7, -0.4, 0.9]) * 1e6


def hex_grid(n, jitter=0.0, seed=0):
    ijk = np.stack(np.meshgrid(*[np.arange(n + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    X = ijk * 0.01
    if jitter:
        rng = np.random.default_rng(seed)
        interior = np.all((ijk > 0) & (ijk < n), axis=1)
        X[interior] += jitter * 0.01 * (rng.random((interior.sum(), 3)) - 0.5)
    node = lambda i, j, k: (i * (n + 1) + j) * (n + 1) + k  # noqa: E731
    ci, cj, ck = (a.ravel() for a in np.meshgrid(*[np.arange(n)] * 3, indexing="ij"))
    cells = np.stack([node(ci + (v & 1), cj + ((v >> 1) & 1), ck + ((v >> 2) & 1)) for v in range(8)], 1)
    return X, np.ascontiguousarray(cells[:, D2FB]).astype(np.int64)


@pytest.fixture(scope="module")
def cylinder():
    from conftest import small_cylinder_mesh
    md = small_cylinder_mesh()
    quads = md.boundary_facet_quads()
    return md.X.copy(), md.cells.copy(), quads, md.nodes_on_box_face("zmin")


@pytest.fixture(scope="module")
def box():
    X, cells = hex_grid(6, jitter=0.45, seed=11)
    return X, cells, vci.exterior_facets(cells)[0], np.flatnonzero(X[:, 2] < 1e-12)


def build_case(X, cells, quads, support, fe_cells, R_value=1.0, trace="fe"):
    """Tables and b as RKPointSet would build them, with FE cells where ``fe_cells``."""
    R = np.where(fe_cells, 0.0, R_value)
    points = np.flatnonzero(R > 0)
    fe_points = np.flatnonzero(R == 0)
    h = rk.nodal_spacing(X, cells)
    T = rk.build_rk_tables(X, h, hex_rk.cell_centroids(cells[points], X), support)
    tables = hex_rk.build_point_tables(cells, X, points, R[points], T)
    owners = vci.facet_owners(quads, cells)
    assert np.all(owners >= 0)
    b = vci.boundary_shape_integrals(X, h, support, cells, R, quads, owners, trace=trace)
    return tables, points, fe_points, b


def layout(name, X, cells, quads, zmin):
    if name == "all-RK":
        return np.zeros(len(cells), dtype=bool)
    if name == "RK-interior":        # cells touching the boundary stay FE
        return np.isin(cells, np.unique(quads)).any(axis=1)
    return np.isin(cells, zmin).any(axis=1)   # "FE-zmin": method=rk with the bottom fixed


def kernel_forces(cells, x, points, fe_points, tables, stress):
    """Internal forces of a uniform Cauchy stress through the solver's FE and RK kernels."""
    nc = len(cells)
    state = (np.tile(stress, (nc, 1)), np.zeros((nc, 1)), np.full(nc, MAT.wave_modulus()), np.zeros(nc),
             np.zeros(nc), np.zeros((nc, 13)))
    mats = (np.zeros(nc, dtype=np.int64), np.array([MAT.kind], dtype=np.int64), MAT.params[None, :].copy(),
            np.array([MAT.density]))
    ctrl = (0.0, 0.0, 0.0, 0.0, False)
    force = np.zeros_like(x)
    geometry = (cells, x, np.zeros_like(x))
    out = hex_fe.fe_forces(fe_points, geometry, state, mats, ctrl, force, np.empty(hex_fe.SCRATCH_SIZE))
    assert out[6] == hex_fe.FAIL_NONE
    out = hex_rk.rk_forces(points, np.arange(len(points)), geometry, tables, state, mats, ctrl, force,
                           hex_rk.make_rk_scratch())
    assert out[6] == hex_rk.FAIL_NONE
    return force


def tensor(s):
    return np.array([[s[0], s[3], s[5]], [s[3], s[1], s[4]], [s[5], s[4], s[2]]])


CASES = [(mesh, s, lay) for mesh in ("cylinder", "box") for s in (1.01, 1.6)
         for lay in ("all-RK", "RK-interior", "FE-zmin")]


@pytest.mark.parametrize("mesh,support,lay", CASES)
def test_integration_constraint_and_uniform_stress(mesh, support, lay, request):
    X, cells, quads, zmin = request.getfixturevalue(mesh)
    tables, points, fe_points, b = build_case(X, cells, quads, support, layout(lay, X, cells, quads, zmin))
    r0, gross = vci.constraint_residual(tables, cells, X, fe_points, b)
    new, info = vci.vci_correct(tables, points, cells, X, fe_points, b, return_info=True)
    r1, _ = vci.constraint_residual(new, cells, X, fe_points, b)
    before = np.abs(r0).max() / gross.max()
    after = np.abs(r1).max() / gross.max()
    print(f"\n{mesh} s={support} {lay}: constraint error before {before:.2e}, after {after:.2e} "
          f"({info['iterations']} CG iterations, largest correction {info['max_correction']:.2f} of max |dPsi|)")
    # (1) before: the one-point rule misses the constraint; after: it holds for every node
    assert before > 1e-3
    assert after < 1e-12
    assert info["uncorrectable"].size == 0
    # same CSR structure, psi and volume0 untouched
    for k in (0, 1, 2, 4):
        assert new[k] is tables[k] or np.array_equal(new[k], tables[k])
    # (3) linear reproduction of the corrected gradients at every point
    off, nodes, psi, dpsi, V0 = new
    row = np.repeat(np.arange(len(points)), np.diff(off))
    s0 = np.zeros((len(points), 3))
    np.add.at(s0, row, dpsi)
    s1 = np.zeros((len(points), 3, 3))
    np.add.at(s1, row, X[nodes][:, :, None] * dpsi[:, None, :])
    h = np.cbrt(V0)[:, None]
    assert np.abs(s0 * h).max() < 1e-12
    assert np.abs(s1 - np.eye(3)).max() < 1e-12
    # (2) uniform stress through the kernels: interior nodes 0, boundary nodes sigma . b_I; also in an
    # affinely deformed configuration x = G X + c (F = G at every point, P = J sigma G^-T uniform)
    boundary = np.zeros(len(X), dtype=bool)
    boundary[np.unique(quads)] = True
    assert np.all(b[~boundary] == 0.0)
    G = np.array([[1.02, 0.03, -0.01], [0.0, 0.97, 0.02], [0.01, -0.02, 1.01]])
    for x in (X, X @ G.T + 0.3):
        F = np.eye(3) if x is X else G
        P = np.linalg.det(F) * tensor(SIGMA) @ np.linalg.inv(F).T
        scale = np.abs(P).max() * gross.max()
        f = kernel_forces(cells, x, points, fe_points, new, SIGMA)
        assert np.abs(f[~boundary]).max() < 1e-12 * scale
        np.testing.assert_allclose(f, b @ P.T, rtol=0, atol=1e-12 * scale)
        f_old = kernel_forces(cells, x, points, fe_points, tables, SIGMA)
        assert np.abs(f_old[~boundary]).max() > 1e-4 * scale       # what the correction removes


def test_blended_rows_are_corrected_too(box):
    """Coupled rows (0 < R < 1) next to FE cells: the constraint holds and the kernel sees no interior force."""
    X, cells, quads, zmin = box
    centre = hex_rk.cell_centroids(cells, X)
    d = np.linalg.norm(centre - centre.mean(axis=0), axis=1)
    R = np.clip((0.03 - d) / 0.015, 0.0, 1.0)                # RK core, blended ring, FE outside
    points, fe_points = np.flatnonzero(R > 0), np.flatnonzero(R == 0)
    assert np.any((R > 0) & (R < 1)) and np.any(R == 1) and fe_points.size
    h = rk.nodal_spacing(X, cells)
    for support in (1.01, 1.6):
        T = rk.build_rk_tables(X, h, centre[points], support)
        tables = hex_rk.build_point_tables(cells, X, points, R[points], T)
        for trace in ("fe", "active"):
            b = vci.boundary_shape_integrals(X, h, support, cells, R, quads, trace=trace)
            new, info = vci.vci_correct(tables, points, cells, X, fe_points, b, return_info=True)
            print(f"\nblended s={support} trace={trace}: before {info['residual_before']:.2e}, "
                  f"after {info['residual_after']:.2e}")
            assert info["residual_before"] > 1e-3
            if trace == "active":
                # RK trace where RK, blended and FE cells meet the boundary: part of r lies in A's
                # null space (module doc), so only a reduction is possible
                assert info["residual_after"] < 1e-3 * info["residual_before"]
                continue
            assert info["residual_after"] < 1e-12
            f = kernel_forces(cells, X, points, fe_points, new, SIGMA)
            interior = np.ones(len(X), dtype=bool)
            interior[np.unique(quads)] = False
            _, gross = vci.constraint_residual(new, cells, X, fe_points, b)
            assert np.abs(f[interior]).max() < 1e-12 * np.abs(SIGMA).max() * gross.max()


@pytest.mark.parametrize("trace", ["fe", "active"])
def test_no_correction_on_a_regular_grid_at_small_support(trace):
    """(4) At s = 1.01 on a regular grid the rows are FE rows: b is met already, nothing changes."""
    X, cells = hex_grid(5)
    quads, owners = vci.exterior_facets(cells)
    h = rk.nodal_spacing(X, cells)
    points = np.arange(len(cells))
    T = rk.build_rk_tables(X, h, hex_rk.cell_centroids(cells, X), 1.01)
    tables = hex_rk.build_point_tables(cells, X, points, 1.0, T)
    b = vci.boundary_shape_integrals(X, h, 1.01, cells, 1.0, quads, owners, trace=trace)
    new, info = vci.vci_correct(tables, points, cells, X, np.zeros(0, dtype=np.int64), b, return_info=True)
    assert info["residual_before"] < 1e-14
    assert np.abs(new[3] - tables[3]).max() <= 1e-14 * np.abs(tables[3]).max()


def test_boundary_integrals_identities(cylinder):
    """sum_I b_I = 0 and sum_I X_I (x) b_I = V I, for both traces (why the constraint is consistent)."""
    X, cells, quads, zmin = cylinder
    h = rk.nodal_spacing(X, cells)
    V = sum(hex_rk.fe_row(X[c])[2] for c in cells)
    for trace in ("fe", "active"):
        b = vci.boundary_shape_integrals(X, h, 1.6, cells, 1.0, quads, trace=trace)
        scale = np.abs(b).max()
        assert np.abs(b.sum(axis=0)).max() < 1e-13 * scale * len(X)
        np.testing.assert_allclose(X.T @ b, V * np.eye(3), rtol=0, atol=1e-13 * V)
    # exterior_facets agrees with the mesh's own exterior facets on one rank
    mine, _ = vci.exterior_facets(cells)
    assert {tuple(sorted(q)) for q in mine} == {tuple(sorted(q)) for q in quads}


def test_active_trace_on_the_cylinder(cylinder):
    """The RK trace: exact with all cells RK; with an FE layer at z = 0 at s = 1.01 it is not solvable."""
    X, cells, quads, zmin = cylinder
    for support, lay, exact in ((1.01, "all-RK", True), (1.6, "all-RK", True), (1.6, "FE-zmin", True),
                                (1.01, "FE-zmin", False)):
        tables, points, fe_points, b = build_case(X, cells, quads, support, layout(lay, X, cells, quads, zmin),
                                             trace="active")
        new, info = vci.vci_correct(tables, points, cells, X, fe_points, b, return_info=True)
        print(f"\nactive trace s={support} {lay}: before {info['residual_before']:.2e}, "
              f"after {info['residual_after']:.2e} ({info['iterations']} iterations)")
        if exact:
            assert info["residual_after"] < 1e-12
        else:   # the leftover is the part of r in A's null space (module doc); still far below "before"
            assert 1e-12 < info["residual_after"] < 1e-3 * info["residual_before"]
