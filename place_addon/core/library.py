"""Motion library: one skeleton and categorised, annotated clips in one versioned file.

File format (version ``FORMAT_VERSION``)
----------------------------------------
A single ``.npz`` archive read with ``allow_pickle=False``.  It holds plain
arrays only, few and large so that loading is a handful of reads:

* ``meta.json`` — a UTF-8 JSON document stored as a ``uint8`` array:
  ``{"format": "place-motion-library", "version": 1, "provenance": {...},
  "clips": [{"name", "category", "fps", "frames", "meta": {...},
  "annotations": {name: [group, first row]}}, ...], "groups": {...}}``
* ``skeleton/<field>`` — the arrays of :meth:`Skeleton.to_arrays`.
* ``root`` ``(ΣT, 3)`` float32 and ``rot`` ``(ΣT, J, 4)`` int16 — every clip's
  root translation and local rotations, concatenated in the order of
  ``meta.json``.  Quaternion components are stored as ``round(q · 32767)``:
  an error below 0.004° per joint, invisible, for half the bytes of float32 —
  which lets the file stay uncompressed (no inflate on load) and small.
* ``ann/<group>`` — annotation arrays of one name, dtype and trailing shape,
  concatenated over the clips that have them (``[group, first row]`` says
  where a clip's rows start).

Scalar annotations (stroke frame, arm-swing direction, ...) live in the clip's
JSON ``meta``.  Writes go to a temporary file in the destination folder and
are renamed over the target, so an interrupted build never leaves a broken
library behind.  Loading validates everything and raises
:class:`LibraryError` with one message naming the file and the problem.
"""

from __future__ import annotations

import io
import json
import math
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
ROTATION_SCALE = 32767.0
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
            if c.clip.skeleton is not self.skeleton and not c.clip.skeleton.same_as(self.skeleton):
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
        # mkstemp makes the file private; give it the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def save_library(library: MotionLibrary, path: str, compress: bool = False) -> None:
    arrays = {f"skeleton/{k}": v for k, v in library.skeleton.to_arrays().items()}
    entries = []
    groups: dict = {}          # group key -> list of arrays
    group_names: dict = {}     # (name, dtype, trailing shape) -> group key
    for c in library.clips:
        ann_index = {}
        for key, arr in sorted(c.annotations.items()):
            arr = np.asarray(arr)
            sig = (key, arr.dtype.str, arr.shape[1:])
            if sig not in group_names:
                group_names[sig] = f"{key}#{len(group_names)}"
                groups[group_names[sig]] = []
            g = group_names[sig]
            ann_index[key] = [g, int(sum(len(a) for a in groups[g]))]
            groups[g].append(arr)
        entries.append({"name": c.name, "category": c.category, "fps": c.clip.fps,
                        "frames": c.clip.n_frames, "meta": c.meta, "annotations": ann_index})
    arrays["root"] = np.concatenate([c.clip.root_translation for c in library.clips]).astype(np.float32) \
        if library.clips else np.zeros((0, 3), np.float32)
    rot = (np.concatenate([c.clip.rotations for c in library.clips]) if library.clips
           else np.zeros((0, library.skeleton.n_joints, 4)))
    arrays["rot"] = np.round(np.clip(rot, -1.0, 1.0) * ROTATION_SCALE).astype(np.int16)
    for g, parts in groups.items():
        arrays[f"ann/{g}"] = np.concatenate(parts)
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "provenance": library.provenance,
            "clips": entries, "groups": sorted(groups)}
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
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, NotImplementedError) as exc:
        fail(f"not a motion library ({exc.__class__.__name__}: {exc})")
    if not hasattr(archive, "files"):
        fail("not a motion library (a single array, not an archive)")
    with archive:
        try:
            return _read_archive(archive, fail)
        except LibraryError as exc:
            if str(exc).startswith(f"{path}:"):
                raise
            raise LibraryError(f"{path}: {exc}") from None
        except (KeyError, ValueError, TypeError, zipfile.BadZipFile, EOFError, OSError,
                NotImplementedError, SkeletonError) as exc:     # zipfile: unsupported version/method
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
    total = 0
    for i, e in enumerate(entries):
        if not isinstance(e, dict) or not {"name", "category", "fps", "frames"} <= set(e):
            fail(f"clip {i}: entry lacks name, category, fps or frames")
        if not isinstance(e["frames"], int) or e["frames"] <= 0:
            fail(f"clip {i} ({e['name']}): frame count {e['frames']!r} is not a positive integer")
        total += e["frames"]
    root = archive["root"]
    rot = archive["rot"]
    if root.shape != (total, 3) or rot.shape != (total, skeleton.n_joints, 4):
        fail(f"motion arrays have shapes {root.shape} and {rot.shape}, expected ({total}, 3) and "
             f"({total}, {skeleton.n_joints}, 4) for {len(entries)} clips")
    # NaN fails both comparisons, so one pass checks finiteness and non-zero length.
    if rot.dtype != np.int16:
        fail(f"rotations are stored as {rot.dtype}, expected int16")
    rot = rot.astype(np.float64)
    norms = np.sqrt(np.einsum("...i,...i->...", rot, rot))
    if not (np.all(norms > 1e-6) and np.all(np.abs(root) < 1e6)):
        fail("motion arrays contain NaN, infinite or zero-length values")
    rot = rot / norms[..., None]
    root = root.astype(np.float64)
    fps_ok = all(isinstance(e["fps"], (int, float)) and math.isfinite(e["fps"]) and e["fps"] > 0
                 for e in entries)
    if not fps_ok:
        fail("a clip has a frame rate that is not a positive number")
    groups = {g: archive[f"ann/{g}"] for g in meta.get("groups", [])}
    rows = dict.fromkeys(groups, 0)         # rows each annotation array must have
    for e in entries:
        for ref in dict(e.get("annotations", {})).values():
            if isinstance(ref, list) and len(ref) == 2 and ref[0] in rows:
                rows[ref[0]] += e["frames"]
    for g, arr in groups.items():          # (NaN is allowed: importers mark undefined frames so)
        if len(arr) != rows[g]:
            fail(f"annotation array {g!r} has {len(arr)} rows for {rows[g]} annotated frames")
    clips = []
    start = 0
    for i, e in enumerate(entries):
        where = f"clip {i} ({e['name']})"
        if not _valid_category(str(e["category"])):
            fail(f"{where}: unknown category {e['category']!r}")
        n = e["frames"]
        ann = {}
        for key, ref in dict(e.get("annotations", {})).items():
            if not (isinstance(ref, list) and len(ref) == 2 and ref[0] in groups):
                fail(f"{where}: annotation {key!r} points at no stored array")
            g, first = ref
            ann[key] = groups[g][first:first + n]
        # Validated and normalised in bulk above; per-clip checks would dominate loading.
        clip = Clip.trusted(skeleton, e["fps"], root[start:start + n], rot[start:start + n])
        clips.append(LibraryClip(str(e["name"]), str(e["category"]), clip, ann, dict(e.get("meta", {}))))
        start += n
    return MotionLibrary(skeleton, clips, dict(meta.get("provenance", {})))
