"""Navigation grids by the content they were built from, in memory and on disk.

Contract
--------
``GRIDS.grid(scene, body_radius, cell) -> NavGrid`` is ``core.navigation.nav_grid_for_scene``
for scene models the glue read from Blender (:func:`remember_geometry` tells it their
geometry fingerprint): a grid depends on the walking geometry, the floor rectangle it
covers (``SceneModel.bounds_xy``: geometry and task points), the radius, the cell and the
code that builds it, and under that key it is

* kept in memory for the session (``size`` grids, newest kept): a model of the same
  geometry with a moved observer or target inside the room gets the grid again, where
  the planner's own per-model cache would build it anew;
* saved with ``core.prepcache`` (kind ``nav-grid``, the ``SAVED_GRIDS`` most recently
  used kept) and read back by the next Blender session that plans the same scene, so
  the first Plan and Bake after opening a file does not rebuild it.

Any edit of the geometry, a role or the floor gives another fingerprint, so a changed
scene never gets an old grid.  A model the glue did not read (the JSON route) is passed
straight to ``nav_grid_for_scene``.  A grid that cannot be stored as plain arrays (a
field of a kind this module does not know), one above ``MAX_SAVED_BYTES``, or a cache
file that does not fit the current ``NavGrid`` is simply built: the cache never fails
its caller.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import weakref
from collections import OrderedDict

import numpy as np
from scipy.sparse import csr_matrix

from ..core import prepcache
from ..core.navigation import NavGrid, nav_grid_for_scene

__all__ = ["GRIDS", "GridCache", "remember_geometry", "MAX_SAVED_BYTES", "SAVED_GRIDS"]

_KIND = "nav-grid"
MAX_SAVED_BYTES = 32 * 2**20     # a 10 m room at 5 cm cells is ~5 MB; far larger ones are rebuilt
# Grids kept on disk: a scene needs one or two (a narrow passage: one per tracking margin
# tried) and another for each floor rectangle its task points span, so the preparation
# cache's default of 8 files per kind held the grids of only a few scenes (~4 MB each).
SAVED_GRIDS = 24

_GEOMETRY: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()   # SceneModel -> geometry key


def remember_geometry(model, geometry_key: str) -> None:
    """``model`` holds the geometry whose ``SceneRead.fingerprint()`` is ``geometry_key``."""
    _GEOMETRY[model] = geometry_key


def _code_digest() -> str:
    from ..core import geometry, navigation
    return prepcache.source_digest(navigation, geometry)


# --------------------------------------------------------------------------- arrays


class _NotStorable(Exception):
    pass


def _put(out, manifest, name, value):
    """One value as plain arrays (``manifest[name]`` says how to read it back)."""
    if value is None:
        manifest[name] = "none"
    elif isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise _NotStorable(name)
        out[name] = value
        manifest[name] = "array"
    elif isinstance(value, (bool, np.bool_)):
        out[name] = np.array(bool(value))
        manifest[name] = "bool"
    elif isinstance(value, (int, np.integer)):
        out[name] = np.array(int(value))
        manifest[name] = "int"
    elif isinstance(value, (float, np.floating)):
        out[name] = np.array(float(value))
        manifest[name] = "float"
    elif isinstance(value, tuple) and all(isinstance(v, (int, np.integer)) for v in value):
        out[name] = np.array(value, dtype=np.int64)
        manifest[name] = "int tuple"
    elif isinstance(value, list) and all(isinstance(v, np.ndarray) and not v.dtype.hasobject
                                         for v in value):
        for i, v in enumerate(value):
            out[f"{name}[{i}]"] = v
        manifest[name] = f"array list {len(value)}"
    elif isinstance(value, csr_matrix):
        for part in ("data", "indices", "indptr"):
            out[f"{name}.{part}"] = getattr(value, part)
        out[f"{name}.shape"] = np.array(value.shape, dtype=np.int64)
        manifest[name] = "csr"
    elif type(value).__module__ == NavGrid.__module__ and hasattr(value, "__dict__"):
        # A helper structure of the navigation module (the outline index): its attributes.
        attrs = {}
        for k, v in vars(value).items():
            _put(out, attrs, f"{name}.{k}", v)
        manifest[name] = {"class": type(value).__name__, "attrs": attrs}
    else:
        raise _NotStorable(f"{name}: {type(value).__name__}")


def _get(arrays, manifest, name):
    kind = manifest[name]
    if isinstance(kind, dict):
        from ..core import navigation
        obj = object.__new__(getattr(navigation, kind["class"]))
        prefix = name + "."
        for key in kind["attrs"]:
            setattr(obj, key[len(prefix):], _get(arrays, kind["attrs"], key))
        return obj
    if kind == "none":
        return None
    if kind == "array":
        return arrays[name]
    if kind == "bool":
        return bool(arrays[name])
    if kind == "int":
        return int(arrays[name])
    if kind == "float":
        return float(arrays[name])
    if kind == "int tuple":
        return tuple(int(v) for v in arrays[name])
    if kind.startswith("array list "):
        return [arrays[f"{name}[{i}]"] for i in range(int(kind.split()[-1]))]
    if kind == "csr":
        return csr_matrix((arrays[f"{name}.data"], arrays[f"{name}.indices"], arrays[f"{name}.indptr"]),
                          shape=tuple(int(v) for v in arrays[f"{name}.shape"]))
    raise KeyError(kind)


def grid_to_arrays(grid: NavGrid) -> dict | None:
    """The grid's fields as plain arrays (``prepcache.save``), or None when one is not storable."""
    out, manifest = {}, {}
    try:
        for f in dataclasses.fields(grid):
            _put(out, manifest, f.name, getattr(grid, f.name))
    except _NotStorable:
        return None
    out["manifest"] = np.array(json.dumps(manifest))
    return out


