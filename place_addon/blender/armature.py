"""Armature and a simple visible body from a core Skeleton.

Contract
--------
``create_armature(context_or_collection, skeleton, name) -> bpy.types.Object``

* One bone per joint that is not an end site; bone name == joint name.  The
  bone's head is the joint's rest world position (armature space, the object
  is created at the identity transform).
* The tail points at the joint's "primary" child: the single child, else a
  child on the midline (spine rather than legs at the hips, neck rather than
  collars at the chest), else the child with the largest subtree.  Children at
  zero offset are followed down to the first joint that is not coincident.
  Leaves without an end site (eyes) get a short bone along the character's
  forward axis.
* Roll: the bone's Z axis is aligned with the character's rest forward axis,
  or with world up for bones that point mostly forward (feet, eyes), so rolls
  are consistent and left/right symmetric.
* The rig description baking needs is stored on the Armature data-block as a
  JSON string (``RIG_PROPERTY``): joint and bone names, the joints' rest world
  positions and rotations, the root joint.  Only names and numbers are stored,
  never references to bpy structs, so it survives undo, mode switches and
  save/reload.
* A body mesh ``<name>_body`` (low-poly capsules per bone, rigid vertex groups,
  Armature modifier, parented to the armature) so a render shows a person.
  Left, right and midline parts get different materials.
"""

from __future__ import annotations

import json

import bpy
import numpy as np
from mathutils import Matrix, Vector

from ..core import quat

__all__ = ["create_armature", "rig_info", "RIG_PROPERTY", "BODY_SUFFIX"]

RIG_PROPERTY = "place_rig"
RIG_VERSION = 1
BODY_SUFFIX = "_body"
_EPS = 1e-4  # metres: joints closer than this are treated as coincident
_UP = np.array([0.0, 0.0, 1.0])


# -- pure geometry (numpy) -----------------------------------------------------

def _subtree_sizes(parents: np.ndarray) -> np.ndarray:
    size = np.ones(len(parents), dtype=np.int64)
    for j in range(len(parents) - 1, 0, -1):
        size[parents[j]] += size[j]
    return size


def bone_layout(skeleton):
    """Heads, tails and roll reference vectors ``(B, 3)`` for the bones of ``skeleton``.

    Returns ``(joint_indices (B,), heads, tails, roll_refs)``; pure numpy so it can be
    reasoned about without Blender.
    """
    pos, rot = skeleton.rest_world()
    J = skeleton.n_joints
    parents = skeleton.parents
    ends = skeleton.end_sites
    midline = _subtree_sides(skeleton) == 0
    size = _subtree_sizes(parents)
    children = [[] for _ in range(J)]
    for j in range(1, J):
        children[parents[j]].append(j)
    forward = quat.rotate(rot[0], skeleton.forward)
    forward = forward - _UP * np.dot(forward, _UP)
    forward = forward / max(np.linalg.norm(forward), 1e-12)

    def reach(j, origin):
        # Primary child first; zero-offset children are followed to their own children.
        kids = sorted(children[j], key=lambda k: (not midline[k], -size[k], k))
        for k in kids:
            if np.linalg.norm(pos[k] - origin) > _EPS:
                return pos[k]
            r = reach(k, origin)
            if r is not None:
                return r
        return None

    joints = [j for j in range(J) if not ends[j]]
    heads = pos[joints]
    tails = np.empty_like(heads)
    length_of = {}
    for b, j in enumerate(joints):
        target = reach(j, pos[j])
        if target is None:
            p = parents[j]
            plen = length_of.get(int(p), 0.1) if p >= 0 else 0.1
            direction = forward if not children[j] else (
                _unit(pos[j] - pos[p]) if p >= 0 and np.linalg.norm(pos[j] - pos[p]) > _EPS else _UP)
            target = pos[j] + direction * max(0.3 * plen, 0.02)
        tails[b] = target
        length_of[j] = float(np.linalg.norm(target - pos[j]))
    dirs = _unit(tails - heads)
    along = np.abs(dirs @ forward) > 0.7
    refs = np.where(along[:, None], _UP[None], forward[None])
    return np.array(joints, dtype=np.int64), heads, tails, refs


