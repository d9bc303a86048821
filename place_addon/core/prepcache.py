"""Disk cache for preparation derived from a motion library (paid once per library, not per process).

Contract
--------
``digest(*parts) -> str``  a content key: a hash over strings, bytes, numbers and numpy
    arrays (dtype, shape and data), in order.  Callers include everything the cached value
    depends on — the library's data *and* the source of the code that derives it, so an
    edited algorithm never reads an old answer.
``load(kind, key) -> dict | None``  the arrays saved under ``kind``/``key``, or None (not
    cached, caching off, or an unreadable file — a cache never fails its caller).  The
    arrays are writable views into one buffer read with a single call (any one of them
    keeps the whole file's buffer alive: callers keep them all).
``save(kind, key, arrays, keep=KEEP_PER_KIND)``  writes ``{name: array}`` atomically (a
    temporary file in the same folder, then ``os.replace``), so a concurrent reader sees
    the old file or the new one, never half of one; only the ``keep`` most recently used
    files of a kind are kept (a load counts as a use).  Errors (read-only home, full
    disk) are ignored: the caller has its value either way; arrays of objects or of
    structured dtypes are not saved.

Location: ``$PLACE_CACHE_DIR`` when set (empty or ``off`` turns caching off), else the
folder a host gave ``set_default_dir`` (Blender: the extension's user folder), else
``$XDG_CACHE_HOME/place_addon`` or ``~/.cache/place_addon``.

File format (``<kind>-<key>.arrays``): a magic line, the length of a JSON header, the
header (per array: name, dtype string, shape, offset, size) and the arrays' raw bytes,
each at a multiple of 64 bytes.  Not ``.npz``: a zip member costs ~0.2 ms to open and
check, and a navigation grid is ~45 arrays, so reading one took ~10 ms against ~1 ms for
one plain read of the same bytes.  A file is used only when its size is exactly what its
header says (a truncated or padded file is a miss); dtypes holding objects are refused,
so nothing in the cache can execute code.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile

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


_SUFFIX = ".arrays"
_MAGIC = b"PLACE arrays 1\n"
_ALIGN = 64            # every array starts at a multiple of this: aligned views, no copies


def _path(kind: str, key: str) -> str | None:
    d = cache_dir()
    return None if d is None else os.path.join(d, f"{kind}-{key}{_SUFFIX}")


def _padded(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def _decode(buf: bytearray) -> dict:
    """The arrays of one file's bytes (views into ``buf``); ValueError when it is not one."""
    if buf[:len(_MAGIC)] != _MAGIC:
        raise ValueError("not a cache file")
    at = len(_MAGIC)
    n_header = int.from_bytes(buf[at:at + 8], "little")
    header = json.loads(bytes(buf[at + 8:at + 8 + n_header]))
    data = _padded(at + 8 + n_header)
    out, end = {}, data
    for name, dtype, shape, offset, nbytes in header:
        dt = np.dtype(dtype)
        shape = tuple(int(s) for s in shape)
        count = int(np.prod(shape, dtype=np.int64))
        if dt.hasobject or dt.fields is not None or nbytes != count * dt.itemsize or offset < 0 \
                or data + offset + nbytes > len(buf):
            raise ValueError(f"array {name!r} does not fit the file")
        out[name] = np.frombuffer(buf, dtype=dt, count=count, offset=data + offset).reshape(shape)
        end = max(end, data + _padded(offset + nbytes))
    if end != len(buf):
        raise ValueError("file size does not match its header")
    return out


def load(kind: str, key: str) -> dict | None:
    path = _path(kind, key)
    if path is None:
        return None
    try:
        with open(path, "rb") as fh:
            buf = bytearray(os.fstat(fh.fileno()).st_size)
            if fh.readinto(buf) != len(buf):
                return None
        arrays = _decode(buf)
    except (OSError, ValueError, TypeError, KeyError, OverflowError):   # missing, truncated, not ours
        return None
    try:
        os.utime(path)          # last used: pruning keeps what is read, not only what was written
    except OSError:
        pass
    return arrays


KEEP_PER_KIND = 8   # files kept per kind: a few libraries and code versions, not all ever


def _prune(folder: str, kind: str, keep: int) -> None:
    """Drop all but the ``keep`` most recently used files of ``kind`` (old code versions'
    keys, scenes not planned for a while), and the kind's files in the earlier ``.npz``
    format, which nothing reads any more."""
    names = [f for f in os.listdir(folder) if f.startswith(f"{kind}-")]
    files = [os.path.join(folder, f) for f in names if f.endswith(_SUFFIX)]
    files.sort(key=lambda f: os.path.getmtime(f), reverse=True)
    stale = [os.path.join(folder, f) for f in names if f.endswith(".npz")]
    for f in files[keep:] + stale:
        try:
            os.unlink(f)
        except OSError:
            pass


def _encode(arrays: dict) -> tuple[bytes, list] | None:
    """The header and the contiguous arrays of a file, or None when one cannot be stored."""
    entries, parts, offset = [], [], 0
    for name, value in arrays.items():
        a = np.asarray(value)         # tobytes() writes C order whatever the layout
        if a.dtype.hasobject or a.dtype.fields is not None:
            return None
        entries.append([str(name), a.dtype.str, list(a.shape), offset, a.nbytes])
        parts.append((offset, a))
        offset = _padded(offset + a.nbytes)
    header = json.dumps(entries).encode()
    head = _MAGIC + len(header).to_bytes(8, "little") + header
    return head + bytes(_padded(len(head)) - len(head)), parts


def save(kind: str, key: str, arrays: dict, keep: int = KEEP_PER_KIND) -> None:
    path = _path(kind, key)
    encoded = _encode(arrays) if path is not None else None
    if encoded is None:
        return
    head, parts = encoded
    tmp = None
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{kind}-", suffix=_SUFFIX, dir=os.path.dirname(path))
        with os.fdopen(fd, "wb") as fh:
            fh.write(head)
            written = 0
            for offset, a in parts:
                fh.write(bytes(offset - written))
                fh.write(a.tobytes())
                written = offset + a.nbytes
            fh.write(bytes(_padded(written) - written))
        os.replace(tmp, path)
        tmp = None
        _prune(os.path.dirname(path), kind, keep)
    except OSError:
        pass
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