def grid_from_arrays(arrays: dict) -> NavGrid | None:
    """The NavGrid of :func:`grid_to_arrays`, or None when the arrays do not fit the current one."""
    try:
        manifest = json.loads(str(arrays["manifest"]))
        names = [f.name for f in dataclasses.fields(NavGrid)]
        if sorted(manifest) != sorted(names):
            return None
        return NavGrid(**{n: _get(arrays, manifest, n) for n in names})
    except (KeyError, ValueError, TypeError, AttributeError):
        return None


# --------------------------------------------------------------------------- cache


class GridCache:
    def __init__(self, size=8):
        self.size = size
        self._grids = OrderedDict()          # content key -> NavGrid
        self._lock = threading.Lock()        # the planning worker and the main thread
        self._code = None
        self.use_disk = True                 # False: build what memory does not hold (benches)
        self.hits = self.loads = self.builds = 0

    def key(self, scene, body_radius, cell) -> str | None:
        geometry = _GEOMETRY.get(scene)
        if geometry is None:
            return None
        if self._code is None:
            self._code = _code_digest()
        lo, hi = scene.bounds_xy()
        return prepcache.digest(self._code, geometry, np.asarray(lo, float), np.asarray(hi, float),
                                float(body_radius), float(cell))

    def grid(self, scene, body_radius: float = 0.25, cell: float = 0.05) -> NavGrid:
        key = self.key(scene, body_radius, cell)
        if key is None:
            return nav_grid_for_scene(scene, body_radius, cell)
        with self._lock:
            grid = self._grids.get(key)
            if grid is not None:
                self._grids.move_to_end(key)
                self.hits += 1
                return grid
        stored = prepcache.load(_KIND, key) if self.use_disk else None
        grid = grid_from_arrays(stored) if stored is not None else None
        if grid is not None:
            self.loads += 1
        else:
            grid = nav_grid_for_scene(scene, body_radius, cell)
            self.builds += 1
            arrays = grid_to_arrays(grid) if self.use_disk else None
            if arrays is not None and sum(a.nbytes for a in arrays.values()) <= MAX_SAVED_BYTES:
                prepcache.save(_KIND, key, arrays, keep=SAVED_GRIDS)
        with self._lock:
            self._grids[key] = grid
            while len(self._grids) > self.size:
                self._grids.popitem(last=False)
        return grid

    def clear(self):
        """Forget the grids of this session (the saved ones stay)."""
        with self._lock:
            self._grids.clear()

    def __len__(self):
        return len(self._grids)


GRIDS = GridCache()
