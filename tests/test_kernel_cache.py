"""fecrk._kernel_cache: cached kernels are dropped exactly when a package source changes."""
import os

from fecrk import _kernel_cache


def _fake_package(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    (pkg / "__pycache__").mkdir()
    (pkg / "forces.py").write_text("BATCH = 8\n")
    (pkg / "sub" / "rk.py").write_text("from pkg.forces import BATCH\n")
    return pkg


def _cached(pkg):
    files = [pkg / "__pycache__" / "forces.f-1.py311.nbi", pkg / "sub" / "__pycache__" / "rk.g-1.py311.1.nbc"]
    for f in files:
        f.write_bytes(b"machine code")
    return files


def test_cache_dropped_when_any_source_changes_and_kept_otherwise(tmp_path, monkeypatch):
    pkg = _fake_package(tmp_path)
    monkeypatch.setattr(_kernel_cache, "_PACKAGE", str(pkg))
    monkeypatch.setattr(_kernel_cache, "_STAMP", str(pkg / "__pycache__" / "kernel_sources.sha256"))
    _kernel_cache.refresh()                       # first import: no stamp yet, nothing cached
    files = _cached(pkg)
    _kernel_cache.refresh()                       # unchanged sources: the cache stays
    assert all(f.exists() for f in files)
    (pkg / "forces.py").write_text("BATCH = 64\n")   # another module's constant changes
    _kernel_cache.refresh()
    assert not any(f.exists() for f in files)
    files = _cached(pkg)
    _kernel_cache.refresh()                       # the stamp now matches again
    assert all(f.exists() for f in files)
    assert os.path.exists(_kernel_cache._STAMP)
