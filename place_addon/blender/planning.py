"""What the operators and the CLI command do, without the operator machinery.

Contract
--------
* :func:`find_placement(context, progress=None, cancel=None)` — reads the scene
  (:mod:`.scene_reader`), runs ``core.placement.find_placements`` with the ranking the
  pipeline uses (the paper's simplified action test, the pipeline's body radius and
  margins, the panel's weights) and returns a :class:`PlacementRun`.  Touches nothing
  in the file.
* :func:`show_preview(context, run)` — puts the ranked candidates (best
  highlighted, the others numbered) and, optionally, the rejected ones (reason and
  detail stored as custom properties ``place_reason`` / ``place_detail``) into the
  collection ``PREVIEW_COLLECTION``, replacing an earlier preview.  No animation
  data is touched.
* :func:`plan_and_bake(context, progress=None, cancel=None)` — validates the task,
  plans with ``core.pipeline``, moves the result into the armature's space and bakes
  it with :func:`.bake.bake_clip` onto the NLA track ``TRACK_NAME`` (the action is
  named ``PLACE <armature>``; head and eye bones carry the gaze), then sets timeline
  markers ``PLACE <event>`` for the events.  An armature PLACE did not make (a
  user's Mixamo, Rigify, MPFB or BVH rig) gets the demonstration retargeted with the
  panel's bone mapping (:mod:`.retarget`); its report is kept on the action
  (``RETARGET_PROPERTY``).  With ``Scene.place.gaze_empty`` an Empty
  ``PLACE Gaze <armature>`` is keyed on every frame at the point the eyes fixate (its
  own ``TRACK_NAME`` track, same frames and events).  Re-planning replaces only what
  an earlier plan baked: the tracks whose strips' actions carry ``PLAN_PROPERTY``,
  the gaze empty and the markers recorded in ``Scene.place.baked_markers``.
* Both run as a :class:`PlanJob`: named stages, the last one the only one that
  changes the file.  ``progress(i)`` is called after stage ``i``; ``cancel()``
  (returning True) is asked before every stage and stops the job with
  :class:`PlanCancelled`.  An error (:class:`PlaceError`, one line) or a cancel
  leaves the file as it was.  :class:`JobRunner` drives a job from a timer: the
  stages that touch ``bpy`` in the caller's thread, the others (library loading,
  scene model, planning) in a worker thread, so the interface stays live.  Those
  stages run on one BLAS thread (:mod:`..core.blas_threads`): the planner's matrices are
  tiny and a second OpenBLAS thread only burned CPU.
* :func:`clear(context)` — removes the preview, the planned tracks and actions and
  the gaze empties on the scene's objects, and the recorded markers; nothing else.

Scene models are cached by content (:class:`SceneModelCache`): the same geometry,
roles and task read again give the same ``SceneModel`` object, so the navigation
grids and the action's obstacle spheres the core caches per model are reused by the
next bake; any change to what the reader produces gives a new key.

Library choice (``Scene.place.library_source``): the built-in file, a library file,
or a BVH folder, imported once per folder content (a hash of the files' names and
bytes) and saved as ``bvh-<hash>.npz`` under :func:`library_cache_dir`, which later
sessions reuse.  Planners are cached by ``core.pipeline.planner_for``; loading one also
builds what its first plan would build lazily (``Planner.prepare``) and routes its
navigation grids through :mod:`.grid_cache`.  In an interactive session the operators
module starts :func:`prepare_in_background` when a file is opened, so the first job finds
its planner ready.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import bpy
import numpy as np

from ..core import quat
from ..core.blas_threads import single_blas_thread
from ..core.library import LibraryError
from ..core.pipeline import PlanCancelled  # the user cancelled the job; the file is unchanged
from ..core.placement import PlacementError, PlacementOptions, PlacementWeights, find_placements
from ..core.scene import SceneError, scene_from_dict
from .armature import create_armature
from .bake import BAKED_PROPERTY, bake_clip, bake_locations, check_rig
from .grid_cache import GRIDS, remember_geometry
from .scene_reader import PREVIEW_PROPERTY, SceneReadError, demonstrator_pose, read_scene

__all__ = ["PlaceError", "PlanCancelled", "PlacementRun", "BakeOutcome", "PlanJob", "JobRunner",
           "SceneModelCache", "PREVIEW_COLLECTION", "TRACK_NAME", "PLAN_PROPERTY", "MARKER_PREFIX",
           "GAZE_EMPTY_PROPERTY", "find_placement", "show_preview", "clear_preview",
           "plan_and_bake", "clear", "planner_for_settings", "prepare_in_background",
           "library_source", "library_cache_dir",
           "add_demonstrator", "validate_task"]

PREVIEW_COLLECTION = "PLACE Preview"
TRACK_NAME = "PLACE Demonstration"
PLAN_PROPERTY = "place_plan"          # on Actions baked by plan_and_bake: the plan summary (JSON)
GAZE_EMPTY_PROPERTY = "place_gaze_of"  # on gaze empties: the armature's name
RETARGET_PROPERTY = "place_retarget"  # on Actions baked onto a user's rig: the retarget report (JSON)
MARKER_PREFIX = "PLACE "
_MATERIALS = {"best": (0.10, 0.85, 0.20, 1.0), "valid": (0.20, 0.45, 0.95, 1.0),
              "rejected": (0.85, 0.15, 0.12, 1.0)}


class PlaceError(Exception):
    """A task that cannot be planned or baked as set up; the message is one line for the user."""


# --------------------------------------------------------------------------- library


def _user_folder(name) -> str:
    """The extension's user folder ``name`` (created), where Blender wants an extension's files."""
    parts = __package__.split(".")
    if parts[0] == "bl_ext" and len(parts) >= 3:
        return bpy.utils.extension_path_user(".".join(parts[:3]), path=name, create=True)
    # Run from a source tree: the same place an installed copy would use.
    path = os.path.join(bpy.utils.user_resource('EXTENSIONS'), ".user", "source",
                        "place_demonstrator", name)
    os.makedirs(path, exist_ok=True)
    return path


def library_cache_dir() -> str:
    """Where imported BVH libraries are kept: the extension's user folder ``libraries``."""
    path = _user_folder("libraries")
    if not path:
        raise PlaceError("library: cannot create the extension's user folder for imported libraries")
    return path