def _subtree_sides(skeleton) -> np.ndarray:
    """−1/0/+1 per joint: right, midline or left, from where its subtree lies at rest.

    Geometric rather than by name, because rigs name sides inconsistently
    (CMU's ``lhand`` carries no recognisable side marker).
    """
    pos, _ = skeleton.rest_world()
    parents = skeleton.parents
    J = len(parents)
    lateral = (pos - pos[0]) @ skeleton.lateral_axis()
    total, count = lateral.copy(), np.ones(J)
    for j in range(J - 1, 0, -1):
        total[parents[j]] += total[j]
        count[parents[j]] += count[j]
    mean = total / count
    threshold = 0.015 * max(float(np.ptp(pos[:, 2])), 1e-3)
    return np.where(np.abs(mean) < threshold, 0, np.sign(mean)).astype(np.int64)


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def body_shapes(skeleton, joints, heads, tails):
    """Per-bone capsule parameters: ``(y0, y1, rx, rz, side)``; y along the bone, side −1/0/+1.

    Roles come from the tree and the rest geometry, not from names: midline
    bones carrying a limb (a left/right subtree longer than 15 % of the height,
    so eyes do not count) are the trunk, other midline bones are neck and head
    (the topmost one is the head), bones hanging off the trunk are girdles (hip
    joints, collars) and the rest are limbs.
    """
    J = skeleton.n_joints
    parents = skeleton.parents
    sides = _subtree_sides(skeleton)
    midline = sides == 0
    pos, _ = skeleton.rest_world()
    height = float(np.ptp(pos[:, 2])) or 1.7
    s = height / 1.7
    extent = np.zeros(J)                   # farthest descendant from each joint
    for j in range(J - 1, 0, -1):
        for a in skeleton.chain(int(parents[j])):
            extent[a] = max(extent[a], float(np.linalg.norm(pos[j] - pos[a])))
    lateral_desc = np.zeros(J, bool)       # carries a limb
    for j in range(J - 1, 0, -1):
        if (not midline[j] and extent[j] > 0.15 * height) or lateral_desc[j]:
            lateral_desc[parents[j]] = True
    lengths = np.linalg.norm(tails - heads, axis=-1)
    bone_of = {int(j): b for b, j in enumerate(joints)}
    neckish = [b for b, j in enumerate(joints) if midline[j] and not lateral_desc[j]]
    head_bone = max(neckish, key=lambda b: tails[b][2]) if neckish else -1
    shapes = []
    for b, j in enumerate(joints):
        L = lengths[b]
        side = int(sides[j])
        if b == head_bone:
            r = 0.1 * s
            shapes.append((0.5 * L, 0.5 * L, r, r * 1.1, side))
        elif midline[j] and lateral_desc[j]:
            shapes.append((0.0, L, 0.13 * s, 0.09 * s, side))
        elif midline[j]:
            shapes.append((0.0, L, 0.05 * s, 0.05 * s, side))
        elif parents[j] >= 0 and int(parents[j]) in bone_of and midline[parents[j]] \
                and lateral_desc[parents[j]]:
            shapes.append((0.0, L, 0.06 * s, 0.06 * s, side))
        else:
            r = float(np.clip(0.16 * L, 0.018 * s, 0.065 * s))
            shapes.append((0.0, L, r, r, side))
    return shapes


def capsule(y0, y1, rx, rz, around=10, cap_rings=3):
    """Vertices ``(V,3)`` and faces (quads and triangles) of a capsule along +Y in bone space."""
    ring_angles = np.linspace(-0.5 * np.pi, 0.0, cap_rings + 1)[1:]
    phi = np.linspace(0.0, 2.0 * np.pi, around, endpoint=False)
    ry = min(rx, rz)
    rings = []
    for a in ring_angles:                       # bottom cap up to the equator at y0
        rings.append((y0 + ry * np.sin(a), np.cos(a)))
    for a in -ring_angles[::-1]:                # top cap from the equator at y1
        rings.append((y1 + ry * np.sin(a), np.cos(a)))
    verts = [(0.0, y0 - ry, 0.0)]
    for y, c in rings:
        for p in phi:
            verts.append((rx * c * np.cos(p), y, rz * c * np.sin(p)))
    verts.append((0.0, y1 + ry, 0.0))
    faces = []
    n = around
    top = len(verts) - 1
    for i in range(n):
        faces.append((0, 1 + (i + 1) % n, 1 + i))
    for r in range(len(rings) - 1):
        a, b = 1 + r * n, 1 + (r + 1) * n
        for i in range(n):
            faces.append((a + i, a + (i + 1) % n, b + (i + 1) % n, b + i))
    last = 1 + (len(rings) - 1) * n
    for i in range(n):
        faces.append((last + i, last + (i + 1) % n, top))
    return np.array(verts), faces


# -- Blender -------------------------------------------------------------------

def _collection_of(context_or_collection):
    if isinstance(context_or_collection, bpy.types.Collection):
        return context_or_collection
    ctx = context_or_collection if context_or_collection is not None else bpy.context
    return ctx.collection if ctx.collection is not None else ctx.scene.collection


def rig_info(armature_obj) -> dict:
    """The rig description stored by :func:`create_armature` (empty dict for other armatures)."""
    raw = armature_obj.data.get(RIG_PROPERTY)
    if not raw:
        return {}
    info = json.loads(raw)
    if info.get("version") != RIG_VERSION:
        raise ValueError(f"armature {armature_obj.name!r} has rig data version {info.get('version')}, "
                         f"expected {RIG_VERSION}")
    return info


