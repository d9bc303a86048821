"""Programmatic SCENE.json builders: boxes, tables, plants, rooms.

Contract
--------
Every builder returns plain SCENE.json structures (DESIGN §4) made of lists, so the
result can be written with ``json.dump`` or fed to ``scene.scene_from_dict``:
object builders return one object dict (closed, outward-wound triangle meshes),
scene builders return a whole scene dict. Used by the tests, the benchmarks and
``sample_scenes/build_json_scenes.py``. Metres, Z up, floor at z = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "box_mesh",
    "cylinder_mesh",
    "merge_meshes",
    "mesh_object",
    "box_object",
    "table_object",
    "plant_object",
    "walls_objects",
    "scene_dict",
    "living_room_scene",
    "narrow_passage_scene",
    "random_room_scene",
    "random_room_layout",
    "TaskLayout",
    "open_table_scene",
    "table_objects_scene",
    "arm_obstacle_scene",
    "short_range_scene",
    "observers_scene",
    "urgency_scene",
    "SAMPLE_SCENES",
    "JSON_SAMPLE_SCENES",
]

_BOX_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # bottom (z-)
        [4, 5, 6], [4, 6, 7],  # top (z+)
        [0, 1, 5], [0, 5, 4],  # y-
        [1, 2, 6], [1, 6, 5],  # x+
        [2, 3, 7], [2, 7, 6],  # y+
        [3, 0, 4], [3, 4, 7],  # x-
    ]
)


def box_mesh(lo, hi, yaw: float = 0.0):
    """Axis-aligned box [lo, hi] (optionally rotated by ``yaw`` radians about its centre)."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array(
        [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0], [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]
    )
    if yaw:
        c = (lo + hi) / 2
        v[:, :2] = (v[:, :2] - c[:2]) @ _rotation(yaw).T + c[:2]
    return v, _BOX_FACES.copy()


def cylinder_mesh(center_xy, radius: float, z0: float, z1: float, segments: int = 12):
    """Closed prism approximating a vertical cylinder."""
    ang = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([center_xy[0] + radius * np.cos(ang), center_xy[1] + radius * np.sin(ang)], axis=1)
    v = np.concatenate(
        [np.c_[ring, np.full(segments, z0)], np.c_[ring, np.full(segments, z1)], [[*center_xy, z0], [*center_xy, z1]]]
    )
    n = segments
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return v, np.array(f)


def merge_meshes(*meshes):
    verts, tris, off = [], [], 0
    for v, f in meshes:
        verts.append(np.asarray(v, float))
        tris.append(np.asarray(f) + off)
        off += len(v)
    return np.concatenate(verts), np.concatenate(tris)


def mesh_object(name, mesh, walk="block", sight=1.0, support=False):
    v, f = mesh
    return {
        "name": name,
        "vertices": np.round(np.asarray(v, float), 6).tolist(),
        "triangles": np.asarray(f, int).tolist(),
        "walk": walk,
        "sight": float(sight),
        "support": bool(support),
    }


def box_object(name, lo, hi, yaw=0.0, walk="block", sight=1.0, support=False):
    return mesh_object(name, box_mesh(lo, hi, yaw), walk, sight, support)


def table_object(name, center_xy, size_xy, height=0.75, top=0.04, leg=0.06, sight=1.0, yaw=0.0):
    """A table: a top slab on four legs, flagged as a support (turned by ``yaw`` radians
    about its centre)."""
    cx, cy = center_xy
    sx, sy = size_xy[0] / 2, size_xy[1] / 2
    parts = [box_mesh([cx - sx, cy - sy, height - top], [cx + sx, cy + sy, height])]
    for dx in (-1, 1):
        for dy in (-1, 1):
            px, py = cx + dx * (sx - leg), cy + dy * (sy - leg)
            parts.append(box_mesh([px - leg / 2, py - leg / 2, 0.0], [px + leg / 2, py + leg / 2, height - top]))
    v, f = merge_meshes(*parts)
    if yaw:
        v = v.copy()
        v[:, :2] = (v[:, :2] - (cx, cy)) @ _rotation(yaw).T + (cx, cy)
    return mesh_object(name, (v, f), "block", sight, True)


