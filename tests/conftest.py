"""Shared fixtures: collective-safe teardown (as DOLFINx's own test suite does) and helpers."""
import gc
import os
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


def run_cli(*args, ranks=1, timeout=600):
    """Run ``fecrk`` in a subprocess (under ``mpirun -n ranks`` when ranks > 1)."""
    cmd = [sys.executable, "-m", "fecrk.cli", *args]
    if ranks > 1:
        cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", str(ranks)] + cmd
    env = dict(os.environ, OMPI_MCA_rmaps_base_oversubscribe="1")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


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
