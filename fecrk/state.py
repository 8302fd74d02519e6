"""Quadrature-space state store of the hexahedral parts: every array is indexed by Gauss point (= owned
cell) and never moves.

FE -> RK conversion changes only which family integrates a point (:attr:`PointState.fe_points` and
the RK family's list); its stress and history stay here. The store is shared by the hexahedral FE
and RK/coupled families (:mod:`fecrk.elements.hex_fe`, :mod:`fecrk.meshfree.coupling`); another
element family (trusses) keeps a store of its own.
"""
from __future__ import annotations

import numpy as np


class PointState:
    """Per-Gauss-point state of all parts.

    Attributes:
        stress: (n, 6) Cauchy stress (Pa), Voigt xx, yy, zz, xy, yz, zx.
        history: (n, max history) material history variables (layout per part's material).
        wave_modulus: (n,) current constrained modulus K + 4G/3 (Pa), for dt and hourglass control.
        volume: (n,) current volume (m^3).
        volume0: (n,) reference volume (m^3).
        part: (n,) part index of each point.
        coupling: (n,) blending value R in [0, 1] (0 = FE, 1 = RK); never decreases.
        dissipation_memory: (n, 13) last hourglass generalised forces and bulk-viscosity pressure.
        triggered: (n,) 1 where the conversion trigger fired.
        spent: (n,) 1 where an RK / coupled point is spent (its kinematics degenerated; it carries no stress).
        eroded: (n,) 1 where an FE point is eroded (:mod:`fecrk.erosion`: out of ``fe_points`` for good).
        fe_points: sorted indices of the points the FE family integrates (the others are RK/coupled);
            replaced (never edited in place) when points convert.
        kinds, params, density: per part: material kind, parameter row (padded), reference density.
    """

    def __init__(self, num_points: int, parts):
        self.parts = list(parts)
        nh = max([p.material.num_history for p in self.parts] + [1])
        self.stress = np.zeros((num_points, 6))
        self.history = np.zeros((num_points, nh))
        self.wave_modulus = np.zeros(num_points)
        self.volume = np.zeros(num_points)
        self.volume0 = np.zeros(num_points)
        self.part = np.full(num_points, -1, dtype=np.int64)
        self.coupling = np.zeros(num_points)
        # Previous hourglass generalised forces (12) and bulk-viscosity pressure (1), for the
        # trapezoidal dissipation accounting of the kernels
        self.dissipation_memory = np.zeros((num_points, 13))
        # 1 where the conversion trigger fired (kept so that a restart rebuilds the same R field)
        self.triggered = np.zeros(num_points)
        self.spent = np.zeros(num_points)
        self.eroded = np.zeros(num_points)
        for index, p in enumerate(self.parts):
            self.part[p.cells] = index
            h0 = p.material.initial_history()
            self.history[np.ix_(p.cells, np.arange(h0.size))] = h0
            self.wave_modulus[p.cells] = p.material.wave_modulus()
        self.kinds = np.array([p.material.kind for p in self.parts], dtype=np.int64)
        width = max([p.material.params.size for p in self.parts] + [1])
        self.params = np.zeros((max(len(self.parts), 1), width))
        for k, p in enumerate(self.parts):
            self.params[k, : p.material.params.size] = p.material.params
        self.density = np.array([p.material.density for p in self.parts])
        self.fe_points = np.arange(num_points, dtype=np.int64)
        # 2 x 2 x 2 Gauss-point state of selectively integrated cells (FE or RK), made on first use
        self.gauss = None
        if np.any(self.part < 0):
            missing = np.flatnonzero(self.part < 0)
            raise ValueError(f"{missing.size} cells belong to no part (first: cell {missing[0]}); "
                             "every cell needs a material")

    def materials(self):
        """(point_part, kinds, params, density) as the kernels take them."""
        return (self.part, self.kinds, self.params, self.density)

    def kernel_tuple(self):
        """(stress, history, wave_modulus, volume, volume0, dissipation_memory) as the kernels take them."""
        return (self.stress, self.history, self.wave_modulus, self.volume, self.volume0, self.dissipation_memory)

    def history_column(self, name: str) -> np.ndarray:
        """Values of history variable ``name`` (NaN at points whose material lacks it)."""
        out = np.full(self.stress.shape[0], np.nan)
        for index, p in enumerate(self.parts):
            if name in p.material.history_names:
                out[p.cells] = self.history[p.cells, p.material.history_index(name)]
        return out

    def history_names(self) -> list:
        """Names of the material history variables of all parts, in first-seen order."""
        names = []
        for p in self.parts:
            for n in p.material.history_names:
                if n not in names:
                    names.append(n)
        return names

    def cell_fields(self) -> dict:
        """Output fields per cell: stress (6), R, the trigger and spent flags and every history variable."""
        fields = {"stress": self.stress, "coupling": self.coupling[:, None], "triggered": self.triggered[:, None],
                  "spent": self.spent[:, None], "eroded": self.eroded[:, None]}
        for name in self.history_names():
            fields[name] = self.history_column(name)[:, None]
        return fields

    def gauss_points(self) -> "GaussState":
        """The Gauss-point state of the selectively integrated cells (made empty on first call)."""
        if self.gauss is None:
            self.gauss = GaussState(self)
        return self.gauss

    def arrays(self) -> dict:
        """Everything needed to restart, by name (with the Gauss-point state, when there is one)."""
        out = {"stress": self.stress, "history": self.history, "wave_modulus": self.wave_modulus,
               "volume": self.volume, "coupling": self.coupling, "dissipation_memory": self.dissipation_memory,
               "triggered": self.triggered, "spent": self.spent, "eroded": self.eroded}
        if self.gauss is not None:
            out.update(self.gauss.arrays())
        return out

    def restore(self, arrays: dict) -> None:
        for name, value in self.arrays().items():
            if name in arrays and not name.startswith(GaussState.PREFIX):
                value[...] = arrays[name]
        if GaussState.PREFIX + "cells" in arrays:
            self.gauss_points().restore(arrays)
        elif self.gauss is not None and self.gauss.cells.size:
            raise ValueError("the checkpoint holds no Gauss-point state, but this run integrates cells selectively "
                             "(integration or selective_radius changed since it was written)")
        if np.any(self.eroded != 0.0):
            # eroded points never come back (the RK family rebuilds its own list from R and the spent flags)
            self.fe_points = self.fe_points[self.eroded[self.fe_points] == 0.0]


