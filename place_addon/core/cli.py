"""``python -m place_addon plan SCENE.json --out RESULT.json [--frames] [--library FILE] [--urgency U]``.

Contract (DESIGN §4)
--------------------
Reads SCENE.json, plans the demonstration with :func:`pipeline.plan` (built-in
library unless ``--library``), writes RESULT.json atomically
(``library.atomic_write_bytes``) and prints one summary line.

RESULT.json (``"format": "place-result", "version": 1``):
  ``ok``, ``reason``; ``placement`` (position, heading_deg, rank, cost and every cost
  term) and ``candidates`` (ranked valid placements) of the first target; ``path``
  (polyline) and ``timeline`` (seconds: departure, departure_end, arrival,
  locomotion_end, action_start, stroke, stroke_end, action_end, end, gaze events and
  Δt) of the first target; ``demonstrations`` (the same per target of a tour, with
  ``attempts``: candidates tried and why they failed); ``metrics`` (DESIGN §5, worst
  case over targets; whole-motion clearance and foot skate); ``timings_ms``:
  ``startup`` (imports, library load, preparation — paid once per process) apart from
  ``planning`` (per stage and total) and ``scene_load``; ``warnings``; ``urgency`` (the
  value ranked with: ``--urgency``, else SCENE.json's ``urgency``, else 0).
  Each candidate's ``terms`` also hold ``comfort_cost`` (its cost at urgency 0) and, with
  several observers (SCENE.json ``observers``), ``observers``: each one's visibility,
  neck turn and share; ``metrics`` then add ``observers`` (visibility of each),
  ``observer_gaze`` (each gaze event's eye-contact time, frame and error) and
  ``observer_gaze_error_deg``, and each observer gaze event names its ``observer``.
  With ``--frames``: ``frames = {fps, count, joints, parents, roles, forward_axes,
  position (T, J, 3), rotation (T, J, 4) w x y z}`` — world values of every joint.

Exit codes: 0 planned and every bound met; 1 planned but no demonstration meets the
bounds or none is possible (RESULT.json is still written, ``ok`` false); 2 bad input —
malformed JSON, missing fields, wrong types, NaN/inf, degenerate meshes (zero-area
triangles, indices out of range; ``--lenient`` drops zero-area triangles instead),
target or observer coincident with the demonstrator, an unreadable library — with
ONE line on stderr naming the field and the problem, and no traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import replace

__all__ = ["add_subparser", "main", "run", "result_dict"]

COMMAND = "plan"


def _configure(parser):
    parser.add_argument("scene", help="SCENE.json (DESIGN §4)")
    parser.add_argument("--out", required=True, help="RESULT.json to write")
    parser.add_argument("--frames", action="store_true", help="include every joint's world pose per frame")
    parser.add_argument("--library", default=None, help="motion library (.npz); default: the built-in one")
    parser.add_argument("--urgency", type=float, default=None, metavar="U",
                        help="0 = comfort (default) … 1 = emergency: trade comfort for a shorter walk; "
                             "overrides SCENE.json's urgency")
    parser.add_argument("--lenient", action="store_true",
                        help="drop zero-area triangles (with a warning) instead of rejecting the scene")
    parser.add_argument("--stroke-time", type=float, default=None, metavar="SECONDS",
                        help="land the stroke at this time (overrides the scene's stroke_time)")
    parser.set_defaults(func=run)
    return parser


def add_subparser(subparsers):
    return _configure(subparsers.add_parser(COMMAND, help="plan a demonstration: SCENE.json → RESULT.json"))


def _r(x, nd=6):
    if isinstance(x, float):
        return round(x, nd) if math.isfinite(x) else None
    return x


def _candidate(c, rank):
    return {"rank": rank, "position": [_r(float(c.position[0])), _r(float(c.position[1]))],
            "heading_deg": _r(math.degrees(c.heading)), "cost": _r(c.cost),
            "terms": {"e_vis": _r(c.e_vis), "e_neck": _r(c.e_neck), "e_action": _r(c.e_action),
                      "path_length": _r(c.path_length), "visibility_observer": _r(c.visibility_observer),
                      "visibility_target": _r(c.visibility_target), "neck_deg": _r(c.neck_deg),
                      "alpha_deg": _r(c.alpha_deg), "beta_deg": _r(c.beta_deg), "theta_deg": _r(c.theta_deg),
                      "phi_deg": _r(c.phi_deg), "distance": _r(c.distance),
                      "rotation_deg": _r(c.rotation_deg), "perturbation": list(c.perturbation),
                      "comfort_cost": _r(c.comfort_cost),
                      **({"observers": [{"name": t.name, "importance": _r(t.importance),
                                         "visibility_observer": _r(t.visibility_observer),
                                         "visibility_target": _r(t.visibility_target), "neck_deg": _r(t.neck_deg),
                                         "alpha_deg": _r(t.alpha_deg), "phi_deg": _r(t.phi_deg)}
                                        for t in c.observers]} if len(c.observers) > 1 else {})}}


def _clean(d):
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_clean(v) for v in d]
    if hasattr(d, "item") and not isinstance(d, (str, bytes)):
        d = d.item()
    return _r(d) if isinstance(d, float) else d


def _step_dict(s):
    return {"target": {"name": s.target.name, "position": [float(v) for v in s.target.position]},
            "placement": _candidate(s.placement, s.rank),
            "candidates": [_candidate(c, i) for i, c in enumerate(s.candidates)],
            "rejected": dict(s.rejected_counts), "navigation_margin_m": s.nav_margin,
            "path": [[_r(float(p[0])), _r(float(p[1]))] for p in s.path.points],
            "path_length": _r(float(s.path.length)), "locomotion_mode": s.locomotion.mode,
            "timeline": _clean(s.timeline), "metrics": _clean(s.metrics), "ok": s.ok,
            "attempts": [{"rank": a.rank, "stage": a.stage, "ok": a.ok, "reason": a.reason} for a in s.attempts],
            "frames": [s.first_frame, s.last_frame]}


def result_dict(demo, frames: bool = False, urgency: float = 0.0) -> dict:
    """RESULT.json content of a :class:`pipeline.Demonstration` (see the module contract)."""
    out = {"format": "place-result", "version": 1, "ok": bool(demo.ok), "reason": demo.reason,
           "warnings": list(demo.warnings), "urgency": float(urgency)}
    steps = [_step_dict(s) for s in demo.steps]
    out["demonstrations"] = steps
    if steps:
        for key in ("placement", "candidates", "path", "timeline"):
            out[key] = steps[0][key]
    out["metrics"] = _clean(demo.metrics)
    out["timings_ms"] = {"planning": _clean(demo.timings_ms)}
    if frames and demo.clip is not None:
        clip = demo.clip
        pos, rot = clip.fk()
        skel = clip.skeleton
        out["frames"] = {"fps": clip.fps, "count": clip.n_frames, "joints": list(skel.names),
                         "parents": [int(p) for p in skel.parents], "roles": dict(demo.roles),
                         "forward_axes": {k: list(map(float, v)) for k, v in demo.forward.items()},
                         "position": pos.round(5).tolist(), "rotation": rot.round(6).tolist()}
    return out


def _fail(msg: str, code: int = 2) -> int:
    print(f"{COMMAND}: error: {' '.join(str(msg).split())}", file=sys.stderr)
    return code


def run(args, startup_ms=None) -> int:
    t0 = time.perf_counter()
    from .library import LibraryError, atomic_write_bytes, load_library
    from .pipeline import BUILTIN_LIBRARY, PlanInputError, Planner, task_from_dict
    from .placement import PlacementError
    from .scene import SceneError, scene_from_dict
    t_imp = time.perf_counter()

    try:
        with open(args.scene, encoding="utf-8") as fh:
            text = fh.read()
    except OSError as exc:
        return _fail(f"{args.scene}: cannot read ({exc.strerror or exc})")
    except UnicodeDecodeError:
        return _fail(f"{args.scene}: not UTF-8 text")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        return _fail(f"{args.scene}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        return _fail(f"--out {args.out}: folder {out_dir} does not exist")
    t_read = time.perf_counter()
    try:
        scene = scene_from_dict(data)
        if not args.lenient:
            bad = [w for w in scene.warnings if "zero-area" in w]
            if bad:
                raise SceneError(bad[0].replace(" dropped", "") + " (degenerate mesh; --lenient drops it)")
        for what, where in (("target", "target.position"), ("observer", "observer.eye"),
                            ("demonstrator", "demonstrator.position")):
            if getattr(scene, what) is None and not (what == "target" and data.get("targets")):
                raise SceneError(f"{where.split('.')[0]}: missing")
        task = task_from_dict(data, scene)
        if args.urgency is not None:
            if not (math.isfinite(args.urgency) and 0.0 <= args.urgency <= 1.0):
                raise PlanInputError(f"--urgency: expected a number from 0 (comfort) to 1 (emergency), "
                                     f"got {args.urgency:g}")
            task = replace(task, urgency=float(args.urgency))
        if getattr(args, "stroke_time", None) is not None:
            if not math.isfinite(args.stroke_time) or args.stroke_time < 0:
                raise PlanInputError(f"--stroke-time: expected a non-negative number of seconds, "
                                     f"got {args.stroke_time}")
            task = replace(task, stroke_time=args.stroke_time)
    except (SceneError, PlanInputError) as exc:
        return _fail(str(exc))
    t_scene = time.perf_counter()
    lib_path = args.library or BUILTIN_LIBRARY
    try:
        library = load_library(lib_path)
    except (LibraryError, OSError) as exc:
        return _fail(f"--library: {exc}")
    t_lib = time.perf_counter()
    try:
        planner = Planner(library)
        planner.action_model(task)        # one plan: only what it needs, not Planner.prepare's all
    except (ValueError, KeyError) as exc:  # a library the planner cannot use (categories, roles)
        return _fail(f"--library {lib_path}: {exc}")
    t_prep = time.perf_counter()
    try:
        demo = planner.plan(scene, task)
    except (PlanInputError, PlacementError) as exc:
        return _fail(str(exc))
    t_plan = time.perf_counter()
    result = result_dict(demo, frames=args.frames, urgency=task.urgency or 0.0)
    startup = {"imports": (t_imp - t0) * 1e3 + float((startup_ms or {}).get("imports", 0.0)),
               "library_load": (t_lib - t_scene) * 1e3, "preparation": (t_prep - t_lib) * 1e3,
               "preparation_parts": dict(planner.prepare_ms)}
    result["timings_ms"].update({"startup": _clean(startup), "scene_load": (t_scene - t_read) * 1e3,
                                 "read": (t_read - t_imp) * 1e3, "plan_call": (t_plan - t_prep) * 1e3})
    try:
        atomic_write_bytes(args.out, json.dumps(result, allow_nan=False).encode("utf-8"))
    except OSError as exc:
        return _fail(f"--out {args.out}: cannot write ({exc.strerror or exc})")
    if not demo.ok:
        return _fail(demo.reason or "no demonstration meets the bounds", 1)
    m = demo.metrics
    print(f"{COMMAND}: wrote {args.out}: {len(demo.steps)} demonstration(s), {m['duration_s']:.2f} s of motion, "
          f"pointing {m['pointing_error_deg']:.2f}°, gaze {m['gaze_error_deg']:.2f}°, "
          f"planned in {demo.timings_ms['total']:.0f} ms")
    return 0


def main(argv=None) -> int:
    t0 = time.perf_counter()
    parser = _configure(argparse.ArgumentParser(prog=f"python -m place_addon {COMMAND}",
                                                description=__doc__.splitlines()[0]))
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return 0 if exc.code in (0, None) else 2
    return run(args, {"imports": (time.perf_counter() - t0) * 1e3})
