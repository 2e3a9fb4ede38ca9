#!/usr/bin/env bash
# The project's test command: builds its own virtual environments and runs the suite on both numpy
# lines the add-on meets (numpy 1.26 as in the bpy wheels, numpy 2.x as in Debian's Blender 5.2).
#   tests/run.sh            both lines
#   PTREE_NUMPY=1 tests/run.sh   only numpy 1.26;  PTREE_NUMPY=2 only numpy 2
set -euo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-python3.11}
command -v "$py" >/dev/null || py=python3
lines=${PTREE_NUMPY:-"1 2"}
for line in $lines; do
  venv=".venv-test-np$line"
  if [ "$line" = 1 ]; then spec="numpy==1.26.4"; else spec="numpy>=2.1,<3"; fi
  if [ ! -x "$venv/bin/python" ]; then
    "$py" -m venv "$venv"
  fi
  "$venv/bin/python" -m pip install -q --upgrade "$spec" pytest hypothesis scipy
  echo "== numpy $("$venv/bin/python" -c 'import numpy; print(numpy.__version__)') =="
  "$venv/bin/python" -m pytest -q tests "$@"
done
