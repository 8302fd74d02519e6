"""Shared fixtures: collective-safe teardown (as DOLFINx's own test suite does) and helpers."""
import gc
import os
import shutil
import subprocess
import sys

import pytest
from mpi4py import MPI

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(autouse=True)
def collective_teardown():
    """Destructors of DOLFINx objects can be collective: collect and synchronise after each test."""
    yield
    gc.collect()
    MPI.COMM_WORLD.Barrier()


def mpi_launcher(ranks):
    """The command prefix that starts ``ranks`` processes of this interpreter's MPI, or None if absent.

    Each stack has its own MPI: Debian's mpi4py uses Open MPI (``mpirun --allow-run-as-root``), the
    PyPI stack's mpi4py the ``mpich`` wheel, whose Hydra ``mpiexec`` lies in the venv's ``bin/``. A
    launcher of the other MPI would start ``ranks`` singletons instead of one job.
    """
    if MPI.get_vendor()[0] == "MPICH":
        exe = os.path.join(sys.prefix, "bin", "mpiexec")
        exe = exe if os.access(exe, os.X_OK) else shutil.which("mpiexec.mpich") or shutil.which("mpiexec.hydra")
        return [exe, "-n", str(ranks)] if exe else None
    exe = shutil.which("mpirun")
    return [exe, "--allow-run-as-root", "--oversubscribe", "-n", str(ranks)] if exe else None


def mpi_env(**extra):
    """os.environ without the variables of the MPI job this process may run in (a nested launcher
    must start a job of its own), plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_"))}
    env["OMPI_MCA_rmaps_base_oversubscribe"] = "1"
    env.update(extra)
    return env


def mpi_command(cmd, ranks):
    """``cmd`` under the MPI launcher with ``ranks`` processes (``cmd`` itself when ranks == 1)."""
    if ranks <= 1:
        return list(cmd)
    launcher = mpi_launcher(ranks)
    if launcher is None:
        import pytest as _pytest
        _pytest.skip("no MPI launcher for this interpreter's MPI")
    return launcher + list(cmd)


def run_cli(*args, ranks=1, timeout=600):
    """Run ``fecrk`` in a subprocess (under the MPI launcher with ``ranks`` processes when ranks > 1)."""
    cmd = mpi_command([sys.executable, "-m", "fecrk.cli", *args], ranks)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=mpi_env())


def serial_and_two_rank_histories(tmp_path, args):
    """Run ``fecrk *args`` on one rank (into tmp_path/one) and on two (tmp_path/two); check both succeeded
    and wrote as many history rows; return (one-rank history, two-rank history)."""
    from fecrk.io import read_history
    r1 = run_cli(*args, "--out", str(tmp_path / "one"))
    r2 = run_cli(*args, "--out", str(tmp_path / "two"), ranks=2)
    assert r1.returncode == 0 and r2.returncode == 0, r1.stderr + r2.stderr
    h1 = read_history(tmp_path / "one" / "history.csv")
    h2 = read_history(tmp_path / "two" / "history.csv")
    assert len(h1["time"]) == len(h2["time"])
    return h1, h2


def assert_same_history(h1, h2, keys, rtol, atol_scale):
    """Each column in ``keys`` of h2 equals h1's to ``rtol``, with an absolute floor of ``atol_scale`` times the
    column's largest magnitude (a column passing through zero is not judged at its near-zero values)."""
    import numpy as np
    for key in keys:
        np.testing.assert_allclose(h2[key], h1[key], rtol=rtol, atol=atol_scale * np.max(np.abs(h1[key])))


def small_cylinder_mesh():
    """The irregular O-grid test cylinder (0.1 m x 0.1 m, 2 x 4 x 16 cells) as fecrk MeshData, serial."""
    import gmsh
    from fecrk import dolfinx_compat as compat
    from fecrk.mesh import mesh_data
    from fecrk.meshes.cylinder import build_cylinder
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("cyl")
        build_cylinder(diameter=0.1, height=0.1, radial_cells=2, axial_cells=4, circumferential_cells=16)
        msh, cell_tags, facet_tags = compat.mesh_from_gmsh(MPI.COMM_SELF)
    finally:
        gmsh.finalize()
    return mesh_data(msh, facet_tags, cell_tags)
