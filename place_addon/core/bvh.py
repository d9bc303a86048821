"""BVH motion files: reader and writer.

Contract
--------
``load_bvh(path, scale="auto", up="Y") -> BVHData`` and the shortcut
``read_bvh(...) -> Clip``.

* Any rotation channel order per joint, a 6-channel root (positions and
  rotations in any order), 3- or 6-channel joints, ``End Site`` blocks (kept as
  end-site joints named ``<parent>_End`` so tips can be measured).
* Units: ``scale`` multiplies file lengths into metres.  ``"auto"`` recognises
  the CMU skeleton (unit 0.056444 m, CMU FAQ) and otherwise infers metres,
  centimetres, inches or millimetres from the figure's rest height.
* Axes: ``up="Y"`` converts a Y-up file to Blender's Z-up the way Blender's
  importer does (file X, Y, Z → world X, −Z, Y); ``up="Z"`` keeps axes.
* Root world position is the position channels' value (absolute), as in
  Blender's importer; a root without position channels sits at its OFFSET.
* Non-root joints with position channels: the mean channel value becomes the
  rest offset (joints of a character do not stretch); the largest deviation is
  reported in ``BVHData.warnings`` when it exceeds 1 mm.

Every malformed input raises one :class:`BVHError` naming the file and the line.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .clip import Clip
from .skeleton import Skeleton

__all__ = ["BVHError", "BVHData", "load_bvh", "read_bvh", "write_bvh", "CMU_UNIT",
           "Y_UP_TO_Z_UP"]

CMU_UNIT = (1.0 / 0.45) * 2.54 / 100.0   # 0.056444 m, CMU FAQ
#: Rotation taking Y-up file axes to Z-up world axes: (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

_ROT = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
_CMU_NAMES = {"LHipJoint", "RHipJoint"}


class BVHError(ValueError):
    """A BVH file is missing, truncated or malformed.  The message names file and line."""


@dataclass
class BVHData:
    clip: Clip
    scale: float                      # file unit -> metres
    channels: dict                    # joint name -> tuple of channel names (file order)
    frame_time: float                 # seconds, as written in the file
    warnings: list = field(default_factory=list)


@dataclass
class _Joint:
    name: str
    parent: int
    line: int
    end_site: bool = False
    offset: np.ndarray = None
    channels: tuple = ()


class _Tokens:
    """Hierarchy tokens with their line numbers; reading past the end is a BVHError."""

    def __init__(self, path, lines, start):
        self.path = path
        self.items = []
        self.motion_line = None
        for n in range(start, len(lines)):
            words = lines[n].split()
            if words and words[0] == "MOTION":
                self.motion_line = n
                break
            self.items.extend((w, n + 1) for w in words)
        self.i = 0

    def error(self, msg, line=None):
        line = self.items[min(self.i, len(self.items) - 1)][1] if line is None and self.items else line
        raise BVHError(f"{self.path}:{line}: {msg}")

    def next(self, what):
        if self.i >= len(self.items):
            self.error(f"file ends inside HIERARCHY, expected {what}")
        tok, line = self.items[self.i]
        self.i += 1
        return tok, line

    def expect(self, word):
        tok, line = self.next(repr(word))
        if tok != word:
            raise BVHError(f"{self.path}:{line}: expected {word!r}, found {tok!r}")

    def number(self, what):
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise BVHError(f"{self.path}:{line}: {what} must be a number, found {tok!r}") from None
        if not math.isfinite(value):
            raise BVHError(f"{self.path}:{line}: {what} is not finite ({tok})")
        return value


def _parse_hierarchy(path, lines):
    start = next((n for n, l in enumerate(lines) if l.strip()), None)
    if start is None:
        raise BVHError(f"{path}: file is empty")
    if lines[start].split()[0] != "HIERARCHY":
        raise BVHError(f"{path}:{start + 1}: expected 'HIERARCHY', found {lines[start].split()[0]!r}")
    toks = _Tokens(path, lines, start + 1)
    if not toks.items:
        raise BVHError(f"{path}:{start + 2}: empty hierarchy, expected 'ROOT'")
    joints: list = []
    stack: list = []
    tok, line = toks.next("'ROOT'")
    if tok != "ROOT":
        raise BVHError(f"{path}:{line}: expected 'ROOT', found {tok!r}")
    while True:
        if tok in ("ROOT", "JOINT"):
            if (tok == "ROOT") != (not stack):
                raise BVHError(f"{path}:{line}: {tok} not allowed here")
            name, _ = toks.next("a joint name")
            if any(j.name == name for j in joints):
                raise BVHError(f"{path}:{line}: duplicate joint name {name!r}")
            toks.expect("{")
            joints.append(_Joint(name, stack[-1] if stack else -1, line))
            stack.append(len(joints) - 1)
        elif tok == "End":
            toks.expect("Site")
            if not stack or joints[stack[-1]].end_site:
                raise BVHError(f"{path}:{line}: End Site not allowed here")
            toks.expect("{")
            base = f"{joints[stack[-1]].name}_End"
            name, k = base, 1
            while any(j.name == name for j in joints):
                name, k = f"{base}{k}", k + 1
            joints.append(_Joint(name, stack[-1], line, end_site=True))
            stack.append(len(joints) - 1)
        elif tok == "OFFSET":
            if not stack:
                raise BVHError(f"{path}:{line}: OFFSET outside a joint")
            joints[stack[-1]].offset = np.array([toks.number("OFFSET x"), toks.number("OFFSET y"),
                                                 toks.number("OFFSET z")])
        elif tok == "CHANNELS":
            if not stack or joints[stack[-1]].end_site:
                raise BVHError(f"{path}:{line}: CHANNELS not allowed here")
            count_tok, _ = toks.next("a channel count")
            if count_tok not in ("0", "3", "6"):
                raise BVHError(f"{path}:{line}: channel count must be 0, 3 or 6, found {count_tok!r}")
            names = []
            for _ in range(int(count_tok)):
                ch, ch_line = toks.next("a channel name")
                if ch not in _ROT and ch not in _POS:
                    raise BVHError(f"{path}:{ch_line}: CHANNELS {count_tok} lists {len(names)} "
                                   f"channel names, then {ch!r}")
                names.append(ch)
            rot = [c for c in names if c in _ROT]
            pos = [c for c in names if c in _POS]
            if len(set(names)) != len(names) or (names and len(rot) != 3) or len(pos) not in (0, 3):
                raise BVHError(f"{path}:{line}: channels {' '.join(names)} must be three distinct "
                               f"rotations and optionally three distinct positions")
            joints[stack[-1]].channels = tuple(names)
        elif tok == "}":
            if not stack:
                raise BVHError(f"{path}:{line}: unbalanced '}}'")
            j = joints[stack.pop()]
            if j.offset is None:
                raise BVHError(f"{path}:{j.line}: joint {j.name!r} has no OFFSET")
            if not stack:
                break
        else:
            raise BVHError(f"{path}:{line}: unexpected {tok!r} in HIERARCHY")
        tok, line = toks.next("'}' or a joint")
    if toks.i != len(toks.items):
        tok, line = toks.items[toks.i]
        raise BVHError(f"{path}:{line}: unexpected {tok!r} after the skeleton (only one ROOT is supported)")
    if toks.motion_line is None:
        raise BVHError(f"{path}:{len(lines)}: no MOTION section")
    return joints, toks.motion_line


def _parse_motion(path, lines, motion_line, n_channels):
    def header(n, key):
        if n >= len(lines):
            raise BVHError(f"{path}:{n}: file ends before '{key}'")
        text = lines[n].strip()
        if not text.startswith(key):
            raise BVHError(f"{path}:{n + 1}: expected '{key}', found {text[:40]!r}")
        return text[len(key):].strip()

    n = motion_line + 1
    while n < len(lines) and not lines[n].strip():
        n += 1
    value = header(n, "Frames:")
    try:
        frames = int(value)
    except ValueError:
        raise BVHError(f"{path}:{n + 1}: frame count must be an integer, found {value!r}") from None
    if frames <= 0:
        raise BVHError(f"{path}:{n + 1}: frame count must be positive, found {frames}")
    value = header(n + 1, "Frame Time:")
    try:
        frame_time = float(value)
    except ValueError:
        raise BVHError(f"{path}:{n + 2}: frame time must be a number, found {value!r}") from None
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise BVHError(f"{path}:{n + 2}: frame time must be positive, found {value!r}")
    first = n + 2
    data = [l for l in lines[first:]]
    while data and not data[-1].strip():
        data.pop()
    if len(data) < frames:
        raise BVHError(f"{path}:{first + len(data)}: MOTION block truncated: Frames says {frames}, "
                       f"found {len(data)} lines of data")
    if len(data) > frames:
        raise BVHError(f"{path}:{first + frames + 1}: more data lines than Frames: {frames}")
    try:
        # numpy's C parser; on failure the slow pass below finds the line to blame.
        values = np.loadtxt(data, ndmin=2, comments=None)
        if values.shape != (frames, n_channels):
            raise ValueError("shape")
    except ValueError:
        for k, line in enumerate(data):
            row = line.split()
            if len(row) != n_channels:
                raise BVHError(f"{path}:{first + k + 1}: expected {n_channels} values, "
                               f"found {len(row)}") from None
            for word in row:
                try:
                    float(word)
                except ValueError:
                    raise BVHError(f"{path}:{first + k + 1}: {word!r} is not a number") from None
        raise BVHError(f"{path}:{first + 1}: MOTION data could not be read") from None
    if not np.all(np.isfinite(values)):
        k = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise BVHError(f"{path}:{first + k + 1}: value is not finite")
    return values.reshape(frames, n_channels), frame_time


def _infer_scale(path, names, rest_heights):
    if _CMU_NAMES <= set(names):
        return CMU_UNIT
    height = float(np.ptp(rest_heights))
    for lo, hi, unit in ((1.0, 2.6, 1.0), (15.0, 45.0, CMU_UNIT), (40.0, 100.0, 0.0254),
                         (100.0, 260.0, 0.01), (1000.0, 2600.0, 0.001)):
        if lo <= height <= hi:
            return unit
    raise BVHError(f"{path}: cannot infer the length unit from a rest height of {height:g}; "
                   f"pass scale= explicitly")


_AXES = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}


def _euler_intrinsic(angles, order):
    """Intrinsic Euler angles ``[..., 3]`` (radians) to quaternions: R = R_a0 · R_a1 · R_a2."""
    q = quat.from_axis_angle(_AXES[order[0]], angles[..., 0])
    for i in (1, 2):
        q = quat.mul(q, quat.from_axis_angle(_AXES[order[i]], angles[..., i]))
    return q


def load_bvh(path, scale="auto", up="Y") -> BVHData:
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8", errors="replace") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise BVHError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise BVHError(f"{path}: is a folder, not a BVH file") from None
    except OSError as exc:
        raise BVHError(f"{path}: cannot read ({exc.strerror})") from None
    if "\0" in text:
        raise BVHError(f"{path}:1: binary data, not a BVH file")
    lines = text.splitlines()
    joints, motion_line = _parse_hierarchy(path, lines)
    n_channels = sum(len(j.channels) for j in joints)
    values, frame_time = _parse_motion(path, lines, motion_line, n_channels)
    T = values.shape[0]

    if up == "Y":
        C = Y_UP_TO_Z_UP
    elif up == "Z":
        C = np.eye(3)
    else:
        raise ValueError(f"up must be 'Y' or 'Z', got {up!r}")
    names = [j.name for j in joints]
    offsets = np.array([j.offset for j in joints])
    up_axis = 1 if up == "Y" else 2
    # Rest heights along the file's up axis, for unit inference.
    rest = np.zeros_like(offsets)
    for k, j in enumerate(joints):
        rest[k] = offsets[k] + (rest[j.parent] if j.parent >= 0 else 0.0)
    if scale == "auto":
        scale = _infer_scale(path, names, rest[:, up_axis])
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale!r}")

    warnings = []
    rotations = quat.identity((T, len(joints)))
    root = np.broadcast_to(offsets[0], (T, 3)).copy()
    by_order: dict = {}   # Euler order -> (joint indices, value columns); one conversion per order
    col = 0
    for k, j in enumerate(joints):
        if not j.channels:
            continue
        cols = {c: col + i for i, c in enumerate(j.channels)}
        col += len(j.channels)
        rot_names = [c for c in j.channels if c in _ROT]
        ks, cs = by_order.setdefault("".join(_ROT[c] for c in rot_names), ([], []))
        ks.append(k)
        cs.append([cols[c] for c in rot_names])
        if any(c in _POS for c in j.channels):
            pos = values[:, [cols["Xposition"], cols["Yposition"], cols["Zposition"]]]
            if j.parent < 0:
                root = pos
            else:
                mean = pos.mean(axis=0)
                dev = float(np.max(np.linalg.norm(pos - mean, axis=1))) * scale
                if dev > 1e-3:
                    warnings.append(f"joint {j.name!r} translates by up to {dev * 100:.1f} cm; "
                                    f"its mean position is used as a fixed offset")
                offsets[k] = mean
    for order, (ks, cs) in by_order.items():
        rotations[:, ks] = _euler_intrinsic(np.radians(values[:, np.array(cs)]), order)

    # Change of basis: vectors v -> C v, rotations q -> (w, C v).
    offsets = offsets @ C.T * scale
    root = root @ C.T * scale
    rotations = np.concatenate([rotations[..., :1], rotations[..., 1:] @ C.T], axis=-1)
    fps = 1.0 / frame_time
    if abs(fps - round(fps)) < 1e-3 * fps:   # ".0083333" is 120 fps written with 5 digits
        fps = float(round(fps))
    skeleton = Skeleton(names=tuple(names), parents=np.array([j.parent for j in joints]),
                        offsets=offsets, end_sites=np.array([j.end_site for j in joints]),
                        forward=C @ np.array([0.0, 0.0, 1.0]) if up == "Y" else np.array([0.0, -1.0, 0.0]))
    clip = Clip(skeleton, fps, root, quat.make_continuous(rotations))
    return BVHData(clip=clip, scale=scale, channels={j.name: j.channels for j in joints if not j.end_site},
                   frame_time=frame_time, warnings=warnings)


def read_bvh(path, scale="auto", up="Y") -> Clip:
    """The clip of a BVH file (see :func:`load_bvh`)."""
    return load_bvh(path, scale=scale, up=up).clip


def write_bvh(path, clip: Clip, order: str = "ZYX", scale: float = 1.0, up: str = "Y",
              precision: int = 9) -> None:
    """Write ``clip`` as BVH: 6-channel root, 3-channel joints in ``order``, End Sites for tips.

    ``scale`` is the length of one file unit in metres (1.0 writes metres).
    The file is written atomically.
    """
    from .library import atomic_write_bytes

    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"order must be a permutation of XYZ, got {order!r}")
    C = Y_UP_TO_Z_UP if up == "Y" else np.eye(3)
    skel = clip.skeleton
    inv_scale = 1.0 / float(scale)
    offsets = skel.offsets @ C * inv_scale
    root = clip.root_translation @ C * inv_scale
    rots = np.concatenate([clip.rotations[..., :1], clip.rotations[..., 1:] @ C], axis=-1)
    animated = np.flatnonzero(~skel.end_sites)
    euler = np.degrees(quat.to_euler(rots[:, animated], order))  # (T, A, 3)
    fmt = f"%.{precision}f"
    rot_channels = " ".join(f"{a}rotation" for a in order)

    out = ["HIERARCHY"]
    children = [[] for _ in range(skel.n_joints)]
    for j in range(1, skel.n_joints):
        children[skel.parents[j]].append(j)

    def emit(j, depth):
        pad = "\t" * depth
        if skel.end_sites[j]:
            out.append(f"{pad}End Site")
        else:
            out.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET " + " ".join(fmt % v for v in offsets[j]))
        if not skel.end_sites[j]:
            pos = "Xposition Yposition Zposition " if j == 0 else ""
            out.append(f"{pad}\tCHANNELS {6 if j == 0 else 3} {pos}{rot_channels}")
        for c in children[j]:
            emit(c, depth + 1)
        out.append(pad + "}")

    # Iterative would be safer for absurd depths; skeletons are a few dozen levels at most.
    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {clip.n_frames}")
    out.append(f"Frame Time: {1.0 / clip.fps:.10f}")
    data = np.concatenate([root, euler.reshape(clip.n_frames, -1)], axis=1)
    lines = [" ".join(fmt % v for v in row) for row in data]
    text = "\n".join(out + lines) + "\n"
    atomic_write_bytes(os.fspath(path), text.encode("utf-8"))
