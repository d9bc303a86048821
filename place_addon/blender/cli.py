"""Headless command: ``blender -b scene.blend -c place --target NAME --observer NAME ...``.

Contract
--------
``run(argv) -> int`` is registered with ``bpy.utils.register_cli_command`` under
``COMMAND``.  One job: ``--target`` and ``--observer`` (object names), optional
``--armature`` (default: the one set in the PLACE panel, else the only armature
in the scene), ``--library FILE`` or ``--bvh-folder DIR`` (default: the panel's
choice), ``--output OUT.blend`` (default: ``<file>_place.blend`` beside the opened
file), ``--preview SHEET.png`` (a Workbench contact sheet of the baked motion),
``--more-observers "NAME[:IMPORTANCE],..."`` (the panel's More Observers; the main
``--observer`` keeps the panel's importance), ``--urgency U`` (0 comfort … 1 emergency),
``--stroke-marker NAME`` (the stroke lands on that timeline marker) and
``--follow-animation`` (the animated target/observer is followed, re-planning while walking);
without them a job uses the file's own settings.
Batch: ``--jobs JOBS.json``, a JSON list of objects with the same keys
(``target``, ``observer``, ``armature``, ``library``, ``bvh_folder``, ``output``,
``preview``, ``more_observers``, ``urgency``, ``stroke_marker``, ``follow_animation``),
run in order in the same session, each starting from the file's own panel
settings; a job without ``output`` is saved by the next job that has one, or at
the end to ``--output``.

Each job prints one line (placement, frames, timings) on stdout.  Exit status:
0 every job baked within the planner's bounds; 1 a job failed (not baked) or was
baked outside the bounds (still saved); 2 bad arguments (unknown option, missing
object, unreadable jobs file).  Every failure is one line on stderr, never a
traceback for bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

import bpy
import numpy as np

__all__ = ["COMMAND", "run", "register", "unregister"]

COMMAND = "place"
_handle = None


class _ArgError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):             # argparse would print usage and exit(2)
        raise _ArgError(message)


def _parser():
    p = _Parser(prog=f"blender -b FILE.blend -c {COMMAND}", add_help=True,
                description="Plan and bake PLACE demonstrations, then save the file.")
    p.add_argument("--target", help="name of the object to point at")
    p.add_argument("--observer", help="name of the observer object")
    p.add_argument("--armature", help="name of the demonstrator armature")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--library", help="motion library file (.npz); default: the panel's choice")
    g.add_argument("--bvh-folder", dest="bvh_folder", help="folder of BVH takes to import as library")
    p.add_argument("--output", help="where to save the .blend (default: <file>_place.blend)")
    p.add_argument("--preview", help="write a contact sheet (.png) of the baked motion")
    p.add_argument("--more-observers", dest="more_observers", metavar="NAME[:IMPORTANCE],...",
                   help="further observers (object names, optionally with an importance, default 1)")
    p.add_argument("--urgency", type=float, metavar="U",
                   help="0 = comfort … 1 = emergency: trade comfort for a shorter walk")
    p.add_argument("--stroke-marker", dest="stroke_marker",
                   help="timeline marker the stroke lands on (e.g. a word of a speech track)")
    p.add_argument("--follow-animation", dest="follow_animation", action="store_true", default=None,
                   help="sample the animated target/observer and re-plan while walking")
    p.add_argument("--jobs", help="JSON list of jobs with the keys above")
    return p


_JOB_KEYS = {"target", "observer", "armature", "library", "bvh_folder", "output", "preview",
             "more_observers", "urgency", "stroke_marker", "follow_animation"}


def _observer_list(text, where):
    """``[(name, importance)]`` of a ``NAME[:IMPORTANCE],...`` value."""
    if not isinstance(text, str) or not text.strip():
        raise _ArgError(f"{where}: expected \"NAME[:IMPORTANCE],...\"")
    out = []
    for part in text.split(","):
        name, sep, weight = part.strip().rpartition(":") if ":" in part else (part.strip(), "", "")
        try:
            importance = float(weight) if sep else 1.0
        except ValueError:
            raise _ArgError(f"{where}: {part.strip()!r}: importance {weight!r} is not a number") from None
        if not name or not (math.isfinite(importance) and importance > 0.0):
            raise _ArgError(f"{where}: {part.strip()!r}: expected NAME or NAME:IMPORTANCE (> 0)")
        out.append((name, importance))
    return out


def _check_context_keys(job, name_of):
    """Check a job's ``more_observers`` and ``urgency``; ``name_of(key)`` names them in errors."""
    if job.get("more_observers") is not None:
        _observer_list(job["more_observers"], name_of("more_observers"))
    u = job.get("urgency")
    if u is not None and (isinstance(u, bool) or not isinstance(u, (int, float)) or not math.isfinite(u)
                          or not 0.0 <= u <= 1.0):
        raise _ArgError(f"{name_of('urgency')}: expected a number from 0 (comfort) to 1 (emergency), got {u!r}")


