"""What the operators and the CLI command do, without the operator machinery.

Contract
--------
* :func:`find_placement(context)` — reads the scene (:mod:`.scene_reader`), runs
  ``core.placement.find_placements`` with the ranking the pipeline uses (the
  paper's simplified action test, the pipeline's body radius and margin, the
  panel's weights) and returns a :class:`PlacementRun`.  Touches nothing in the file.
* :func:`show_preview(context, run)` — puts the ranked candidates (best
  highlighted, the others numbered) and, optionally, the rejected ones (reason and
  detail stored as custom properties ``place_reason`` / ``place_detail``) into the
  collection ``PREVIEW_COLLECTION``, replacing an earlier preview.  No animation
  data is touched.
* :func:`plan_and_bake(context, progress)` — validates the task, plans with
  ``core.pipeline.plan``, moves the result into the armature's space and bakes it
  with :func:`.bake.bake_clip` onto the NLA track ``TRACK_NAME`` (the action is
  named ``PLACE <armature>``; head and eye bones carry the gaze), then sets timeline
  markers ``PLACE <event>`` for the events.  An armature PLACE did not make (a
  user's Mixamo, Rigify, MPFB or BVH rig) gets the demonstration retargeted with the
  panel's bone mapping (:mod:`.retarget`); its report is kept on the action
  (``RETARGET_PROPERTY``).  Everything that can fail runs
  before the first change to the file, so an error (:class:`PlaceError`, one line)
  leaves it as it was.  Re-planning replaces only what an earlier plan baked: the
  track's strips whose actions carry ``PLAN_PROPERTY`` and the markers recorded in
  ``Scene.place.baked_markers``.
* :func:`clear(context)` — removes the preview, the planned tracks and actions on
  the scene's objects and the recorded markers; nothing else.

Library choice (``Scene.place.library_source``): the built-in file, a library file,
or a BVH folder imported once per folder state (file names, sizes, times) and kept
in memory.  Planners are cached by ``core.pipeline.planner_for``.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field, replace

import bpy
import numpy as np

from ..core import quat
from ..core.library import LibraryError, MotionLibrary
from ..core.placement import PlacementError, PlacementOptions, PlacementWeights, find_placements
from ..core.scene import SceneError
from .armature import create_armature
from .bake import BAKED_PROPERTY, bake_clip, check_rig
from .scene_reader import PREVIEW_PROPERTY, SceneReadError, demonstrator_pose, read_scene

__all__ = ["PlaceError", "PlacementRun", "BakeOutcome", "PREVIEW_COLLECTION", "TRACK_NAME",
           "PLAN_PROPERTY", "MARKER_PREFIX", "find_placement", "show_preview", "clear_preview",
           "plan_and_bake", "clear", "planner_for_settings", "add_demonstrator", "validate_task"]

PREVIEW_COLLECTION = "PLACE Preview"
TRACK_NAME = "PLACE Demonstration"
PLAN_PROPERTY = "place_plan"          # on Actions baked by plan_and_bake: the plan summary (JSON)
RETARGET_PROPERTY = "place_retarget"  # on Actions baked onto a user's rig: the retarget report (JSON)
MARKER_PREFIX = "PLACE "
_MATERIALS = {"best": (0.10, 0.85, 0.20, 1.0), "valid": (0.20, 0.45, 0.95, 1.0),
              "rejected": (0.85, 0.15, 0.12, 1.0)}


class PlaceError(Exception):
    """A task that cannot be planned or baked as set up; the message is one line for the user."""


# --------------------------------------------------------------------------- library


_BVH_CACHE: dict = {}


def _folder_state(folder):
    state = []
    for root, _, files in os.walk(folder):
        for f in sorted(files):
            if f.lower().endswith(".bvh"):
                st = os.stat(os.path.join(root, f))
                state.append((os.path.relpath(os.path.join(root, f), folder), st.st_size, st.st_mtime_ns))
    return tuple(sorted(state))


def library_source(settings):
    """What ``core.pipeline.planner_for`` takes: a library path or a MotionLibrary."""
    from ..core.pipeline import BUILTIN_LIBRARY
    src = settings.library_source if settings is not None else 'BUILTIN'
    if src == 'BUILTIN':
        if not os.path.isfile(BUILTIN_LIBRARY):
            raise PlaceError(f"library missing: the built-in library is not at {BUILTIN_LIBRARY}")
        return BUILTIN_LIBRARY
    if src == 'FILE':
        if not settings.library_path:
            raise PlaceError("library missing: choose a library file in the PLACE panel")
        path = os.path.abspath(bpy.path.abspath(settings.library_path))
        if not os.path.isfile(path):
            raise PlaceError(f"library missing: {path} does not exist")
        return path
    folder = os.path.abspath(bpy.path.abspath(settings.bvh_folder)) if settings.bvh_folder else ""
    if not folder or not os.path.isdir(folder):
        raise PlaceError(f"library missing: BVH folder {folder or '(none)'} does not exist")
    key = (folder, _folder_state(folder))
    lib = _BVH_CACHE.get(key)
    if lib is None:
        from ..core.importer import MotionImportError, import_bvh_folder
        try:
            lib = import_bvh_folder(folder).library
        except MotionImportError as exc:
            raise PlaceError(f"library: {exc}") from None
        for k in [k for k in _BVH_CACHE if k[0] == folder]:
            del _BVH_CACHE[k]
        _BVH_CACHE[key] = lib
    return lib


def planner_for_settings(settings):
    from ..core.pipeline import planner_for
    src = library_source(settings)
    try:
        return planner_for(src)
    except (LibraryError, OSError) as exc:
        raise PlaceError(f"library: {exc}") from None
    except (ValueError, KeyError) as exc:     # a library without the categories the planner needs
        name = src if isinstance(src, str) else "imported BVH library"
        raise PlaceError(f"library {name}: not usable for planning ({exc})") from None


# --------------------------------------------------------------------------- task


def validate_task(context, settings):
    """Check what the panel says before any work; raises PlaceError naming what is missing."""
    arm = settings.armature
    if arm is None:
        raise PlaceError("no demonstrator: choose an armature (or Add Demonstrator) in the PLACE panel")
    if arm.type != 'ARMATURE':
        raise PlaceError(f"demonstrator {arm.name!r} is not an armature")
    if context.scene.objects.get(arm.name) is None:
        raise PlaceError(f"demonstrator {arm.name!r} is not in scene {context.scene.name!r}")
    if settings.target is None:
        raise PlaceError("no target: choose the object to point at in the PLACE panel")
    if settings.observer is None:
        raise PlaceError("no observer: choose who watches (an object, camera or empty) in the PLACE panel")
    for role, obj in (("target", settings.target), ("observer", settings.observer)):
        if context.scene.objects.get(obj.name) is None:
            raise PlaceError(f"{role} {obj.name!r} is not in scene {context.scene.name!r}")
        if obj == arm:
            raise PlaceError(f"the {role} cannot be the demonstrator itself")
    if settings.target == settings.observer:
        raise PlaceError("the target and the observer are the same object")


def _read(context, settings):
    try:
        read = read_scene(context, settings)
        return read, read.model()
    except (SceneReadError, SceneError) as exc:
        raise PlaceError(f"scene: {exc}") from None


def _armature_space(clip, armature_obj):
    """The world-space clip expressed in the armature object's space (upright, unscaled only)."""
    _, yaw, m = demonstrator_pose(armature_obj)
    R = m[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-4) and abs(R[2, 2] - 1.0) < 1e-4):
        raise PlaceError(f"demonstrator {armature_obj.name!r} is tilted or scaled: keep it upright "
                         f"at scale 1 (Object > Apply > Rotation & Scale)")
    obj_yaw = math.atan2(R[1, 0], R[0, 0])
    q = quat.from_yaw(-obj_yaw)
    root = quat.rotate(q[None], clip.root_translation - m[:3, 3][None])
    rots = clip.rotations.copy()
    rots[:, 0] = quat.mul(q[None], rots[:, 0])
    return clip.replace(root_translation=root, rotations=rots)


