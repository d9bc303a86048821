"""Write the JSON sample scenes of this folder from the programmatic builders.

    python sample_scenes/build_json_scenes.py

living_room.json: a coffee table with a fax on it, a seated observer on a sofa, a
house plant (opacity 0.5) that blocks part of the candidate placements, a rug
(walkable, transparent), a shelf, an armchair and walls.
narrow_passage.json: a room split by a wall with a single 0.6 m gap that the
demonstrator (body radius 0.25 m) must pass to reach a table.
table_objects.json: the living room with a cup and a book beside the fax; a tour
``targets`` list visits all three (Fig. 18-19).
arm_obstacle.json: a cup behind a lamp on a table; the arm avoids the lamp (Fig. 20).
short_range.json: the start is 0.6 m from the placement; short-range stepping (Fig. 13).
observers.json (JSON only): three observers around an open table, a cabinet hiding one
of them from part of the placements (README "Several observers").
urgency.json (JSON only): the observer across the table, the start on its far side: the
comfortable placement is a long walk around it (README "Urgency").
"""
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from place_addon.core import scene_builders  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402



def main():
    for stem, build in {**scene_builders.SAMPLE_SCENES, **scene_builders.JSON_SAMPLE_SCENES}.items():
        data = build()
        scene_from_dict(data)  # refuse to write a scene our own validator rejects
        path = os.path.join(HERE, f"{stem}.json")
        with open(path, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1)
        print(f"wrote {path}: {len(data['objects'])} objects")


if __name__ == "__main__":
    main()