def create_armature(context_or_collection, skeleton, name: str, body: bool = True):
    """Create an armature object (and its body mesh) for ``skeleton``; returns the armature object."""
    collection = _collection_of(context_or_collection)
    joints, heads, tails, refs = bone_layout(skeleton)
    names = [skeleton.names[j] for j in joints]
    parent_bone = {}
    for j in joints:
        p = int(skeleton.parents[j])
        parent_bone[skeleton.names[j]] = skeleton.names[p] if p >= 0 else None

    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    collection.objects.link(obj)
    bone_of = _edit_bones(obj, names, heads, tails, refs, parent_bone)

    pos, rot = skeleton.rest_world()
    arm[RIG_PROPERTY] = json.dumps({
        "version": RIG_VERSION,
        "joints": list(skeleton.names),
        "bones": bone_of,
        "root": skeleton.names[0],
        "rest_positions": np.round(pos, 12).tolist(),
        "rest_rotations": np.round(rot, 12).tolist(),
        "forward": skeleton.forward.tolist(),
    })
    for pb in obj.pose.bones:
        pb.rotation_mode = 'QUATERNION'
    arm.display_type = 'OCTAHEDRAL'
    if body:
        _create_body(obj, skeleton, joints, heads, tails, collection, bone_of)
    return obj


def _edit_bones(obj, names, heads, tails, refs, parent_bone):
    """Create the bones in edit mode, restoring the caller's active object and mode.

    Returns joint name -> bone name (equal unless Blender shortened a long name).
    """
    view_layer = bpy.context.view_layer
    temp_link = None
    view_layer.update()
    if view_layer.objects.get(obj.name) is None:
        # Edit mode needs the object in the view layer (its collection may be
        # excluded or not linked to the scene); link it to the scene briefly.
        temp_link = bpy.context.scene.collection
        temp_link.objects.link(obj)
        view_layer.update()
    prev_active = view_layer.objects.active
    prev_mode = prev_active.mode if prev_active is not None else 'OBJECT'
    if prev_active is not None and prev_mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    view_layer.objects.active = obj
    try:
        bpy.ops.object.mode_set(mode='EDIT')
        eb = obj.data.edit_bones
        bone_of = {}
        for n, h, t, r in zip(names, heads, tails, refs):
            bone = eb.new(n)
            bone.head = Vector(h)
            bone.tail = Vector(t)
            bone.align_roll(Vector(r))
            bone_of[n] = bone.name
        for n in names:
            p = parent_bone[n]
            if p is not None:
                child, par = eb[bone_of[n]], eb[bone_of[p]]
                child.parent = par
                child.use_connect = (child.head - par.tail).length < 1e-6
        bpy.ops.object.mode_set(mode='OBJECT')
    finally:
        if obj.mode != 'OBJECT':
            bpy.ops.object.mode_set(mode='OBJECT')
        view_layer.objects.active = prev_active
        if prev_active is not None and prev_mode != 'OBJECT':
            bpy.ops.object.mode_set(mode=prev_mode)
        if temp_link is not None:
            temp_link.objects.unlink(obj)
    return bone_of


_SIDE_COLOURS = {0: (0.75, 0.72, 0.66, 1.0), 1: (0.25, 0.45, 0.80, 1.0), -1: (0.80, 0.35, 0.25, 1.0)}
_SIDE_NAMES = {0: "mid", 1: "left", -1: "right"}


def _create_body(arm_obj, skeleton, joints, heads, tails, collection, bone_of):
    shapes = body_shapes(skeleton, joints, heads, tails)
    bones = arm_obj.data.bones
    all_verts, all_faces, mat_index, groups = [], [], [], []
    offset = 0
    for b, j in enumerate(joints):
        bname = bone_of[skeleton.names[j]]
        y0, y1, rx, rz, side = shapes[b]
        v, f = capsule(y0, y1, rx, rz)
        M = np.array(bones[bname].matrix_local)        # bone space -> armature space at rest
        v = v @ M[:3, :3].T + M[:3, 3]
        all_verts.append(v)
        all_faces.extend(tuple(i + offset for i in face) for face in f)
        mat_index.extend([{0: 0, 1: 1, -1: 2}[side]] * len(f))
        groups.append((bname, range(offset, offset + len(v))))
        offset += len(v)
    verts = np.concatenate(all_verts)
    mesh = bpy.data.meshes.new(arm_obj.name + BODY_SUFFIX)
    mesh.from_pydata(verts.tolist(), [], all_faces)
    for side in (0, 1, -1):
        mname = f"PLACE_body_{_SIDE_NAMES[side]}"
        mat = bpy.data.materials.get(mname) or bpy.data.materials.new(mname)
        mat.diffuse_color = _SIDE_COLOURS[side]
        mesh.materials.append(mat)
    mesh.polygons.foreach_set("material_index", mat_index)
    mesh.polygons.foreach_set("use_smooth", [True] * len(mat_index))
    mesh.update()
    body = bpy.data.objects.new(arm_obj.name + BODY_SUFFIX, mesh)
    collection.objects.link(body)
    body.parent = arm_obj
    for bname, idx in groups:
        body.vertex_groups.new(name=bname).add(list(idx), 1.0, 'REPLACE')
    mod = body.modifiers.new("Armature", 'ARMATURE')
    mod.object = arm_obj
    body.hide_select = False
    return body