def _rotation(yaw):
    return np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])


def plant_object(name, center_xy, pot_radius=0.18, pot_height=0.4, leaf_radius=0.35, height=1.7, opacity=0.5):
    """A house plant: pot plus foliage as prisms, partially see-through."""
    pot = cylinder_mesh(center_xy, pot_radius, 0.0, pot_height, 10)
    leaves = cylinder_mesh(center_xy, leaf_radius, pot_height, height, 12)
    return mesh_object(name, merge_meshes(pot, leaves), "block", opacity, False)


def walls_objects(lo_xy, hi_xy, thickness=0.15, height=2.5, prefix="wall"):
    """Four walls enclosing the rectangle [lo_xy, hi_xy] (inner faces on it)."""
    (x0, y0), (x1, y1) = lo_xy, hi_xy
    t = thickness
    boxes = [
        ([x0 - t, y0 - t, 0], [x1 + t, y0, height]),
        ([x0 - t, y1, 0], [x1 + t, y1 + t, height]),
        ([x0 - t, y0, 0], [x0, y1, height]),
        ([x1, y0, 0], [x1 + t, y1, height]),
    ]
    return [box_object(f"{prefix}_{i}", lo, hi) for i, (lo, hi) in enumerate(boxes)]


def scene_dict(objects, target=None, observer=None, demonstrator=None, action=None, floor_z=0.0):
    d = {"floor_z": float(floor_z), "objects": list(objects)}
    if target is not None:
        d["target"] = {"name": target[0], "position": [float(x) for x in target[1]]}
    if observer is not None:
        d["observer"] = {"name": observer[0], "eye": [float(x) for x in observer[1]]}
    if demonstrator is not None:
        d["demonstrator"] = {"position": [float(x) for x in demonstrator[0]], "heading_deg": float(demonstrator[1])}
    if action is not None:
        d["action"] = dict(action)
    return d


def open_table_scene(observer_xy=(0.0, 3.0), plant_xy=None, start=((0.0, -3.0), 90.0), walls=True):
    """A 1.2 x 0.8 m table at the origin (near edge y = -0.4), target on it.

    The observer's eye is at 1.6 m above ``observer_xy``. With ``plant_xy`` a house
    plant (opacity 0.5) stands there.
    """
    objs = [table_object("table", (0.0, 0.0), (1.2, 0.8))]
    objs.append(box_object("fax", [-0.1, -0.15, 0.75], [0.1, 0.05, 0.85], sight=1.0, walk="free"))
    if plant_xy is not None:
        objs.append(plant_object("plant", plant_xy))
    if walls:
        objs += walls_objects((-5.0, -5.0), (5.0, 5.0))
    return scene_dict(
        objs,
        target=("fax", (0.0, -0.05, 0.8)),
        observer=("viewer", (observer_xy[0], observer_xy[1], 1.6)),
        demonstrator=start,
        action={"type": "point", "preferred_distance": 1.0},
    )


def living_room_scene():
    """A 7 x 6 m living room: a coffee table with a fax on it, a sofa with a seated
    observer, a house plant partly between them, a rug, a shelf and walls."""
    objs = walls_objects((0.0, 0.0), (7.0, 6.0))
    objs.append(table_object("table", (3.5, 3.0), (1.4, 0.8), height=0.75))
    objs.append(box_object("fax", [3.3, 2.75, 0.75], [3.55, 2.95, 0.87], walk="free"))
    sofa = merge_meshes(
        box_mesh([5.6, 1.9, 0.0], [6.5, 4.1, 0.45]),
        box_mesh([6.3, 1.9, 0.45], [6.5, 4.1, 0.9]),
    )
    objs.append(mesh_object("sofa", sofa, "block", 1.0, False))
    objs.append(plant_object("plant", (4.75, 2.35)))
    objs.append(box_object("rug", [2.0, 1.5, 0.0], [5.0, 4.5, 0.01], walk="free", sight=0.0))
    objs.append(box_object("shelf", [0.0, 5.55, 0.0], [2.5, 6.0, 1.9]))
    objs.append(box_object("armchair", [1.0, 0.6, 0.0], [1.8, 1.4, 0.8]))
    return scene_dict(
        objs,
        target=("fax", (3.42, 2.85, 0.81)),
        observer=("viewer", (6.0, 3.0, 1.15)),
        demonstrator=((0.8, 3.0), 0.0),
        action={"type": "point", "preferred_distance": 1.0},
    )


