#!/usr/bin/env bash
# The headless demo on a bundled example: scatters arrows along the plume's velocity and writes
# demo/plume_demo.blend and demo/plume_demo.png. Makes its own environment with the bpy wheel
# (Blender as a Python module, ~375 MB, from PyPI) on a fresh machine.
#   blend_examples/demo.sh            # with the bpy wheel
#   BLENDER=/path/to/blender blend_examples/demo.sh     # with a Blender binary instead
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p demo
args=(--volume blend_examples/plume.vdb --count 8000 --orient VECTOR --glyph ARROW
      --scale-by-value 0.6 --out demo/plume_demo.blend --render demo/plume_demo.png)
if [ -n "${BLENDER:-}" ]; then
  exec "$BLENDER" -b --factory-startup -P ptree_addon/batch.py -- "${args[@]}"
fi
py=${PYTHON:-python3.11}
command -v "$py" >/dev/null || { echo "needs python3.11 (the bpy wheels' Python)" >&2; exit 2; }
venv=.venv-demo
[ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q "bpy==5.0.1" "numpy==1.26.4"
exec "$venv/bin/python" -m ptree_addon.batch "${args[@]}"