def _use_extension_prep_cache():
    """Library preparation is cached (core.prepcache) in the extension's user folder ``cache``,
    not in ``~/.cache``; without a folder it is simply rebuilt each session."""
    from ..core import prepcache
    try:
        prepcache.set_default_dir(_user_folder("cache") or None)
    except OSError:
        prepcache.set_default_dir(None)


def _folder_state(folder):
    state = []
    for root, _, files in os.walk(folder):
        for f in sorted(files):
            if f.lower().endswith(".bvh"):
                st = os.stat(os.path.join(root, f))
                state.append((os.path.relpath(os.path.join(root, f), folder), st.st_size, st.st_mtime_ns))
    return tuple(sorted(state))


_CONTENT_KEYS: dict = {}          # (folder, file states) -> content hash; files are read once


def _folder_content_key(folder):
    state = _folder_state(folder)
    key = _CONTENT_KEYS.get((folder, state))
    if key is None:
        h = hashlib.blake2b(digest_size=16)
        for rel, _, _ in state:          # names (with their sub-folder labels) and bytes
            h.update(rel.replace(os.sep, "/").encode() + b"\0")
            with open(os.path.join(folder, rel), "rb") as fh:
                h.update(hashlib.blake2b(fh.read(), digest_size=16).digest())
        key = _CONTENT_KEYS[(folder, state)] = h.hexdigest()
    return key


