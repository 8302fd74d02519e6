"""Contact at the edges between facets (fecrk.contact, issue #12): a slave that projects inside no facet.

Outside a convex ridge (a slave with thickness) and behind a concave valley (a penetrated slave) there is a
gap between the facets' prisms. Before, a loaded spring was dropped there ("slides_off" of the energy split)
and its energy lost; now the closest point is on the shared edge (LS-DYNA's nearest segment, the point clamped
to its boundary), whose distance continues the plane distances of the neighbouring prisms. Checked with one
slave driven along a prescribed path (the kernel, step by step) around a ridge and through a valley, then
away: the closed cycle absorbs no energy beyond the trapezoidal rule's (measured: under 1e-5 of the spring's
energy), every force is equal and opposite and passes through the contact point (linear and angular momentum),
and an open edge (where the surface ends) still takes no contact.
"""
import math

import numpy as np
import pytest

from fecrk import contact as C

#: stiffness of the driven cases: soft = 1, sofscl 0.5, m_s = 1 kg, facets of four 1 kg nodes, dt_ref = dt
DT = 1e-3
K = 0.5 * 0.5 * (1.0 * 4.0 / 5.0) / DT ** 2


class Driven:
    """One slave (1 kg, ``thickness`` m) against fixed master facets ``quads`` on nodes ``mx``, moved through
    the kernel along prescribed positions: x^{n+1} and v^{n+1/2} = (x^{n+1} - x^n) / dt, as the solver calls it."""

    def __init__(self, mx, quads, thickness=0.0, ignore=1, mirror=None):
        self.mx = np.ascontiguousarray(mx, dtype=float)
        self.quads = np.ascontiguousarray(quads, dtype=np.int64)
        nf, nm = self.quads.shape[0], self.mx.shape[0]
        self.nbr = C.facet_neighbours(self.quads, self.mx, mirror)
        c = self.mx[self.quads]
        self.size = np.sqrt(0.5 * np.linalg.norm(np.cross(c[:, 2] - c[:, 0], c[:, 3] - c[:, 1]), axis=1))
        self.ctl = np.zeros(C.N_CONTROLS)
        self.ctl[[C.C_SOFT, C.C_SOFSCL, C.C_DT_REF, C.C_DEPTH, C.C_REACH, C.C_IGNORE]] = \
            [1, 0.5, DT, 1.0, 1.1 * self.size.max(), ignore]
        self.thick = np.full(1, float(thickness))
        self.x = None
        self.state = [np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((nm, 3)), np.zeros((nm, 3)), np.zeros(1),
                      np.zeros(1), np.full(1, -1, dtype=np.int64), np.zeros(1), np.zeros((1, 3)),
                      np.full(1, C.S_NEW, dtype=np.int64)]
        self.cand = np.arange(nf, dtype=np.int64)
        self.absorbed = 0.0
        self.split = np.zeros(len(C.SPLIT_CAUSES))
        self.events = np.zeros(len(C.SPLIT_EVENTS))
        self.momentum = 0.0             # largest |sum of forces| / |force on the slave| over the steps
        self.moment = 0.0               # the same for the moments about the origin (N m / (N m))
        self.fn_max = 0.0

    def step(self, p):
        p = np.asarray(p, dtype=float)
        if self.x is None:
            self.x = p[None].copy()
        v = (p[None] - self.x) / DT
        self.x = p[None].copy()
        f_int = np.zeros((1, 3))
        res = np.zeros(C.N_RESULTS)
        ft, fs_old, fm, fm_old, gap, fn, facet, offset, track, state = self.state
        C.pair_forces(self.x, v, f_int, np.zeros(1, dtype=np.int64), self.thick, np.ones(1), self.mx,
                      np.zeros_like(self.mx), np.ones(self.mx.shape[0]), self.quads, self.size,
                      np.full(self.quads.shape[0], 4.0), np.zeros(self.quads.shape[0]), self.nbr,
                      np.array([0, self.cand.size], dtype=np.int64), self.cand, self.ctl, DT, ft, fs_old, fm, fm_old,
                      gap, fn, facet, offset, track, state, np.zeros((4, 3)), res)
        self.absorbed += res[C.R_WORK] - res[C.R_FRICTION]
        self.split += res[C.R_S_DEEP_NEW:C.R_S_REST + 1]
        self.events += res[C.R_N_DEEP:C.R_N_DEEP + len(C.SPLIT_EVENTS)]
        f_s = -f_int[0]                                   # the force on the slave
        if np.linalg.norm(f_s) > 0:
            total = f_s + fm.sum(axis=0)
            moment = np.cross(self.x[0], f_s) + np.cross(self.mx, fm).sum(axis=0)
            self.momentum = max(self.momentum, np.linalg.norm(total) / np.linalg.norm(f_s))
            self.moment = max(self.moment, np.linalg.norm(moment) / (np.linalg.norm(f_s) * np.linalg.norm(self.x[0])))
        self.fn_max = max(self.fn_max, float(fn[0]))
        return float(fn[0])

    def path(self, points):
        return [self.step(p) for p in points]