def table_objects_scene():
    """The living room with a cup and a book beside the fax (paper Fig. 18-19): a tour
    ``targets`` list visits all three; ``target`` is the fax."""
    d = living_room_scene()
    d["objects"].append(box_object("cup", [3.7, 2.95, 0.75], [3.78, 3.03, 0.85], walk="free"))
    d["objects"].append(box_object("book", [3.05, 3.05, 0.75], [3.3, 3.25, 0.79], walk="free"))
    d["targets"] = [d["target"], {"name": "cup", "position": [3.74, 2.99, 0.8]},
                    {"name": "book", "position": [3.17, 3.15, 0.77]}]
    return d


def arm_obstacle_scene():
    """A cup behind a lamp on a table (paper Fig. 20): from the front the pointing arm
    must pass the lamp, so action synthesis has to avoid it."""
    objs = [table_object("table", (0.0, 0.0), (1.2, 0.8))]
    objs.append(box_object("cup", [0.1, -0.17, 0.75], [0.18, -0.09, 0.85], walk="free"))
    objs.append(box_object("lamp", [-0.1, -0.32, 0.75], [0.02, -0.2, 1.35]))
    objs += walls_objects((-4.0, -4.0), (4.0, 4.0))
    return scene_dict(
        objs,
        target=("cup", (0.14, -0.13, 0.8)),
        observer=("viewer", (1.8, 1.8, 1.6)),
        demonstrator=((-2.5, -2.5), 45.0),
        action={"type": "point", "preferred_distance": 0.7},
    )


def short_range_scene():
    """The demonstrator starts 0.6 m from where it should stand (paper Fig. 13): too
    close for departure + arrival, so a short-range stepping clip is used."""
    objs = [table_object("table", (0.0, 0.0), (1.2, 0.8))]
    objs.append(box_object("book", [-0.15, -0.25, 0.75], [0.05, -0.1, 0.79], walk="free"))
    objs += walls_objects((-3.0, -3.0), (3.0, 3.0))
    return scene_dict(
        objs,
        target=("book", (-0.05, -0.17, 0.77)),
        observer=("viewer", (1.6, -1.2, 1.6)),
        demonstrator=((-0.9, 0.5), 30.0),
        action={"type": "point", "preferred_distance": 1.0},
    )


#: Observers around the open table of ``observers_scene``: west, east and across (north).
OBSERVER_SEATS = (("west", (-2.6, 0.6, 1.6)), ("east", (2.6, 0.6, 1.6)), ("north", (0.4, 3.2, 1.6)))


def observers_scene(n_observers=2, importance=None, start=((0.0, -3.5), 90.0), cabinet=True):
    """The open table with ``n_observers`` (2 or 3) of ``OBSERVER_SEATS`` around it, on
    different sides, each with its ``importance`` (default 1 each), as an ``observers``
    list. With ``cabinet`` a tall cabinet stands east of the table, hiding the east
    observer from the placements south-east of the target, where the west observer alone
    would put the demonstrator (it faces west from there)."""
    d = open_table_scene(start=start)
    del d["observer"]
    w = importance if importance is not None else (1.0,) * n_observers
    d["observers"] = [{"name": name, "eye": list(eye), "importance": float(wi)}
                      for (name, eye), wi in zip(OBSERVER_SEATS[:n_observers], w)]
    if cabinet:
        d["objects"].append(box_object("cabinet", [1.35, -0.7, 0.0], [1.75, 0.1, 2.0]))
    return d


