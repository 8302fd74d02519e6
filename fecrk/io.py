"""Output layer: time histories, ParaView fields, RK particle clouds, summaries, checkpoints, plots.

Every function and class here is collective over its communicator: all ranks call it with the same
arguments (except the rank-local arrays), and an error found on any rank is raised on every rank, so
a bad call cannot leave some ranks waiting in a collective. Small files (CSV, JSON, PNG, PVD) are
written by rank 0 only.

What goes where:

* :class:`History` -- CSV time history, units in the headers (``time [s],kinetic [J],...``), one
  row appended and flushed per call, so a crashed run keeps its rows; restartable.
* :class:`FieldOutput` -- XDMF/HDF5 through DOLFINx's ``XDMFFile``: the mesh once, then at every
  output time the P1 nodal vectors and the DG0 cell (Gauss point) fields.
  DOLFINx 0.5.2 writes DG0 scalars, 3-vectors and 3x3 tensors cell-centred, but a 6-component DG0
  vector comes out as a node-centred ``Vector`` of the wrong length; so 6-component (Voigt
  ``xx, yy, zz, xy, yz, zx``) cell fields are written as symmetric 3x3 tensors (9 components,
  row-major) and any other component count as separate scalar fields ``name_0``, ``name_1``, ...
  Where DOLFINx has ADIOS2 (the PyPI 0.11 wheel; not Debian's 0.5.2) the same fields also go to VTX
  folders ``<stem>_points.bp``, ``<stem>_cells_scalar.bp``, ``<stem>_cells_vector.bp``,
  ``<stem>_cells_tensor.bp`` (one writer per element, as VTX asks), which ParaView reads and which
  stay readable after a killed run.
* :class:`ParticleOutput` -- point clouds (the RK nodes) as one VTU file per output time (meshio)
  plus a ``.pvd`` collection, rewritten after every step, which ParaView opens as a time series.
* :func:`write_summary` / :func:`read_summary` -- JSON run summary.
* :func:`save_checkpoint` / :func:`load_checkpoint` -- one ``.npz`` per rank plus ``checkpoint.json``.
* :func:`read_history` / :func:`plot_curves` -- CSV back to arrays, curves to PNG (matplotlib Agg).
* :class:`Progress` -- a throttled progress line with step, time, dt, ETA and energy error.

Only :mod:`fecrk.dolfinx_compat` touches DOLFINx.
"""
from __future__ import annotations

import csv
import json
import math
import numbers
import os
import re
import sys
import tempfile
import time as _time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from fecrk import dolfinx_compat as compat

__all__ = [
    "OutputError", "CheckpointError", "History", "FieldOutput", "ParticleOutput", "write_summary",
    "read_summary", "save_checkpoint", "load_checkpoint", "read_history", "history_units", "plot_curves",
    "Progress", "VOIGT_ORDER",
]

#: Order of the six components of symmetric tensors (stress, strain) in fecrk's arrays
VOIGT_ORDER = ("xx", "yy", "zz", "xy", "yz", "zx")
#: Voigt index of each entry of a row-major 3x3 tensor
_VOIGT_TO_FULL = np.array([0, 3, 5, 3, 1, 4, 5, 4, 2])

CHECKPOINT_JSON = "checkpoint.json"
CHECKPOINT_FORMAT = 2          # 2: generations (rank files named by step, checkpoint.json names them)


class OutputError(RuntimeError):
    """An output file cannot be written or read as asked."""


class CheckpointError(OutputError):
    """A checkpoint is missing, incomplete or does not fit this run (rank count, ...)."""


# ---------------------------------------------------------------------------------------------------
# collective helpers

def _world(comm):
    if comm is None:
        from mpi4py import MPI
        return MPI.COMM_SELF
    return comm


def _raise_everywhere(comm, error: str | None, exc_type=OutputError) -> None:
    """Raise ``exc_type`` on every rank if any rank reports an error message (collective)."""
    errors = comm.allgather(error)
    bad = [(r, e) for r, e in enumerate(errors) if e]
    if bad:
        if comm.size == 1:
            raise exc_type(bad[0][1])
        raise exc_type("; ".join(f"rank {r}: {e}" for r, e in bad))


