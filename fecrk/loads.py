"""Boundary conditions and loads: velocity constraints, pressure on facets, body force, initial velocity.

Node sets are local node indices (owned and ghost; constraints are applied identically on every copy).
Velocity constraints are imposed on v^{n+1/2} after the update, so they are exact; their reaction
forces are recorded for the external-work balance.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Union

import numba
import numpy as np

from fecrk.contributors import NO_LIMIT, ForceContributor
from fecrk.exact_sum import deposit

Amplitude = Union[float, Callable[[float], float]]

AXES = {"x": 0, "y": 1, "z": 2}


def components_of(spec) -> tuple:
    """'xyz' / 'z' / [0, 2] -> tuple of axis indices."""
    if isinstance(spec, str):
        bad = [c for c in spec if c not in AXES]
        if bad or not spec:
            raise ValueError(f"components = {spec!r}: use letters from 'xyz'")
        return tuple(AXES[c] for c in spec)
    out = tuple(int(c) for c in spec)
    if any(c not in (0, 1, 2) for c in out):
        raise ValueError(f"components = {spec!r}: allowed axis indices are 0, 1, 2")
    return out


def evaluate(amplitude: Amplitude, t: float) -> float:
    return float(amplitude(t)) if callable(amplitude) else float(amplitude)


@dataclass
class VelocityBC:
    """Prescribed velocity ``value(t)`` (m/s) on ``components`` of ``nodes`` (fixed when 0).

    ``fe_layer``: the cells touching these nodes stay FE in the rk and coupled methods (the default:
    RK shape functions do not interpolate, so a constraint on nodal values is a constraint on the
    field only where the FE functions are used). False is allowed for a symmetry plane only (one
    component, zero velocity): its cells may then convert wherever their RK rows are the cell's own
    nodes (:mod:`fecrk.meshfree.coupling`), where zero nodal normal velocity is the mirror condition.
    """

    nodes: np.ndarray
    components: tuple
    value: Amplitude = 0.0
    name: str = "bc"
    fe_layer: bool = True

    def __post_init__(self):
        self.nodes = np.asarray(self.nodes, dtype=np.int64)
        self.components = components_of(self.components)
        if not self.fe_layer and (len(self.components) != 1 or callable(self.value) or self.value != 0.0):
            raise ValueError(f"{self.name}: fe_layer = False is allowed for a symmetry plane only (one component, "
                             f"zero velocity); got components {self.components}, value {self.value!r}")


def fixed(nodes, components="xyz", name="fixed") -> VelocityBC:
    """Zero velocity (clamped) on the given components."""
    return VelocityBC(nodes, components, 0.0, name)


def symmetry(nodes, axis, name="symmetry", fe_layer=True) -> VelocityBC:
    """Symmetry plane normal to ``axis`` ('x', 'y' or 'z'): zero normal velocity.

    ``fe_layer = False`` lets the plane's cells convert to RK where their RK rows are their own nodes
    (see :class:`VelocityBC`); the default keeps them FE, as every constraint does.
    """
    return VelocityBC(nodes, axis, 0.0, name, fe_layer)


@dataclass
class PressureLoad:
    """Pressure ``p(t)`` (Pa, positive pushes into the body) on quadrilateral facets.

    ``quads`` are (n, 4) local node indices, each ordered around its face; ``outward`` fixes the
    sign of each face normal (computed once). With ``follower`` the area vectors follow the current
    geometry (as a fluid pressure does).
    """

    quads: np.ndarray
    pressure: Amplitude
    follower: bool = True
    name: str = "pressure"
    outward: np.ndarray = field(default=None, repr=False)


def orient_outward(quads: np.ndarray, cells: np.ndarray, X: np.ndarray):
    """Keep the facets that bound an owned cell and return (quads, sign) with outward sign +-1.

    Facets of cells owned by other ranks are dropped here, so each facet load is added exactly once.
    """
    from fecrk.elements.hex_ops import HEX_FACES
    face_cell = {}
    for c in range(cells.shape[0]):
        for f in HEX_FACES:
            face_cell[tuple(sorted(cells[c, f]))] = c
    keep = []
    sign = []
    for k, q in enumerate(quads):
        c = face_cell.get(tuple(sorted(q)))
        if c is None:
            continue
        n = np.cross(X[q[2]] - X[q[0]], X[q[3]] - X[q[1]])
        centroid = X[cells[c]].mean(axis=0)
        keep.append(k)
        sign.append(1.0 if np.dot(n, X[q].mean(axis=0) - centroid) > 0 else -1.0)
    return quads[np.asarray(keep, dtype=np.int64)].reshape(-1, 4), np.asarray(sign)


@numba.njit(cache=True)
def add_pressure_forces(quads, sign, x, pressure, force):
    """Add ``-p * A_out / 4`` to each node of each face (N); ``A_out`` outward area vector (m^2)."""
    for k in range(quads.shape[0]):
        n0, n1, n2, n3 = quads[k, 0], quads[k, 1], quads[k, 2], quads[k, 3]
        d1x = x[n2, 0] - x[n0, 0]
        d1y = x[n2, 1] - x[n0, 1]
        d1z = x[n2, 2] - x[n0, 2]
        d2x = x[n3, 0] - x[n1, 0]
        d2y = x[n3, 1] - x[n1, 1]
        d2z = x[n3, 2] - x[n1, 2]
        s = -0.125 * pressure * sign[k]       # A = 0.5 d1 x d2, a quarter to each node
        fx = s * (d1y * d2z - d1z * d2y)
        fy = s * (d1z * d2x - d1x * d2z)
        fz = s * (d1x * d2y - d1y * d2x)
        for n in (n0, n1, n2, n3):
            deposit(force, n, 0, fx, 3)
            deposit(force, n, 1, fy, 3)
            deposit(force, n, 2, fz, 3)


class BodyForce(ForceContributor):
    """Acceleration field ``g`` (m/s^2) on the lumped mass: ``f = m g`` at every node."""

    name = "body-force"
    side = "external"

    def __init__(self, acceleration):
        self.acceleration = np.asarray(acceleration, float)

    def forces(self, dt):
        n = self.nodes
        add_body_force(n.mass, n.num_owned, self.acceleration, n.f_ext)
        return NO_LIMIT


@numba.njit(cache=True)
def add_body_force(mass, num_owned, acceleration, force):
    """``m g`` on the owned nodes (N; the complete nodal mass, kg), so that the scatter sums it once."""
    for n in range(num_owned):
        for i in range(3):
            deposit(force, n, i, mass[n] * acceleration[i], 3)


class Pressures(ForceContributor):
    """The model's pressure loads (:class:`PressureLoad`) on facets of owned cells."""

    name = "pressures"
    side = "external"

    def __init__(self, loads):
        self.loads = list(loads)

    def forces(self, dt):
        n = self.nodes
        for load in self.loads:
            xref = n.x if load.follower else n.X
            add_pressure_forces(load.quads, load.outward, xref, evaluate(load.pressure, n.t), n.f_ext)
        return NO_LIMIT


def body_force(model, options) -> list:
    """The body-force contributor when the model has a non-zero acceleration field."""
    g = np.asarray(model.body_force, float)
    return [BodyForce(g)] if np.any(g != 0.0) else []


def pressures(model, options) -> list:
    """The pressure contributor when the model has pressure loads."""
    return [Pressures(model.pressures)] if model.pressures else []
