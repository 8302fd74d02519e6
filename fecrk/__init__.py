"""fecrk: explicit dynamics of concrete on DOLFINx hexahedra with damage-triggered FE->RK evolution.

The public API, imported lazily (``import fecrk`` stays cheap; DOLFINx loads on first use)::

    from fecrk import (mesh_data, box_mesh, Model, LinearElastic, KCCConcrete, VelocityBC, fixed,
                       symmetry, ExplicitSolver, SolverOptions, run_scene)
"""
from importlib import import_module

from fecrk import _kernel_cache

__version__ = "0.1.0"

_kernel_cache.refresh()

_EXPORTS = {
    "mesh_data": "fecrk.mesh", "box_mesh": "fecrk.mesh", "MeshData": "fecrk.mesh", "MeshError": "fecrk.mesh",
    "Model": "fecrk.model", "Part": "fecrk.model",
    "VelocityBC": "fecrk.loads", "fixed": "fecrk.loads", "symmetry": "fecrk.loads",
    "LinearElastic": "fecrk.materials", "MaterialError": "fecrk.materials",
    "KCCConcrete": "fecrk.materials.kcc",
    "ExplicitSolver": "fecrk.solver", "SolverOptions": "fecrk.options", "SolverFailure": "fecrk.solver",
    "OptionError": "fecrk.options",
    "run_scene": "fecrk.run", "prepare": "fecrk.run",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'fecrk' has no attribute {name!r}")
