"""Characters' rigs in the conventions of common tools, built from the built-in humanoid's
joint positions with other proportions, rest poses, names and rolls.

A rig is a list of :class:`Bone` (world space, Z up, metres, parents first).  Bones follow
Blender's convention: the bone frame's Y axis runs from head to tail and the roll turns
the frame about it; :func:`blender_bone_frame` is Blender's construction (the shortest
rotation from +Y onto the bone, then the roll), so :func:`target_rig` gives the rest
frames Blender gives the same bones.  ``tests/blender`` builds real armatures from the
same lists.

Conventions, as the tools create them:

* Mixamo: ``mixamorig:`` names, T-pose, every bone pointing at its child, leaf bones
  ``HeadTop_End``, ``*HandIndex4``, ``*Toe_End``; imported from FBX as a Y-up armature in
  centimetres under a 90° X rotation and 0.01 scale.
* Rigify deform bones: ``DEF-`` names, the limbs split into two segments
  (``DEF-thigh.L`` → ``DEF-thigh.L.001``), pelvis bones ``DEF-pelvis.L`` between the
  hips and the thighs, ``DEF-spine.005`` between neck and head, no eye bones, arms a
  little lowered, all under a ``root`` bone on the floor.
* Rigify FK controls: ``torso``, ``spine_fk.00N``, ``neck``, ``head``, ``shoulder.L``,
  ``upper_arm_fk.L`` …, ``thigh_fk.L`` …, hung from ``MCH-`` parent bones.
* MakeHuman/MPFB default skeleton: ``root`` at the pelvis, ``spine05``…``spine01``,
  ``neck01``…``neck03``, ``clavicle.L`` → ``shoulder01.L`` → ``upperarm01.L`` →
  ``upperarm02.L`` …, ``eye.L``, the MakeHuman A-pose (arms about 45° down).
"""

from dataclasses import dataclass

import numpy as np

from place_addon.core import quat
from place_addon.core.humanoid import humanoid_skeleton
from place_addon.core.kinematics import fk
from place_addon.core.retarget import PRESETS, TargetRig
from place_addon.core.skeleton import Skeleton


@dataclass
class Bone:
    name: str
    parent: str | None
    head: np.ndarray
    tail: np.ndarray
    roll: float


def blender_bone_frame(head, tail, roll):
    d = np.asarray(tail, float) - np.asarray(head, float)
    q = quat.between(np.array([0.0, 1.0, 0.0]), d)
    return quat.mul(q, quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), roll))


def target_rig(bones, name="rig", forward=(0.0, -1.0, 0.0)) -> TargetRig:
    index = {b.name: i for i, b in enumerate(bones)}
    return TargetRig([b.name for b in bones], [index[b.parent] if b.parent else -1 for b in bones],
                     np.array([b.head for b in bones]), np.array([b.tail for b in bones]),
                     np.array([blender_bone_frame(b.head, b.tail, b.roll) for b in bones]), name,
                     forward=forward)


def humanoid_positions(scale=1.0, leg_scale=1.0, arm_down_deg=0.0, yaw_deg=0.0):
    """Rest joint positions of the built-in humanoid, taller or shorter, longer legs, arms
    lowered by ``arm_down_deg`` (A-pose), turned by ``yaw_deg`` about Z."""
    skel = humanoid_skeleton()
    offs = skel.offsets * scale
    legs = [j for j, n in enumerate(skel.names) if n.endswith(("Leg", "Foot")) and "Up" not in n]
    offs[legs] *= leg_scale
    offs[0, 2] += 0.83 * scale * (leg_scale - 1.0)
    rots = quat.identity(skel.n_joints)
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        rots[skel.index(side + "Arm")] = quat.from_axis_angle([0.0, 1.0, 0.0],
                                                              np.radians(arm_down_deg) * sign)
    pos, _ = fk(Skeleton(skel.names, skel.parents, offs, end_sites=skel.end_sites),
                offs[0][None], rots[None])
    pos = quat.rotate(quat.from_yaw(np.radians(yaw_deg))[None], pos[0])
    return skel, {n: pos[j] for j, n in enumerate(skel.names)}


def _roll(rng):
    return float(rng.uniform(-np.pi, np.pi))


