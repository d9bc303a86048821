#!/usr/bin/env bash
# The main job: on a fresh machine, set up what is needed and bake the living-room scene
# headlessly with the built-in library; writes out/living_room_baked.blend and the
# contact sheet out/living_room_sheet.png, prints the chosen placement and timings.
#   tools/bake_living_room.sh [ENV]      ENV: py311-bpy45 (default) or py313-bpy5
# With a Blender executable the same is:
#   blender -b sample_scenes/living_room.blend -c place --target fax --observer viewer \
#     --output out/living_room_baked.blend --preview out/living_room_sheet.png
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="$(tools/venv.sh "${1:-py311-bpy45}")"
[ -f sample_scenes/living_room.blend ] || "$py" sample_scenes/build_blend_scenes.py living_room >&2
mkdir -p out
exec "$py" tools/place_cli.py sample_scenes/living_room.blend --target fax --observer viewer \
  --output out/living_room_baked.blend --preview out/living_room_sheet.png