def _library_spec(settings):
    """What to load, checked in the main thread: ``("file", path)`` or ``("bvh", folder, path)``."""
    from ..core.pipeline import BUILTIN_LIBRARY
    src = settings.library_source if settings is not None else 'BUILTIN'
    if src == 'BUILTIN':
        if not os.path.isfile(BUILTIN_LIBRARY):
            raise PlaceError(f"library missing: the built-in library is not at {BUILTIN_LIBRARY}")
        return ("file", BUILTIN_LIBRARY)
    if src == 'FILE':
        if not settings.library_path:
            raise PlaceError("library missing: choose a library file in the PLACE panel")
        path = os.path.abspath(bpy.path.abspath(settings.library_path))
        if not os.path.isfile(path):
            raise PlaceError(f"library missing: {path} does not exist")
        return ("file", path)
    folder = os.path.abspath(bpy.path.abspath(settings.bvh_folder)) if settings.bvh_folder else ""
    if not folder or not os.path.isdir(folder):
        raise PlaceError(f"library missing: BVH folder {folder or '(none)'} does not exist")
    try:
        key = _folder_content_key(folder)
    except OSError as exc:
        raise PlaceError(f"library: BVH folder {folder}: {exc.strerror or exc}") from None
    return ("bvh", folder, os.path.join(library_cache_dir(), f"bvh-{key}.npz"))


def _library_path(spec) -> str:
    """The library file of ``spec``; a BVH folder is imported and saved on first use (no bpy)."""
    if spec[0] == "file":
        return spec[1]
    _, folder, path = spec
    if os.path.isfile(path):
        return path
    from ..core.importer import MotionImportError, import_bvh_folder
    from ..core.library import save_library
    try:
        lib = import_bvh_folder(folder).library
    except MotionImportError as exc:
        raise PlaceError(f"library: {exc}") from None
    try:
        save_library(lib, path)            # atomic: an interrupted save leaves no file
    except OSError as exc:
        raise PlaceError(f"library: cannot save the imported library to {path}: "
                         f"{exc.strerror or exc}") from None
    return path


def library_source(settings) -> str:
    """The library file ``core.pipeline.planner_for`` takes for the panel's choice."""
    return _library_path(_library_spec(settings))


def _planner(path):
    from ..core.pipeline import planner_for
    _use_extension_prep_cache()
    try:
        planner = planner_for(path)
    except (LibraryError, OSError) as exc:
        raise PlaceError(f"library: {exc}") from None
    except (ValueError, KeyError) as exc:     # a library without the categories the planner needs
        raise PlaceError(f"library {path}: not usable for planning ({exc})") from None
    planner.grid_builder = GRIDS.grid     # grids by content, kept across bakes and sessions
    # The walk's tables and the action clusters, built with the library rather than inside
    # the session's first plan (kept on the planner: a no-op after the first call).
    planner.prepare()
    return planner


def planner_for_settings(settings):
    return _planner(library_source(settings))


def prepare_in_background(settings):
    """Start loading the planner of ``settings``' library (the built-in one or a library file;
    a BVH folder is imported only when a job asks) in a worker thread, so that an interactive
    session's first Find Placement or Plan and Bake does not wait for it; returns the thread,
    or None when there is nothing to load.  A library that cannot be loaded is left for the
    job to report."""
    try:
        spec = _library_spec(settings)
    except PlaceError:
        return None
    if spec[0] != "file":
        return None
    thread = threading.Thread(target=_prepare_quietly, args=(spec[1],), name="PLACE preparing",
                              daemon=True)
    thread.start()
    return thread


def _prepare_quietly(path):
    try:
        with _WORKER_LOCK, single_blas_thread():
            _planner(path)
    except PlaceError:
        pass


# --------------------------------------------------------------------------- scene models


class SceneModelCache:
    """SceneModels by the content of the read (see the module contract).

    A model is immutable, so handing the same object out again is safe; the core keeps
    its navigation grids and obstacle spheres per model object.  With the same geometry
    and another task (the observer moved) the new model shares the old one's BVHs.

    Eight models: a batch (or a user) alternating between a few targets and observers of
    one scene finds them all again instead of rebuilding grids and spheres per job (the
    living room's cost ~3 MB a model).
    """

    def __init__(self, size=8):
        self.size = size
        self._models = OrderedDict()      # (geometry key, task key) -> SceneModel
        self.hits = self.misses = 0

    def model(self, read):
        geometry, task = read.fingerprint()
        key = (geometry, task)
        model = self._models.get(key)
        if model is not None:
            self._models.move_to_end(key)
            self.hits += 1
            return model
        self.misses += 1
        base = next((m for (g, _), m in reversed(self._models.items()) if g == geometry), None)
        if base is None:
            model = read.model()
        else:                              # validate the task fields alone, keep the geometry
            fields = {k: v for k, v in read.data.items() if k != "objects"}
            t = scene_from_dict({**fields, "objects": []})
            model = base.with_task(target=t.target, observer=t.observer, observers=t.observers,
                                   demonstrator=t.demonstrator, action=t.action)
        remember_geometry(model, geometry)
        self._models[key] = model
        while len(self._models) > self.size:
            self._models.popitem(last=False)
        return model

    def __len__(self):
        return len(self._models)

    def clear(self):
        self._models.clear()