def _jobs(args):
    if args.jobs is None:
        if not args.target or not args.observer:
            raise _ArgError("--target and --observer are required (or --jobs FILE)")
        job = {k: getattr(args, k) for k in _JOB_KEYS - {"output"} if getattr(args, k) is not None}
        _check_context_keys(job, lambda key: "--" + key.replace("_", "-"))
        return [job]
    try:
        with open(args.jobs, encoding="utf-8") as fh:
            jobs = json.load(fh)
    except OSError as exc:
        raise _ArgError(f"--jobs {args.jobs}: cannot read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise _ArgError(f"--jobs {args.jobs}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    if not isinstance(jobs, list) or not jobs:
        raise _ArgError(f"--jobs {args.jobs}: expected a non-empty JSON list of jobs")
    for i, job in enumerate(jobs):
        if not isinstance(job, dict):
            raise _ArgError(f"--jobs {args.jobs}: job {i + 1}: expected an object")
        unknown = set(job) - _JOB_KEYS
        if unknown:
            raise _ArgError(f"--jobs {args.jobs}: job {i + 1}: unknown key {sorted(unknown)[0]!r}")
        if "follow_animation" in job and not isinstance(job["follow_animation"], bool):
            raise _ArgError(f"--jobs {args.jobs}: job {i + 1}: 'follow_animation' must be true or false")
        if "stroke_marker" in job and not isinstance(job["stroke_marker"], str):
            raise _ArgError(f"--jobs {args.jobs}: job {i + 1}: 'stroke_marker' must be a marker name")
        for key in ("target", "observer"):
            if not isinstance(job.get(key), str):
                raise _ArgError(f"--jobs {args.jobs}: job {i + 1}: {key!r} must be an object name")
        if job.get("library") and job.get("bvh_folder"):
            raise _ArgError(f"--jobs {args.jobs}: job {i + 1}: give 'library' or 'bvh_folder', not both")
        _check_context_keys(job, lambda key: f"--jobs {args.jobs}: job {i + 1}: {key!r}")
    return jobs


def _object(scene, name, what):
    obj = scene.objects.get(name)
    if obj is None:
        raise _ArgError(f"{what} {name!r}: no such object in scene {scene.name!r}")
    return obj


_BASE_KEYS = ("armature", "library_source", "library_path", "bvh_folder", "urgency",
              "stroke_marker", "follow_animation")


def _base_settings(s):
    base = {k: getattr(s, k) for k in _BASE_KEYS}
    base["observers"] = [(i.object, i.importance, i.use_eye_offset, tuple(i.eye_offset)) for i in s.observers]
    return base


def _configure(context, job, base):
    scene = context.scene
    s = scene.place
    for key in _BASE_KEYS:            # every job starts from the file's own panel settings
        setattr(s, key, base[key])
    s.target = _object(scene, job["target"], "--target")
    s.observer = _object(scene, job["observer"], "--observer")
    if job.get("urgency") is not None:
        s.urgency = float(job["urgency"])
    if job.get("more_observers") is not None:
        more = [(_object(scene, name, "--more-observers"), w, False, (0.0, 0.0, 1.6))
                for name, w in _observer_list(job["more_observers"], "--more-observers")]
    else:
        more = base["observers"]
    s.observers.clear()
    for obj, importance, use_eye, offset in more:
        item = s.observers.add()
        item.object, item.importance, item.use_eye_offset, item.eye_offset = obj, importance, use_eye, offset
    if job.get("armature"):
        arm = _object(scene, job["armature"], "--armature")
        if arm.type != 'ARMATURE':
            raise _ArgError(f"--armature {arm.name!r}: not an armature")
        s.armature = arm
    elif s.armature is None or scene.objects.get(s.armature.name) is None:
        arms = [o for o in scene.objects if o.type == 'ARMATURE']
        if len(arms) != 1:
            raise _ArgError(f"--armature: required, the scene has {len(arms)} armatures")
        s.armature = arms[0]
    if job.get("stroke_marker"):
        if scene.timeline_markers.get(job["stroke_marker"]) is None:
            raise _ArgError(f"--stroke-marker {job['stroke_marker']!r}: no timeline marker of that name")
        s.stroke_marker = job["stroke_marker"]
    if job.get("follow_animation") is not None:
        s.follow_animation = job["follow_animation"]
    if job.get("library"):
        s.library_source, s.library_path = 'FILE', os.path.abspath(job["library"])
    elif job.get("bvh_folder"):
        s.library_source, s.bvh_folder = 'BVH', os.path.abspath(job["bvh_folder"])


def _default_output():
    path = bpy.data.filepath
    if not path:
        raise _ArgError("--output: required when no .blend file is open")
    stem, _ = os.path.splitext(path)
    return stem + "_place.blend"


def _save(path):
    path = os.path.abspath(path)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    return path


def _preview(context, outcome, path):
    from .render import render_contact_sheet
    strip = outcome.strip
    frames = sorted({int(round(f)) for f in np.linspace(strip.frame_start, strip.frame_end, 8)})
    path = os.path.abspath(path)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    # From the front and 75 degrees up: at 60 degrees the dividing wall of the narrow passage
    # hid the character walking behind it; this steep, walls (2.5 m) hide at most ~0.7 m behind them.
    view = (0.0, -math.cos(math.radians(75.0)), math.sin(math.radians(75.0)))
    return render_contact_sheet(context.scene.place.armature, frames, path, scene=context.scene,
                                view=view, floor_z=context.scene.place.floor_z, columns=4)


def run(argv) -> int:
    """The registered command (see the module contract)."""
    from .planning import PlaceError, plan_and_bake
    try:
        args = _parser().parse_args(list(argv))
        jobs = _jobs(args)
        final_output = args.output
        if final_output is None and not jobs[-1].get("output"):
            final_output = _default_output()
    except _ArgError as exc:
        print(f"place: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:            # --help
        return int(exc.code or 0)
    status = 0
    context = bpy.context
    base = _base_settings(context.scene.place)
    pending = False
    for i, job in enumerate(jobs):
        label = f"job {i + 1}" if len(jobs) > 1 else "place"
        try:
            _configure(context, job, base)
            outcome = plan_and_bake(context)
        except _ArgError as exc:
            print(f"{label}: {exc}", file=sys.stderr)
            return 2
        except PlaceError as exc:
            print(f"{label}: {exc}", file=sys.stderr)
            status = 1
            continue
        except Exception as exc:          # a bug, not bad input: still one line, still exit 1
            print(f"{label}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
            status = 1
            continue
        pending = True
        demo = outcome.demonstration
        c = demo.steps[0].placement
        t = outcome.seconds
        print(f"{label}: {context.scene.place.armature.name} -> {job['target']}: placement "
              f"({c.position[0]:.3f}, {c.position[1]:.3f}) heading {math.degrees(c.heading):.1f}°, "
              f"frames {outcome.strip.frame_start:g}-{outcome.strip.frame_end:g}, "
              f"read {t['read'] * 1e3:.1f} ms, plan {t['plan'] * 1e3:.0f} ms, "
              f"bake {t['bake'] * 1e3:.1f} ms")
        if outcome.warning:
            print(f"{label}: {outcome.warning}", file=sys.stderr)
            status = 1
        if job.get("preview"):
            print(f"{label}: preview {_preview(context, outcome, job['preview'])}")
        if job.get("output"):
            print(f"{label}: saved {_save(job['output'])}")
            pending = False
    if pending and final_output:
        print(f"place: saved {_save(final_output)}")
    return status


def register():
    global _handle
    _handle = bpy.utils.register_cli_command(COMMAND, run)


def unregister():
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
