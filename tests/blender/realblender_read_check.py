"""Run inside a real Blender: read VDB files with the add-on's own reader (Blender's openvdb)
and write what was read as JSON, for the wheel's reader to compare against.

    blender -b --factory-startup -P tests/blender/realblender_read_check.py -- OUT.json FILE...
"""
import hashlib
import json
import os
import sys

sys.path.insert(0, os.getcwd())
from ptree_addon.io import vdb  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1:]
out, files = args[0], args[1:]
res = {}
for f in files:
    g = vdb.read_vdb(f, "density")
    res[f] = {"shape": list(g.values.shape), "sum": float(g.values.astype("float64").sum()),
              "sha": hashlib.sha256(g.values.tobytes()).hexdigest(),
              "index_to_world": g.index_to_world.tolist()}
with open(out, "w") as fh:
    json.dump(res, fh)
print("READ", len(res))