SCENE_MODELS = SceneModelCache()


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
    seen = {settings.observer.name}
    for i, item in enumerate(settings.observers, start=2):
        obj = item.object
        if obj is None:
            raise PlaceError(f"observer {i} is empty: choose who watches or remove it from More Observers")
        if context.scene.objects.get(obj.name) is None:
            raise PlaceError(f"observer {obj.name!r} is not in scene {context.scene.name!r}")
        if obj == arm or obj == settings.target:
            raise PlaceError(f"observer {obj.name!r} cannot be the {'demonstrator' if obj == arm else 'target'}")
        if obj.name in seen:
            raise PlaceError(f"observer {obj.name!r} is listed twice")
        seen.add(obj.name)


def _read(context, settings):
    try:
        return read_scene(context, settings)
    except (SceneReadError, SceneError) as exc:
        raise PlaceError(f"scene: {exc}") from None


def _upright_matrix(armature_obj):
    """The armature's world matrix, refused unless upright and unscaled (the clip is rigid)."""
    try:
        _, _, m = demonstrator_pose(armature_obj)
    except SceneReadError as exc:
        raise PlaceError(f"scene: {exc}") from None
    R = m[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-4) and abs(R[2, 2] - 1.0) < 1e-4):
        raise PlaceError(f"demonstrator {armature_obj.name!r} is tilted or scaled: keep it upright "
                         f"at scale 1 (Object > Apply > Rotation & Scale)")
    return m


def _armature_space(clip, m):
    """The world-space clip expressed in the space of an armature with world matrix ``m``."""
    q = quat.from_yaw(-math.atan2(m[1, 0], m[0, 0]))
    root = quat.rotate(q[None], clip.root_translation - m[:3, 3][None])
    rots = clip.rotations.copy()
    rots[:, 0] = quat.mul(q[None], rots[:, 0])
    return clip.replace(root_translation=root, rotations=rots)


def _pipeline_options(settings, planner):
    from ..core.pipeline import PipelineOptions
    weights = PlacementWeights(visibility=settings.weight_visibility, neck=settings.weight_neck,
                               action=settings.weight_action, path=settings.weight_path)
    opt = PipelineOptions(placement=PlacementOptions(weights=weights, urgency=settings.urgency))
    extra = settings.clearance - planner.body_radius
    if extra < -1e-9:
        raise PlaceError(f"clearance radius {settings.clearance:.2f} m is smaller than the "
                         f"body's own radius {planner.body_radius:.2f} m")
    # The clearance radius is the body's footprint; the pipeline's tracking margins come on top
    # of it, exactly as on the JSON route (without them the path hugs walls and the swinging
    # arms touch them in a narrow passage).
    return replace(opt, nav_margins=tuple(max(extra, 0.0) + m for m in opt.nav_margins))


# --------------------------------------------------------------------------- jobs

_WORKER_LOCK = threading.Lock()      # one job's planning stage at a time (shared core caches)


