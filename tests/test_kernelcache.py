"""The numba cache is keyed on the sources: a change anywhere in them drops the cached kernels."""

import os

from rbpf import kernelcache


def _tree(tmp_path):
    a = tmp_path / "pkg"
    b = tmp_path / "other"
    for d in (a, b):
        (d / "__pycache__").mkdir(parents=True)
    (a / "k.py").write_text("X = 1\n")
    (b / "s.py").write_text("Y = 2\n")
    return [str(a), str(b)]


def test_key_follows_every_source(tmp_path):
    dirs = _tree(tmp_path)
    k0 = kernelcache.source_key(dirs)
    assert kernelcache.source_key(dirs) == k0
    (tmp_path / "other" / "s.py").write_text("Y = 3\n")      # a callee in the other package
    k1 = kernelcache.source_key(dirs)
    assert k1 != k0
    (tmp_path / "other" / "s.py").write_text("Y = 2\n")
    assert kernelcache.source_key(dirs) == k0
    (tmp_path / "pkg" / "new.py").write_text("")
    assert kernelcache.source_key(dirs) != k0


def test_cached_kernels_dropped_when_sources_change(tmp_path):
    dirs = _tree(tmp_path)
    assert kernelcache.ensure_fresh(dirs)            # no stamp yet
    cached = [tmp_path / "pkg" / "__pycache__" / "k.f-3.py311.nbi", tmp_path / "other" / "__pycache__" / "s.g-1.nbc"]
    for f in cached:
        f.write_bytes(b"x")
    assert not kernelcache.ensure_fresh(dirs)        # same sources: kept
    assert all(f.exists() for f in cached)
    (tmp_path / "other" / "s.py").write_text("Y = 4\n")
    assert kernelcache.ensure_fresh(dirs)
    assert not any(f.exists() for f in cached)
    assert not kernelcache.ensure_fresh(dirs)


def test_the_installed_packages_are_covered():
    dirs = kernelcache.package_dirs()
    assert [d.rstrip("/").split("/")[-1] for d in dirs] == ["rbpf", "scanmatch"]
    assert os.path.isdir(dirs[1])
