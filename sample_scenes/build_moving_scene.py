"""Write moving_target.json: a parcel sliding along a counter while the demonstrator walks up.

    python sample_scenes/build_moving_scene.py

A 5 m counter across a 12 × 12 m room; the parcel (the target) moves 2.4 m along it
during the first 3 s and stops; the observer stands across the counter.  The
demonstrator starts 6 m away, so the placement is re-planned during the approach
(README, "Moving targets and observers").
"""
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from place_addon.core import scene_builders as B  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402


def moving_target_scene(distance=2.4, duration=3.0):
    objs = [B.table_object("counter", (0.0, 0.0), (5.0, 0.8), height=0.9)]
    objs += B.walls_objects((-6.0, -6.0), (6.0, 6.0))
    start_x = -1.6
    data = B.scene_dict(objs, target=("parcel", (start_x, 0.0, 0.95)),
                        observer=("viewer", (0.4, 2.2, 1.6)),
                        demonstrator=((-4.5, -4.5), 30.0),
                        action={"type": "point", "preferred_distance": 1.0})
    n = 7
    data["target"]["motion"] = [{"t": duration * i / (n - 1),
                                 "position": [start_x + distance * i / (n - 1), 0.0, 0.95]} for i in range(n)]
    return data


def main():
    data = moving_target_scene()
    scene_from_dict(data)
    path = os.path.join(HERE, "moving_target.json")
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1)
    print(f"wrote {path}: {len(data['objects'])} objects, {len(data['target']['motion'])} target samples")


if __name__ == "__main__":
    main()
