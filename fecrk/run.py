"""Run a scene by name or TOML file: validate, build, solve, post-process, write the summary."""
from __future__ import annotations

import os

from mpi4py import MPI

from fecrk.scenes import SceneError, get_scene


def load_toml(path: str) -> tuple:
    """(scene name, field values) from a TOML file with a top-level ``scene = "..."`` key."""
    import tomllib
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SceneError(f"cannot read scene file {path}: {exc}") from None
    if "scene" not in data:
        raise SceneError(f"{path}: missing key 'scene' (the built-in scene this file configures)")
    name = data.pop("scene")
    if not isinstance(name, str):
        raise SceneError(f"{path}: scene = {name!r} is not a string (the name of a built-in scene, "
                         "e.g. scene = \"wave-bar\")")
    return name, data


def release_free_heap() -> None:
    """Give the heap pages that are free back to the operating system (glibc's ``malloc_trim``; a no-op
    elsewhere). Building the mesh (gmsh, DOLFINx) and the solver frees tens of MB of small blocks that
    would otherwise stay resident for the whole run and under the post-processing (docs/slab_blast.md,
    "Memory"); results do not change."""
    import ctypes
    import ctypes.util
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.malloc_trim(ctypes.c_size_t(0))
    except (OSError, AttributeError):        # not glibc: nothing to give back this way
        pass


def prepare(scene: str, values: dict = None):
    """Validated scene instance from a scene name or a ``.toml`` path plus overriding values."""
    values = dict(values or {})
    if scene.endswith(".toml"):
        scene, file_values = load_toml(scene)
        file_values.update(values)
        values = file_values
    cls = get_scene(scene)
    return cls(cls.configure(values))


def run_scene(scene, values: dict = None, output_dir: str = None, comm=MPI.COMM_WORLD, restart: str = None,
              on_start=None):
    """Run a scene; returns (solver, result). Raises SceneError before any step on bad input.

    ``restart``: a checkpoint folder to continue (its scene and configuration must match; only
    :data:`fecrk.options.RESTART_FIELDS` may differ). ``on_start``: called once the input is accepted,
    before anything is written.
    """
    from fecrk import io
    from fecrk.solver import ExplicitSolver, SolverFailure
    instance = scene if hasattr(scene, "build") else prepare(scene, values)
    model, options, probes = instance.build(comm, output_dir)
    solver = ExplicitSolver(model, options, scene=instance.name, probes=probes, config=instance.config)
    release_free_heap()                      # the mesh generator's and the set-up's temporaries
    started = []

    def _start():
        started.append(True)
        if on_start is not None:
            on_start()
    try:
        result = solver.run(restart_from=restart, on_start=_start)
    except SolverFailure:
        # Keep what the failed run wrote, and say which configuration it was
        if output_dir and started:
            path = os.path.join(output_dir, "summary.json")
            summary = io.read_summary(path) if os.path.exists(path) else {}
            summary["config"] = instance.config
            io.write_summary(path, summary, comm)
        raise
    release_free_heap()                      # the run's last temporaries, before the pictures
    extra = instance.postprocess(solver, result)
    result.summary.update(extra)
    result.summary["config"] = instance.config
    if output_dir:
        io.write_summary(os.path.join(output_dir, "summary.json"), result.summary, comm)
    return solver, result
