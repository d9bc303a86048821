"""Seeded corruptions of a motion library file: every one loads a sound library or raises
one LibraryError line naming the file — never another exception, never NaN motion.

The library is a small real one: a few clips of the built-in library, saved as the
extension saves libraries.  Corruptions: random bytes overwritten, truncation, a member of
the archive dropped or replaced by an array of another dtype/shape or with NaN, and seeded
mutations of the ``meta.json`` document.
"""

import io
import json
import os
import zipfile

import numpy as np
import pytest

from fuzzing import mutate_json, one_clear_line
from place_addon.core.library import LibraryError, MotionLibrary, load_library, save_library
from place_addon.core.pipeline import BUILTIN_LIBRARY


@pytest.fixture(scope="module")
def small_library_bytes(tmp_path_factory):
    full = load_library(BUILTIN_LIBRARY)
    picked, seen = [], set()
    for c in full.clips:                       # one clip per category, annotations and all
        if c.category not in seen:
            seen.add(c.category)
            picked.append(c)
    path = tmp_path_factory.mktemp("lib") / "small.npz"
    save_library(MotionLibrary(full.skeleton, picked, full.provenance), str(path))
    return path.read_bytes()


def _members(data):
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        return {n: z.read(n) for n in z.namelist()}


def _archive(members):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, blob in members.items():
            z.writestr(name, blob)
    return buf.getvalue()


def _npy(arr):
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _load_npy(blob):
    return np.load(io.BytesIO(blob), allow_pickle=False)


def _check(path, label, outcomes):
    try:
        lib = load_library(str(path))
    except LibraryError as exc:
        msg = str(exc)
        assert msg.startswith(f"{path}: ") and one_clear_line(msg), (label, msg)
        outcomes["error"] += 1
        return
    except Exception as exc:                  # noqa: BLE001 - the point of the test
        raise AssertionError(f"{label}: {type(exc).__name__}: {exc}") from exc
    for c in lib.clips:
        assert np.all(np.isfinite(c.clip.root_translation)), label
        assert np.allclose(np.linalg.norm(c.clip.rotations, axis=-1), 1.0, atol=1e-6), label
    outcomes["loaded"] += 1


def test_byte_corruptions_and_truncations(small_library_bytes, tmp_path):
    rng = np.random.default_rng(20260601)
    data = small_library_bytes
    outcomes = {"error": 0, "loaded": 0}
    for k in range(120):
        blob = bytearray(data)
        if k % 3 == 0:
            blob = blob[:int(rng.integers(len(blob)))]
            label = f"truncated to {len(blob)}"
        else:
            # Concentrate on the zip headers and the first members (meta, skeleton), where
            # a byte decides more than inside the motion arrays.
            span = len(blob) if k % 3 == 1 else 4096
            at = rng.integers(0, span, size=int(rng.integers(1, 9)))
            at = np.r_[at, len(blob) - 1 - rng.integers(0, 256, size=2)]   # central directory
            for i in at:
                blob[int(i)] = int(rng.integers(256))
            label = f"bytes {sorted(int(i) for i in at)} overwritten"
        path = tmp_path / f"c{k}.npz"
        path.write_bytes(bytes(blob))
        _check(path, label, outcomes)
    assert outcomes["error"] >= 60, outcomes


def test_member_swaps(small_library_bytes, tmp_path):
    rng = np.random.default_rng(7)
    members = _members(small_library_bytes)
    arrays = [n for n in members if n != "meta.json.npy"]
    outcomes = {"error": 0, "loaded": 0}
    for k in range(60):
        m = dict(members)
        name = arrays[int(rng.integers(len(arrays)))]
        arr = _load_npy(m[name])
        op = k % 5
        if op == 0:
            del m[name]
            label = f"{name} removed"
        elif op == 1:
            m[name] = _npy(arr.astype(np.float64) if arr.dtype.kind != "U" else np.zeros(3))
            label = f"{name} as float64"
        elif op == 2:
            m[name] = _npy(arr.reshape(-1)[:max(arr.size - 3, 0)])
            label = f"{name} flattened and shortened"
        elif op == 3 and arr.dtype.kind == "f":
            flat = arr.copy().reshape(-1)
            flat[int(rng.integers(flat.size))] = np.nan
            m[name] = _npy(flat.reshape(arr.shape))
            label = f"NaN in {name}"
        else:
            m[name] = b"\x93NUMPY garbage"
            label = f"{name} not an array"
        path = tmp_path / f"m{k}.npz"
        path.write_bytes(_archive(m))
        _check(path, label, outcomes)
    assert outcomes["error"] >= 40, outcomes


def test_meta_json_mutations(small_library_bytes, tmp_path):
    rng = np.random.default_rng(11)
    members = _members(small_library_bytes)
    meta = json.loads(bytes(_load_npy(members["meta.json.npy"])).decode("utf-8"))
    outcomes = {"error": 0, "loaded": 0}
    for k in range(150):
        doc, label = mutate_json(meta, rng)
        m = dict(members)
        text = json.dumps(doc)
        m["meta.json.npy"] = _npy(np.frombuffer(text.encode("utf-8"), np.uint8))
        path = tmp_path / f"j{k}.npz"
        path.write_bytes(_archive(m))
        _check(path, label, outcomes)
    # Mutating provenance or a clip's free-form meta still loads: both outcomes occur.
    assert outcomes["error"] >= 30 and outcomes["loaded"] >= 10, outcomes


def test_not_a_library_at_all(tmp_path):
    for name, content in (("empty.npz", b""), ("text.npz", b"hello"),
                          ("array.npz", _npy(np.zeros(3))), ("zip.npz", _archive({"a.txt": b"1"}))):
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(LibraryError) as info:
            load_library(str(path))
        assert str(info.value).startswith(f"{path}: ") and one_clear_line(str(info.value))
    folder = tmp_path / "folder.npz"
    os.mkdir(folder)
    with pytest.raises(LibraryError) as info:
        load_library(str(folder))
    assert one_clear_line(str(info.value)), info.value