def _on_root(comm, fn, exc_type=OutputError):
    """Run ``fn()`` on rank 0, broadcast its result; an exception there is raised on all ranks."""
    result, error = None, None
    if comm.rank == 0:
        try:
            result = fn()
        except Exception as exc:  # noqa: BLE001 -- re-raised on every rank below
            if isinstance(exc, exc_type):
                error = str(exc)
            else:
                error = f"{type(exc).__name__}: {exc}"
    result, error = comm.bcast((result, error), root=0)
    if error is not None:
        raise exc_type(error)
    return result


def _atomic_write_text(path: Path, text: str) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _json_default(obj):
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.complexfloating):
        return [float(obj.real), float(obj.imag)]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (Path, os.PathLike)):
        return os.fspath(obj)
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


def _to_json(data) -> str:
    return json.dumps(data, indent=2, default=_json_default, sort_keys=False) + "\n"


# ---------------------------------------------------------------------------------------------------
# CSV time history

_HEADER_RE = re.compile(r"^\s*(.*?)\s*\[(.*)\]\s*$")


def _split_header(entry: str):
    """``"kinetic [J]"`` -> ``("kinetic", "J")``; no brackets -> ``(entry, "")``."""
    m = _HEADER_RE.match(entry)
    if m:
        return m.group(1), m.group(2)
    return entry.strip(), ""


def _format_value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, numbers.Integral):
        return str(int(v))
    return "%.17g" % float(v)


class History:
    """CSV time history written as the run goes (rank 0 writes; all ranks call).

    The header is ``name [unit]`` per column, e.g. ``time [s],kinetic [J],internal [J]``; floats are
    written with ``%.17g`` so they read back bit for bit. Every row is flushed at once, so a crashed
    run keeps all rows written before the crash.

    Args:
        path: CSV file name.
        columns: ``[(name, unit), ...]`` in column order; the first is normally ``("time", "s")``.
            A plain string is a dimensionless column (unit ``-``). Names may not contain ``,[]``.
        comm: MPI communicator (None: serial).
        resume_time: restart time (s). If given and ``path`` exists, its header must equal the one
            ``columns`` makes; rows whose first column (time) is at or after ``resume_time`` are dropped
            (the restarted run writes them again) and new rows are appended. If the file does not
            exist, a new one is started.

    Raises:
        OutputError: bad column names, header mismatch on resume, unwritable file.
    """

    def __init__(self, path, columns, comm=None, resume_time: float | None = None):
        self.comm = _world(comm)
        self.path = Path(path)
        self.columns = []
        for col in columns:
            name, unit = (col, "-") if isinstance(col, str) else (col[0], col[1] or "-")
            if not name or any(ch in name for ch in ",[]\n") or any(ch in unit for ch in ",[]\n"):
                raise OutputError(f"bad history column {col!r}: names and units may not contain , [ ]")
            self.columns.append((str(name), str(unit)))
        names = [n for n, _ in self.columns]
        if len(set(names)) != len(names):
            raise OutputError(f"duplicate history column names in {names}")
        self.header = [f"{n} [{u}]" for n, u in self.columns]
        self._fh = None
        _on_root(self.comm, lambda: self._open(resume_time))

    def _open(self, resume_time):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_time is not None and self.path.exists():
            with open(self.path, newline="") as fh:
                rows = list(csv.reader(fh))
            if not rows or [h.strip() for h in rows[0]] != self.header:
                found = rows[0] if rows else "(empty file)"
                raise OutputError(f"cannot resume {self.path}: header {found} differs from {self.header}")
            # rows at or after the checkpoint time are written again by the restarted run
            kept = [r for r in rows[1:] if r and float(r[0]) < float(resume_time)]
            lines = [",".join(self.header)] + [",".join(r) for r in kept]
            _atomic_write_text(self.path, "\n".join(lines) + "\n")
            self._fh = open(self.path, "a", newline="")
        else:
            self._fh = open(self.path, "w", newline="")
            self._fh.write(",".join(self.header) + "\n")
            self._fh.flush()
        return None

    def write(self, values) -> None:
        """Append one row (``values`` in column order, SI units as in the header) and flush.

        Values should be the same on all ranks (reduce them first); rank 0's are written.
        """
        values = list(values)
        if len(values) != len(self.columns):
            raise OutputError(f"history row has {len(values)} values for {len(self.columns)} columns "
                              f"({[n for n, _ in self.columns]})")
        if self.comm.rank == 0:
            if self._fh is None:
                raise OutputError(f"history {self.path} is closed")
            self._fh.write(",".join(_format_value(v) for v in values) + "\n")
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_history(csv_path) -> dict:
    """Read a :class:`History` CSV: ``{name: 1-D float array}``, names without units, in file order.

    Raises:
        OutputError: missing file or malformed rows.
    """
    path = Path(csv_path)
    if not path.exists():
        raise OutputError(f"history file {path} does not exist")
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r]
    if not rows:
        raise OutputError(f"history file {path} is empty (no header)")
    names = [_split_header(h)[0] for h in rows[0]]
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], dtype=float).reshape(-1, len(names))
    except ValueError as exc:
        raise OutputError(f"malformed row in {path}: {exc}") from exc
    return {n: data[:, i].copy() for i, n in enumerate(names)}


