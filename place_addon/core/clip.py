"""Clip: a motion as arrays, one skeleton, one frame rate.

Contract
--------
* ``root_translation`` ``(T, 3)``: the root joint's world position per frame (metres, Z up).
* ``rotations`` ``(T, J, 4)``: local joint rotations (w, x, y, z), unit length.
* Frame ``i`` is at time ``i / fps`` seconds; ``duration = (T - 1) / fps``.

Clips are values: every operation returns a new clip and never edits its input.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quat
from .kinematics import fk, local_from_world
from .skeleton import Skeleton

__all__ = ["Clip", "ClipError"]


class ClipError(ValueError):
    """Clip arrays are inconsistent with each other or with the skeleton."""


@dataclass(frozen=True, eq=False)
class Clip:
    skeleton: Skeleton
    fps: float
    root_translation: np.ndarray
    rotations: np.ndarray

    def __post_init__(self):
        fps = float(self.fps)
        root = np.asarray(self.root_translation, dtype=float)
        rots = np.asarray(self.rotations, dtype=float)
        J = self.skeleton.n_joints
        if not np.isfinite(fps) or fps <= 0:
            raise ClipError(f"fps must be a positive number, got {self.fps!r}")
        if rots.ndim != 3 or rots.shape[1:] != (J, 4):
            raise ClipError(f"rotations have shape {rots.shape}, expected (T, {J}, 4)")
        if root.shape != (rots.shape[0], 3):
            raise ClipError(f"root_translation has shape {root.shape}, expected ({rots.shape[0]}, 3)")
        if rots.shape[0] == 0:
            raise ClipError("clip has no frames")
        if not (np.all(np.isfinite(root)) and np.all(np.isfinite(rots))):
            raise ClipError("clip contains NaN or infinite values")
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "root_translation", root)
        object.__setattr__(self, "rotations", quat.normalize(rots))

    @classmethod
    def trusted(cls, skeleton: Skeleton, fps: float, root_translation: np.ndarray,
                rotations: np.ndarray) -> "Clip":
        """A clip from arrays already validated and normalised in bulk (library loading)."""
        clip = object.__new__(cls)
        for name, value in (("skeleton", skeleton), ("fps", float(fps)),
                            ("root_translation", root_translation), ("rotations", rotations)):
            object.__setattr__(clip, name, value)
        return clip

    # -- basic properties ----------------------------------------------------
    @property
    def n_frames(self) -> int:
        return self.rotations.shape[0]

    def __len__(self) -> int:
        return self.n_frames

    @property
    def duration(self) -> float:
        return (self.n_frames - 1) / self.fps

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.fps

    def replace(self, **changes) -> "Clip":
        fields = dict(skeleton=self.skeleton, fps=self.fps,
                      root_translation=self.root_translation, rotations=self.rotations)
        fields.update(changes)
        return Clip(**fields)

    # -- slicing and joining -------------------------------------------------
    def __getitem__(self, frames) -> "Clip":
        """Frame slicing: ``clip[10:50]``; integer or array indices are allowed too."""
        if isinstance(frames, (int, np.integer)):
            frames = slice(frames, frames + 1 if frames != -1 else None)
        return self.replace(root_translation=self.root_translation[frames],
                            rotations=self.rotations[frames])

    @staticmethod
    def concatenate(clips) -> "Clip":
        clips = list(clips)
        if not clips:
            raise ClipError("nothing to concatenate")
        first = clips[0]
        for c in clips[1:]:
            if not c.skeleton.same_as(first.skeleton):
                raise ClipError("cannot concatenate clips of different skeletons")
            if abs(c.fps - first.fps) > 1e-9:
                raise ClipError(f"cannot concatenate clips at {first.fps} and {c.fps} fps; resample first")
        return first.replace(root_translation=np.concatenate([c.root_translation for c in clips]),
                             rotations=np.concatenate([c.rotations for c in clips]))

    # -- time ----------------------------------------------------------------
    def sample(self, times) -> "Clip":
        """Clip evaluated at arbitrary times (seconds), clamped to the clip; slerp between frames."""
        i0, i1, a = self._bracket(times)
        root = (1.0 - a)[:, None] * self.root_translation[i0] + a[:, None] * self.root_translation[i1]
        rots = quat.slerp(self.rotations[i0], self.rotations[i1], a[:, None])
        return self.replace(root_translation=root, rotations=rots)

    def sample_root(self, times):
        """Root translation (n, 3) and root rotation (n, 4) of :meth:`sample` at ``times``,
        without the other joints (the same values)."""
        i0, i1, a = self._bracket(times)
        root = (1.0 - a)[:, None] * self.root_translation[i0] + a[:, None] * self.root_translation[i1]
        return root, quat.normalize(quat.slerp(self.rotations[i0, 0], self.rotations[i1, 0], a))

    def _bracket(self, times):
        """The frames either side of each of ``times`` (seconds, clamped) and the fraction between."""
        t = np.clip(np.asarray(times, dtype=float) * self.fps, 0.0, self.n_frames - 1)
        i0 = np.floor(t).astype(np.int64)
        i1 = np.minimum(i0 + 1, self.n_frames - 1)
        return i0, i1, t - i0

    def resample(self, fps: float) -> "Clip":
        """Same motion at another frame rate; the last frame lands on or before the original end."""
        fps = float(fps)
        n = int(np.floor(self.duration * fps + 1e-9)) + 1
        return self.sample(np.arange(n) / fps).replace(fps=fps)

    # -- space ---------------------------------------------------------------
    def fk(self):
        """World positions ``(T,J,3)`` and rotations ``(T,J,4)``."""
        return fk(self.skeleton, self.root_translation, self.rotations)

    def floor_trajectory(self):
        """Root projected on the floor: positions ``(T,2)`` and unwrapped headings ``(T,)`` (rad, CCW from +X)."""
        heading = quat.yaw_of(self.rotations[:, 0], self.skeleton.forward)
        return self.root_translation[:, :2].copy(), np.unwrap(heading)

    def mirrored(self, mirror_map=None) -> "Clip":
        """Mirror across the character's sagittal plane through the world origin.

        Works in world space relative to the rest pose, so it is correct for
        skeletons whose joints carry rest rotations too: each joint's world
        rotation away from rest is reflected and handed to its left/right
        counterpart.  Assumes a left/right symmetric rest pose.

        ``mirror_map`` (optional, ``(J,)`` ints) pairs joints explicitly where
        names do not (``lhand``/``rhand``); default :meth:`Skeleton.mirror_map`.
        """
        skel = self.skeleton
        n = skel.lateral_axis()
        M = np.eye(3) - 2.0 * np.outer(n, n)
        _, world = self.fk()
        _, rest_world = skel.rest_world()
        delta = quat.mul(world, quat.inv(rest_world)[None])
        # A reflected rotation keeps its angle; its axis (a pseudo-vector) maps to -M·axis.
        reflected = np.concatenate([delta[..., :1], -(delta[..., 1:] @ M.T)], axis=-1)
        mirror = skel.mirror_map() if mirror_map is None else np.asarray(mirror_map, dtype=np.int64)
        if mirror.shape != (skel.n_joints,):
            raise ClipError(f"mirror_map has shape {mirror.shape}, expected ({skel.n_joints},)")
        new_world = quat.mul(reflected[:, mirror], rest_world[None])
        root = self.root_translation @ M.T
        return self.replace(root_translation=root,
                            rotations=quat.make_continuous(local_from_world(skel, new_world)))

    def transformed(self, yaw: float, translation_xy) -> "Clip":
        """Rigidly moved on the floor: rotate by ``yaw`` about the world origin's Z, then translate."""
        q = quat.from_yaw(yaw)
        root = quat.rotate(q, self.root_translation)
        root[:, :2] += np.asarray(translation_xy, dtype=float)
        rots = self.rotations.copy()
        rots[:, 0] = quat.mul(q, rots[:, 0])
        return self.replace(root_translation=root, rotations=rots)
