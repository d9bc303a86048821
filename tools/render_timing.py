"""Pictures of the issue-11 features, as PNGs (no matplotlib): timing strips and a moving-target trail.

    python tools/render_timing.py timeline -o docs/stroke_timing.png
    python tools/render_timing.py moving -o docs/moving_target.png

``timeline``: the living room planned for several requested stroke times, one strip per
request on a common time axis (1 s ticks): waiting (grey), walking (orange, darker =
slower playback), the action (blue), the requested time (black bar above the strip)
and the stroke the motion shows (red bar below it).  Labels: requested time, and the
walking speed.

``moving``: sample_scenes/moving_target.json top-down: the counter, the target's track
(magenta line, a dot per second), the first plan's path and placement (grey), each
re-plan's path and placement (orange) from the touchdown where it was made (orange
dot), the final path (blue) and placement (green), the root's trail (black), the
skeleton every 8th frame (darker = earlier) and the observer (cyan ring).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import replace

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

from render_trail import Canvas  # noqa: E402

from place_addon.core import metrics  # noqa: E402
from place_addon.core.pipeline import plan, task_from_dict  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402

SAMPLES = os.path.join(os.path.dirname(HERE), "sample_scenes")

# 3 × 5 pixel glyphs, rows top to bottom.
_GLYPHS = {
    "0": "111101101101111", "1": "010110010010111", "2": "111001111100111", "3": "111001111001111",
    "4": "101101111001001", "5": "111100111001111", "6": "111100111101111", "7": "111001010010010",
    "8": "111101111101111", "9": "111101111001111", ".": "000000000000010", "s": "000011110011110",
    "x": "000101010101000", " ": "000000000000000", "-": "000000111000000",
}


def text(img, x, y, s, colour=(0, 0, 0), scale=3):
    """Draw ``s`` with its top-left corner at pixel (x, y)."""
    for ch in s:
        g = _GLYPHS[ch]
        for r in range(5):
            for c in range(3):
                if g[r * 3 + c] == "1":
                    img[y + r * scale:y + (r + 1) * scale, x + c * scale:x + (c + 1) * scale] = colour
        x += 4 * scale


def write_png(img, path):
    c = Canvas((0, 0), (1, 1), 1)
    c.img = img
    c.write_png(path)


def timeline(out, requests=(1.0, 3.4, 4.0, 4.2, 6.0)):
    with open(os.path.join(SAMPLES, "living_room.json")) as fh:
        data = json.load(fh)
    sc = scene_from_dict(data)
    task = task_from_dict(data, sc)
    demos = [plan(sc, replace(task, stroke_time=t)) for t in requests]
    t_max = max(d.clip.duration for d in demos) + 0.3
    px, left, row, bar = 110, 250, 70, 30
    w, h = int(left + t_max * px + 20), 40 + row * len(demos)
    img = np.full((h, w, 3), 255, np.uint8)
    for s in range(int(t_max) + 1):                       # 1 s ticks and labels
        x = left + s * px
        img[20:h, x] = (215, 215, 215)
        text(img, x - 4, 4, str(s), (120, 120, 120), 2)
    for i, (t, d) in enumerate(zip(requests, demos)):
        st = d.metrics["stroke_timing"]
        tl = d.steps[0].timeline
        y = 40 + i * row
        fps = d.clip.fps
        X = lambda v: int(left + v * px)  # noqa: E731
        img[y:y + bar, X(0):X(st["idle_s"])] = (170, 170, 170)
        shade = int(np.clip(255 * (st["speed"] - 0.8) / 0.45, 0, 255))
        img[y:y + bar, X(st["idle_s"]):X(tl["action_start"])] = (255 - shade // 3, 150 - shade // 3, 30)
        img[y:y + bar, X(tl["action_start"]):X(tl["action_end"])] = (60, 110, 220)
        xr, xs = X(t), X(st["frame"] / fps)
        img[y - 8:y + 2, max(0, xr - 2):xr + 2] = (0, 0, 0)
        img[y + bar - 2:y + bar + 8, xs - 2:xs + 2] = (220, 0, 0)
        text(img, 8, y + 7, f"{t:.1f}s", (0, 0, 0))
        text(img, 120, y + 7, f"{st['speed']:.2f}x", (200, 90, 0))
    write_png(img, out)
    for t, d in zip(requests, demos):
        st = d.metrics["stroke_timing"]
        print(f"requested {t:.2f} s: {st['status']}, stroke at {st['achieved']:.3f} s, speed {st['speed']:.3f}, "
              f"wait {st['idle_s']:.2f} s, skate {d.metrics['foot_skate_cm_mean']:.2f} cm")
    print(f"-> {out}")


def moving(out, every=8):
    with open(os.path.join(SAMPLES, "moving_target.json")) as fh:
        data = json.load(fh)
    sc = scene_from_dict(data)
    task = task_from_dict(data, sc)
    d = plan(sc, task)
    mv = d.metrics["moving"]
    pos, _ = d.clip.fk()
    skel = d.clip.skeleton
    canvas = Canvas((-5.0, -5.0), (3.5, 2.8), 110)
    footprint = sc.walk_obstacles_2d()
    canvas.triangles(footprint, (90, 90, 90))
    for tri in footprint:
        canvas.polyline(np.vstack([tri, tri[:1]]), (90, 90, 90), 2)

    def placement(p, colour):
        x, y, hd = p
        c = np.array([x, y])
        f = np.array([math.cos(math.radians(hd)), math.sin(math.radians(hd))])
        canvas.polyline(np.array([c, c + 0.35 * f]), colour, 4)
        ring = c + 0.12 * np.stack([np.cos(np.linspace(0, 2 * np.pi, 20)), np.sin(np.linspace(0, 2 * np.pi, 20))], -1)
        canvas.polyline(ring, colour, 3)

    canvas.polyline(np.array(mv["first_plan"]["path"]), (170, 170, 170), 3)
    placement(mv["first_plan"]["placement"], (150, 150, 150))
    fps = d.clip.fps
    for c in mv["replans"]:
        if c["replanned"]:
            canvas.polyline(np.array(c["path"]), (240, 160, 60), 3)
            placement(c["placement"], (240, 140, 30))
            f = c["frame"]
            dot = pos[f, 0, :2] + 0.07 * np.stack([np.cos(np.linspace(0, 2 * np.pi, 12)),
                                                  np.sin(np.linspace(0, 2 * np.pi, 12))], -1)
            canvas.polyline(dot, (240, 120, 0), 5)
    canvas.polyline(np.asarray(d.steps[0].path.points)[:, :2], (40, 90, 230), 3)
    par, chi, _ = metrics.body_capsules(skel)
    for f in list(range(0, d.clip.n_frames, every)) + [d.clip.n_frames - 1]:
        shade = int(180 * f / d.clip.n_frames)
        for p, c in zip(par, chi):
            canvas.polyline(pos[f, [p, c], :2], (shade, shade, shade), 1.5)
    canvas.polyline(pos[:, 0, :2], (0, 0, 0), 1)
    track = task.target_motion
    ts = np.linspace(track.times[0], d.clip.duration, 200)
    canvas.polyline(np.array([track.at(t)[:2] for t in ts]), (200, 0, 160), 3)
    for t in np.arange(0.0, d.clip.duration, 1.0):
        p = track.at(t)[:2]
        canvas.polyline(np.array([p - 0.04, p + 0.04]), (200, 0, 160), 7)
    placement([*d.steps[0].placement.position, math.degrees(d.steps[0].placement.heading)], (30, 160, 60))
    eye = sc.observer.eye[:2]
    canvas.polyline(eye + 0.15 * np.stack([np.cos(np.linspace(0, 2 * np.pi, 24)),
                                           np.sin(np.linspace(0, 2 * np.pi, 24))], -1), (0, 160, 190), 5)
    canvas.write_png(out)
    n = sum(c["replanned"] for c in mv["replans"])
    print(f"{len(mv['replans'])} re-plan checks, {n} re-planned; stroke at "
          f"{d.steps[0].metrics['stroke_frame'] / fps:.2f} s, pointing vs the moved target "
          f"{mv['pointing_error_deg']:.2f}°, joins: speed jump {mv['root_speed_jump']:.3f} m/s "
          f"(inside {mv['root_speed_jump_inside']:.3f}), angular {mv['angular_velocity_jump']:.1f} rad/s "
          f"(inside {mv['angular_velocity_jump_inside']:.1f}) -> {out}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("timeline", "moving"))
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args(argv)
    (timeline if args.what == "timeline" else moving)(args.output)


if __name__ == "__main__":
    main()
