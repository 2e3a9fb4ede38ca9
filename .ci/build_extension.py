#!/usr/bin/env python3
"""Build the installable extension zip: dist/ptree_addon-<version>.zip.

    python3 .ci/build_extension.py [--out DIR]

The zip holds the package's files at its root (blender_manifest.toml beside __init__.py), which
is the layout Blender's Install from Disk and `blender --command extension build` agree on. It
is what Blender would build itself, made without needing a Blender binary. The manifest's
``wheels`` (``ptree_addon/wheels/*.whl``: the scientific volume readers' libraries) go in at
the paths the manifest names; a listed wheel that is missing, or a wheel in the folder that is
not listed, stops the build.
"""
import argparse
import fnmatch
import os
import sys
import zipfile

try:
    import tomllib
except ImportError:   # Python < 3.11
    tomllib = None

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = os.path.join(ROOT, "ptree_addon")
EXCLUDE = ("__pycache__", "*.pyc", ".*")


def manifest():
    path = os.path.join(PKG, "blender_manifest.toml")
    with open(path, "rb") as f:
        text = f.read()
    if tomllib is None:
        import re
        ver = re.search(rb'^version\s*=\s*"([^"]+)"', text, re.M).group(1).decode()
        wheels = re.findall(rb'"(\./wheels/[^"]+\.whl)"', text)
        return {"id": "ptree_addon", "version": ver, "wheels": [w.decode() for w in wheels]}
    m = tomllib.loads(text.decode())
    for key in ("schema_version", "id", "version", "name", "type", "blender_version_min",
                "license", "maintainer", "tagline"):
        if key not in m:
            sys.exit(f"blender_manifest.toml lacks {key!r}")
    return m


def check_wheels(m) -> None:
    """Every wheel the manifest lists is there, pure Python, and every wheel there is listed."""
    listed = [os.path.normpath(os.path.join(PKG, w)) for w in m.get("wheels", [])]
    for w in listed:
        if not os.path.isfile(w):
            sys.exit(f"blender_manifest.toml lists a wheel that is missing: {w}")
        if not w.endswith("-none-any.whl"):
            sys.exit(f"not a pure-Python wheel (the extension must install everywhere): {w}")
    folder = os.path.join(PKG, "wheels")
    present = [os.path.normpath(os.path.join(folder, n)) for n in os.listdir(folder)
               if n.endswith(".whl")] if os.path.isdir(folder) else []
    extra = sorted(set(present) - set(listed))
    if extra:
        sys.exit(f"wheels in {folder} that blender_manifest.toml does not list: {extra}")


def build(out_dir):
    m = manifest()
    check_wheels(m)
    os.makedirs(out_dir, exist_ok=True)
    out = os.path.join(out_dir, f"{m['id']}-{m['version']}.zip")
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for dirpath, dirnames, filenames in os.walk(PKG):
            dirnames[:] = sorted(d for d in dirnames
                                 if not any(fnmatch.fnmatch(d, p) for p in EXCLUDE))
            for name in sorted(filenames):
                if any(fnmatch.fnmatch(name, p) for p in EXCLUDE):
                    continue
                full = os.path.join(dirpath, name)
                z.write(full, os.path.relpath(full, PKG))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "dist"))
    print(build(ap.parse_args().out))
