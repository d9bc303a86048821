"""Motion library: one skeleton and categorised, annotated clips in one versioned file.

File format (version ``FORMAT_VERSION``)
----------------------------------------
A single ``.npz`` archive read with ``allow_pickle=False``.  It holds plain
arrays only:

* ``meta.json`` — a UTF-8 JSON document stored as a ``uint8`` array:
  ``{"format": "place-motion-library", "version": 1, "provenance": {...},
  "clips": [{"name", "category", "fps", "frames", "meta": {...},
  "annotations": [names of array annotations]}, ...]}``
* ``skeleton/<field>`` — the arrays of :meth:`Skeleton.to_arrays`.
* ``clip<i>/root``, ``clip<i>/rot`` — root translation ``(T,3)`` and local
  rotations ``(T,J,4)`` of clip ``i`` in the order of ``meta.json``.
* ``clip<i>/ann/<name>`` — per-clip annotation arrays (foot contacts, phase, ...).

Scalar annotations (stroke frame, arm-swing direction, ...) live in the clip's
JSON ``meta``.  Writes go to a temporary file in the destination folder and
are renamed over the target, so an interrupted build never leaves a broken
library behind.  Loading validates everything and raises
:class:`LibraryError` with one message naming the file and the problem.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field

import numpy as np

from .clip import Clip
from .skeleton import Skeleton, SkeletonError

__all__ = [
    "FORMAT_NAME", "FORMAT_VERSION", "CATEGORIES", "LibraryError", "LibraryClip",
    "MotionLibrary", "save_library", "load_library", "atomic_write_bytes",
]

FORMAT_NAME = "place-motion-library"
FORMAT_VERSION = 1

#: Locomotion categories of paper §5 plus idle; actions are ``action:<cluster>``.
CATEGORIES = ("departure", "arrival", "walk_cycle", "short_range", "idle")
_SKELETON_FIELDS = ("names", "parents", "offsets", "rest_rotations", "end_sites", "forward")


class LibraryError(ValueError):
    """A library file or library content is unusable."""


def _valid_category(category: str) -> bool:
    return category in CATEGORIES or (category.startswith("action:") and len(category) > 7)


@dataclass(frozen=True, eq=False)
class LibraryClip:
    name: str
    category: str
    clip: Clip
    annotations: dict = field(default_factory=dict)   # name -> array with len == frames
    meta: dict = field(default_factory=dict)          # JSON-serialisable scalars and lists

    def __post_init__(self):
        if not _valid_category(self.category):
            raise LibraryError(f"clip {self.name!r}: unknown category {self.category!r}")
        for key, arr in self.annotations.items():
            if np.asarray(arr).shape[:1] != (self.clip.n_frames,):
                raise LibraryError(f"clip {self.name!r}: annotation {key!r} has "
                                   f"{np.asarray(arr).shape[:1]} frames, clip has {self.clip.n_frames}")


@dataclass(frozen=True, eq=False)
class MotionLibrary:
    skeleton: Skeleton
    clips: tuple
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "clips", tuple(self.clips))
        names = [c.name for c in self.clips]
        if len(set(names)) != len(names):
            raise LibraryError("library has duplicate clip names")
        for c in self.clips:
            if not c.clip.skeleton.same_as(self.skeleton):
                raise LibraryError(f"clip {c.name!r} uses a different skeleton from the library's")

    def category(self, category: str) -> list:
        return [c for c in self.clips if c.category == category]

    def categories(self) -> dict:
        out: dict = {}
        for c in self.clips:
            out[c.category] = out.get(c.category, 0) + 1
        return out

    def get(self, name: str) -> LibraryClip:
        for c in self.clips:
            if c.name == name:
                return c
        raise KeyError(f"library has no clip named {name!r}")

    def require(self, *categories: str) -> None:
        """Raise :class:`LibraryError` naming every category that has no clip."""
        have = self.categories()
        missing = [c for c in categories if not have.get(c)]
        if missing:
            raise LibraryError(f"motion library has no clips of category {', '.join(missing)}")


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=folder)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def save_library(library: MotionLibrary, path: str, compress: bool = True) -> None:
    arrays = {f"skeleton/{k}": v for k, v in library.skeleton.to_arrays().items()}
    entries = []
    for i, c in enumerate(library.clips):
        arrays[f"clip{i}/root"] = c.clip.root_translation.astype(np.float32)
        arrays[f"clip{i}/rot"] = c.clip.rotations.astype(np.float32)
        for key, arr in c.annotations.items():
            arrays[f"clip{i}/ann/{key}"] = np.asarray(arr)
        entries.append({"name": c.name, "category": c.category, "fps": c.clip.fps,
                        "frames": c.clip.n_frames, "meta": c.meta,
                        "annotations": sorted(c.annotations)})
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION,
            "provenance": library.provenance, "clips": entries}
    arrays["meta.json"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), np.uint8)
    buf = io.BytesIO()
    (np.savez_compressed if compress else np.savez)(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_library(path: str) -> MotionLibrary:
    def fail(msg):
        raise LibraryError(f"{path}: {msg}")

    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        fail("no such file")
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        fail(f"not a motion library ({exc.__class__.__name__}: {exc})")
    if not hasattr(archive, "files"):
        fail("not a motion library (a single array, not an archive)")
    with archive:
        try:
            return _read_archive(archive, fail)
        except LibraryError:
            raise
        except (KeyError, ValueError, TypeError, zipfile.BadZipFile, EOFError, OSError,
                SkeletonError) as exc:
            fail(f"corrupt motion library ({exc.__class__.__name__}: {exc})")


def _read_archive(archive, fail) -> MotionLibrary:
    if "meta.json" not in archive.files:
        fail("not a motion library (no meta.json)")
    try:
        meta = json.loads(bytes(archive["meta.json"]).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        fail(f"meta.json is not valid JSON ({exc})")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        fail("not a motion library (wrong format tag)")
    if meta.get("version") != FORMAT_VERSION:
        fail(f"library format version {meta.get('version')!r} is not supported "
             f"(this extension reads version {FORMAT_VERSION})")
    missing = [k for k in _SKELETON_FIELDS if f"skeleton/{k}" not in archive.files]
    if missing:
        fail(f"skeleton arrays missing: {', '.join(missing)}")
    skeleton = Skeleton.from_arrays({k: archive[f"skeleton/{k}"] for k in _SKELETON_FIELDS})
    entries = meta.get("clips")
    if not isinstance(entries, list):
        fail("meta.json has no clip list")
    clips = []
    for i, e in enumerate(entries):
        where = f"clip {i} ({e.get('name', '?') if isinstance(e, dict) else '?'})"
        if not isinstance(e, dict) or not {"name", "category", "fps", "frames"} <= set(e):
            fail(f"{where}: entry lacks name, category, fps or frames")
        if not _valid_category(str(e["category"])):
            fail(f"{where}: unknown category {e['category']!r}")
        root = archive[f"clip{i}/root"].astype(float)
        rot = archive[f"clip{i}/rot"].astype(float)
        if root.shape != (e["frames"], 3) or rot.shape != (e["frames"], skeleton.n_joints, 4):
            fail(f"{where}: arrays have shapes {root.shape} and {rot.shape}, "
                 f"expected ({e['frames']}, 3) and ({e['frames']}, {skeleton.n_joints}, 4)")
        ann = {k: archive[f"clip{i}/ann/{k}"] for k in e.get("annotations", [])}
        clip = Clip(skeleton, float(e["fps"]), root, rot)
        clips.append(LibraryClip(str(e["name"]), str(e["category"]), clip, ann, dict(e.get("meta", {}))))
    return MotionLibrary(skeleton, clips, dict(meta.get("provenance", {})))
