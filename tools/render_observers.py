"""Top-down pictures of the README's "Several observers" and "Urgency" sections, as PNGs.

    python tools/render_observers.py observers -o docs/several_observers.png
    python tools/render_observers.py urgency -o docs/urgency.png

``observers``: the observers sample scene with three observers (west, east, north;
discs in red, green, blue). Valid placement candidates are small blue dots, those
rejected because an observer could not see small red dots; the planned path from the
start (disc) is purple, the demonstrator at the stroke black, and from its eyes a line in each observer's
colour at that observer's eye-contact frame, ending where the eyes' forward axis
passes the observer's distance. The grey cross is where the west observer alone would
put the demonstrator: the cabinet hides the east observer from there (dashed grey).

``urgency``: the urgency sample scene planned at urgency 0 (green), 0.5 (orange) and
1 (red): each path and the demonstrator at its stroke, with its eyes' line of sight to
the observer (the black disc across the table).

Obstacles seen from above are dark grey. Drawn with ``render_trail.Canvas`` (no matplotlib).
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
from dataclasses import replace

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

from render_trail import Canvas  # noqa: E402

from place_addon.core import metrics, quat, scene_builders  # noqa: E402
from place_addon.core.pipeline import RankingScreen, plan, planner_for, task_from_dict  # noqa: E402
from place_addon.core.placement import PlacementOptions, find_placements  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402

OBSERVER_COLOURS = ((210, 40, 40), (30, 150, 60), (40, 90, 230))
PATH_COLOUR = (140, 60, 190)
URGENCY_COLOURS = {0.0: (30, 150, 60), 0.5: (235, 140, 20), 1.0: (210, 30, 30)}


def disc(canvas, centre, radius, colour):
    c = np.asarray(centre, float)[:2]
    canvas.mask(lambda p: np.linalg.norm(p - c, axis=-1) <= radius, colour)


def cross(canvas, centre, size, colour):
    c = np.asarray(centre, float)[:2]
    for d in ((1, 1), (1, -1)):
        d = np.array(d) * size
        canvas.polyline(np.array([c - d, c + d]), colour, 3)


def dashed(canvas, a, b, colour, dash=0.12):
    a, b = np.asarray(a, float)[:2], np.asarray(b, float)[:2]
    n = max(1, int(np.linalg.norm(b - a) / dash))
    pts = a + np.linspace(0, 1, n + 1)[:, None] * (b - a)
    for i in range(0, n, 2):
        canvas.polyline(pts[i:i + 2], colour, 2)


def base_canvas(scene, lo, hi, px_per_m):
    """Every walking obstacle's triangles seen from above (a box's top fills its footprint)."""
    canvas = Canvas(lo, hi, px_per_m)
    for o in scene.objects:
        if o.walk == "block" and len(o.triangles):
            canvas.triangles(o.vertices[o.triangles][:, :, :2], (90, 90, 90))
    return canvas


def skeleton(canvas, demo, frame, colour):
    pos, _ = demo.clip[frame:frame + 1].fk()
    par, chi, _ = metrics.body_capsules(demo.clip.skeleton)
    for p, c in zip(par, chi):
        canvas.polyline(pos[0, [p, c], :2], colour, 3)


def sight_line(canvas, demo, frame, eye_point, colour):
    """From the eyes' midpoint along the left eye's forward axis, as far as ``eye_point``."""
    pos, rot = demo.clip[frame:frame + 1].fk()
    skel = demo.clip.skeleton
    roles = demo.roles
    le, re_ = skel.index(roles["left_eye"]), skel.index(roles["right_eye"])
    mid = 0.5 * (pos[0, le] + pos[0, re_])
    f = quat.rotate(rot[0, le], np.asarray(demo.forward["left_eye"], float))
    reach = np.linalg.norm(np.asarray(eye_point)[:2] - mid[:2]) / max(np.linalg.norm(f[:2]), 1e-6)
    canvas.polyline(np.array([mid[:2], mid[:2] + f[:2] * reach]), colour, 2)


def observers_picture(path, px_per_m):
    data = scene_builders.observers_scene(3)
    scene = scene_from_dict(data)
    planner = planner_for()
    opt = PlacementOptions(body=replace(PlacementOptions().body, radius=planner.body_radius + 0.05))
    action = RankingScreen(planner.action_model(task_from_dict(data, scene)))
    ranked = find_placements(scene, action, options=opt)
    solo = copy.deepcopy(data)
    del solo["observers"]
    solo["observer"] = {"name": "west", "eye": data["observers"][0]["eye"]}
    west_only = find_placements(scene_from_dict(solo), action, options=opt).best
    demo = plan(scene)
    step = demo.steps[0]

    canvas = base_canvas(scene, (-3.2, -4.0), (3.2, 3.8), px_per_m)
    for r in ranked.rejected:
        if r.reason == "visibility":
            disc(canvas, r.position, 0.035, (230, 120, 120))
    for c in ranked.candidates:
        disc(canvas, c.position, 0.035, (120, 150, 230))
    canvas.polyline(np.asarray(step.path.points)[:, :2], PATH_COLOUR, 3)
    disc(canvas, scene.demonstrator.position, 0.08, PATH_COLOUR)
    east = scene.observers[1]
    dashed(canvas, west_only.position, east.eye, (150, 150, 150))
    cross(canvas, west_only.position, 0.12, (120, 120, 120))
    fs = step.metrics["stroke_frame"]
    skeleton(canvas, demo, fs, (0, 0, 0))
    colour_of = {o.name: col for o, col in zip(scene.observers, OBSERVER_COLOURS)}
    seen = set()
    for g in step.metrics["observer_gaze"]:
        if g["observer"] in seen:
            continue
        seen.add(g["observer"])
        eye = next(o.eye for o in scene.observers if o.name == g["observer"])
        sight_line(canvas, demo, g["frame"], eye, colour_of[g["observer"]])
    for o in scene.observers:
        disc(canvas, o.eye, 0.16, colour_of[o.name])
    disc(canvas, scene.target.position, 0.05, (0, 0, 0))
    canvas.write_png(path)
    print(f"several observers: placement ({step.placement.position[0]:.2f}, {step.placement.position[1]:.2f}), "
          f"eye contact {[(g['observer'], round(g['error_deg'], 2)) for g in step.metrics['observer_gaze']]}, "
          f"west alone: ({west_only.position[0]:.2f}, {west_only.position[1]:.2f}) -> {path}")


def urgency_picture(path, px_per_m):
    data = scene_builders.urgency_scene()
    scene = scene_from_dict(data)
    task = task_from_dict(data, scene)
    canvas = base_canvas(scene, (-2.2, -2.2), (3.2, 3.4), px_per_m)
    for u, colour in URGENCY_COLOURS.items():
        demo = plan(scene, replace(task, urgency=u))
        step = demo.steps[0]
        canvas.polyline(np.asarray(step.path.points)[:, :2], colour, 3)
        fs = step.metrics["stroke_frame"]
        skeleton(canvas, demo, fs, colour)
        sight_line(canvas, demo, fs, scene.observer.eye, colour)
        print(f"urgency {u}: walked {step.path.length:.2f} m, neck {step.placement.neck_deg:.0f} deg, "
              f"gaze error {step.metrics['gaze_error_deg']:.2f} deg, ok {demo.ok}")
    disc(canvas, scene.observer.eye, 0.16, (0, 0, 0))
    disc(canvas, scene.demonstrator.position, 0.08, (120, 120, 120))
    disc(canvas, scene.target.position, 0.05, (0, 0, 0))
    canvas.write_png(path)
    print(f"-> {path}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("picture", choices=("observers", "urgency"))
    ap.add_argument("--px-per-m", type=float, default=100.0)
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args(argv)
    (observers_picture if args.picture == "observers" else urgency_picture)(args.output, args.px_per_m)


if __name__ == "__main__":
    main()
