"""One BLAS thread while PLACE plans: the planner's matrices are tiny.

The OpenBLAS that numpy (and scipy) ship starts a worker thread per core.  For the
planner's small products a second thread only adds hand-over and spinning: it burned
20–90 ms of CPU per Plan and Bake on top of the ~250 ms the planning thread itself
used, and a large product woken by accident doubled a whole plan's CPU time on two
cores (``bench/bench_blender.py --blas`` compares both).  ``single_blas_thread()`` sets
every OpenBLAS already loaded into the process to one thread for the ``with`` block
and puts the previous counts back afterwards; the caller's own numpy work outside the
block keeps its threads.  ``Planner.plan`` and ``Planner.prepare`` run inside it, so
every host (Blender, the ``plan`` command, a script) plans on one thread.  A library
without the OpenBLAS thread functions (MKL, Accelerate) is left alone.

The setting is per library, not per thread: while a job plans in a worker thread, a
numpy product in another thread of the process also runs on one BLAS thread.
Standard library only (ctypes): core code, no Blender.
"""

from __future__ import annotations

import ctypes
import glob
import os
import sys
import threading
from contextlib import contextmanager

__all__ = ["single_blas_thread", "blas_thread_counts"]

# (get, set) symbol names: numpy's own OpenBLAS (64-bit ints: "64_"), and the
# scipy-openblas builds that numpy >= 2 and scipy ship ("scipy_" prefix).
_SYMBOLS = tuple((f"{p}openblas_get_num_threads{s}", f"{p}openblas_set_num_threads{s}")
                 for p in ("", "scipy_") for s in ("64_", ""))
_PACKAGES = ("numpy", "scipy")
_LIBRARY_GLOBS = ("{site}/{pkg}.libs/*openblas*", "{site}/{pkg}/.libs/*openblas*",
                  "{site}/{pkg}/.dylibs/*openblas*")

_lock = threading.Lock()
_depth = 0
_saved: list = []
_candidates: list | None = None     # the OpenBLAS files numpy and scipy ship (listed once)
_found: dict = {}                   # file -> (get, set) of the loaded ones
_scanned_at = None                  # len(sys.modules) at the last scan


def _loaded(path):
    """The library at ``path`` if this process has already loaded it (never loads one)."""
    mode = getattr(os, "RTLD_NOLOAD", None)
    try:
        if mode is not None:
            return ctypes.CDLL(path, mode=mode | getattr(os, "RTLD_LAZY", 1))
        return ctypes.CDLL(path)          # Windows: the packages' DLLs load with the package
    except OSError:
        return None


def _candidate_files():
    """The OpenBLAS files of the installed packages; the folders do not change in a session,
    so they are listed once (the glob was most of a scan's cost)."""
    global _candidates
    if _candidates is None:
        import importlib.util
        found = []
        for pkg in _PACKAGES:
            spec = importlib.util.find_spec(pkg)
            if spec is None or not spec.submodule_search_locations:
                continue
            site = os.path.dirname(os.path.abspath(list(spec.submodule_search_locations)[0]))
            for pattern in _LIBRARY_GLOBS:
                for path in sorted(glob.glob(pattern.format(site=site, pkg=pkg))):
                    real = os.path.realpath(path)
                    if real not in found and os.path.isfile(real):
                        found.append(real)
        _candidates = found
    return _candidates


def _bind(lib):
    """(get, set) of ``lib``'s OpenBLAS thread functions, or None."""
    for get_name, set_name in _SYMBOLS:
        get, put = getattr(lib, get_name, None), getattr(lib, set_name, None)
        if get is not None and put is not None:
            get.restype, get.argtypes = ctypes.c_int, []
            put.restype, put.argtypes = None, [ctypes.c_int]
            return get, put
    return None


def _libs():
    """The loaded OpenBLAS libraries; the files not loaded yet are tried again only after
    modules were imported (scipy loads its own OpenBLAS with its first linear-algebra import)."""
    global _scanned_at
    if _scanned_at != len(sys.modules):
        _scanned_at = len(sys.modules)
        for path in _candidate_files():
            if path not in _found:
                lib = _loaded(path)
                funcs = _bind(lib) if lib is not None else None
                if funcs is not None:
                    _found[path] = funcs
    return list(_found.values())


def blas_thread_counts() -> list:
    """The thread count of every OpenBLAS loaded into this process (tests, benches)."""
    with _lock:
        return [get() for get, _ in _libs()]


@contextmanager
def single_blas_thread():
    """Every loaded OpenBLAS on one thread inside the block (nested blocks share one setting)."""
    global _depth
    with _lock:
        if _depth == 0:
            _saved[:] = [(put, get()) for get, put in _libs()]
            for put, n in _saved:
                if n != 1:
                    put(1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for put, n in _saved:
                    if n != 1:
                        put(n)
                _saved.clear()