class PlanJob:
    """Find Placement (``bake=False``) or Plan and Bake as stages (see the module contract).

    Between stages the job holds names and plain data, never ``bpy`` references: while a
    :class:`JobRunner` waits for the worker, the user may undo or delete objects.  With
    ``verify_unchanged`` the bake stage reads the scene again and refuses to write when
    anything the plan depends on changed meanwhile.
    """

    def __init__(self, bake=True, verify_unchanged=False):
        self.bake = bake
        self.verify_unchanged = verify_unchanged
        self.cancel_requested = False
        self.index = 0
        self.result = None
        self.seconds = {}
        # Plain functions, not bound methods: a bound method refers back to the job, and that
        # cycle kept every finished job (its scene read, model, grids and clips) alive until a
        # full garbage collection, which Blender's many long-lived objects make rare.
        cls = PlanJob
        self.stages = [("Checking the task", cls._check, True),
                       ("Loading the motion library", cls._load_library, False),
                       ("Reading the scene", cls._read_scene, True),
                       ("Preparing the scene model", cls._prepare_model, False)]
        if bake:
            self.stages += [("Planning the demonstration", cls._plan, False),
                            ("Baking", cls._bake, True)]
        else:
            self.stages += [("Searching placements", cls._search, False)]

    # ------------------------------------------------------------------ driving
    @property
    def done(self) -> bool:
        return self.index >= len(self.stages)

    @property
    def label(self) -> str:
        return self.stages[min(self.index, len(self.stages) - 1)][0]

    @property
    def touches_bpy(self) -> bool:
        return self.stages[self.index][2]

    def cancel(self):
        self.cancel_requested = True

    def run_stage(self, context):
        """Run the next stage (``context`` for the stages that touch bpy, else unused)."""
        if self.cancel_requested:
            raise PlanCancelled(f"cancelled before: {self.label}")
        label, fn, main = self.stages[self.index]
        t0 = time.perf_counter()
        if main:
            fn(self, context)
        else:
            with _WORKER_LOCK, single_blas_thread():
                fn(self)
        self.seconds[label] = time.perf_counter() - t0
        self.index += 1

    def run(self, context, progress=None, cancel=None):
        """All remaining stages in this thread; ``cancel()`` is asked before each."""
        while not self.done:
            if cancel is not None and cancel():
                self.cancel()
            self.run_stage(context)
            _step(progress, self.index)
        return self.result

    # ------------------------------------------------------------------ stages
    def _armature(self, context):
        arm = context.scene.place.armature
        if context.scene.name != self.scene_name or arm is None or arm.name != self.arm_name:
            raise PlaceError("the scene or its demonstrator changed while planning; plan again")
        return arm

    def _check(self, context):
        settings = context.scene.place
        validate_task(context, settings)
        self.scene_name, self.arm_name = context.scene.name, settings.armature.name
        self.library = _library_spec(settings)

    def _load_library(self):
        self.planner = _planner(_library_path(self.library))

    def _read_scene(self, context):
        settings = context.scene.place
        arm = self._armature(context)
        if self.bake:
            self.mapping = _retarget_mapping(arm, settings)
            if self.mapping is None:
                try:
                    check_rig(arm, self.planner.skeleton)
                except ValueError as exc:
                    raise PlaceError(f"demonstrator: {exc}; use Add Demonstrator for the chosen "
                                     f"library") from None
            # Our own rig takes the clip rigidly; a user's rig is retargeted in its own frame.
            self.arm_matrix = _upright_matrix(arm) if self.mapping is None else None
            self.fps = context.scene.render.fps / context.scene.render.fps_base
            self.frame_start = int(context.scene.frame_start)
            self.gaze_empty = bool(settings.gaze_empty)
        self.exhaustive = bool(settings.exhaustive)
        self.options = _pipeline_options(settings, self.planner)
        self.read = _read(context, settings)

    def _prepare_model(self):
        from ..core.pipeline import task_from_dict
        try:
            self.model = SCENE_MODELS.model(self.read)
            self.task = task_from_dict(self.read.data, self.model)
            self.action = self.planner.action_model(self.task)
        except ValueError as exc:          # SceneError and PlanInputError are ValueErrors
            raise PlaceError(f"task: {exc}") from None

    def _search(self):
        from ..core.navigation import reach_from
        from ..core.pipeline import RankingScreen
        t0 = time.perf_counter()
        popt, planner, model = self.options, self.planner, self.model
        result, radius = None, planner.body_radius
        for margin in popt.nav_margins:
            radius = planner.body_radius + margin
            options = replace(popt.placement, body=replace(popt.placement.body, radius=radius),
                              nav_cell=popt.nav_cell, stop_after=None if self.exhaustive else 8)
            grid = GRIDS.grid(model, radius, popt.nav_cell)
            try:
                result = find_placements(model, RankingScreen(self.action), grid,
                                         reach_from(grid, model.demonstrator.position), options)
            except PlacementError as exc:
                if "demonstrator start" in str(exc) and margin != popt.nav_margins[-1]:
                    continue              # as the pipeline does: a smaller margin may fit
                raise PlaceError(f"placement: {exc}") from None
            if result.ok:
                break
        msgs = [f"{name}: {why}" for name, why in self.read.skipped
                if not why.startswith(("role", "floor"))]
        self.result = PlacementRun(result, model, self.read, radius, time.perf_counter() - t0, msgs)

    def _plan(self):
        from ..core.pipeline import PlanInputError
        try:
            demo = self.planner.plan(self.model, self.task, self.options, checkpoint=self._checkpoint)
        except (PlanInputError, PlacementError) as exc:
            raise PlaceError(f"plan: {exc}") from None
        if demo.clip is None:
            raise PlaceError(f"no valid placement or motion: {demo.reason}")
        clip = demo.clip if abs(demo.clip.fps - self.fps) < 1e-9 else demo.clip.resample(self.fps)
        self.demo = demo
        # A user's rig is retargeted in the bake stage: that reads the rig's bones.
        self.clip = _armature_space(clip, self.arm_matrix) if self.mapping is None else clip
        self.markers = _events(demo, self.fps, self.frame_start)
        self.gaze_points = _gaze_points(self.planner, demo, self.model, self.options,
                                        clip.n_frames, self.fps) if self.gaze_empty else None

    def _checkpoint(self, stage):
        """Asked by the planner between its stages: a cancel stops the worker there."""
        if self.cancel_requested:
            raise PlanCancelled(f"cancelled while planning ({stage})")

    def _bake(self, context):
        scene = context.scene
        settings = scene.place
        arm = self._armature(context)
        if self.verify_unchanged:
            validate_task(context, settings)
            if _read(context, settings).fingerprint() != self.read.fingerprint():
                raise PlaceError("the scene changed while planning; plan again")
        demo, name = self.demo, f"PLACE {arm.name}"
        retargeted = None
        if self.mapping is None:
            # Nothing before this stage changed the file; from here on it changes.
            action, track, strip = bake_clip(arm, self.clip, name, track_name=TRACK_NAME,
                                             scene=scene, frame_start=self.frame_start)
        else:
            # The user's own rig: retargeted (its checks run before its bake writes anything).
            from ..core.retarget import RetargetError
            from .retarget import bake_retargeted
            try:
                action, track, strip, retargeted = bake_retargeted(
                    arm, demo, self.planner, [o.eye for o in self.model.observer_group], self.mapping, name,
                    TRACK_NAME, scene=scene, frame_start=self.frame_start,
                    floor_z=self.model.floor_z)
            except RetargetError as exc:
                raise PlaceError(f"retarget: {exc}") from None
            action[RETARGET_PROPERTY] = json.dumps(retargeted.report.lines())
        _remove_recorded_markers(scene)
        action[PLAN_PROPERTY] = _plan_summary(demo)
        if action.name != name and bpy.data.actions.get(name) is None:
            action.name = name            # the previous bake held the name until bake_clip removed it
        if strip.name != action.name:
            strip.name = action.name
        empty = _bake_gaze_empty(scene, arm, self.gaze_points, self.frame_start, demo)
        for mname, frame in self.markers:
            scene.timeline_markers.new(mname, frame=frame)
        settings.baked_markers = json.dumps(self.markers)
        warning = "" if demo.ok else f"bounds not met: {demo.reason}"
        settings.last_report = (warning + "; " if warning else "") + \
            f"{self.clip.n_frames} frames at {self.fps:g} fps" + \
            (f"; retargeted with mapping {self.mapping.name}" if self.mapping is not None else "")
        st = self.seconds
        seconds = {"library": st["Checking the task"] + st["Loading the motion library"],
                   "read": st["Reading the scene"] + st["Preparing the scene model"],
                   "plan": st["Planning the demonstration"]}
        self.result = BakeOutcome(demo, action, track, strip, self.markers, seconds, warning, empty,
                                  retargeted)