def mixamo_bones(scale=1.06, leg_scale=1.04, drop=(), seed=1, yaw_deg=0.0, arm_down_deg=0.0):
    """Mixamo's rig: one bone per joint, tails at the child (the midline child at a fork)."""
    skel, P = humanoid_positions(scale, leg_scale, arm_down_deg, yaw_deg)
    names = PRESETS["mixamo"]
    rng = np.random.default_rng(seed)
    primary = {"Hips": "Spine", "Spine2": "Neck", "Head": "HeadTop_End"}
    bones = []
    kept = set()
    for j, n in enumerate(skel.names):
        if n in drop or n not in names:
            continue
        p = int(skel.parents[j])
        while p >= 0 and skel.names[p] in drop:
            p = int(skel.parents[p])
        kids = [skel.names[k] for k in skel.children(j) if skel.names[k] not in drop]
        child = primary.get(n, kids[0] if kids else None)
        if child is None or child in drop:
            child = kids[0] if kids else None
        tail = P[child] if child else P[n] + 0.6 * (P[n] - P[skel.names[p]])
        if n.endswith("Eye"):
            tail = P[n] + quat.rotate(quat.from_yaw(np.radians(yaw_deg)), np.array([0.0, -0.03, 0.0]))
        bones.append(Bone(names[n], names[skel.names[p]] if p >= 0 else None, P[n], tail, _roll(rng)))
        kept.add(n)
    return bones


def _chain_bones(spec, P, rng):
    """Bones from ``(name, parent, head point, tail point)`` with points named by joint or
    given as ``(joint a, joint b, fraction)``."""
    def point(p):
        if isinstance(p, str):
            return P[p]
        if isinstance(p, tuple) and isinstance(p[0], str):
            a, b, t = p
            return P[a] + t * (P[b] - P[a])
        return np.asarray(p, float)
    return [Bone(n, par, point(h), point(t), _roll(rng)) for n, par, h, t in spec]


def rigify_def_bones(scale=0.96, leg_scale=1.0, arm_down_deg=15.0, seed=2):
    _, P = humanoid_positions(scale, leg_scale, arm_down_deg)
    P["Floor"] = np.array([0.0, 0.0, 0.0])
    P["FloorBack"] = np.array([0.0, 0.25 * scale, 0.0])
    rng = np.random.default_rng(seed)
    spec = [("root", None, "Floor", "FloorBack"),
            ("DEF-spine", "root", "Hips", "Spine"),
            ("DEF-spine.001", "DEF-spine", "Spine", "Spine1"),
            ("DEF-spine.002", "DEF-spine.001", "Spine1", "Spine2"),
            ("DEF-spine.003", "DEF-spine.002", "Spine2", "Neck"),
            ("DEF-spine.004", "DEF-spine.003", "Neck", ("Neck", "Head", 0.5)),
            ("DEF-spine.005", "DEF-spine.004", ("Neck", "Head", 0.5), "Head"),
            ("DEF-spine.006", "DEF-spine.005", "Head", "HeadTop_End")]
    for S, s in (("Left", "L"), ("Right", "R")):
        spec += [
            (f"DEF-pelvis.{s}", "DEF-spine", "Hips", f"{S}UpLeg"),
            (f"DEF-thigh.{s}", f"DEF-pelvis.{s}", f"{S}UpLeg", (f"{S}UpLeg", f"{S}Leg", 0.5)),
            (f"DEF-thigh.{s}.001", f"DEF-thigh.{s}", (f"{S}UpLeg", f"{S}Leg", 0.5), f"{S}Leg"),
            (f"DEF-shin.{s}", f"DEF-thigh.{s}.001", f"{S}Leg", (f"{S}Leg", f"{S}Foot", 0.5)),
            (f"DEF-shin.{s}.001", f"DEF-shin.{s}", (f"{S}Leg", f"{S}Foot", 0.5), f"{S}Foot"),
            (f"DEF-foot.{s}", f"DEF-shin.{s}.001", f"{S}Foot", f"{S}ToeBase"),
            (f"DEF-toe.{s}", f"DEF-foot.{s}", f"{S}ToeBase", f"{S}Toe_End"),
            (f"DEF-shoulder.{s}", "DEF-spine.003", f"{S}Shoulder", f"{S}Arm"),
            (f"DEF-upper_arm.{s}", f"DEF-shoulder.{s}", f"{S}Arm", (f"{S}Arm", f"{S}ForeArm", 0.5)),
            (f"DEF-upper_arm.{s}.001", f"DEF-upper_arm.{s}", (f"{S}Arm", f"{S}ForeArm", 0.5), f"{S}ForeArm"),
            (f"DEF-forearm.{s}", f"DEF-upper_arm.{s}.001", f"{S}ForeArm", (f"{S}ForeArm", f"{S}Hand", 0.5)),
            (f"DEF-forearm.{s}.001", f"DEF-forearm.{s}", (f"{S}ForeArm", f"{S}Hand", 0.5), f"{S}Hand"),
            (f"DEF-hand.{s}", f"DEF-forearm.{s}.001", f"{S}Hand", f"{S}HandIndex1"),
            (f"DEF-f_index.01.{s}", f"DEF-hand.{s}", f"{S}HandIndex1", f"{S}HandIndex2"),
            (f"DEF-f_index.02.{s}", f"DEF-f_index.01.{s}", f"{S}HandIndex2", f"{S}HandIndex3"),
            (f"DEF-f_index.03.{s}", f"DEF-f_index.02.{s}", f"{S}HandIndex3", f"{S}HandIndexTip")]
    return _order(_chain_bones(spec, P, rng))


