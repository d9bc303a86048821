"""Disk cache for preparation derived from a motion library (paid once per library, not per process).

Contract
--------
``digest(*parts) -> str``  a content key: a hash over strings, bytes, numbers and numpy
    arrays (dtype, shape and data), in order.  Callers include everything the cached value
    depends on — the library's data *and* the source of the code that derives it, so an
    edited algorithm never reads an old answer.
``load(kind, key) -> dict | None``  the arrays saved under ``kind``/``key``, or None (not
    cached, caching off, or an unreadable file — a cache never fails its caller).
``save(kind, key, arrays)``  writes ``{name: array}`` atomically (a temporary file in the
    same folder, then ``os.replace``), so a concurrent reader sees the old file or the new
    one, never half of one; only the ``KEEP_PER_KIND`` newest files of a kind are kept.
    Errors (read-only home, full disk) are ignored: the caller has its value either way.

Location: ``$PLACE_CACHE_DIR`` when set (empty or ``off`` turns caching off), else the
folder a host gave ``set_default_dir`` (Blender: the extension's user folder), else
``$XDG_CACHE_HOME/place_addon`` or ``~/.cache/place_addon``.  Files are plain ``.npz``
read with ``allow_pickle=False``: nothing in the cache can execute code.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile

import numpy as np

__all__ = ["digest", "load", "save", "cache_dir", "set_default_dir", "source_digest"]

_host_dir: str | None = None


def cache_dir() -> str | None:
    """The cache folder, or None when caching is off."""
    env = os.environ.get("PLACE_CACHE_DIR")
    if env is not None:
        return None if env.strip() in ("", "off") else env
    if _host_dir is not None:
        return _host_dir
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "place_addon")


def set_default_dir(path: str | None) -> None:
    """Where the cache lives when ``$PLACE_CACHE_DIR`` is not set (None: the XDG default)."""
    global _host_dir
    _host_dir = path


def digest(*parts) -> str:
    h = hashlib.blake2b(digest_size=20)
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p)
            h.update(f"array:{a.dtype.str}:{a.shape}".encode())
            h.update(a.tobytes())
        elif isinstance(p, bytes):
            h.update(b"bytes:" + p)
        else:
            h.update(f"{type(p).__name__}:{p!r}".encode())
        h.update(b"\0")
    return h.hexdigest()


def source_digest(*modules) -> str:
    """Digest of the source files of ``modules`` (the code a cached value was derived with)."""
    parts = []
    for m in modules:
        with open(m.__file__, "rb") as fh:
            parts.append(fh.read())
    return digest(*parts)


def _path(kind: str, key: str) -> str | None:
    d = cache_dir()
    return None if d is None else os.path.join(d, f"{kind}-{key}.npz")


def load(kind: str, key: str) -> dict | None:
    path = _path(kind, key)
    if path is None or not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):   # truncated, bad CRC
        return None


KEEP_PER_KIND = 8   # newest files kept per kind: a few libraries and code versions, not all ever


def _prune(folder: str, kind: str) -> None:
    """Drop all but the ``KEEP_PER_KIND`` newest files of ``kind`` (old code versions' keys)."""
    files = [os.path.join(folder, f) for f in os.listdir(folder)
             if f.startswith(f"{kind}-") and f.endswith(".npz")]
    files.sort(key=lambda f: os.path.getmtime(f), reverse=True)
    for f in files[KEEP_PER_KIND:]:
        try:
            os.unlink(f)
        except OSError:
            pass


def save(kind: str, key: str, arrays: dict) -> None:
    path = _path(kind, key)
    if path is None:
        return
    tmp = None
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{kind}-", suffix=".npz", dir=os.path.dirname(path))
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
        tmp = None
        _prune(os.path.dirname(path), kind)
    except OSError:
        pass
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
