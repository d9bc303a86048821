"""Bake a core Clip onto an armature as a slotted Action on its own NLA track.

Contract
--------
``bake_clip(armature_obj, clip, action_name, track_name="PLACE", scene=None,
frame_start=None) -> (action, nla_track, nla_strip)``

* The clip is resampled to the scene frame rate; clip frame ``i`` lands on
  scene frame ``frame_start + i`` (default: the scene's start frame).
* Joint ``j`` drives the bone of the same name.  With ``D_j = W_j · R_j⁻¹``
  (the joint's world rotation relative to its rest world rotation ``R_j``) and
  ``B_j`` the bone's rest orientation in armature space, the pose-bone local
  rotation is ``B_j⁻¹ · D_parent⁻¹ · D_j · B_j`` (``D_parent = 1`` for the root).
  Then the posed bone frame is ``D_j · B_j`` and every bone head lands where core
  FK puts the joint.  The root bone also gets ``location = B_root⁻¹ · (p_root −
  head_rest)``.  Everything is computed for all frames at once in numpy.
* Keys are written in bulk (``keyframe_points.add`` + ``foreach_set``), linear
  interpolation, quaternion signs made continuous over time.
* The Action is a 4.4+ slotted action (one slot, one layer, one keyframe
  strip, one channelbag) and is put on an NLA track named ``track_name``.
  Other tracks and the armature's active action are left alone.  A previous
  bake of ours on a track of that name is replaced; a user's track that happens
  to carry the name is kept and ours gets a unique name.
* Positions are in armature space: the armature object's transform moves the
  whole baked motion.
* All keys are written into the new Action before anything else changes; if that
  fails, the Action is removed again, so the file keeps its previous animation.

``bake_locations(obj, locations, action_name, ...)`` keys an object's location the
same way (the gaze-target empty).
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core import quat
from .armature import rig_info

__all__ = ["bake_clip", "bake_locations", "check_rig", "pose_bone_world_heads", "bone_local_rotations", "BAKED_PROPERTY"]

BAKED_PROPERTY = "place_baked"     # custom property marking Actions written by bake_clip
_LINEAR = 1                        # index of 'LINEAR' in the keyframe interpolation enum


def _scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def _rest_orientations(armature_obj, bone_names):
    """Rest orientations (w,x,y,z) and heads of the given bones in armature space."""
    bones = armature_obj.data.bones
    quats = np.array([tuple(bones[n].matrix_local.to_quaternion()) for n in bone_names])
    heads = np.array([tuple(bones[n].head_local) for n in bone_names])
    return quats, heads


def _joint_mapping(armature_obj, skeleton):
    """Joint indices with a bone, their bone names, and the joints' rest world rotations."""
    info = rig_info(armature_obj)
    bones = armature_obj.data.bones
    mapping = info.get("bones") or {n: n for n in skeleton.names if n in bones}
    joints, names = [], []
    for j, jn in enumerate(skeleton.names):
        if skeleton.end_sites[j]:
            continue
        bn = mapping.get(jn)
        if bn is None or bn not in bones:
            raise ValueError(f"armature {armature_obj.name!r} has no bone for joint {jn!r}")
        joints.append(j)
        names.append(bn)
    rest_pos, rest_rot = skeleton.rest_world()
    if info:
        stored_names = info["joints"]
        idx = [stored_names.index(skeleton.names[j]) for j in joints]
        stored_pos = np.asarray(info["rest_positions"])[idx]
        err = np.max(np.linalg.norm(stored_pos - rest_pos[joints], axis=-1))
        if err > 1e-4:
            raise ValueError(f"clip skeleton does not match the rest pose of armature "
                             f"{armature_obj.name!r} (joints differ by up to {err * 1000:.1f} mm)")
        rest_rot = np.asarray(info["rest_rotations"])[idx]
    else:
        rest_rot = rest_rot[joints]
    parent_col = {j: c for c, j in enumerate(joints)}
    parents = np.array([parent_col.get(int(skeleton.parents[j]), -1) for j in joints])
    return np.array(joints), names, rest_rot, parents