def rigify_fk_bones(scale=1.0, seed=3):
    _, P = humanoid_positions(scale, 1.0, 10.0)
    P["Floor"] = np.array([0.0, 0.0, 0.0])
    P["FloorBack"] = np.array([0.0, 0.25, 0.0])
    P["Below"] = P["Hips"] + np.array([0.0, 0.0, -0.1])
    rng = np.random.default_rng(seed)
    spec = [("root", None, "Floor", "FloorBack"),
            ("torso", "root", "Hips", ("Hips", "Spine", 0.5)),
            ("MCH-spine", "torso", "Hips", "Spine"),
            ("spine_fk.001", "MCH-spine", "Spine", "Spine1"),
            ("spine_fk.002", "spine_fk.001", "Spine1", "Spine2"),
            ("spine_fk.003", "spine_fk.002", "Spine2", "Neck"),
            ("neck", "spine_fk.003", "Neck", "Head"),
            ("head", "neck", "Head", "HeadTop_End")]
    for S, s in (("Left", "L"), ("Right", "R")):
        spec += [
            (f"eye.{s}", "head", f"{S}Eye", (f"{S}Eye", "HeadTop_End", -0.15)),
            (f"MCH-thigh_parent.{s}", "torso", f"{S}UpLeg", (f"{S}UpLeg", f"{S}Leg", 0.2)),
            (f"thigh_fk.{s}", f"MCH-thigh_parent.{s}", f"{S}UpLeg", f"{S}Leg"),
            (f"shin_fk.{s}", f"thigh_fk.{s}", f"{S}Leg", f"{S}Foot"),
            (f"foot_fk.{s}", f"shin_fk.{s}", f"{S}Foot", f"{S}ToeBase"),
            (f"toe_fk.{s}", f"foot_fk.{s}", f"{S}ToeBase", f"{S}Toe_End"),
            (f"shoulder.{s}", "spine_fk.003", f"{S}Shoulder", f"{S}Arm"),
            (f"MCH-upper_arm_parent.{s}", f"shoulder.{s}", f"{S}Arm", (f"{S}Arm", f"{S}ForeArm", 0.2)),
            (f"upper_arm_fk.{s}", f"MCH-upper_arm_parent.{s}", f"{S}Arm", f"{S}ForeArm"),
            (f"forearm_fk.{s}", f"upper_arm_fk.{s}", f"{S}ForeArm", f"{S}Hand"),
            (f"hand_fk.{s}", f"forearm_fk.{s}", f"{S}Hand", f"{S}HandIndex1"),
            (f"f_index.01.{s}", f"hand_fk.{s}", f"{S}HandIndex1", f"{S}HandIndex2"),
            (f"f_index.02.{s}", f"f_index.01.{s}", f"{S}HandIndex2", f"{S}HandIndex3"),
            (f"f_index.03.{s}", f"f_index.02.{s}", f"{S}HandIndex3", f"{S}HandIndexTip")]
    return _order(_chain_bones(spec, P, rng))