class JobRunner:
    """Drives a :class:`PlanJob` from a timer, one stage per :meth:`tick`.

    Stages that touch ``bpy`` run in the calling (main) thread; the others in a worker
    thread, so the caller returns at once and sees Esc.  A cancel takes effect at the
    next tick; a planning call already in flight stops at the planner's next checkpoint
    (between its stages) and its partial work is dropped; nothing is written.
    """

    def __init__(self, job: PlanJob):
        self.job = job
        self._thread = None
        self._error = None

    def tick(self, context) -> bool:
        """Advance the job; True while work remains.  Raises what the job raises."""
        job = self.job
        if self._thread is not None:
            if self._thread.is_alive():
                return True
            self._thread = None
            if self._error is not None:
                err, self._error = self._error, None
                raise err
        if job.cancel_requested:
            raise PlanCancelled(f"cancelled before: {job.label}")
        if job.done:
            return False
        if job.touches_bpy:
            job.run_stage(context)
            return not job.done
        self._thread = threading.Thread(target=self._work, name="PLACE planning", daemon=True)
        self._thread.start()
        return True

    def _work(self):
        try:
            self.job.run_stage(None)
        except BaseException as exc:       # handed to the main thread by the next tick
            self._error = exc

    def cancel(self):
        self.job.cancel()

    def wait(self, timeout=None):
        """Join the worker thread (tests and shutdown)."""
        if self._thread is not None:
            self._thread.join(timeout)