def urgency_scene():
    """The open table with the observer across it (north) and the demonstrator starting
    north-east: the comfortable placement (facing the observer over the table) is behind
    the table, a 5 m walk; standing on the near side is half that, with the head turned
    back to the observer -- the paper's emergency trade-off (§9)."""
    return open_table_scene(observer_xy=(0.0, 3.0), start=((2.5, 2.5), 180.0))


def narrow_passage_scene(gap=0.6, wall_thickness=0.2):
    """A 10 x 6 m room split by a wall at y = 3 with a single gap of ``gap`` metres."""
    objs = walls_objects((0.0, 0.0), (10.0, 6.0))
    y0, y1 = 3.0 - wall_thickness / 2, 3.0 + wall_thickness / 2
    gx = 6.3
    objs.append(box_object("divider_left", [0.0, y0, 0.0], [gx - gap / 2, y1, 2.5]))
    objs.append(box_object("divider_right", [gx + gap / 2, y0, 0.0], [10.0, y1, 2.5]))
    objs.append(table_object("table", (2.0, 4.8), (1.2, 0.7)))
    objs.append(box_object("vase", [1.9, 4.65, 0.75], [2.05, 4.8, 0.95], walk="free"))
    return scene_dict(
        objs,
        target=("vase", (1.97, 4.72, 0.85)),
        observer=("viewer", (3.5, 5.4, 1.6)),
        demonstrator=((2.0, 1.0), 90.0),
        action={"type": "point", "preferred_distance": 1.0},
    )


@dataclass(frozen=True)
class TaskLayout:
    """Where the task of a seeded room sits: the target and what holds it, the
    demonstrator's start and the observer's eye.  ``keep_clear_m``: obstacles keep their
    centres this far from the target's holder (``holder_xy``)."""
    target_name: str
    target: tuple               # (x, y, z)
    holder: dict                # the table (a support) or the plinth, as an object dict
    target_object: dict
    holder_xy: tuple
    keep_clear_m: float
    start: tuple                # (x, y)
    heading_deg: float
    observer_eye: tuple         # (x, y, z)


def _fixed_room_layout(size):
    """The original layout: a table in the middle, the start at a corner, the observer east."""
    c = (size / 2, size / 2)
    cup = box_object("cup", [c[0] - 0.04, c[1] - 0.04, 0.75], [c[0] + 0.04, c[1] + 0.04, 0.85], walk="free")
    return TaskLayout("cup", (c[0], c[1], 0.8), table_object("table", c, (1.0, 0.7)), cup, c, 1.8,
                      (0.7, 0.7), 45.0, (size - 1.5, size / 2 + 1.0, 1.6))


#: Ranges of a varied task layout (metres): the target is on a table (2 rooms in 3) or on a
#: plinth (no support: the placement frame comes from the start) at these heights; the
#: observer's eye stands this far (horizontally) from the target at these heights.
VARIED_TARGET_Z = (0.8, 1.5)
VARIED_OBSERVER_DISTANCE = (2.0, 5.0)
VARIED_OBSERVER_EYE_Z = (1.5, 1.8)