def _segment(a, b, n):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return [a + (b - a) * s for s in np.linspace(0.0, 1.0, n + 1)[1:]]


def _arc(radius, phi0, phi1, n, centre=(0.0, 0.5, 0.0), sign=1.0):
    """Points at ``radius`` about the edge (the y axis through ``centre``), angle phi from +z towards +x
    (sign = -1: from -z towards +x)."""
    c = np.asarray(centre, float)
    return [c + radius * np.array([math.sin(f), 0.0, sign * math.cos(f)]) for f in np.linspace(phi0, phi1, n + 1)[1:]]


def _roof(theta):
    """Facet A (z = 0, x in [-1, 0], normal +z) and facet B (down from the edge x = 0 at theta, normal
    (sin theta, 0, cos theta)): a convex ridge along the y axis."""
    c, s = math.cos(theta), math.sin(theta)
    mx = [(-1, 0, 0), (0, 0, 0), (0, 1, 0), (-1, 1, 0), (c, 0, -s), (c, 1, -s)]
    return mx, [[0, 1, 2, 3], [1, 4, 5, 2]]


def _valley(theta):
    """Facet A (z = 0, x in [-1, 0]) and facet B (up from x = 0 at theta, normal (-sin theta, 0, cos theta)):
    a concave valley along the y axis."""
    c, s = math.cos(theta), math.sin(theta)
    mx = [(-1, 0, 0), (0, 0, 0), (0, 1, 0), (-1, 1, 0), (c, 0, s), (c, 1, s)]
    return mx, [[0, 1, 2, 3], [1, 4, 5, 2]]


def test_facet_neighbours_finds_the_shared_edges():
    mx, quads = _roof(0.5)
    nbr = C.facet_neighbours(np.array(quads))
    assert nbr.tolist() == [[-1, 1, -1, -1], [-1, -1, -1, 0]]


def ride_over_the_ridge(theta, ignore, n=400, thickness=0.2, standoff=0.15):
    """A slave with thickness pressed to ``standoff`` over facet A slides over the ridge at that distance
    (round the edge) and along B, then leaves B along its normal: a closed cycle from open to open."""
    mx, quads = _roof(theta)
    d = Driven(mx, quads, thickness=thickness, ignore=ignore)
    nb = np.array([math.sin(theta), 0.0, math.cos(theta)])
    tb = np.array([math.cos(theta), 0.0, -math.sin(theta)])
    y = np.array([0.0, 0.5, 0.0])
    pts = [np.array([-0.5, 0.5, 0.3])]
    pts += _segment(pts[-1], [-0.5, 0.5, standoff], n)
    pts += _segment(pts[-1], [0.0, 0.5, standoff], n)
    pts += _arc(standoff, 0.0, theta, n)
    pts += _segment(pts[-1], y + standoff * nb + 0.5 * tb, n)
    pts += _segment(pts[-1], y + 0.3 * nb + 0.5 * tb, n)
    forces = d.path(pts)
    return d, forces


