"""Motion library from Actions already in the .blend file (glue for the core importer).

Contract
--------
``armature_skeleton(obj) -> Skeleton``
    One joint per bone (parents before children), at the bone's rest head in
    world space; the joint's rest orientation is the bone's.  Every bone
    without children also gets an end-site joint ``<bone>_End`` at its tail,
    as the BVH reader names them, so toe and finger tips can be found.  The
    character faces the armature object's −Y (Blender's convention).
``clip_from_action(obj, action, scene=None) -> Clip``
    The action evaluated alone on ``obj`` (NLA off, the action assigned for
    the duration) at every whole frame of its frame range, as the dependency
    graph shows it (constraints and any rotation mode included), in core
    conventions: metres, Z up, w-x-y-z local rotations, the scene's frame
    rate.  ``obj``'s animation data is restored afterwards.
``armature_actions(obj) -> [Action]``
    The actions in the file that animate bones of ``obj``.
``import_actions(obj, actions, out_path=None, action_labels=None, report=None) -> ImportResult``
    Extracts each action and runs :func:`core.importer.build_library_from_clips`
    (take name = action name), writing the library atomically to ``out_path``.
    A bad input raises :class:`core.importer.MotionImportError` with one
    message and writes nothing.
"""

from __future__ import annotations

import os
import re

import bpy
import numpy as np
from mathutils import Vector

from ..core import quat
from ..core.clip import Clip
from ..core.importer import ImportResult, MotionImportError, build_library_from_clips
from ..core.library import save_library
from ..core.skeleton import Skeleton

__all__ = ["armature_skeleton", "clip_from_action", "armature_actions", "import_actions"]

_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


def _bone_order(obj) -> list:
    """Bones parents first (depth-first from each root, in the armature's order)."""
    order = []

    def visit(bone):
        order.append(bone)
        for child in bone.children:
            visit(child)

    for bone in obj.data.bones:
        if bone.parent is None:
            visit(bone)
    return order


def _matrix_quat(m) -> np.ndarray:
    q = m.to_3x3().normalized().to_quaternion()
    return np.array([q.w, q.x, q.y, q.z])


def _check_armature(obj):
    if obj is None or obj.type != 'ARMATURE':
        raise MotionImportError(f"{getattr(obj, 'name', obj)!r} is not an armature")
    roots = [b.name for b in obj.data.bones if b.parent is None]
    if len(roots) != 1:
        raise MotionImportError(f"armature {obj.name!r} has {len(roots)} root bones "
                                f"({', '.join(roots[:4]) or 'none'}); a motion needs exactly one")


def armature_skeleton(obj) -> Skeleton:
    """The armature's rest pose as a core skeleton (see the contract)."""
    _check_armature(obj)
    bones = _bone_order(obj)
    mw = obj.matrix_world
    index = {b.name: i for i, b in enumerate(bones)}
    names, parents, pos, rot, ends = [], [], [], [], []
    for b in bones:
        names.append(b.name)
        parents.append(index[b.parent.name] if b.parent else -1)
        pos.append(np.array(mw @ b.head_local))
        rot.append(_matrix_quat(mw @ b.matrix_local))
        ends.append(False)
    used = set(names)
    for i, b in enumerate(bones):
        if not b.children:
            name, k = f"{b.name}_End", 2
            while name in used:
                name, k = f"{b.name}_End{k}", k + 1
            used.add(name)
            names.append(name)
            parents.append(i)
            pos.append(np.array(mw @ b.tail_local))
            rot.append(rot[i])
            ends.append(True)
    # End sites were appended after all bones; their parents are earlier, so the order holds.
    pos, rot = np.array(pos), np.array(rot)
    parents = np.array(parents)
    offsets = pos.copy()
    rest = rot.copy()
    child = parents >= 0
    inv_parent = quat.inv(rot[parents[child]])
    offsets[child] = quat.rotate(inv_parent, pos[child] - pos[parents[child]])
    rest[child] = quat.mul(inv_parent, rot[child])
    forward_world = np.array(mw.to_3x3().normalized() @ Vector((0.0, -1.0, 0.0)))
    forward = quat.rotate(quat.inv(rot[0]), forward_world)
    return Skeleton(tuple(names), parents, offsets, rest, np.array(ends), forward)