# --------------------------------------------------------------------------- placement


@dataclass
class PlacementRun:
    result: object                 # core PlacementResult
    scene: object                  # SceneModel read from Blender
    read: object                   # SceneRead
    body_radius: float
    seconds: float
    messages: list = field(default_factory=list)


def find_placement(context, progress=None, cancel=None) -> PlacementRun:
    return PlanJob(bake=False).run(context, progress, cancel)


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
    gaze_empty: object = None       # bpy Object, when baked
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
            # With several observers each observer event names whom the eyes address.
            who = f" {g['observer']}" if "observer" in g and "observers" in s.metrics else ""
            out.append((pre + f"gaze {g['kind']}{who}", start + int(round(g["start"] * fps))))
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


def _summary_value(v):
    """JSON value of a metric; nested metrics too (per-leg lists, stroke timing, moving-target
    re-plans).  Module level: a recursive closure would be a reference cycle per bake."""
    if isinstance(v, dict):
        return {k: _summary_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_summary_value(x) for x in v]
    return v if isinstance(v, (str, bool, int)) else float(v)


def _plan_summary(demo):
    step = demo.steps[0]
    c = step.placement
    clean = _summary_value
    return json.dumps({
        "ok": demo.ok, "reason": demo.reason,
        "placement": {"position": [float(c.position[0]), float(c.position[1])],
                      "heading_deg": math.degrees(c.heading), "cost": float(c.cost),
                      "rank": step.rank},
        "timeline": {k: v for k, v in step.timeline.items() if isinstance(v, (int, float))},
        "metrics": {k: clean(v) for k, v in demo.metrics.items()},
        "timings_ms": {k: float(v) for k, v in demo.timings_ms.items()},
    })


def plan_and_bake(context, progress=None, cancel=None) -> BakeOutcome:
    job = PlanJob(bake=True)
    out = job.run(context, progress, cancel)
    out.seconds["bake"] = job.seconds["Baking"]
    out.seconds["total"] = sum(job.seconds.values())
    return out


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


