#!/usr/bin/env bash
# Create (or reuse) a project virtual environment with pinned versions.
#   tools/venv.sh py311-bpy45   -> .venv/py311-bpy45  (Python 3.11, bpy 4.5 LTS)
#   tools/venv.sh py313-bpy5    -> .venv/py313-bpy5   (Python 3.13, newest bpy 5.x)
# Prints the environment's python path on stdout; progress goes to stderr.
# The environment is rebuilt when its requirements file changes.
set -euo pipefail
name="$1"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
req="$root/tools/requirements/$name.txt"
[ -f "$req" ] || { echo "tools/venv.sh: unknown environment '$name' (no $req)" >&2; exit 2; }
case "$name" in
  py311-*) base="${PLACE_PYTHON311:-$(command -v python3.11 || true)}"
           [ -n "$base" ] || base="$(command -v python3)";;
  py313-*) base="${PLACE_PYTHON313:-/root/.pyenv/versions/3.13.0/bin/python}"
           [ -x "$base" ] || base="$(command -v python3.13 || true)";;
esac
[ -n "${base:-}" ] && [ -x "$base" ] || { echo "tools/venv.sh: no Python interpreter for $name" >&2; exit 2; }
venv="$root/.venv/$name"
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setting up $venv from $req (first run downloads bpy, a few hundred MB)" >&2
  rm -rf "$venv"
  "$base" -m venv "$venv"
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req" >&2
  echo "$want" > "$stamp"
fi
echo "$venv/bin/python"