def _pipeline_options(settings, planner):
    from ..core.pipeline import PipelineOptions
    weights = PlacementWeights(visibility=settings.weight_visibility, neck=settings.weight_neck,
                               action=settings.weight_action, path=settings.weight_path)
    opt = PipelineOptions(placement=PlacementOptions(weights=weights))
    if settings.clearance > 0.0:
        margin = settings.clearance - planner.body_radius
        if margin < -1e-9:
            raise PlaceError(f"clearance radius {settings.clearance:.2f} m is smaller than the "
                             f"body's own radius {planner.body_radius:.2f} m")
        opt = replace(opt, nav_margins=(max(margin, 0.0),))
    return opt


# --------------------------------------------------------------------------- placement


@dataclass
class PlacementRun:
    result: object                 # core PlacementResult
    scene: object                  # SceneModel read from Blender
    read: object                   # SceneRead
    body_radius: float
    seconds: float
    messages: list = field(default_factory=list)


def find_placement(context, progress=None) -> PlacementRun:
    settings = context.scene.place
    t0 = time.perf_counter()
    validate_task(context, settings)
    _step(progress, 1)
    planner = planner_for_settings(settings)
    _step(progress, 2)
    read, model = _read(context, settings)
    _step(progress, 3)
    from ..core.pipeline import task_from_dict
    from ..core.navigation import nav_grid_for_scene, reach_from
    try:
        task = task_from_dict(read.data, model)
        action = planner.action_model(task)
    except ValueError as exc:
        raise PlaceError(f"task: {exc}") from None
    from ..core.pipeline import RankingScreen
    popt = _pipeline_options(settings, planner)
    result, radius = None, planner.body_radius
    for margin in popt.nav_margins:
        radius = planner.body_radius + margin
        options = replace(popt.placement, body=replace(popt.placement.body, radius=radius),
                          nav_cell=popt.nav_cell, stop_after=None if settings.exhaustive else 8)
        grid = nav_grid_for_scene(model, radius, popt.nav_cell)
        try:
            result = find_placements(model, RankingScreen(action), grid,
                                     reach_from(grid, model.demonstrator.position), options)
        except PlacementError as exc:
            if "demonstrator start" in str(exc) and margin != popt.nav_margins[-1]:
                continue              # as the pipeline does: a smaller margin may fit
            raise PlaceError(f"placement: {exc}") from None
        if result.ok:
            break
    _step(progress, 4)
    msgs = [f"{name}: {why}" for name, why in read.skipped if not why.startswith(("role", "floor"))]
    return PlacementRun(result, model, read, radius, time.perf_counter() - t0, msgs)


