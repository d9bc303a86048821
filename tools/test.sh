#!/usr/bin/env bash
# The whole test suite, on both supported Blender generations:
#   Python 3.11 + bpy 4.5 LTS, and Python 3.13 + the newest bpy 5.x.
# Creates the pinned virtual environments on first use (tools/venv.sh).
# Extra arguments go to pytest (e.g. tools/test.sh -k bvh).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
status=0
for env in py311-bpy45 py313-bpy5; do
  py="$(tools/venv.sh "$env")"
  echo "=== $env: $("$py" -c 'import sys, bpy; print("Python", sys.version.split()[0], "bpy", bpy.app.version_string)')"
  "$py" -m pytest -q -p no:cacheprovider tests "$@" || status=$?
done
exit $status