def mpfb_bones(scale=0.98, leg_scale=0.97, arm_down_deg=45.0, seed=4):
    _, P = humanoid_positions(scale, leg_scale, arm_down_deg)
    rng = np.random.default_rng(seed)
    spec = [("root", None, "Hips", ("Hips", "Spine", 0.6)),
            ("spine05", "root", ("Hips", "Spine", 0.6), "Spine"),
            ("spine04", "spine05", "Spine", ("Spine", "Spine1", 0.5)),
            ("spine03", "spine04", ("Spine", "Spine1", 0.5), "Spine1"),
            ("spine02", "spine03", "Spine1", "Spine2"),
            ("spine01", "spine02", "Spine2", "Neck"),
            ("neck01", "spine01", "Neck", ("Neck", "Head", 0.4)),
            ("neck02", "neck01", ("Neck", "Head", 0.4), ("Neck", "Head", 0.7)),
            ("neck03", "neck02", ("Neck", "Head", 0.7), "Head"),
            ("head", "neck03", "Head", "HeadTop_End")]
    for S, s in (("Left", "L"), ("Right", "R")):
        spec += [
            (f"eye.{s}", "head", f"{S}Eye", (f"{S}Eye", "HeadTop_End", -0.15)),
            (f"pelvis.{s}", "root", "Hips", f"{S}UpLeg"),
            (f"upperleg01.{s}", f"pelvis.{s}", f"{S}UpLeg", (f"{S}UpLeg", f"{S}Leg", 0.5)),
            (f"upperleg02.{s}", f"upperleg01.{s}", (f"{S}UpLeg", f"{S}Leg", 0.5), f"{S}Leg"),
            (f"lowerleg01.{s}", f"upperleg02.{s}", f"{S}Leg", (f"{S}Leg", f"{S}Foot", 0.5)),
            (f"lowerleg02.{s}", f"lowerleg01.{s}", (f"{S}Leg", f"{S}Foot", 0.5), f"{S}Foot"),
            (f"foot.{s}", f"lowerleg02.{s}", f"{S}Foot", f"{S}ToeBase"),
            (f"toe1-1.{s}", f"foot.{s}", f"{S}ToeBase", f"{S}Toe_End"),
            (f"clavicle.{s}", "spine01", f"{S}Shoulder", (f"{S}Shoulder", f"{S}Arm", 0.6)),
            (f"shoulder01.{s}", f"clavicle.{s}", (f"{S}Shoulder", f"{S}Arm", 0.6), f"{S}Arm"),
            (f"upperarm01.{s}", f"shoulder01.{s}", f"{S}Arm", (f"{S}Arm", f"{S}ForeArm", 0.5)),
            (f"upperarm02.{s}", f"upperarm01.{s}", (f"{S}Arm", f"{S}ForeArm", 0.5), f"{S}ForeArm"),
            (f"lowerarm01.{s}", f"upperarm02.{s}", f"{S}ForeArm", (f"{S}ForeArm", f"{S}Hand", 0.5)),
            (f"lowerarm02.{s}", f"lowerarm01.{s}", (f"{S}ForeArm", f"{S}Hand", 0.5), f"{S}Hand"),
            (f"wrist.{s}", f"lowerarm02.{s}", f"{S}Hand", (f"{S}Hand", f"{S}HandIndex1", 0.4)),
            (f"metacarpal2.{s}", f"wrist.{s}", (f"{S}Hand", f"{S}HandIndex1", 0.4), f"{S}HandIndex1"),
            (f"finger2-1.{s}", f"metacarpal2.{s}", f"{S}HandIndex1", f"{S}HandIndex2"),
            (f"finger2-2.{s}", f"finger2-1.{s}", f"{S}HandIndex2", f"{S}HandIndex3"),
            (f"finger2-3.{s}", f"finger2-2.{s}", f"{S}HandIndex3", f"{S}HandIndexTip")]
    return _order(_chain_bones(spec, P, rng))


def _order(bones):
    """Parents before children (the spec lists them per side)."""
    done, out = set(), []
    pending = list(bones)
    while pending:
        for b in list(pending):
            if b.parent is None or b.parent in done:
                out.append(b)
                done.add(b.name)
                pending.remove(b)
    return out


NO_FINGERS_EYES_NECK = ("Neck", "LeftEye", "RightEye") + tuple(
    f"{S}HandIndex{k}" for S in ("Left", "Right") for k in ("1", "2", "3", "Tip"))


# -- Blender armatures from these lists (bpy imported only here) ------------------------

CMU_UNIT = 0.056444          # metres per CMU BVH unit (CMU FAQ)


def build_armature(name, bones, start, import_transform=None):
    """An armature object with ``bones`` (a character at the origin facing −Y) standing at
    ``start``; ``import_transform`` is the object's own transform as an importer leaves it
    (the bones are written in the object's space, as the importer would)."""
    import bpy
    from mathutils import Matrix, Vector
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.matrix_world = start @ (import_transform or Matrix.Identity(4))
    place = obj.matrix_world.inverted() @ start
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    eb = arm.edit_bones
    for b in bones:
        e = eb.new(b.name)
        e.head = place @ Vector(b.head)
        e.tail = place @ Vector(b.tail)
        e.roll = b.roll
        if b.parent:
            e.parent = eb[b.parent]
            e.use_connect = (e.head - e.parent.tail).length < 1e-6
    bpy.ops.object.mode_set(mode='OBJECT')
    return obj


def mixamo_armature(start, **kw):
    """Mixamo's rig as Blender's FBX importer leaves it: a Y-up armature in centimetres under
    a 90° X rotation and 0.01 scale."""
    from mathutils import Matrix
    return build_armature("mixamo", mixamo_bones(**kw), start,
                          Matrix.Rotation(np.pi / 2, 4, 'X') @ Matrix.Scale(0.01, 4))


def cmu_armature(path, start):
    """A CMU take imported with Blender's own BVH importer (File > Import > BVH), its own
    action unassigned (PLACE bakes on an NLA track under it)."""
    import bpy
    bpy.ops.import_anim.bvh(filepath=path, global_scale=CMU_UNIT)
    obj = bpy.context.object
    obj.animation_data.action = None
    obj.matrix_world = start
    return obj
