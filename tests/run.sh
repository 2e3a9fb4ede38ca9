#!/usr/bin/env bash
# The project's test command. It builds its own virtual environments and runs the suite on every
# Python the add-on meets:
#   np1     numpy 1.26 (as in the bpy wheels), no Blender: the core, fields, pipeline
#   np2     numpy 2.x (as in Debian's Blender 5.2), no Blender
#   bpy45   the bpy 4.5 LTS wheel (Python 3.11): everything, Blender tests included
#   bpy50   the bpy 5.0.1 wheel (Python 3.11): everything
# Tests that need the real Blender binary (../shared/tools/real-blender) run where it is set up
# and skip with a reason elsewhere.
#   tests/run.sh                  all four
#   PTREE_ENVS="np1 bpy50" tests/run.sh    a subset;  extra arguments go to pytest
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python3.11}
command -v "$py" >/dev/null || py=python3
envs=${PTREE_ENVS:-"np1 np2 bpy45 bpy50"}
for env in $envs; do
  case "$env" in
    np1)   spec=("numpy==1.26.4") ;;
    np2)   spec=("numpy>=2.1,<3") ;;
    bpy45) spec=("bpy==4.5.*" "numpy==1.26.4") ;;
    bpy50) spec=("bpy==5.0.1" "numpy==1.26.4" "distributed>=2024.1") ;;   # the Dask farm tests
    *) echo "unknown test environment $env" >&2; exit 2 ;;
  esac
  venv=".venv-test-$env"
  [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --upgrade "${spec[@]}" pytest hypothesis scipy
  # the scientific volume readers' libraries, from the wheels the extension bundles (offline)
  "$venv/bin/python" -m pip install -q --no-deps ptree_addon/wheels/*.whl
  echo "== $env: numpy $("$venv/bin/python" -c 'import numpy; print(numpy.__version__)') =="
  "$venv/bin/python" -m pytest -q -p no:cacheprovider tests "$@"
done
