"""Top-down skeleton trail of a synthesised locomotion (paper Fig. 12), written as a PNG.

Obstacles (their floor footprint, dark grey), the band where the root may not go
(closer to an obstacle than the body radius, light grey), the planned path (blue),
the root's trail (black) and the skeleton every ``--every`` frames, coloured by
piece: departure green, walk steps orange, transition purple, arrival red.  Bones
whose capsule penetrates an obstacle (exact mesh distance, the metric the bench
uses) are drawn in bright red.

    python tools/render_trail.py --scene narrow --start 2 1 90 --goal 4.5 4.6 90 -o trail.png
    python tools/render_trail.py --bench-pair 15 --pairs 30 -o pair15.png   # a bench pair

No matplotlib: triangles and lines are rasterised with numpy, the PNG written with zlib.
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import sys
import zlib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from place_addon.core import humanoid, metrics  # noqa: E402
from place_addon.core.library import load_library  # noqa: E402
from place_addon.core.locomotion.path import GridClearance  # noqa: E402
from place_addon.core.locomotion.pieces import LocomotionSet, leg_chains  # noqa: E402
from place_addon.core.locomotion.synthesis import synthesize  # noqa: E402
from place_addon.core.navigation import nav_grid_for_scene, plan_path, straighten_narrow_passages  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402
from place_addon.core.scene_builders import narrow_passage_scene, random_room_scene  # noqa: E402

LIBRARY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                       "place_addon", "data", "builtin_library.npz")
TRACKING_MARGIN = 0.03
KIND_COLOURS = {"departure": (40, 150, 60), "walk": (230, 140, 20), "transition": (140, 60, 190),
                "arrival": (200, 40, 40), "short_range": (20, 150, 170)}


class Canvas:
    def __init__(self, lo, hi, px_per_m):
        self.lo = np.asarray(lo, float)
        self.scale = float(px_per_m)
        w, h = np.ceil((np.asarray(hi) - self.lo) * self.scale).astype(int) + 1
        self.img = np.full((h, w, 3), 255, np.uint8)

    def _px(self, xy):
        p = (np.asarray(xy, float) - self.lo) * self.scale
        return np.stack([p[..., 0], self.img.shape[0] - 1 - p[..., 1]], -1)   # y up

    def triangles(self, tris, colour):
        h, w = self.img.shape[:2]
        for tri in self._px(tris):
            x0, y0 = np.floor(tri.min(0)).astype(int)
            x1, y1 = np.ceil(tri.max(0)).astype(int)
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
            if x1 < x0 or y1 < y0:
                continue
            gx, gy = np.meshgrid(np.arange(x0, x1 + 1) + 0.5, np.arange(y0, y1 + 1) + 0.5)
            a, b, c = tri
            d = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
            if abs(d) < 1e-12:
                continue
            l1 = ((b[1] - c[1]) * (gx - c[0]) + (c[0] - b[0]) * (gy - c[1])) / d
            l2 = ((c[1] - a[1]) * (gx - c[0]) + (a[0] - c[0]) * (gy - c[1])) / d
            inside = (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
            self.img[y0:y1 + 1, x0:x1 + 1][inside] = colour

    def mask(self, fn, colour):
        """Colour every pixel whose world point satisfies ``fn(points (…, 2)) -> bool``."""
        h, w = self.img.shape[:2]
        gx, gy = np.meshgrid(np.arange(w) + 0.5, h - 1 - np.arange(h) + 0.5)
        world = np.stack([gx, gy], -1) / self.scale + self.lo
        self.img[fn(world)] = colour

    def polyline(self, pts, colour, width=1.0):
        pts = self._px(pts)
        h, w = self.img.shape[:2]
        r = max(0.5, width / 2)
        for a, b in zip(pts[:-1], pts[1:]):
            n = max(2, int(np.ceil(np.linalg.norm(b - a) * 2)))
            for p in a + np.linspace(0, 1, n)[:, None] * (b - a):
                x0, x1 = int(max(p[0] - r, 0)), int(min(p[0] + r, w - 1))
                y0, y1 = int(max(p[1] - r, 0)), int(min(p[1] + r, h - 1))
                if x0 <= x1 and y0 <= y1:          # off-canvas points draw nothing
                    self.img[y0:y1 + 1, x0:x1 + 1] = colour

    def write_png(self, path):
        h, w = self.img.shape[:2]
        raw = b"".join(b"\x00" + self.img[y].tobytes() for y in range(h))

        def chunk(tag, data):
            return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

        with open(path, "wb") as f:
            f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                    + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def bench_pair(index, n_pairs):
    """The ``index``-th start/placement pair of ``bench_locomotion.py --pairs n_pairs``."""
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench"))
    from bench_locomotion import rooms, sample_pairs
    rng = np.random.default_rng(0)
    room_list = list(rooms())
    per_room = int(math.ceil(n_pairs / len(room_list)))
    k = 0
    for name, scene in room_list:
        grid = nav_grid_for_scene(scene, body_radius=RADIUS + TRACKING_MARGIN)
        for start, goal, path in sample_pairs(scene, grid, rng, per_room):
            if k == index:
                return name, scene, grid, start, goal, path.points
            k += 1
    raise SystemExit(f"--bench-pair {index}: the bench has only {k} pairs for --pairs {n_pairs}")


RADIUS = 0.25


def main(argv=None):
    global RADIUS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="narrow", help="narrow | cluttered:SEED")
    ap.add_argument("--start", type=float, nargs=3, default=(2.0, 1.0, 90.0), metavar=("X", "Y", "DEG"))
    ap.add_argument("--goal", type=float, nargs=3, default=(4.5, 4.6, 90.0), metavar=("X", "Y", "DEG"))
    ap.add_argument("--bench-pair", type=int, default=None, help="render this pair of the locomotion bench")
    ap.add_argument("--pairs", type=int, default=100, help="the bench's --pairs (with --bench-pair)")
    ap.add_argument("--every", type=int, default=6, help="draw the skeleton every N frames")
    ap.add_argument("--px-per-m", type=float, default=120.0)
    ap.add_argument("--window", type=float, nargs=4, metavar=("X0", "Y0", "X1", "Y1"),
                    help="draw only this floor rectangle (default: the whole scene)")
    ap.add_argument("-o", "--output", default="trail.png")
    args = ap.parse_args(argv)

    lib = load_library(LIBRARY)
    skel = lib.skeleton
    locoset = LocomotionSet.from_library(lib, leg_chains(skel, ("LeftFoot", "RightFoot")))
    RADIUS = humanoid.body_radius(skel)
    if args.bench_pair is not None:
        label, scene, grid, start, goal, path = bench_pair(args.bench_pair, args.pairs)
    else:
        kind, _, seed = args.scene.partition(":")
        scene = scene_from_dict(narrow_passage_scene(gap=0.6) if kind == "narrow"
                                else random_room_scene(seed=int(seed or 0), n_obstacles=30))
        grid = nav_grid_for_scene(scene, body_radius=RADIUS + TRACKING_MARGIN)
        start = (args.start[0], args.start[1], math.radians(args.start[2]))
        goal = (args.goal[0], args.goal[1], math.radians(args.goal[2]))
        planned = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2]))
        if not planned.ok:
            raise SystemExit(f"no path from {start[:2]} to {goal[:2]}: {planned.reason}")
        path, label = planned.points, args.scene
    clearance = GridClearance(grid)
    res = synthesize(locoset, path, start, goal, clearance, RADIUS + TRACKING_MARGIN)
    pos, _ = res.clip.fk()
    par, chi, rad = metrics.body_capsules(skel)

    lo, hi = scene.bounds_xy()
    if args.window:
        lo, hi = np.array(args.window[:2]), np.array(args.window[2:])
    canvas = Canvas(np.asarray(lo) - 0.3, np.asarray(hi) + 0.3, args.px_per_m)
    canvas.mask(lambda p: clearance(p) < RADIUS, (225, 225, 225))
    footprint = scene.walk_obstacles_2d()
    canvas.triangles(footprint, (90, 90, 90))
    for tri in footprint:                       # walls project to zero-area triangles: draw edges
        canvas.polyline(np.vstack([tri, tri[:1]]), (90, 90, 90), 2)
    canvas.polyline(np.asarray(path)[:, :2], (40, 90, 230), 3)
    canvas.polyline(pos[:, 0, :2], (0, 0, 0), 1)
    frame_kind = {}
    for kind, _, a, b in res.segments:
        for f in range(a, b + 1):
            frame_kind[f] = kind
    worst = math.inf
    for f in list(range(0, res.clip.n_frames, args.every)) + [res.clip.n_frames - 1]:
        value, _, bone = metrics.clearance(pos[f:f + 1], scene, (par, chi, rad))
        worst = min(worst, value)
        colour = KIND_COLOURS.get(frame_kind.get(f, ""), (0, 0, 0))
        for k, (p, c) in enumerate(zip(par, chi)):
            hit = value < 0 and chi[k] == bone
            canvas.polyline(pos[f, [p, c], :2], (255, 0, 0) if hit else colour, 3 if hit else 1.5)
    canvas.write_png(args.output)
    print(f"{label}: {res.mode}, {res.clip.n_frames} frames, arrival {res.arrival_error_m * 100:.1f} cm, "
          f"min clearance of the drawn frames {worst * 100:.1f} cm, warnings {res.warnings} -> {args.output}")


if __name__ == "__main__":
    main()