def _gaze_points(planner, demo, model, options, n_frames, fps):
    """World point the eyes fixate, per frame at ``fps``: the gaze stage's own eye points,
    recomputed from each leg's motion before gaze (the eye points do not depend on the head
    limit the pipeline also passes)."""
    from ..core.gaze import apply_gaze
    pts = np.empty((demo.clip.n_frames, 3))
    for step in demo.steps:
        co = step.coordinated
        got = apply_gaze(co.clip, step.gaze_plan, step.target.position,
                         np.array([o.eye for o in model.observer_group]),
                         planner.roles, planner.forward, walk_end=co.locomotion_end,
                         floor_z=model.floor_z, options=options.gaze).gaze_points
        n = min(len(got), len(pts) - step.first_frame)
        pts[step.first_frame:step.first_frame + n] = got[:n]
    src = np.arange(len(pts)) / demo.clip.fps
    dst = np.arange(n_frames) / fps
    return np.stack([np.interp(dst, src, pts[:, i]) for i in range(3)], axis=-1)


def _gaze_empties(scene, arm_name=None):
    return [o for o in scene.objects if o.get(GAZE_EMPTY_PROPERTY) is not None
            and (arm_name is None or o[GAZE_EMPTY_PROPERTY] == arm_name)]


def _remove_gaze_empty(obj) -> list:
    """Delete one of our gaze empties; returns the actions its tracks held."""
    actions = []
    if obj.animation_data is not None:
        actions = [s.action for t in obj.animation_data.nla_tracks for s in t.strips if s.action]
    bpy.data.objects.remove(obj)
    return actions


def _remove_unused_baked(actions):
    n = 0
    for act in set(actions):
        if act.users == 0 and act.get(BAKED_PROPERTY):
            bpy.data.actions.remove(act)
            n += 1
    return n


def _bake_gaze_empty(scene, arm, points, frame_start, demo):
    """The gaze empty of ``arm`` keyed at ``points`` (world), or none when ``points`` is None.
    An earlier plan's empty is reused (constraints aimed at it keep working) or removed."""
    old = _gaze_empties(scene, arm.name)
    if points is None:
        _remove_unused_baked([a for o in old for a in _remove_gaze_empty(o)])
        return None
    if old:
        empty = old[0]
    else:
        empty = bpy.data.objects.new(f"PLACE Gaze {arm.name}", None)
        empty.empty_display_type = 'SPHERE'
        empty.empty_display_size = 0.04
        empty[GAZE_EMPTY_PROPERTY] = arm.name
        (arm.users_collection[0] if arm.users_collection else scene.collection).objects.link(empty)
    action, _, _ = bake_locations(empty, points, f"PLACE Gaze {arm.name}", track_name=TRACK_NAME,
                                  frame_start=frame_start)
    action[PLAN_PROPERTY] = json.dumps({"gaze_of": arm.name, "ok": demo.ok})
    return empty


def _is_plan_track(track):
    strips = list(track.strips)
    return bool(strips) and all(s.action is not None and s.action.get(PLAN_PROPERTY) is not None
                                for s in strips)


def clear(context) -> dict:
    """Remove what this extension made in the scene (see the module contract); returns counts."""
    scene = context.scene
    counts = {"preview": clear_preview(scene), "tracks": 0, "actions": 0,
              "markers": _remove_recorded_markers(scene), "empties": 0}
    actions = []
    for obj in _gaze_empties(scene):
        actions += _remove_gaze_empty(obj)
        counts["empties"] += 1
    for obj in scene.objects:
        adt = obj.animation_data
        if adt is None:
            continue
        for track in [t for t in adt.nla_tracks if _is_plan_track(t)]:
            actions += [s.action for s in track.strips]
            adt.nla_tracks.remove(track)
            counts["tracks"] += 1
    counts["actions"] = _remove_unused_baked(actions)
    return counts


# --------------------------------------------------------------------------- demonstrator


def add_demonstrator(context, name="Demonstrator"):
    """The character of the chosen library with a visible body at the 3D cursor, facing −Y."""
    settings = context.scene.place
    if settings.library_source == 'BUILTIN':
        from ..core.humanoid import humanoid_skeleton
        skeleton = humanoid_skeleton()
    else:
        skeleton = planner_for_settings(settings).skeleton
    if context.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    obj = create_armature(context, skeleton, name, body=True)
    cursor = context.scene.cursor.location
    obj.location = (cursor.x, cursor.y, settings.floor_z)
    settings.armature = obj
    return obj
