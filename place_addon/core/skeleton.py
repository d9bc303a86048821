"""Skeleton: joint names, a topologically sorted ``parents`` array and rest offsets.

Contract
--------
* ``parents[0] == -1`` and ``parents[j] < j`` for every other joint, so a single
  forward loop visits parents before children.
* ``offsets[j]`` is joint ``j``'s rest position in its parent's frame (metres,
  Z up).  The root's offset is its rest position in the world.
* ``rest_rotations[j]`` is the joint's local rotation at rest (w, x, y, z).  BVH
  skeletons have identity rest rotations; rigs with oriented joints do not.
* ``end_sites[j]`` marks joints that carry no rotation of their own (BVH "End
  Site"): finger tips, head top.  They exist so tips can be measured.
* ``forward`` is the root's local axis that points where the character faces
  at rest.  Characters authored for Blender face −Y, hence the default.

A skeleton is immutable and compared by value, so clips can check that they
share one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from . import quat

__all__ = ["Skeleton", "SkeletonError", "mirror_name"]

UP = np.array([0.0, 0.0, 1.0])


class SkeletonError(ValueError):
    """A skeleton definition is inconsistent."""


_MIRROR_PATTERNS = [
    # (regex, replacement for left -> right, replacement for right -> left)
    (re.compile(r"Left"), "Right"), (re.compile(r"Right"), "Left"),
    (re.compile(r"left"), "right"), (re.compile(r"right"), "left"),
    (re.compile(r"LEFT"), "RIGHT"), (re.compile(r"RIGHT"), "LEFT"),
    (re.compile(r"\.L$"), ".R"), (re.compile(r"\.R$"), ".L"),
    (re.compile(r"_L$"), "_R"), (re.compile(r"_R$"), "_L"),
    (re.compile(r"_l$"), "_r"), (re.compile(r"_r$"), "_l"),
    (re.compile(r"^L(?=[A-Z_])"), "R"), (re.compile(r"^R(?=[A-Z_])"), "L"),
]


def mirror_name(name: str) -> str:
    """The name of the joint on the other side (``LeftArm`` → ``RightArm``), or ``name`` itself."""
    for pattern, repl in _MIRROR_PATTERNS:
        if pattern.search(name):
            return pattern.sub(repl, name, count=1)
    return name


@dataclass(frozen=True, eq=False)
class Skeleton:
    names: tuple
    parents: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray = None
    end_sites: np.ndarray = None
    forward: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        parents = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        offsets = np.asarray(self.offsets, dtype=float)
        n = len(names)
        if n == 0:
            raise SkeletonError("skeleton has no joints")
        if len(set(names)) != n:
            dup = sorted({x for x in names if names.count(x) > 1})
            raise SkeletonError(f"duplicate joint names: {', '.join(dup)}")
        if parents.shape != (n,) or offsets.shape != (n, 3):
            raise SkeletonError(
                f"{n} names but parents has shape {parents.shape} and offsets {offsets.shape}")
        if parents[0] != -1 or np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, n)):
            raise SkeletonError("parents must be topologically sorted with a single root at index 0")
        if not np.all(np.isfinite(offsets)):
            raise SkeletonError("offsets contain NaN or infinite values")
        rest = quat.identity(n) if self.rest_rotations is None else quat.normalize(self.rest_rotations)
        if rest.shape != (n, 4):
            raise SkeletonError(f"rest_rotations has shape {rest.shape}, expected ({n}, 4)")
        ends = np.zeros(n, bool) if self.end_sites is None else np.asarray(self.end_sites, bool)
        if ends.shape != (n,):
            raise SkeletonError(f"end_sites has shape {ends.shape}, expected ({n},)")
        fwd = np.asarray(self.forward, dtype=float)
        fwd = fwd / max(np.linalg.norm(fwd), 1e-12)
        for attr, value in (("names", names), ("parents", parents), ("offsets", offsets),
                            ("rest_rotations", rest), ("end_sites", ends), ("forward", fwd)):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, attr, value)
        object.__setattr__(self, "_index", {name: i for i, name in enumerate(names)})

    # -- lookups -------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.names)

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"skeleton has no joint named {name!r}") from None

    def indices(self, names) -> np.ndarray:
        return np.array([self.index(n) for n in names], dtype=np.int64)

    def has(self, name: str) -> bool:
        return name in self._index

    def children(self, j: int) -> np.ndarray:
        return np.flatnonzero(self.parents == j)

    def chain(self, j: int) -> list:
        """Joint indices from the root down to ``j``."""
        out = []
        while j >= 0:
            out.append(int(j))
            j = int(self.parents[j])
        return out[::-1]

    def mirror_map(self) -> np.ndarray:
        """``m[j]`` is the index of joint ``j``'s left/right counterpart (itself on the midline)."""
        return np.array([self._index.get(mirror_name(n), i) for i, n in enumerate(self.names)],
                        dtype=np.int64)

    # -- rest pose -----------------------------------------------------------
    def rest_world(self):
        """World positions ``(J, 3)`` and rotations ``(J, 4)`` of the rest pose (fresh copies)."""
        cached = self.__dict__.get("_rest_world")
        if cached is None:
            # The skeleton is immutable: one FK serves every call (IK asks on every solve).
            from .kinematics import fk
            pos, rot = fk(self, self.offsets[0][None], self.rest_rotations[None])
            cached = (pos[0], rot[0])
            object.__setattr__(self, "_rest_world", cached)
        return cached[0].copy(), cached[1].copy()

    def lateral_axis(self) -> np.ndarray:
        """World axis pointing to the character's left at rest (normal of the sagittal plane)."""
        fwd = quat.rotate(self.rest_rotations[0], self.forward)
        fwd = fwd - UP * np.dot(fwd, UP)
        left = np.cross(UP, fwd)
        return left / max(np.linalg.norm(left), 1e-12)

    # -- value semantics -----------------------------------------------------
    def same_as(self, other: "Skeleton", atol: float = 1e-9) -> bool:
        return (self.names == other.names
                and np.array_equal(self.parents, other.parents)
                and np.allclose(self.offsets, other.offsets, atol=atol)
                and np.allclose(np.abs(np.sum(self.rest_rotations * other.rest_rotations, -1)), 1.0,
                                atol=atol)
                and np.array_equal(self.end_sites, other.end_sites))

    def __eq__(self, other):
        return isinstance(other, Skeleton) and self.same_as(other)

    __hash__ = None

    def to_arrays(self) -> dict:
        """Plain arrays for storage (no pickle): see :meth:`from_arrays`."""
        return {"names": np.array(self.names, dtype=str), "parents": np.array(self.parents),
                "offsets": np.array(self.offsets), "rest_rotations": np.array(self.rest_rotations),
                "end_sites": np.array(self.end_sites), "forward": np.array(self.forward)}

    @classmethod
    def from_arrays(cls, arrays: dict) -> "Skeleton":
        return cls(names=tuple(str(n) for n in arrays["names"]), parents=arrays["parents"],
                   offsets=arrays["offsets"], rest_rotations=arrays["rest_rotations"],
                   end_sites=arrays["end_sites"], forward=arrays["forward"])