def _step(progress, i):
    if progress is not None:
        progress(i)


def _marker_mesh(name, radius):
    """A disc of the body's radius with an arrow along +X (the heading)."""
    n = 24
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ring = np.c_[radius * np.cos(a), radius * np.sin(a), np.zeros(n)]
    arrow = np.array([[radius * 0.2, -0.06, 0.0], [radius * 1.7, 0.0, 0.0], [radius * 0.2, 0.06, 0.0]])
    verts = np.vstack([[[0.0, 0.0, 0.0]], ring, arrow])
    faces = [(0, 1 + i, 1 + (i + 1) % n) for i in range(n)] + [(n + 1, n + 2, n + 3)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.update()
    mesh[PREVIEW_PROPERTY] = True
    return mesh


def _preview_material(kind):
    name = f"PLACE_preview_{kind}"
    mat = bpy.data.materials.get(name)
    if mat is None:
        mat = bpy.data.materials.new(name)
        mat[PREVIEW_PROPERTY] = True
    mat.diffuse_color = _MATERIALS[kind]
    return mat


def clear_preview(scene) -> int:
    """Remove the preview collection(s) of ``scene`` and their data; returns objects removed."""
    removed = 0
    for coll in [c for c in bpy.data.collections if c.get(PREVIEW_PROPERTY)]:
        if coll.name not in {c.name for c in scene.collection.children_recursive}:
            continue
        for obj in list(coll.objects):
            if obj.get(PREVIEW_PROPERTY):
                data = obj.data
                bpy.data.objects.remove(obj)
                removed += 1
                if data is not None and data.users == 0 and data.get(PREVIEW_PROPERTY):
                    bpy.data.meshes.remove(data)
        if not coll.objects and not coll.children:
            bpy.data.collections.remove(coll)
    for mat in [m for m in bpy.data.materials if m.get(PREVIEW_PROPERTY) and m.users == 0]:
        bpy.data.materials.remove(mat)
    return removed


def show_preview(context, run: PlacementRun, show_rejected=True) -> bpy.types.Collection:
    scene = context.scene
    clear_preview(scene)
    floor = float(run.scene.floor_z) + 0.005
    coll = bpy.data.collections.new(PREVIEW_COLLECTION)
    coll[PREVIEW_PROPERTY] = True
    scene.collection.children.link(coll)
    meshes = {}
    for kind in ("best", "valid", "rejected"):
        mesh = _marker_mesh(f"PLACE_preview_{kind}", run.body_radius)
        mesh.materials.append(_preview_material(kind))
        meshes[kind] = mesh

    def add(name, kind, xy, heading, scale, props):
        obj = bpy.data.objects.new(name, meshes[kind])
        obj[PREVIEW_PROPERTY] = True
        obj.location = (float(xy[0]), float(xy[1]), floor + (0.002 if kind == "best" else 0.0))
        obj.rotation_euler = (0.0, 0.0, float(heading))
        obj.scale = (scale, scale, 1.0)
        obj.color = _MATERIALS[kind]
        obj.hide_select = False
        for k, v in props.items():
            obj[k] = v
        coll.objects.link(obj)
        return obj

    res = run.result
    for rank, c in enumerate(res.candidates):
        kind = "best" if rank == 0 else "valid"
        obj = add("PLACE best" if rank == 0 else f"PLACE candidate {rank + 1:02d}", kind,
                  c.position, c.heading, 1.15 if rank == 0 else 0.8, {
                      "place_rank": rank + 1, "place_cost": c.cost, "place_e_visibility": c.e_vis,
                      "place_e_neck": c.e_neck, "place_e_action": c.e_action,
                      "place_path_length": c.path_length,
                      "place_visibility_observer": c.visibility_observer,
                      "place_visibility_target": c.visibility_target, "place_neck_deg": c.neck_deg,
                      "place_alpha_deg": c.alpha_deg, "place_beta_deg": c.beta_deg,
                      "place_theta_deg": c.theta_deg, "place_phi_deg": c.phi_deg,
                      "place_heading_deg": math.degrees(c.heading)})
        if rank == 0:
            obj.show_name = True
            obj.show_in_front = True
    if show_rejected:
        for i, r in enumerate(res.rejected):
            add(f"PLACE rejected {i + 1:02d} {r.reason}", "rejected", r.position, r.heading, 0.5,
                {"place_reason": r.reason, "place_detail": r.detail,
                 "place_rotation_deg": r.rotation_deg, "place_heading_deg": math.degrees(r.heading)})
    return coll


# --------------------------------------------------------------------------- bake


@dataclass
class BakeOutcome:
    demonstration: object           # core Demonstration
    action: object                  # bpy Action
    track: object
    strip: object
    markers: list                   # (name, frame)
    seconds: dict                   # stage -> seconds
    warning: str = ""
    retarget: object = None         # core RetargetResult when baked onto a user's rig

    def summary(self) -> str:
        step = self.demonstration.steps[0]
        c = step.placement
        ms = self.demonstration.timings_ms.get("total", 0.0)
        return (f"placement ({c.position[0]:.2f}, {c.position[1]:.2f}) m, heading "
                f"{math.degrees(c.heading):.1f}° (rank {step.rank + 1} of {len(step.candidates)}); "
                f"baked frames {self.strip.frame_start:g}–{self.strip.frame_end:g} on track "
                f"{self.track.name!r}; planning {ms:.0f} ms")


def _events(demo, fps, start):
    """Timeline markers (name, frame) for the events of every step."""
    out = []
    many = len(demo.steps) > 1
    for i, s in enumerate(demo.steps):
        tl = s.timeline
        pre = MARKER_PREFIX + (f"{i + 1} " if many else "")
        for key, label in (("departure", "departure"), ("arrival", "arrival"),
                           ("action_start", "action start"), ("stroke", "stroke"),
                           ("stroke_end", "stroke end"), ("action_end", "action end")):
            if key in tl:
                out.append((pre + label, start + int(round(tl[key] * fps))))
        for g in tl.get("gaze", ()):
            out.append((pre + f"gaze {g['kind']}", start + int(round(g["start"] * fps))))
    return out


def _recorded_markers(settings):
    try:
        rec = json.loads(settings.baked_markers or "[]")
        return [(str(n), int(f)) for n, f in rec]
    except (ValueError, TypeError):
        return []


def _remove_recorded_markers(scene) -> int:
    rec = set(_recorded_markers(scene.place))
    n = 0
    for m in [m for m in scene.timeline_markers if (m.name, m.frame) in rec]:
        scene.timeline_markers.remove(m)
        n += 1
    scene.place.baked_markers = "[]"
    return n


def _plan_summary(demo):
    step = demo.steps[0]
    c = step.placement
    clean = lambda v: v if isinstance(v, (str, bool, int)) else float(v)  # noqa: E731
    return json.dumps({
        "ok": demo.ok, "reason": demo.reason,
        "placement": {"position": [float(c.position[0]), float(c.position[1])],
                      "heading_deg": math.degrees(c.heading), "cost": float(c.cost),
                      "rank": step.rank},
        "timeline": {k: v for k, v in step.timeline.items() if isinstance(v, (int, float))},
        "metrics": {k: clean(v) for k, v in demo.metrics.items()},
        "timings_ms": {k: float(v) for k, v in demo.timings_ms.items()},
    })


def plan_and_bake(context, progress=None) -> BakeOutcome:
    scene = context.scene
    settings = scene.place
    t = {"start": time.perf_counter()}
    validate_task(context, settings)
    arm = settings.armature
    _step(progress, 1)
    planner = planner_for_settings(settings)
    mapping = _retarget_mapping(arm, settings)
    if mapping is None:
        try:
            check_rig(arm, planner.skeleton)
        except ValueError as exc:
            raise PlaceError(f"demonstrator: {exc}; use Add Demonstrator for the chosen library") from None
    _step(progress, 2)
    t["library"] = time.perf_counter()
    read, model = _read(context, settings)
    t["read"] = time.perf_counter()
    _step(progress, 3)
    from ..core.pipeline import PlanInputError, task_from_dict
    opt = _pipeline_options(settings, planner)
    try:
        task = task_from_dict(read.data, model)
        demo = planner.plan(model, task, opt)
    except (PlanInputError, PlacementError) as exc:
        raise PlaceError(f"plan: {exc}") from None
    t["plan"] = time.perf_counter()
    if demo.clip is None:
        raise PlaceError(f"no valid placement or motion: {demo.reason}")
    _step(progress, 4)
    fps = scene.render.fps / scene.render.fps_base
    start = int(scene.frame_start)
    markers = _events(demo, fps, start)
    name = f"PLACE {arm.name}"

    res = None
    if mapping is None:
        clip = _armature_space(demo.clip, arm)
        # Nothing above changed the file; from here on it changes.
        action, track, strip = bake_clip(arm, clip, name, track_name=TRACK_NAME, scene=scene,
                                         frame_start=start)
    else:
        # The user's own rig: retargeted (checks run before its bake writes anything).
        from ..core.retarget import RetargetError
        from .retarget import bake_retargeted
        try:
            action, track, strip, res = bake_retargeted(
                arm, demo, planner, model.observer.eye, mapping, name, TRACK_NAME, scene=scene,
                frame_start=start, floor_z=model.floor_z)
        except RetargetError as exc:
            raise PlaceError(f"retarget: {exc}") from None
        action[RETARGET_PROPERTY] = json.dumps(res.report.lines())
    _remove_recorded_markers(scene)
    action[PLAN_PROPERTY] = _plan_summary(demo)
    if action.name != name and bpy.data.actions.get(name) is None:
        action.name = name            # the previous bake held the name until bake_clip removed it
    if strip.name != action.name:
        strip.name = action.name
    for mname, frame in markers:
        scene.timeline_markers.new(mname, frame=frame)
    settings.baked_markers = json.dumps(markers)
    t["bake"] = time.perf_counter()
    _step(progress, 5)
    warning = "" if demo.ok else f"bounds not met: {demo.reason}"
    settings.last_report = (warning + "; " if warning else "") + \
        f"{len(demo.clip)} frames at {demo.clip.fps:g} fps" + \
        (f"; retargeted with mapping {mapping.name}" if mapping is not None else "")
    seconds = {"library": t["library"] - t["start"], "read": t["read"] - t["library"],
               "plan": t["plan"] - t["read"], "bake": t["bake"] - t["plan"],
               "total": t["bake"] - t["start"]}
    return BakeOutcome(demo, action, track, strip, markers, seconds, warning, res)


def _retarget_mapping(arm, settings):
    """None for PLACE's own armature (baked directly), else the bone mapping for the user's rig."""
    from ..core.retarget import RetargetError
    from .retarget import is_own_armature, mapping_from_settings
    if is_own_armature(arm):
        return None
    try:
        return mapping_from_settings(arm, settings)
    except RetargetError as exc:
        raise PlaceError(f"retarget: {exc}") from None


def _is_plan_track(track):
    strips = list(track.strips)
    return bool(strips) and all(s.action is not None and s.action.get(PLAN_PROPERTY) is not None
                                for s in strips)


def clear(context) -> dict:
    """Remove what this extension made in the scene (see the module contract); returns counts."""
    scene = context.scene
    counts = {"preview": clear_preview(scene), "tracks": 0, "actions": 0,
              "markers": _remove_recorded_markers(scene)}
    actions = set()
    for obj in scene.objects:
        adt = obj.animation_data
        if adt is None:
            continue
        for track in [t for t in adt.nla_tracks if _is_plan_track(t)]:
            actions.update(s.action for s in track.strips)
            adt.nla_tracks.remove(track)
            counts["tracks"] += 1
    for act in actions:
        if act.users == 0 and act.get(BAKED_PROPERTY):
            bpy.data.actions.remove(act)
            counts["actions"] += 1
    return counts


# --------------------------------------------------------------------------- demonstrator


def add_demonstrator(context, name="Demonstrator"):
    """The character of the chosen library with a visible body at the 3D cursor, facing −Y."""
    settings = context.scene.place
    if settings.library_source == 'BUILTIN':
        from ..core.humanoid import humanoid_skeleton
        skeleton = humanoid_skeleton()
    else:
        src = library_source(settings)
        if isinstance(src, MotionLibrary):
            skeleton = src.skeleton
        else:
            skeleton = planner_for_settings(settings).skeleton
    if context.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    obj = create_armature(context, skeleton, name, body=True)
    cursor = context.scene.cursor.location
    obj.location = (cursor.x, cursor.y, settings.floor_z)
    settings.armature = obj
    return obj