@pytest.mark.parametrize("theta_deg", [30.0, 60.0])
def test_a_thick_slave_riding_over_a_convex_ridge_keeps_its_spring_and_its_energy(theta_deg):
    """Measured before the edge contact (kernel of 466e162): at 30 degrees the spring (k 0.05^2 / 2 = 250 J)
    was dropped in the gap between the prisms and 250 J lost ("slides_off" +250.0 J, absorbed +250.0 J with
    ignore = 1); now the cycle absorbs 1e-15 of it (2e-5 with ignore = 1) and the force stays k 0.05 round the
    edge."""
    e_spring = 0.5 * K * 0.05 ** 2
    for ignore in (0, 1):
        d, forces = ride_over_the_ridge(math.radians(theta_deg), ignore)
        i = C.SPLIT_CAUSES.index("slides_off")
        print(f"ridge {theta_deg:g} deg ignore={ignore}: absorbed {d.absorbed:.3e} J of a {e_spring:.0f} J spring, "
              f"split {dict(zip(C.SPLIT_CAUSES, np.round(d.split, 6)))}, events {d.events.tolist()}")
        assert d.split[i] == 0.0
        # ignore = 1: the offset booked at the switch from the edge to B (below) stays on the books, 2e-5
        assert abs(d.absorbed) < (1e-4 if ignore else 1e-12) * e_spring
        assert forces[-1] == 0.0 and d.fn_max == pytest.approx(K * 0.05, rel=1e-9)
        # on the constant-standoff part (the slide, the arc, the slide on B) the force is k (t - standoff); with
        # ignore = 1 the switch from the edge to B books the chord's O(dphi^2) cut as an offset (1e-7 m here)
        n = 400
        ride = np.array(forces[n + 1:4 * n])
        assert np.allclose(ride, K * 0.05, rtol=1e-4)
        # the arc is an edge contact but for the tolerance bands of the two facets (2 % beyond their edges)
        assert d.events[C.SPLIT_EVENTS.index("edge_contacts")] > n / 2
        assert d.momentum < 1e-14 and d.moment < 1e-12


@pytest.mark.parametrize("theta_deg", [30.0, 60.0])
def test_a_penetrated_slave_through_a_concave_valley_keeps_its_spring_and_its_energy(theta_deg):
    """A node 0.05 behind facet A slides under the valley's edge at 0.05 from it (round the edge: the gap where
    it projects inside neither facet) and on behind B, then out along B's normal. Measured before: 250 J lost in
    the gap at 30 degrees; now under 1e-5 of it."""
    theta = math.radians(theta_deg)
    e_spring = 0.5 * K * 0.05 ** 2
    nb = np.array([-math.sin(theta), 0.0, math.cos(theta)])
    tb = np.array([math.cos(theta), 0.0, math.sin(theta)])
    y = np.array([0.0, 0.5, 0.0])
    n = 400
    for ignore in (0, 1):
        d = Driven(*_valley(theta), ignore=ignore)
        pts = [np.array([-0.5, 0.5, 0.1])]
        pts += _segment(pts[-1], [-0.5, 0.5, -0.05], n)
        pts += _segment(pts[-1], [0.0, 0.5, -0.05], n)
        pts += _arc(0.05, 0.0, theta, n, sign=-1.0)
        pts += _segment(pts[-1], y - 0.05 * nb + 0.5 * tb, n)
        pts += _segment(pts[-1], y + 0.1 * nb + 0.5 * tb, n)
        forces = d.path(pts)
        print(f"valley {theta_deg:g} deg ignore={ignore}: absorbed {d.absorbed:.3e} J of a {e_spring:.0f} J spring, "
              f"split {dict(zip(C.SPLIT_CAUSES, np.round(d.split, 6)))}")
        assert d.split[C.SPLIT_CAUSES.index("slides_off")] == 0.0
        assert abs(d.absorbed) < 1e-12 * e_spring
        assert np.allclose(np.array(forces[n + 1:4 * n]), K * 0.05, rtol=1e-5)
        assert forces[-1] == 0.0
        assert d.momentum < 1e-14 and d.moment < 1e-12


def test_an_open_edge_takes_no_contact():
    """One facet alone (every edge open: the surface ends): a thick slave beyond its edge, within its thickness
    of the edge, is not in contact, and one sliding off it behind the plane is released, as before."""
    mx, quads = _roof(0.5)
    d = Driven(mx, [quads[0]], thickness=0.2)
    assert d.step([0.1, 0.5, 0.1]) == 0.0                        # beyond x = 0, 0.14 from the edge
    d = Driven(mx, [quads[0]], ignore=0)
    forces = d.path(_segment([-0.5, 0.5, 0.1], [-0.5, 0.5, -0.05], 50) + _segment([-0.5, 0.5, -0.05],
                                                                                   [0.3, 0.5, -0.05], 200))
    assert forces[60] == pytest.approx(K * 0.05, rel=1e-9) and forces[-1] == 0.0
    assert d.split[C.SPLIT_CAUSES.index("slides_off")] > 0.0 and d.events[C.SPLIT_EVENTS.index("edge_contacts")] == 0


