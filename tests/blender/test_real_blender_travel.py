"""Glyphs that travel, in the real Blender 5.2 (Debian's binary; the helpers and the skip are
test_real_blender's): the extension passes Blender's own validator and Blender's own build
gives the same zip; a baked animation renders the same glyphs with and without the add-on
(``--factory-startup``); USD export, which needs ``pxr`` (this build has none), is refused
with that reason and writes nothing. These skip, with the reason, where the tool is absent."""
import hashlib
import json
import os
import sys
import zipfile

import numpy as np
import pytest

from tests.blender.pictures import glyph_mask, png_rgb
from tests.blender.test_real_blender import REASON, ROOT, blender, tree, work  # noqa: F401

pytestmark = pytest.mark.skipif(bool(REASON), reason=REASON or "available")


def _zip_contents(path) -> dict:
    with zipfile.ZipFile(path) as z:
        return {i.filename: hashlib.sha256(z.read(i)).hexdigest() for i in z.infolist()
                if not i.is_dir()}


def _ours(out_dir) -> str:
    """.ci/build_extension.py's zip of the tree() copy (the one Blender reads too)."""
    sys.path.insert(0, os.path.join(ROOT, ".ci"))
    import build_extension
    build_extension.PKG = os.path.join(tree(), "ptree_addon")
    try:
        return build_extension.build(str(out_dir))
    finally:
        build_extension.PKG = os.path.join(ROOT, "ptree_addon")


def test_the_extension_passes_blenders_validator_and_blender_builds_the_same(tmp_path):
    """`blender --command extension validate` on the zip (it refused the 79-character tagline
    before), and `blender --command extension build` of the same source: the same files with
    the same bytes as .ci/build_extension.py's zip."""
    ours = _ours(tmp_path / "ours")
    r = blender(["--command", "extension", "validate", ours])
    print(r.stdout[-2000:], r.stderr[-2000:])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "Success parsing TOML" in r.stdout + r.stderr
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    r = blender(["--command", "extension", "build", "--source-dir",
                 os.path.join(tree(), "ptree_addon"), "--output-dir", str(theirs)])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    (built,) = list(theirs.glob("*.zip"))
    assert built.name == os.path.basename(ours)
    a, b = _zip_contents(ours), _zip_contents(built)
    assert sorted(a) == sorted(b) and a == b
    assert "blender_manifest.toml" in a and any(n.startswith("wheels/") for n in a)


def _render(blend, out, frames, addon: bool):
    flags = ["--addons", "bl_ext.user_default.ptree_addon"] if addon else ["--factory-startup"]
    args = ["-b", str(blend), *flags, "-o", str(out) + "_#"]
    for f in frames:
        args += ["-f", str(f)]
    r = blender(args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    return {f: png_rgb(f"{out}_{f}.png") for f in frames}


def _differ(a, b) -> float:
    """Fraction of pixels whose colour differs."""
    return float((np.abs(a - b).max(axis=-1) > 0).mean())


def test_a_baked_animation_renders_the_same_glyphs_without_the_add_on(work):
    """A 12-frame animated scatter baked by the installed extension and saved; frames 3 and 9
    rendered with the add-on enabled and with --factory-startup (no add-on: a farm node):
    the glyph masks are equal pixel for pixel and so are the colours; the two frames differ
    in both. Unbaked, the same file without the add-on renders the saved frame's glyphs on
    every frame (what the object's note says)."""
    import bpy  # noqa: F401  (the wheel loads the pictures)
    from tests.blender.test_animation import write_sequence
    d, z = work
    seq = d / "travel12"
    seq.mkdir(exist_ok=True)
    first = write_sequence(seq, n=24, frames=12)
    pics, notes = {}, {}
    for kind in ("unbaked", "baked"):
        blend = d / f"travel_{kind}.blend"
        r = blender(["-b", "--factory-startup", "-P", "tests/blender/realblender_anim_check.py",
                     "--", z, first, str(blend), "12"] + (["bake"] if kind == "baked" else []))
        assert r.returncode == 0 and blend.exists(), r.stdout[-3000:] + r.stderr[-2000:]
        notes[kind] = next(ln for ln in r.stdout.splitlines() if ln.startswith("NOTE "))
        for addon in (True, False):
            pics[kind, addon] = _render(blend, d / f"{kind}_{'addon' if addon else 'plain'}",
                                        (3, 9), addon)
    figures = {}
    for kind in ("unbaked", "baked"):
        for addon in (True, False):
            p = pics[kind, addon]
            figures[f"{kind} {'with' if addon else 'without'} the add-on: frames 3/9 differ"] = \
                _differ(p[3], p[9])
    for f in (3, 9):
        a, b = pics["baked", True][f], pics["baked", False][f]
        ga, gb = glyph_mask(a), glyph_mask(b)
        figures[f"baked frame {f}: glyph pixels (add-on / none), mask mismatches, max |rgb|"] = \
            (int(ga.sum()), int(gb.sum()), int((ga != gb).sum()), float(np.abs(a - b).max()))
        assert ga.mean() > 0.005, f                               # glyphs are in the picture
        assert np.array_equal(ga, gb), f                          # glyph pixel for glyph pixel
        assert np.abs(a - b).max() < 1e-6, f                      # and colour for colour
    print(json.dumps(figures, indent=1))
    assert figures["baked without the add-on: frames 3/9 differ"] > 0.005
    assert figures["baked with the add-on: frames 3/9 differ"] > 0.005
    # unbaked, without the add-on: the saved frame on every frame, as the note says
    assert figures["unbaked without the add-on: frames 3/9 differ"] == 0.0
    assert "Not baked" in notes["unbaked"] and "Bake glyph animation" in notes["unbaked"]
    assert "Baked frames 1-12" in notes["baked"]


def test_usd_export_is_refused_where_blender_has_no_pxr(work):
    """Debian's 5.2 is built without USD: the batch's --usd exits 2 before any work and the
    operator reports why in the status bar (a RuntimeError from a script); nothing written."""
    d, z = work
    target = d / "nopxr.usda"
    r = blender(["-b", "--factory-startup", "-P", "ptree_addon/batch.py", "--",
                 "--volume", str(d / "plume.vdb"), "--count", "300", "--usd", str(target)])
    assert r.returncode == 2, r.stdout[-2000:] + r.stderr[-2000:]
    assert "--usd: USD export needs pxr, OpenUSD's Python module" in r.stderr
    assert "ptree batch: plume" not in r.stdout            # refused before the scatter
    code = f"""
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
assert bpy.ops.extensions.package_install_files(filepath={str(z)!r}, repo="user_default",
                                                enable_on_install=True) == {{'FINISHED'}}
bpy.ops.ptree.load_points  # registered
try:
    bpy.ops.ptree.export_usd(filepath={str(target)!r})
except RuntimeError as e:
    print("REFUSED", str(e).replace(chr(10), " "))
"""
    script = d / "nopxr_check.py"
    script.write_text(code)
    r = blender(["-b", "--factory-startup", "-P", str(script)])
    assert "REFUSED" in r.stdout and "USD export needs pxr" in r.stdout, r.stdout[-3000:]
    assert not target.exists() and not list(d.glob(".nopxr.usda*"))