def check_rig(armature_obj, skeleton) -> None:
    """Raise ValueError unless clips on ``skeleton`` can be baked onto ``armature_obj``."""
    _joint_mapping(armature_obj, skeleton)


def bone_local_rotations(world_rotations, joint_rest_world, bone_rest, parents):
    """Pose-bone local quaternions ``(T, B, 4)``.

    ``world_rotations`` ``(T,B,4)``: the joints' world rotations; ``joint_rest_world`` ``(B,4)``;
    ``bone_rest`` ``(B,4)``: bone rest orientations in armature space; ``parents`` ``(B,)`` column
    of each bone's parent (−1 for the root).  See the module contract for the formula.
    """
    D = quat.mul(world_rotations, quat.inv(joint_rest_world)[None])
    Dp = np.where((parents >= 0)[None, :, None], D[:, np.maximum(parents, 0)], quat.identity(1)[None])
    rel = quat.mul(quat.inv(Dp), D)
    local = quat.mul(quat.mul(quat.inv(bone_rest)[None], rel), bone_rest[None])
    local = quat.normalize(local)
    # Start in the w >= 0 hemisphere, then keep neighbouring keys on the same side.
    local = np.where(local[:1, :, :1] < 0.0, -local, local)
    return quat.make_continuous(local, axis=0)