def _varied_room_layout(rng, size):
    """A seeded task layout inside a ``size`` x ``size`` room.

    Holder: a table (0.8-1.4 x 0.6-0.9 m, top at 0.75-1.1 m, any yaw) with the target
    anywhere on its top 12 cm in from the edges, or a 0.3 m plinth with the target
    free-standing on it at 0.8-1.5 m; 1.6 m or more from the walls.  Observer: 2-5 m from
    the target, eye at 1.5-1.8 m, 0.5 m from walls and the holder.  Start: anywhere 0.7 m
    from the walls, 1 m from the holder and the observer, any heading.
    """
    def inside(p, margin):
        return margin <= p[0] <= size - margin and margin <= p[1] <= size - margin

    hxy = rng.uniform(1.6, size - 1.6, 2)
    yaw = float(rng.uniform(0.0, math.pi))
    if rng.random() < 2.0 / 3.0:
        sx, sy = rng.uniform(0.8, 1.4), rng.uniform(0.6, 0.9)
        height = float(rng.uniform(VARIED_TARGET_Z[0] - 0.05, 1.1))
        local = rng.uniform(-1.0, 1.0, 2) * (sx / 2 - 0.12, sy / 2 - 0.12)
        txy = hxy + _rotation(yaw) @ local
        holder = table_object("table", tuple(hxy), (sx, sy), height=height, yaw=yaw)
        name, tz, half, half_h = "cup", height + 0.05, 0.04, 0.05
        radius = math.hypot(sx, sy) / 2
    else:
        tz = float(rng.uniform(*VARIED_TARGET_Z))
        txy = hxy
        holder = box_object("plinth", [hxy[0] - 0.15, hxy[1] - 0.15, 0.0], [hxy[0] + 0.15, hxy[1] + 0.15, tz - 0.1],
                            yaw=yaw)
        name, half, half_h = "vase", 0.08, 0.1
        radius = math.hypot(0.3, 0.3) / 2
    # the target object stands on its holder, the target point at its centre
    target_object = box_object(name, [txy[0] - half, txy[1] - half, tz - half_h],
                               [txy[0] + half, txy[1] + half, tz + half_h], yaw=yaw, walk="free")
    while True:
        ang, dist = rng.uniform(0.0, 2 * math.pi), rng.uniform(*VARIED_OBSERVER_DISTANCE)
        obs = txy + dist * np.array([math.cos(ang), math.sin(ang)])
        if inside(obs, 0.5) and np.linalg.norm(obs - hxy) >= radius + 0.5:
            break
    eye_z = float(rng.uniform(*VARIED_OBSERVER_EYE_Z))
    while True:
        start = rng.uniform(0.7, size - 0.7, 2)
        if np.linalg.norm(start - hxy) >= radius + 1.0 and np.linalg.norm(start - obs) >= 1.0:
            break
    heading = float(rng.uniform(-180.0, 180.0))
    return TaskLayout(name, (float(txy[0]), float(txy[1]), float(tz)), holder, target_object,
                      (float(hxy[0]), float(hxy[1])), radius + 1.2, (float(start[0]), float(start[1])),
                      heading, (float(obs[0]), float(obs[1]), eye_z))


def random_room_layout(seed: int, size: float = 10.0) -> TaskLayout:
    """The varied task layout ``random_room_scene(seed, vary_task=True)`` uses (rooms of
    6 m or more: the holder keeps 1.6 m from the walls, the observer 2 m from the target)."""
    if not size >= 6.0:
        raise ValueError(f"random_room_layout: size {size} m is too small for a varied task layout (6 m or more)")
    # Its own stream: the obstacles draw from ``default_rng(seed)`` as in the fixed rooms.
    return _varied_room_layout(np.random.default_rng([seed, 1]), size)


#: The seeded house plant of ``random_room_scene(..., plant=True)``: its centre lies this
#: fraction of the way from the target to the observer, this far (m) to one side of the
#: observer's line of sight, so its foliage (radius 0.35 m) leaves the target in view.
PLANT_ALONG = (0.3, 0.7)
PLANT_ASIDE = (0.5, 1.1)


def _room_plant(seed, target_xy, viewer, start):
    """The seeded plant (opacity 0.5) beside the observer's line of sight, or None when no
    draw keeps it 0.6 m from the observer and 1.0 m from the start and the target."""
    rng = np.random.default_rng([seed, 2])      # its own stream: rooms keep their obstacles
    u = viewer - target_xy
    side = np.array([-u[1], u[0]]) / np.linalg.norm(u)
    for _ in range(20):
        c = target_xy + rng.uniform(*PLANT_ALONG) * u + rng.choice((-1.0, 1.0)) * rng.uniform(*PLANT_ASIDE) * side
        if (np.linalg.norm(c - viewer) >= 0.6 and np.linalg.norm(c - start) >= 1.0
                and np.linalg.norm(c - target_xy) >= 1.0):
            return plant_object("plant", (float(c[0]), float(c[1])))
    return None


