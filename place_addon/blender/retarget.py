"""Bake a planned demonstration onto the user's own armature (retargeting).

Contract
--------
* :func:`rig_from_armature(obj)` — the armature's rest pose as a core
  :class:`~place_addon.core.retarget.TargetRig` in world space (metres): bone heads,
  tails and rest frames (``matrix_world @ bone.matrix_local`` without its scale, so
  rolls are included), parents first.  The object may be rotated and scaled
  uniformly (a Mixamo FBX import is Y-up in centimetres under a 90° X rotation and
  0.01 scale); uneven scale is an error.
* :func:`mapping_for(obj, preset, text)` — the bone mapping: ``'AUTO'`` guesses it
  (``core.retarget.guess_mapping``), a preset name picks that preset, ``'TEXT'``
  reads the JSON of a Text data-block (``{"bones": {library joint: bone}}``), which
  :func:`store_mapping` writes so a user can edit a preset or a guess.
* :func:`bake_retargeted(obj, demo, planner, observer_eye, mapping, ...)` —
  retargets ``demo.clip`` (core, world space) and bakes it with
  :func:`.bake.bake_clip` onto the bones involved (the mapped bones and the bones
  between them; the bones above the hips' common ancestor are left at rest).
  Returns ``(action, track, strip, RetargetResult)``.
* :func:`evaluated_bones(obj, frames, names)` — world heads and bone frames of pose
  bones as Blender evaluates them, for measuring the result on the rig itself.

Errors are :class:`~place_addon.core.retarget.RetargetError` (one line, nothing
written): every check runs before the bake.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import quat
from ..core.clip import Clip
from ..core.retarget import BoneMap, RetargetError, TargetRig, guess_mapping, preset, retarget_clip
from .bake import bake_clip

__all__ = ["rig_from_armature", "mapping_for", "store_mapping", "bake_retargeted",
           "evaluated_bones", "rig_floor", "is_own_armature", "mapping_from_settings"]


def _rotation(m: np.ndarray) -> np.ndarray:
    """The rotation of a 3×3 matrix with (uniform or not) scale removed, as a quaternion."""
    r = m / np.maximum(np.linalg.norm(m, axis=0, keepdims=True), 1e-12)
    return quat.from_matrix(r)


def _rig(obj, world: bool) -> TargetRig:
    bones = list(obj.data.bones)
    index = {b.name: i for i, b in enumerate(bones)}
    mw = np.array(obj.matrix_world) if world else np.eye(4)
    heads = np.array([tuple(b.head_local) for b in bones]) @ mw[:3, :3].T + mw[:3, 3]
    tails = np.array([tuple(b.tail_local) for b in bones]) @ mw[:3, :3].T + mw[:3, 3]
    frames = np.array([_rotation(mw[:3, :3] @ np.array(b.matrix_local)[:3, :3]) for b in bones])
    parents = [index[b.parent.name] if b.parent is not None else -1 for b in bones]
    # Where the object faces: its −Y axis, or +Z for a Y-up import whose −Y axis is vertical.
    fwd = -mw[:3, 1] if np.hypot(*mw[:2, 1]) > 1e-6 else mw[:3, 2]
    return TargetRig([b.name for b in bones], parents, heads, tails, frames, obj.name,
                     forward=tuple(fwd / max(np.linalg.norm(fwd), 1e-12)))


def rig_from_armature(obj) -> TargetRig:
    if obj is None or obj.type != 'ARMATURE':
        raise RetargetError(f"{getattr(obj, 'name', obj)!r} is not an armature")
    if not len(obj.data.bones):
        raise RetargetError(f"armature {obj.name!r} has no bones")
    scale = np.linalg.norm(np.array(obj.matrix_world)[:3, :3], axis=0)
    if np.ptp(scale) > 1e-4 * scale.max():
        raise RetargetError(f"armature {obj.name!r} is scaled unevenly ({scale[0]:.3g}, "
                            f"{scale[1]:.3g}, {scale[2]:.3g}): apply its scale first")
    return _rig(obj, world=True)


def rig_floor(obj):
    """Height of the rig's soles at rest (world): its object origin when the rest feet stand
    on it (rigs modelled on the floor), else ``None`` to estimate it from the feet (a BVH
    import whose rest pose hangs from the hips at the origin)."""
    rig = rig_from_armature(obj)
    origin_z = float(np.array(obj.matrix_world)[2, 3])
    lowest = float(min(rig.heads[:, 2].min(), rig.tails[:, 2].min()))
    return origin_z if abs(lowest - origin_z) < 0.05 else None


def mapping_for(obj, preset_name: str = 'AUTO', text=None) -> BoneMap:
    if preset_name == 'TEXT':
        if text is None:
            raise RetargetError("bone mapping: choose the Text data-block that holds it")
        return BoneMap.from_json(text.as_string(), where=f"bone mapping text {text.name!r}")
    if preset_name == 'AUTO':
        return guess_mapping(rig_from_armature(obj))
    return preset(preset_name)


def is_own_armature(obj) -> bool:
    """Made by PLACE for the library's skeleton (baked directly), rather than a user's rig."""
    from .armature import RIG_PROPERTY
    return bool(obj.data.get(RIG_PROPERTY))


def mapping_from_settings(obj, settings) -> BoneMap:
    """The mapping ``Scene.place`` chooses for ``obj`` (``bone_mapping`` / ``bone_mapping_text``)."""
    return mapping_for(obj, settings.bone_mapping, settings.bone_mapping_text)


def store_mapping(mapping: BoneMap, name: str):
    """Write ``mapping`` as JSON into the Text data-block ``name`` (created or replaced)."""
    text = bpy.data.texts.get(name) or bpy.data.texts.new(name)
    text.clear()
    text.write(mapping.to_json())
    return text


def bake_retargeted(obj, demo, planner, observer_eye, mapping: BoneMap, action_name: str,
                    track_name: str, scene=None, frame_start=None, floor_z: float = 0.0):
    """Retarget ``demo`` onto ``obj`` and bake it (see the module contract).  ``observer_eye``:
    one eye point, or one per observer (several observers)."""
    step = demo.steps[0]
    clip = demo.clip
    fps = clip.fps
    target = step.target.position
    res = retarget_clip(
        clip, rig_from_armature(obj), mapping, planner.roles, planner.forward, floor_z=floor_z,
        rig_floor_z=rig_floor(obj), anchor_frame=int(round(step.timeline["locomotion_end"] * fps)),
        target=target, look_points=[*np.asarray(observer_eye, float).reshape(-1, 3), target],
        hand=step.metrics.get("hand"))
    arm_clip = _armature_space(obj, res.clip, res.skeleton.names)
    action, track, strip = bake_clip(obj, arm_clip, action_name, track_name=track_name, scene=scene,
                                     frame_start=frame_start)
    if obj.animation_data.action is not None:
        res.report.notes.append(f"the armature's active action {obj.animation_data.action.name!r} "
                                f"plays over the NLA bake: unassign it to see the demonstration")
    return action, track, strip, res


def _armature_space(obj, clip: Clip, bone_names) -> Clip:
    """The world-space rig clip on the armature-space skeleton of the same bones."""
    skel = _rig(obj, world=False).skeleton(bone_names)
    mw = np.array(obj.matrix_world)
    inv = np.linalg.inv(mw)
    root = clip.root_translation @ inv[:3, :3].T + inv[:3, 3]
    rots = clip.rotations.copy()
    rots[:, 0] = quat.mul(quat.inv(_rotation(mw[:3, :3]))[None], rots[:, 0])
    return Clip(skel, clip.fps, root, rots)


def evaluated_bones(obj, frames, names, scene=None):
    """World heads ``(F, B, 3)`` and frames ``(F, B, 4)`` of the pose bones ``names``."""
    scene = scene if scene is not None else bpy.context.scene
    original = scene.frame_current
    pos = np.empty((len(frames), len(names), 3))
    rot = np.empty((len(frames), len(names), 4))
    try:
        for f, frame in enumerate(frames):
            scene.frame_set(int(frame))
            ob = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mw = np.array(ob.matrix_world)
            for b, n in enumerate(names):
                m = mw @ np.array(ob.pose.bones[n].matrix)
                pos[f, b] = m[:3, 3]
                rot[f, b] = _rotation(m[:3, :3])
    finally:
        scene.frame_set(original)
    return pos, rot