def _write_curve(channelbag, group, data_path, index, frames, values):
    fc = channelbag.fcurves.new(data_path, index=index)
    fc.group = group
    kp = fc.keyframe_points
    kp.add(len(frames))
    co = np.empty(2 * len(frames), dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    kp.foreach_set("co", co)
    kp.foreach_set("interpolation", np.full(len(frames), _LINEAR, dtype=np.int32))
    fc.update()
    return fc


def _find_or_make_track(adt, track_name):
    """Our track named ``track_name`` (emptied of our old strips), or a new one."""
    names = {t.name for t in adt.nla_tracks}
    for track in adt.nla_tracks:
        if track.name != track_name:
            continue
        strips = list(track.strips)
        if all(s.action is not None and s.action.get(BAKED_PROPERTY) for s in strips):
            for s in strips:
                old = s.action
                track.strips.remove(s)
                if old.users == 0:
                    bpy.data.actions.remove(old)
            return track
    track = adt.nla_tracks.new()
    name, i = track_name, 1
    while name in names:
        name, i = f"{track_name}.{i:03d}", i + 1
    track.name = name
    return track


def bake_clip(armature_obj, clip, action_name: str, track_name: str = "PLACE", scene=None,
              frame_start=None):
    """Bake ``clip`` onto ``armature_obj``; returns ``(action, nla_track, nla_strip)``."""
    scene = scene if scene is not None else bpy.context.scene
    fps = _scene_fps(scene)
    if abs(clip.fps - fps) > 1e-9:
        clip = clip.resample(fps)
    start = int(scene.frame_start if frame_start is None else frame_start)   # NLA strips start on whole frames
    skeleton = clip.skeleton
    joints, bone_names, joint_rest, parents = _joint_mapping(armature_obj, skeleton)
    bone_rest, bone_heads = _rest_orientations(armature_obj, bone_names)

    _, world_rot = clip.fk()
    local = bone_local_rotations(world_rot[:, joints], joint_rest, bone_rest, parents)
    root_col = int(np.flatnonzero(parents < 0)[0])
    root_loc = quat.rotate(quat.inv(bone_rest[root_col])[None],
                           clip.root_translation - bone_heads[root_col][None])
    frames = start + np.arange(clip.n_frames, dtype=float)

    action = bpy.data.actions.new(action_name)
    try:
        action[BAKED_PROPERTY] = True
        slot = action.slots.new('OBJECT', armature_obj.name)
        layer = action.layers.new("PLACE")
        channelbag = layer.strips.new(type='KEYFRAME').channelbag(slot, ensure=True)
        for col, bname in enumerate(bone_names):
            group = channelbag.groups.new(bname)
            base = f'pose.bones["{bpy.utils.escape_identifier(bname)}"]'
            if col == root_col:
                for i in range(3):
                    _write_curve(channelbag, group, base + ".location", i, frames, root_loc[:, i])
            for i in range(4):
                _write_curve(channelbag, group, base + ".rotation_quaternion", i, frames,
                             local[:, col, i])
    except BaseException:
        # A half-written action must not stay in the file; nothing else was touched yet.
        bpy.data.actions.remove(action)
        raise

    pose_bones = armature_obj.pose.bones
    for bname in bone_names:
        if pose_bones[bname].rotation_mode != 'QUATERNION':
            pose_bones[bname].rotation_mode = 'QUATERNION'

    track, strip = _put_on_track(armature_obj, action, slot, track_name, start)
    strip.blend_type = 'REPLACE'
    return action, track, strip


def _put_on_track(obj, action, slot, track_name, start):
    """Put ``action`` on our NLA track of ``obj`` as a strip from frame ``start``."""
    adt = obj.animation_data or obj.animation_data_create()
    track = _find_or_make_track(adt, track_name)
    strip = track.strips.new(action.name, start, action)
    if strip.action_slot != slot:       # assigning the same slot again crashed bpy 4.5.15
        strip.action_slot = slot
    strip.extrapolation = 'HOLD_FORWARD'
    return track, strip


def bake_locations(obj, locations, action_name: str, track_name: str = "PLACE", scene=None,
                   frame_start=None):
    """Key ``obj.location`` to ``locations`` ``(F, 3)`` on consecutive scene frames from
    ``frame_start``, in bulk with linear interpolation, as a slotted Action on its own NLA
    track (replacing our earlier bake there, as :func:`bake_clip` does).  Returns
    ``(action, nla_track, nla_strip)``."""
    scene = scene if scene is not None else bpy.context.scene
    start = int(scene.frame_start if frame_start is None else frame_start)
    locations = np.asarray(locations, dtype=float)
    frames = start + np.arange(len(locations), dtype=float)
    action = bpy.data.actions.new(action_name)
    try:
        action[BAKED_PROPERTY] = True
        slot = action.slots.new('OBJECT', obj.name)
        channelbag = action.layers.new("PLACE").strips.new(type='KEYFRAME').channelbag(slot, ensure=True)
        group = channelbag.groups.new("Object Transforms")
        for i in range(3):
            _write_curve(channelbag, group, "location", i, frames, locations[:, i])
    except BaseException:
        bpy.data.actions.remove(action)     # as in bake_clip: no half-written action stays
        raise
    track, strip = _put_on_track(obj, action, slot, track_name, start)
    return action, track, strip


def pose_bone_world_heads(armature_obj, frames, bone_names=None, scene=None, tails=False):
    """World positions ``(F, B, 3)`` of pose-bone heads (or tails) at the given scene frames.

    Evaluates the dependency graph at each frame, as a render would; restores the
    scene's current frame afterwards.
    """
    scene = scene if scene is not None else bpy.context.scene
    names = list(bone_names) if bone_names is not None else [b.name for b in armature_obj.data.bones]
    original = scene.frame_current
    out = np.empty((len(frames), len(names), 3))
    try:
        for f, frame in enumerate(frames):
            whole = int(np.floor(frame))
            scene.frame_set(whole, subframe=float(frame) - whole)
            depsgraph = bpy.context.evaluated_depsgraph_get()
            ob = armature_obj.evaluated_get(depsgraph)
            mw = ob.matrix_world
            pbs = ob.pose.bones
            for b, n in enumerate(names):
                pb = pbs[n]
                out[f, b] = tuple(mw @ (pb.tail if tails else pb.head))
    finally:
        scene.frame_set(original)
    return out
