"""Keep numba's on-disk kernel cache consistent with the package sources.

numba keys a cached kernel on its own source file only. A kernel that inlines helpers or freezes
constants from another module (the RK loop uses ``fecrk.elements.hex_fe``' batch layout, every kernel the
operators of ``fecrk.elements.hex_ops``) would otherwise run stale machine code after that other module changes,
which can read past a scratch array. On import, the hash of all ``fecrk`` sources is compared with
the one stored next to the cache; when they differ, every cached kernel of the package is dropped
and recompiles on first use.
"""
from __future__ import annotations

import hashlib
import os

_PACKAGE = os.path.dirname(os.path.abspath(__file__))
_STAMP = os.path.join(_PACKAGE, "__pycache__", "kernel_sources.sha256")


def _source_hash() -> str:
    digest = hashlib.sha256()
    for root, dirs, files in os.walk(_PACKAGE):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(root, name)
                digest.update(os.path.relpath(path, _PACKAGE).encode())
                with open(path, "rb") as f:
                    digest.update(f.read())
    return digest.hexdigest()


def refresh() -> None:
    """Drop numba cache files of the package when any of its sources changed since they were written."""
    current = _source_hash()
    try:
        with open(_STAMP) as f:
            if f.read().strip() == current:
                return
    except OSError:
        pass
    for root, dirs, files in os.walk(_PACKAGE):
        if os.path.basename(root) != "__pycache__":
            continue
        for name in files:
            if name.endswith((".nbi", ".nbc")):
                try:
                    os.remove(os.path.join(root, name))
                except OSError:      # another process (an MPI rank) removed it first
                    pass
    try:
        os.makedirs(os.path.dirname(_STAMP), exist_ok=True)
        tmp = f"{_STAMP}.{os.getpid()}"
        with open(tmp, "w") as f:
            f.write(current)
        os.replace(tmp, _STAMP)
    except OSError:                  # a read-only install: numba then caches elsewhere or not at all
        pass