def history_units(csv_path) -> dict:
    """``{name: unit}`` from a :class:`History` CSV header."""
    with open(csv_path, newline="") as fh:
        header = next(csv.reader(fh))
    return dict(_split_header(h) for h in header)


# ---------------------------------------------------------------------------------------------------
# XDMF mesh fields

class FieldOutput:
    """XDMF/HDF5 output of nodal (P1) and cell (DG0) fields through DOLFINx's XDMFFile.

    The mesh is written once; each :meth:`write` appends every declared field at time ``t``.
    ``path`` ``out.xdmf`` also makes ``out.h5`` (DOLFINx's layout: ``/Mesh/mesh/geometry``,
    ``/Function/<name>/<t>``).

    Cell field storage by component count ``ncomp``: 1 -> scalar, 3 -> vector, 9 -> 3x3 tensor
    (row-major), 6 -> symmetric 3x3 tensor built from Voigt ``xx, yy, zz, xy, yz, zx``
    (DOLFINx 0.5.2 mis-writes 6-component DG0 vectors), anything else -> scalar fields
    ``name_0`` ... ``name_{ncomp-1}``.

    Args:
        mesh_data: :class:`fecrk.mesh.MeshData`.
        path: ``.xdmf`` file name.
        cell_fields: ``{name: ncomp}`` of the per-cell fields (e.g. ``{"damage": 1, "stress": 6}``).
        point_fields: names of the nodal 3-vector fields.
    """

    def __init__(self, mesh_data, path, cell_fields: dict | None = None,
                 point_fields=("displacement", "velocity"), resume: bool = False):
        self.md = mesh_data
        self.comm = mesh_data.comm
        self.path = Path(path)
        self.point_fields = tuple(point_fields)
        self.cell_fields = {str(k): int(v) for k, v in (cell_fields or {}).items()}
        for name, nc in self.cell_fields.items():
            if nc < 1:
                raise OutputError(f"cell field {name!r} needs at least one component, got {nc}")
        clash = set(self.point_fields) & set(self.cell_fields)
        if clash:
            raise OutputError(f"field names used for both point and cell fields: {sorted(clash)}")
        msh = mesh_data.msh
        # VTX writers hold their functions for the whole run; XDMF takes one function at a time, so without
        # VTX each field's function lives only while it is written (about 250 B a cell fewer on the slab)
        self._keep = bool(compat.HAS_VTX)
        self._p1 = {n: compat.function(mesh_data.V, n) if self._keep else None for n in self.point_fields}
        self._spaces = {}
        self._cell = {}        # name -> list of (function or None, DG0 space key, function name, block size,
        #                        source component index or None)
        for name, nc in self.cell_fields.items():
            if nc in (1, 3):
                parts = [(nc, name, nc, None)]
            elif nc in (6, 9):
                parts = [("tensor", name, 9, _VOIGT_TO_FULL if nc == 6 else None)]
            else:
                parts = [(1, f"{name}_{k}", 1, np.array([k])) for k in range(nc)]
            for key, fname, bs, comp in parts:
                space = self._space(key)
                self._cell.setdefault(name, []).append(
                    (compat.function(space, fname) if self._keep else None, key, fname, bs, comp))
        self._dg0_dofs = {}
        for key, W in self._spaces.items():
            if mesh_data.num_cells == 0:        # a rank without cells (dofmap_array cannot reshape 0 rows)
                self._dg0_dofs[key] = np.zeros(0, dtype=np.int64)
                continue
            dofs = compat.dofmap_array(W)[: mesh_data.num_cells, 0]
            self._dg0_dofs[key] = np.asarray(dofs, dtype=np.int64)
        if self.comm.rank == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if resume and self.path.exists():
                self._keep_previous_part()
        self.comm.barrier()
        # The file is closed between writes (DOLFINx 0.5.2 keeps the HDF5 file open otherwise, and a
        # killed run then leaves it unreadable): every write reopens it in append mode
        xdmf = compat.xdmf_file(self.comm, str(self.path), "w")
        compat.xdmf_write_mesh(xdmf, msh)
        xdmf.close()
        self._xdmf = None
        self._vtx = self._open_vtx() if compat.HAS_VTX else []
        self._open = True
        self.times = []

    _VTX_LABELS = {1: "cells_scalar", 3: "cells_vector", "tensor": "cells_tensor"}

    def _vtx_path(self, label: str, stem: str | None = None) -> Path:
        return self.path.with_name(f"{stem or self.path.stem}_{label}.bp")

    def _open_vtx(self) -> list:
        """One VTX writer per element (P1 vector, each DG0 shape), kept open until :meth:`close`."""
        groups = [("points", list(self._p1.values()))]
        for key, W in self._spaces.items():
            funcs = [f for fl in self._cell.values() for f, k, _, _, _ in fl if k == key]
            groups.append((self._VTX_LABELS[key], funcs))
        return [compat.vtx_writer(self.comm, self._vtx_path(label), funcs) for label, funcs in groups if funcs]

    def _keep_previous_part(self) -> None:
        """A restart into the run's folder keeps the fields written before it as ``<stem>.partN.xdmf/.h5``."""
        n = 1
        while self.path.with_name(f"{self.path.stem}.part{n}.xdmf").exists():
            n += 1
        stem = f"{self.path.stem}.part{n}"
        h5 = self.path.with_suffix(".h5")
        text = self.path.read_text().replace(f"{h5.name}:", f"{stem}.h5:")
        if h5.exists():
            os.replace(h5, self.path.with_name(stem + ".h5"))
        for label in ["points", *self._VTX_LABELS.values()]:
            if self._vtx_path(label).exists():
                os.replace(self._vtx_path(label), self._vtx_path(label, stem))
        _atomic_write_text(self.path.with_name(stem + ".xdmf"), text)
        self.path.unlink()

    def _space(self, key):
        if key not in self._spaces:
            self._spaces[key] = (compat.cell_tensor_dg0_space(self.md.msh) if key == "tensor"
                                 else compat.cell_dg0_space(self.md.msh, key))
        return self._spaces[key]


    def write(self, t: float, node_fields: dict, cell_values: dict | None = None) -> None:
        """Append all fields at time ``t`` (s) (collective).

        Args:
            t: time (s).
            node_fields: ``{name: (num_nodes, 3) array}`` for every declared point field, local nodes
                including ghosts, in :class:`fecrk.mesh.MeshData` node order (SI units, e.g. m, m/s).
            cell_values: ``{name: (num_cells_owned, ncomp) array}`` for every declared cell field
                (``(num_cells_owned,)`` allowed for scalars), owned cells in MeshData order.

        Raises:
            OutputError: on every rank if any rank's fields are missing or mis-shaped.
        """
        cell_values = cell_values or {}
        error = None
        try:
            missing = [n for n in self.point_fields if n not in node_fields]
            missing += [n for n in self.cell_fields if n not in cell_values]
            extra = [n for n in node_fields if n not in self.point_fields]
            extra += [n for n in cell_values if n not in self.cell_fields]
            if missing or extra:
                raise OutputError(f"fields missing {missing}, undeclared {extra}")
            nodal = {}
            for name in self.point_fields:
                a = np.asarray(node_fields[name], dtype=float)
                if a.shape != (self.md.num_nodes, 3):
                    raise OutputError(f"point field {name!r} has shape {a.shape}, "
                                      f"expected {(self.md.num_nodes, 3)} (owned + ghost nodes)")
                nodal[name] = a
            cells = {}
            for name, nc in self.cell_fields.items():
                a = np.asarray(cell_values[name], dtype=float)
                if a.ndim == 1 and nc == 1:
                    a = a[:, None]
                if a.shape != (self.md.num_cells, nc):
                    raise OutputError(f"cell field {name!r} has shape {a.shape}, "
                                      f"expected {(self.md.num_cells, nc)} (owned cells)")
                cells[name] = a
        except OutputError as exc:
            error = str(exc)
        if error is None and not self._open:
            error = f"field output {self.path} is closed"
        _raise_everywhere(self.comm, error)

        xdmf = compat.xdmf_file(self.comm, str(self.path), "a")
        try:
            for name, a in nodal.items():
                f = self._p1[name] if self._keep else compat.function(self.md.V, name)
                compat.function_array(f)[:] = a.ravel()
                compat.scatter_forward(f.x)
                compat.xdmf_write_function(xdmf, f, t)
                del f
            for name, a in cells.items():
                for f, key, fname, bs, comp in self._cell[name]:
                    if f is None:
                        f = compat.function(self._spaces[key], fname)
                    vals = a if comp is None else a[:, comp]
                    arr = compat.function_array(f).reshape(-1, bs)
                    arr[self._dg0_dofs[key]] = vals
                    compat.scatter_forward(f.x)
                    compat.xdmf_write_function(xdmf, f, t)
                    del f, arr
        finally:
            xdmf.close()
        for writer in self._vtx:
            writer.write(float(t))
        self.times.append(float(t))

    def close(self) -> None:
        """The XDMF file is not kept open between writes; VTX writers are closed here. Later writes are
        refused (collective)."""
        if self._open:
            for writer in self._vtx:
                writer.close()
            self._vtx = []
        self._open = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------------------------------------