class GaussState:
    """Stress, history and wave modulus at the 2 x 2 x 2 Gauss points of the selectively integrated cells,
    FE (:mod:`fecrk.elements.hex_sri`) and RK (:mod:`fecrk.elements.hex_rk_sri`) alike; a cell's eight
    points keep their state when it converts from one family to the other.

    Cells are added as they become selective (set-up; RK conversions); a new cell's eight points start from
    its point state (stress, history, modulus), so adding is neither a jump in stress nor in energy. Rows
    never move once given, but the arrays may be re-allocated when they grow: kernels take
    :meth:`kernel_arrays` anew every step.

    Attributes:
        cells: local cell indices, in the order their rows were given.
        slot: (num_cells,) row of each cell in the arrays below (-1: not selective).
        stress: (m, 8, 6) Cauchy stress (Pa); history: (m, 8, nh); modulus: (m, 8) (Pa).
    """

    PREFIX = "selective_"

    def __init__(self, point_state: PointState):
        self.point_state = point_state
        n, nh = point_state.history.shape
        self.slot = np.full(n, -1, dtype=np.int64)
        self.cells = np.zeros(0, dtype=np.int64)
        self._size = 0
        self.stress = np.zeros((0, 8, 6))
        self.history = np.zeros((0, 8, nh))
        self.modulus = np.zeros((0, 8))

    def add(self, cells) -> int:
        """Give rows to the ``cells`` that have none (their eight points start from the point state);
        returns how many were added."""
        cells = np.unique(np.asarray(cells, dtype=np.int64))
        new = cells[self.slot[cells] < 0]
        if new.size == 0:
            return 0
        m = self._size + new.size
        if m > self.stress.shape[0]:
            capacity = max(m, int(1.5 * self.stress.shape[0]))     # amortised growth: conversions come in waves
            for name in ("stress", "history", "modulus"):
                old = getattr(self, name)
                grown = np.zeros((capacity,) + old.shape[1:])
                grown[:self._size] = old[:self._size]
                setattr(self, name, grown)
        rows = np.arange(self._size, m)
        ps = self.point_state
        self.stress[rows] = ps.stress[new][:, None, :]
        self.history[rows] = ps.history[new][:, None, :]
        self.modulus[rows] = ps.wave_modulus[new][:, None]
        self.slot[new] = rows
        self.cells = np.concatenate([self.cells, new])
        self._size = m
        return int(new.size)

    def kernel_arrays(self) -> tuple:
        """(slot, stress, history, modulus) as the selective kernels take them."""
        return (self.slot, self.stress, self.history, self.modulus)

    def arrays(self) -> dict:
        m = self._size
        return {self.PREFIX + "cells": self.cells, self.PREFIX + "stress": self.stress[:m],
                self.PREFIX + "history": self.history[:m], self.PREFIX + "modulus": self.modulus[:m]}

    def restore(self, arrays: dict) -> None:
        """Take the checkpoint's rows; it must hold every cell that has a row already (the set-up's)."""
        cells = np.asarray(arrays[self.PREFIX + "cells"], dtype=np.int64)
        have = np.zeros(self.slot.size, dtype=bool)
        have[cells] = True
        if not have[self.cells].all():
            raise ValueError("the checkpoint does not hold the Gauss-point state of the same selectively "
                             "integrated cells (integration or selective_radius changed since it was written)")
        self.slot[:] = -1
        self.slot[cells] = np.arange(cells.size)
        self.cells = cells.copy()
        self._size = cells.size
        self.stress = np.array(arrays[self.PREFIX + "stress"], dtype=np.float64).reshape(cells.size, 8, 6)
        self.history = np.array(arrays[self.PREFIX + "history"], dtype=np.float64).reshape(
            cells.size, 8, self.history.shape[2])
        self.modulus = np.array(arrays[self.PREFIX + "modulus"], dtype=np.float64).reshape(cells.size, 8)