def test_a_node_on_a_symmetry_plane_is_held_by_the_edge_the_facet_shares_with_its_mirror():
    """The quarter model's V-groove: one facet rising from the symmetry plane x = 0 (its mirror image, not
    modelled, closes the valley). A node on the plane pressed 0.05 below the valley's edge projects inside no
    facet beyond its tolerance band; before, its spring was dropped there (the tip of the quarter projectile:
    88 springs and 1.6 kJ of the J2 demo at 0.4 ms). With the edge on the plane shared with the mirror image,
    the spring is k 0.05, vertical (the mirror's pull cancels across the plane), and the cycle absorbs nothing;
    without the plane's flag the edge is open, as before."""
    theta = math.radians(30.0)
    mx = [(0, 0, 0), (math.cos(theta), 0, math.sin(theta)), (math.cos(theta), 1, math.sin(theta)), (0, 1, 0)]
    quads = [[0, 1, 2, 3]]
    path = _segment([0.0, 0.5, 0.1], [0.0, 0.5, -0.05], 200) + _segment([0.0, 0.5, -0.05], [0.0, 0.5, 0.1], 200)
    held = Driven(mx, quads, ignore=0, mirror=np.array([1, 0, 0, 1]))
    assert held.nbr.tolist() == [[-1, -1, -1, -2]]
    forces = held.path(path)
    assert max(forces) == pytest.approx(K * 0.05, rel=1e-12) and forces[-1] == 0.0
    assert abs(held.absorbed) < 1e-12 * 0.5 * K * 0.05 ** 2
    assert held.momentum < 1e-14 and held.moment < 1e-12
    # unflagged, the edge is open: held only in the facet's tolerance band (to 0.02 below the edge), then dropped
    free = Driven(mx, quads, ignore=0)
    assert max(free.path(path)) == pytest.approx(K * 0.02, rel=1e-6)
    assert free.split[C.SPLIT_CAUSES.index("slides_off")] > 0.0


def test_two_equally_near_edges_are_chosen_by_their_nodes_not_by_round_off_or_corner_order():
    """The tip facet of the coarse penetration case at step 53 (warped; its edges 0-1 and 3-0 on the symmetry
    planes y = 0 and x = 0) and the slab node on the axis below its corner: inside no facet, at the same distance
    from both mirror edges (to round-off). Before, the first edge of the facet's corner order strictly nearer took
    it, so a cyclic rotation of the quad or a 1e-15 m change of a corner (what a different partition's round-off
    does) turned the force from the x-z to the y-z plane: 1 and 2 ranks differed by 1e-7 at the end. Now edges
    within 1e-9 facet sizes of the nearest are ties, taken by the lowest node pair: the same edge and force."""
    mx0 = np.array([[0.0, 0.0, 0.06494738567992506], [0.052221999725636785, 0.0, 0.06364627782097809],
                    [0.041793211521793466, 0.041793211521793425, 0.06902621171120009],
                    [0.0, 0.05222199972563685, 0.06364627782097813]])
    p = np.array([0.0, 0.0, 0.06446286409277924])
    mirror = np.array([3, 2, 0, 1])                 # node 0 on both planes, 1 on y = 0, 3 on x = 0
    ref = None
    for eps in (0.0, 1e-15, -1e-15):
        mx = mx0.copy()
        mx[3, 2] += eps                             # edge 3-0 nearer (eps < 0) or farther than edge 0-1
        for rot in range(4):
            d = Driven(mx, np.roll(np.arange(4), rot)[None], ignore=0, mirror=mirror)
            d.ctl[C.C_REACH] = 1.0
            assert d.step(p) > 0.0
            assert d.events[C.SPLIT_EVENTS.index("edge_contacts")] == 1
            f_slave, f_master = d.state[1][0].copy(), d.state[3].copy()
            if ref is None:
                ref = f_slave, f_master
                assert ref[0][0] != 0.0 and ref[0][1] == 0.0     # edge 0-1 (nodes 0, 1 < nodes 0, 3), in y = 0
            assert np.allclose(f_slave, ref[0], rtol=1e-9, atol=1e-9 * abs(ref[0]).max()), (eps, rot, f_slave)
            assert np.allclose(f_master, ref[1], rtol=1e-9, atol=1e-9 * abs(ref[1]).max()), (eps, rot)