def random_room_scene(seed: int = 0, n_obstacles: int = 30, size: float = 10.0, vary_task: bool = False,
                      plant: bool = False):
    """A size x size room with ``n_obstacles`` seeded boxes/cylinders.

    By default the task is always the same: a table with a target in the middle, the
    start at a corner, the observer east of the table.  With ``vary_task`` the task layout
    is seeded too (``random_room_layout``: target height and holder, observer, start).
    Obstacle centres keep about 1.2 m beyond the corners of the target's holder, 1.2 m
    from the start, 0.9 m from the observer and from its line of sight to the target, so
    the task stays solvable.  With ``plant`` a house plant (sight 0.5, from a stream of
    its own: the rest of the room is unchanged) stands beside that line of sight
    (``PLANT_ALONG``, ``PLANT_ASIDE``), so it hides the demonstrator from the observer
    at some placements: visibility then matters.
    """
    rng = np.random.default_rng(seed)
    lay = random_room_layout(seed, size) if vary_task else _fixed_room_layout(size)
    objs = walls_objects((0.0, 0.0), (size, size))
    holder = np.array(lay.holder_xy)
    target_xy = np.array(lay.target[:2])
    start = np.array(lay.start)
    viewer = np.array(lay.observer_eye[:2])
    objs.append(lay.holder)
    placed = 0
    while placed < n_obstacles:
        c = rng.uniform(0.4, size - 0.4, 2)
        if np.linalg.norm(c - holder) < lay.keep_clear_m or np.linalg.norm(c - start) < 1.2 \
                or np.linalg.norm(c - viewer) < 0.9:
            continue
        # keep the observer's line of sight to the target open
        u = viewer - target_xy
        t = np.clip(np.dot(c - target_xy, u) / np.dot(u, u), 0.0, 1.0)
        if np.linalg.norm(c - (target_xy + t * u)) < 0.9:
            continue
        if rng.random() < 0.7:
            sx, sy = rng.uniform(0.2, 0.9, 2)
            h = rng.uniform(0.4, 2.0)
            objs.append(box_object(f"obstacle_{placed}", [c[0] - sx / 2, c[1] - sy / 2, 0], [c[0] + sx / 2, c[1] + sy / 2, h], yaw=rng.uniform(0, np.pi)))
        else:
            objs.append(mesh_object(f"obstacle_{placed}", cylinder_mesh(c, rng.uniform(0.1, 0.35), 0.0, rng.uniform(0.5, 1.9), 10)))
        placed += 1
    objs.append(lay.target_object)
    if plant:
        house_plant = _room_plant(seed, target_xy, viewer, start)
        if house_plant is not None:
            objs.append(house_plant)
    return scene_dict(
        objs,
        target=(lay.target_name, lay.target),
        observer=("viewer", lay.observer_eye),
        demonstrator=(lay.start, lay.heading_deg),
        action={"type": "point", "preferred_distance": 1.0},
    )


#: The sample scenes in the spirit of the paper's figures, by file stem; the JSON and the
#: .blend build scripts in ``sample_scenes/`` both write these.
SAMPLE_SCENES = {
    "living_room": living_room_scene,
    "table_objects": table_objects_scene,
    "arm_obstacle": arm_obstacle_scene,
    "narrow_passage": narrow_passage_scene,
    "short_range": short_range_scene,
}

#: Sample scenes written only as JSON (``sample_scenes/build_json_scenes.py``): their several
#: observers have no .blend form yet (the panel has one observer).
JSON_SAMPLE_SCENES = {
    "observers": lambda: observers_scene(3),
    "urgency": urgency_scene,
}