# Particle clouds (RK nodes)

class ParticleOutput:
    """Time series of a distributed point cloud: one VTU per step (meshio) + a ``.pvd`` collection.

    Each step gathers the ranks' points to rank 0, orders them by global id and writes
    ``<stem>_vtu/<stem>_NNNNNN.vtu`` (vertex cells, point data = the fields plus ``global_id``); the
    ``.pvd`` (open this in ParaView) is rewritten atomically after every step, so a crashed run keeps
    a readable series. The number of points may change from step to step.

    Args:
        path: ``.pvd`` file name.
        comm: MPI communicator (None: serial).
    """

    def __init__(self, path, comm=None):
        self.comm = _world(comm)
        self.path = Path(path)
        if self.path.suffix != ".pvd":
            self.path = self.path.with_suffix(".pvd")
        self.dir = self.path.parent / f"{self.path.stem}_vtu"
        self.entries = []      # (t, relative file name)
        _on_root(self.comm, lambda: self.dir.mkdir(parents=True, exist_ok=True))

    def write(self, t: float, points, global_ids, fields: dict | None = None) -> None:
        """Append the cloud at time ``t`` (s) (collective).

        Args:
            t: time (s).
            points: (n_local, 3) coordinates (m) of this rank's points (owned nodes only).
            global_ids: (n_local,) global node ids; the file is in increasing global-id order.
            fields: ``{name: (n_local,) or (n_local, k) array}``, same names on every rank, e.g.
                ``velocity`` (m/s), ``displacement`` (m), ``node_class`` (0 = FE, 1 = coupled, 2 = RK).

        Raises:
            OutputError: on every rank if shapes disagree or names differ between ranks.
        """
        import meshio

        fields = fields or {}
        error = None
        try:
            pts = np.asarray(points, dtype=float).reshape(-1, 3)
            gids = np.asarray(global_ids, dtype=np.int64).ravel()
            if gids.shape[0] != pts.shape[0]:
                raise OutputError(f"{pts.shape[0]} points but {gids.shape[0]} global ids")
            local = {}
            for name, v in fields.items():
                a = np.asarray(v)
                if a.shape[:1] != (pts.shape[0],):
                    raise OutputError(f"particle field {name!r} has shape {a.shape} for {pts.shape[0]} points")
                local[str(name)] = a
        except OutputError as exc:
            error = str(exc)
            pts, gids, local = None, None, None
        _raise_everywhere(self.comm, error)
        gathered = self.comm.gather((pts, gids, local), root=0)
        step = len(self.entries)
        fname = f"{self.path.stem}_{step:06d}.vtu"

        def _write():
            names = sorted(gathered[0][2])
            for r, (_, _, f) in enumerate(gathered):
                if sorted(f) != names:
                    raise OutputError(f"particle field names differ: rank 0 {names}, rank {r} {sorted(f)}")
            allp = np.concatenate([g[0] for g in gathered])
            allg = np.concatenate([g[1] for g in gathered])
            order = np.argsort(allg, kind="stable")
            if np.any(np.diff(allg[order]) == 0):
                raise OutputError("duplicate global ids in the particle cloud (pass owned nodes only)")
            point_data = {}
            for n in names:
                parts = [g[2][n] for g in gathered]
                ref = next((p for p in parts if p.shape[0]), parts[0])
                parts = [p if p.shape[0] else np.zeros((0,) + ref.shape[1:], dtype=ref.dtype) for p in parts]
                a = np.concatenate(parts)[order]
                if a.dtype == np.bool_:
                    a = a.astype(np.int8)
                if a.ndim > 1:
                    a = a.reshape(a.shape[0], -1)
                point_data[n] = np.ascontiguousarray(a)
            point_data["global_id"] = allg[order]
            n = allp.shape[0]
            mesh = meshio.Mesh(allp[order], [("vertex", np.arange(n, dtype=np.int64)[:, None])],
                               point_data=point_data)
            tmp = self.dir / f".{fname}.tmp.vtu"
            # raw binary, not zlib: 1.4 ms instead of 5.3 ms for 900 points, inside the time loop
            meshio.write(tmp, mesh, file_format="vtu", compression=None)
            os.replace(tmp, self.dir / fname)
            self._write_pvd(self.entries + [(float(t), f"{self.dir.name}/{fname}")])
            return None

        _on_root(self.comm, _write)
        self.entries.append((float(t), f"{self.dir.name}/{fname}"))

    def _write_pvd(self, entries) -> None:
        root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
        coll = ET.SubElement(root, "Collection")
        for t, f in entries:
            ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=f)
        if hasattr(ET, "indent"):           # Python >= 3.9
            ET.indent(root)
        _atomic_write_text(self.path, ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n")

    def close(self) -> None:
        """Nothing stays open between steps; kept for symmetry with the other writers."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_particles(pvd_path):
    """``[(t, meshio.Mesh), ...]`` from a :class:`ParticleOutput` series (for tests and scripts)."""
    import meshio
    pvd = Path(pvd_path)
    root = ET.parse(pvd).getroot()
    return [(float(ds.get("timestep")), meshio.read(pvd.parent / ds.get("file")))
            for ds in root.iter("DataSet")]


# ---------------------------------------------------------------------------------------------------
# JSON summary

def write_summary(path, data: dict, comm=None) -> None:
    """Write ``data`` as indented JSON on rank 0 (atomically); numpy scalars/arrays become JSON numbers/lists.

    Args:
        path: JSON file name.
        data: the summary (quantities in SI units; say so in the key names or a ``units`` entry).
        comm: MPI communicator (None: serial).
    """
    comm = _world(comm)

    def _write():
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        _atomic_write_text(p, _to_json(data))
    _on_root(comm, _write)


def read_summary(path) -> dict:
    """Read a JSON summary written by :func:`write_summary`."""
    with open(path) as fh:
        return json.load(fh)


# ---------------------------------------------------------------------------------------------------
# Checkpoints

def _rank_file(directory: Path, rank: int, step: int | None = None) -> Path:
    """The rank file of the checkpoint generation of ``step`` (None: the format-1 name, no generation)."""
    if step is None:
        return directory / f"checkpoint_rank{rank}.npz"
    return directory / f"checkpoint_rank{rank}.step{int(step)}.npz"


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_checkpoint(directory, comm, step: int, time: float, arrays: dict, meta: dict | None = None) -> None:
    """Write a restart checkpoint (collective) as a new generation, then switch to it.

    Each rank writes its ``arrays`` to the generation's ``checkpoint_rank{r}.step{step}.npz`` (temp file,
    fsync, ``os.replace``); once all ranks succeeded, rank 0 replaces ``checkpoint.json`` (step, time,
    nranks, the generation's file names, meta), the one small file that names the current generation;
    only then each rank deletes its files of older generations. A kill at any point leaves
    ``checkpoint.json`` naming a complete generation (the old one or the new one).

    Args:
        directory: checkpoint directory (created if needed).
        comm: MPI communicator (None: serial).
        step: time step number.
        time: simulation time (s).
        arrays: ``{name: numeric ndarray}`` of this rank's state; names may not start with ``__``.
        meta: JSON-serialisable run data (same on all ranks; rank 0's is written).

    Raises:
        CheckpointError: on every rank if any rank failed to write.
    """
    comm = _world(comm)
    directory = Path(directory)
    error = None
    try:
        directory.mkdir(parents=True, exist_ok=True)
        payload = {}
        for k, v in arrays.items():
            if str(k).startswith("__"):
                raise CheckpointError(f"checkpoint array name {k!r} is reserved (starts with '__')")
            a = np.asarray(v)
            if a.dtype == object:
                raise CheckpointError(f"checkpoint array {k!r} has dtype object; only numeric arrays are saved")
            payload[str(k)] = a
        payload["__step__"] = np.array(int(step))
        payload["__time__"] = np.array(float(time))
        payload["__nranks__"] = np.array(comm.size)
        target = _rank_file(directory, comm.rank, step)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(fh, **payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, target)
            _fsync_dir(directory)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except Exception as exc:  # noqa: BLE001 -- reported on every rank
        error = str(exc) if isinstance(exc, CheckpointError) else f"{type(exc).__name__}: {exc}"
    _raise_everywhere(comm, error, CheckpointError)

    info = {"format": CHECKPOINT_FORMAT, "step": int(step), "time": float(time), "nranks": comm.size,
            "files": [_rank_file(directory, r, step).name for r in range(comm.size)], "meta": meta or {}}

    def _switch():
        _atomic_write_text(directory / CHECKPOINT_JSON, _to_json(info))
        _fsync_dir(directory)
    _on_root(comm, _switch, CheckpointError)
    # the new generation is current: drop this rank's files of older generations
    current = _rank_file(directory, comm.rank, step).name
    for old in directory.glob(f"checkpoint_rank{comm.rank}.*npz"):
        if old.name != current:
            try:
                old.unlink()
            except OSError:
                pass


def load_checkpoint(directory, comm=None):
    """Read a checkpoint written by :func:`save_checkpoint` with the same number of ranks (collective).

    Args:
        directory: checkpoint directory.
        comm: MPI communicator (None: serial).

    Returns:
        ``(step, time, arrays, meta)``: step number, time (s), this rank's ``{name: ndarray}`` and the
        run metadata.

    Raises:
        CheckpointError: on every rank if ``checkpoint.json`` or a rank file is missing or
            inconsistent, or the checkpoint was written by a different number of ranks.
    """
    comm = _world(comm)
    directory = Path(directory)

    def _read_json():
        p = directory / CHECKPOINT_JSON
        if not directory.is_dir():
            raise CheckpointError(f"no checkpoint in {directory}: the folder is missing")
        if not p.exists():
            raise CheckpointError(f"no checkpoint in {directory}: {CHECKPOINT_JSON} is missing")
        try:
            with open(p) as fh:
                info = json.load(fh)
            if not isinstance(info, dict):
                raise ValueError("not a JSON object")
            int(info["step"]), float(info["time"]), int(info["nranks"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"corrupt {p}: {type(exc).__name__}: {exc}") from None
        if int(info.get("nranks", -1)) != comm.size:
            raise CheckpointError(f"checkpoint {directory} was written by {info.get('nranks')} MPI ranks; "
                                  f"this run has {comm.size}. Restart with mpirun -n {info.get('nranks')}")
        files = info.get("files")
        if files is not None and (not isinstance(files, list) or len(files) != comm.size
                                  or not all(isinstance(f, str) for f in files)):
            raise CheckpointError(f"corrupt {p}: its file list {files!r} does not name one file per rank")
        return info

    info = _on_root(comm, _read_json, CheckpointError)
    error, arrays = None, {}
    try:
        files = info.get("files")
        path = directory / Path(files[comm.rank]).name if files else _rank_file(directory, comm.rank)
        if not path.exists():
            raise CheckpointError(f"checkpoint file {path} is missing")
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        if int(data.get("__step__", -1)) != int(info["step"]):
            raise CheckpointError(f"{path.name} holds step {int(data.get('__step__', -1))} but "
                                  f"{CHECKPOINT_JSON} says step {info['step']} (incomplete checkpoint)")
        arrays = {k: v for k, v in data.items() if not k.startswith("__")}
    except CheckpointError as exc:
        error = str(exc)
    except Exception as exc:  # noqa: BLE001
        error = f"cannot read checkpoint file for rank {comm.rank}: {type(exc).__name__}: {exc}"
    _raise_everywhere(comm, error, CheckpointError)
    return int(info["step"]), float(info["time"]), arrays, info.get("meta", {})


# ---------------------------------------------------------------------------------------------------
# Plots

def plot_curves(csv_path, png_path, x: str, ys, title: str, xlabel: str | None = None,
                ylabel: str | None = None, scale_x: float = 1.0, scale_y: float = 1.0, comm=None) -> None:
    """Plot history columns against another with matplotlib's Agg backend (rank 0 only).

    Args:
        csv_path: a :class:`History` CSV.
        png_path: output PNG.
        x: column name (without unit) for the abscissa, e.g. ``"time"``.
        ys: column names for the curves.
        title: plot title.
        xlabel, ylabel: axis labels; default ``name [unit]`` from the header (x) and the common unit
            of ``ys`` (y). Give them when you scale.
        scale_x, scale_y: factors applied to the data (e.g. 1e3 for s -> ms).
        comm: MPI communicator; only its rank 0 plots (None: plot here).

    Raises:
        OutputError: unknown column names (listing the available ones).
    """
    comm = _world(comm)

    def _plot():
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        data = read_history(csv_path)
        units = history_units(csv_path)
        unknown = [c for c in [x, *ys] if c not in data]
        if unknown:
            raise OutputError(f"unknown history columns {unknown}; available: {list(data)}")
        fig = Figure(figsize=(7, 4.5))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        for y in ys:
            ax.plot(data[x] * scale_x, data[y] * scale_y, label=y)
        ax.set_title(title)
        ax.set_xlabel(xlabel if xlabel is not None else f"{x} [{units.get(x, '-')}]")
        yunits = {units.get(y, "-") for y in ys}
        ax.set_ylabel(ylabel if ylabel is not None else
                      (f"[{yunits.pop()}]" if len(yunits) == 1 else ""))
        if len(ys) > 1:
            ax.legend()
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        Path(png_path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(png_path, dpi=120)

    _on_root(comm, _plot)


# ---------------------------------------------------------------------------------------------------
# Progress line

def _fmt_duration(seconds: float) -> str:
    if not math.isfinite(seconds) or seconds < 0:
        return "--"
    s = int(round(seconds))
    if s < 120:
        return f"{s} s"
    m, s = divmod(s, 60)
    if m < 120:
        return f"{m} min {s:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


class Progress:
    """Throttled progress line on rank 0, e.g.
    ``step 1200  t 1.234e-04 s  dt 1.02e-07 s  ETA 12 s  energy error 0.03%``.

    The ETA extrapolates the wall time since the first :meth:`update` over the simulated time
    still to go (so a restarted run is timed from its restart).

    Args:
        comm: MPI communicator (None: serial); only rank 0 prints, no communication.
        every_s: minimum wall time between lines (s).
        stream: where to print.
    """

    def __init__(self, comm=None, every_s: float = 2.0, stream=None):
        self.comm = _world(comm)
        self.every_s = float(every_s)
        self.stream = sys.stdout if stream is None else stream
        self._wall0 = None
        self._t0 = None
        self._last = -math.inf
        self.lines = 0

    def eta(self, t: float, t_end: float) -> float:
        """Estimated wall time to ``t_end`` (s); inf before any progress."""
        if self._wall0 is None or t <= self._t0:
            return math.inf
        return (_time.perf_counter() - self._wall0) * (t_end - t) / (t - self._t0)

    def update(self, step: int, t: float, dt: float, t_end: float, energy_error: float | None = None,
               force: bool = False) -> bool:
        """Print a line if ``every_s`` passed since the last one (or ``force``).

        Args:
            step: step number.
            t: simulation time (s).
            dt: time step (s).
            t_end: end time (s).
            energy_error: energy balance error as a fraction (printed in percent); None to omit.
            force: print regardless of the throttle (e.g. on the last step).

        Returns:
            True if a line was printed (rank 0 only).
        """
        if self.comm.rank != 0:
            return False
        now = _time.perf_counter()
        if self._wall0 is None:
            self._wall0, self._t0 = now, float(t)
        if not force and now - self._last < self.every_s:
            return False
        self._last = now
        line = f"step {int(step)}  t {t:.3e} s  dt {dt:.2e} s  ETA {_fmt_duration(self.eta(t, t_end))}"
        if energy_error is not None:
            line += f"  energy error {100.0 * float(energy_error):.2f}%"
        print(line, file=self.stream, flush=True)
        self.lines += 1
        return True