def _action_bones(action) -> set:
    """Bone names the action's F-curves animate (slotted 4.4+ actions and legacy ones)."""
    curves = []
    for layer in getattr(action, "layers", ()):
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", ()):
                curves.extend(bag.fcurves)
    if not curves and hasattr(action, "fcurves"):
        curves = list(action.fcurves)
    out = set()
    for fc in curves:
        m = _BONE_PATH.match(fc.data_path)
        if m:
            out.add(m.group(1).replace('\\"', '"'))
    return out


def armature_actions(obj) -> list:
    """Actions in the file that animate at least one bone of ``obj``."""
    bones = {b.name for b in obj.data.bones}
    return [a for a in bpy.data.actions if _action_bones(a) & bones]


def clip_from_action(obj, action, scene=None) -> Clip:
    """Evaluate ``action`` alone on ``obj`` into a core clip (see the contract)."""
    skeleton = armature_skeleton(obj)
    if not (_action_bones(action) & {b.name for b in obj.data.bones}):
        raise MotionImportError(f"action {action.name!r} animates no bone of armature {obj.name!r}")
    scene = scene if scene is not None else bpy.context.scene
    start, end = (int(round(f)) for f in action.frame_range)
    frames = np.arange(start, max(start, end) + 1)
    fps = scene.render.fps / scene.render.fps_base
    bones = [n for n, e in zip(skeleton.names, skeleton.end_sites) if not e]
    parents = skeleton.parents
    created = obj.animation_data is None
    ad = obj.animation_data_create()
    saved = {"action": ad.action, "use_nla": ad.use_nla}
    if hasattr(ad, "action_slot"):
        saved["action_slot"] = ad.action_slot
    original = scene.frame_current
    world = np.empty((len(frames), len(bones), 4))
    root = np.empty((len(frames), 3))
    try:
        ad.use_nla = False
        ad.action = action
        if hasattr(ad, "action_slot") and ad.action_slot is None and len(action.slots):
            ad.action_slot = action.slots[0]
        for f, frame in enumerate(frames):
            scene.frame_set(int(frame))
            ob = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mw = ob.matrix_world
            pbs = ob.pose.bones
            for b, name in enumerate(bones):
                world[f, b] = _matrix_quat(mw @ pbs[name].matrix)
            root[f] = tuple(mw @ pbs[bones[0]].head)
    finally:
        ad.action = saved["action"]
        if "action_slot" in saved and saved["action_slot"] is not None and ad.action is not None:
            ad.action_slot = saved["action_slot"]
        ad.use_nla = saved["use_nla"]
        if created:
            obj.animation_data_clear()
        scene.frame_set(original)
    J = skeleton.n_joints
    local = np.empty((len(frames), J, 4))
    local[:, :len(bones)] = world
    local[:, len(bones):] = skeleton.rest_rotations[len(bones):]
    nonroot = np.arange(1, len(bones))
    local[:, nonroot] = quat.mul(quat.inv(world[:, parents[nonroot]]), world[:, nonroot])
    return Clip(skeleton, fps, root, quat.make_continuous(local, axis=0))


def import_actions(obj, actions, out_path=None, action_labels=None, report=None,
                   scene=None) -> ImportResult:
    """Extract ``actions`` on armature ``obj`` and build a library (see the contract)."""
    _check_armature(obj)
    actions = list(actions)
    if not actions:
        raise MotionImportError(f"armature {obj.name!r}: no actions animate its bones")
    named = [(a.name, clip_from_action(obj, a, scene)) for a in actions]
    result = build_library_from_clips(named, action_labels=action_labels, report=report,
                                      provenance={"blend_armature": obj.name,
                                                  "actions": [a.name for a in actions]})
    if out_path is not None:
        path = os.fspath(bpy.path.abspath(out_path) if str(out_path).startswith("//") else out_path)
        save_library(result.library, path)
        result.written = path
        if report is not None:
            report(f"written: {path}")
    return result
