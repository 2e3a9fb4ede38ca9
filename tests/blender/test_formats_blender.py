"""The File source in Blender: scientific volumes (MRC/CCP4, NIfTI, TIFF, DICOM, .vti) through
the panel's settings, the operator, the batch CLI's ``--volume FILE`` and the installed
extension zip, whose bundled wheels must be what reads them."""
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
mrcfile = pytest.importorskip("mrcfile", reason="tests/run.sh installs the bundled wheels")

from ptree_addon.io import formats  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from tests.io import format_files as tf  # noqa: E402


def run_py(args, tmp_path, timeout=300):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender-user"),
               PYTHONPATH=ROOT)
    return subprocess.run([sys.executable] + args, cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def plume_map(tmp_path_factory):
    """The plume as a cryo-EM-like map: columns along Z, rows along X, sections along Y, with
    an origin (Angstrom)."""
    sys.path.insert(0, ROOT)
    from blend_examples.make_examples import plume_fields
    d, _, h, o = plume_fields((16, 18, 24))
    path = tmp_path_factory.mktemp("map") / "plume.map"
    tf.write_mrc(path, np.ascontiguousarray(d.transpose(1, 0, 2)), voxel=(h, h, h),
                 axes=(3, 1, 2), origin=tuple(float(c) for c in o))
    return str(path)


@pytest.fixture
def context(addon, scene):
    """Blender's context: the add-on registered (from the first test that asks until the module
    ends) and an empty scene and cache (the fixtures in conftest.py)."""
    yield bpy.context


def _glyph_positions(obj):
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64) @ np.array(obj.matrix_world)[:3, :3].T + \
        np.array(obj.matrix_world)[:3, 3]


def _outputs():
    return [o for o in bpy.data.objects if o.get("ptree_output")]


def _in_data(g, world):
    inv = np.linalg.inv(g.index_to_world)
    x = (np.c_[world, np.ones(len(world))] @ inv.T)[:, :3]
    j = np.clip(np.floor(x).astype(int), 0, np.array(g.shape) - 1)
    return g.values[j[:, 0], j[:, 1], j[:, 2]] > 0


def test_file_source_scatters_a_map_and_a_new_unit_scale_keeps_the_tree(context, plume_map):
    p = context.scene.ptree
    p.source = "FILE"
    p.file_path = plume_map
    assert bpy.ops.ptree.scatter_glyphs(count=800, orient="GRADIENT") == {'FINISHED'}
    (obj,) = _outputs()
    assert obj.get("ptree_source") == "FILE:plume"
    g = formats.read(plume_map)
    world = _glyph_positions(obj)
    assert len(world) == 800 and np.all(_in_data(g, world))
    # mm -> m style rescale: the same glyphs, ten times closer to the origin, tree from cache
    p.unit_scale = 0.1
    assert bpy.ops.ptree.scatter_glyphs(count=800, orient="GRADIENT") == {'FINISHED'}
    assert p.stat_cached
    (obj,) = _outputs()
    np.testing.assert_allclose(_glyph_positions(obj), 0.1 * world, rtol=1e-5, atol=1e-6)


def test_panel_file_line_describes_the_file_or_says_why_not(context, plume_map, tmp_path):
    from ptree_addon.blender.ui import source_panels
    info, error = source_panels.file_info(plume_map)
    assert error == "" and formats.describe(info).startswith("MRC/CCP4 map, 16x18x24")
    junk = tmp_path / "junk.map"
    junk.write_bytes(b"x" * 3000)
    info, error = source_panels.file_info(str(junk))
    assert info is None and "not a readable MRC/CCP4 map" in error
    assert source_panels.file_info(str(tmp_path / "gone.map"))[0] is None


def test_dicom_file_source_is_named_after_its_series_folder(context, tmp_path):
    px = (tf.blob((6, 7, 5)).transpose(2, 1, 0) * 1000).astype(np.uint16)
    tf.write_series(str(tmp_path / "CT_head"), px, [1, 0, 0], [0, 1, 0], [0, 0, 2], [0, 0, 0],
                    1, 1)
    p = context.scene.ptree
    p.source = "FILE"
    p.file_path = str(tmp_path / "CT_head" / "IM0002")        # one file of the series
    assert bpy.ops.ptree.scatter_glyphs(count=300, orient="NONE") == {'FINISHED'}
    (obj,) = _outputs()
    assert obj.get("ptree_source") == "FILE:CT_head"
    assert np.all(_in_data(formats.read(str(tmp_path / "CT_head")), _glyph_positions(obj)))


def test_file_source_bad_file_leaves_the_scene_as_it_was(context, tmp_path):
    bad = tmp_path / "broken.map"
    bad.write_bytes(b"not a map at all" * 100)
    p = context.scene.ptree
    p.source = "FILE"
    p.file_path = str(bad)
    before = set(bpy.data.objects.keys())
    with pytest.raises(RuntimeError) as e:
        bpy.ops.ptree.scatter_glyphs(count=100)
    assert "broken.map" in str(e.value)
    assert set(bpy.data.objects.keys()) == before


def test_file_source_4d_nifti_reads_the_scene_frame(context, tmp_path):
    nib = pytest.importorskip("nibabel")
    v = np.zeros((8, 8, 8, 3), np.float32)
    for t in range(3):              # a blob in a different corner per time point
        v[t * 2:t * 2 + 2, 1:3, 1:3, t] = 1.0
    path = str(tmp_path / "four.nii")
    nib.save(nib.Nifti1Image(v, np.eye(4)), path)
    p = context.scene.ptree
    p.source = "FILE"
    p.file_path = path
    for frame, t in ((1, 0), (3, 2), (9, 2)):        # frame 1 is the first volume; past the end
        context.scene.frame_set(frame)
        assert bpy.ops.ptree.scatter_glyphs(count=200, orient="NONE") == {'FINISHED'}
        (obj,) = _outputs()
        world = _glyph_positions(obj)
        # index space = world (identity affine, voxel centres at integers)
        x = world[:, 0] + 0.5
        assert np.all((x >= 2 * t) & (x <= 2 * t + 2)), (frame, x.min(), x.max())


def _slice_folder(tmp_path, shape=(12, 10, 6)):
    """A blob as a folder of 8-bit PNG slices (as a CT exported by a viewer)."""
    sys.path.insert(0, os.path.join(ROOT, "tests", "io"))
    from test_image import write_png
    v = tf.blob(shape)
    v = v / v.max()
    folder = tmp_path / "slices"
    folder.mkdir()
    for z in range(shape[2]):
        rgba = np.ones(shape[:2] + (4,))
        rgba[..., :3] = v[:, :, z, None]
        write_png(folder / f"slice_{z + 1:03d}.png", rgba)
    return str(folder)


def test_file_source_reads_a_folder_of_image_slices_as_the_slice_stack_does(context, tmp_path):
    """A folder of slices chosen as File (the panel says "image slices" for it) scatters as the
    Slice stack source does, with the stack's voxel size; its unit scale places the glyphs and
    keeps the tree; a new voxel size builds a new one. It was refused before."""
    from ptree_addon.blender.ui import source_panels
    folder = _slice_folder(tmp_path)
    info, error = source_panels.file_info(folder)
    assert error == "" and formats.describe(info) == "image slices"
    p = context.scene.ptree
    p.source = "STACK"
    p.stack_folder = folder
    p.voxel_size = (1.0, 1.0, 2.0)
    assert bpy.ops.ptree.scatter_glyphs(count=600, orient="NONE") == {'FINISHED'}
    (stack_obj,) = _outputs()
    want = _glyph_positions(stack_obj)
    bpy.ops.ptree.clear_glyphs()
    p.source = "FILE"
    p.file_path = folder
    assert bpy.ops.ptree.scatter_glyphs(count=600, orient="NONE") == {'FINISHED'}
    (obj,) = _outputs()
    assert obj.get("ptree_source") == "FILE:slices"
    world = _glyph_positions(obj)
    np.testing.assert_allclose(world, want, rtol=1e-6, atol=1e-6)
    assert np.ptp(world[:, 2]) > 6.0         # 6 slices 2 apart: z spans up to 12, not 6
    p.unit_scale = 0.5
    assert bpy.ops.ptree.scatter_glyphs(count=600, orient="NONE") == {'FINISHED'}
    assert p.stat_cached
    np.testing.assert_allclose(_glyph_positions(_outputs()[0]), 0.5 * want, rtol=1e-5,
                               atol=1e-6)
    p.voxel_size = (1.0, 1.0, 1.0)           # the stack's setting is in the File's tree key
    assert bpy.ops.ptree.scatter_glyphs(count=600, orient="NONE") == {'FINISHED'}
    assert not p.stat_cached


def test_batch_volume_reads_a_folder_of_image_slices(tmp_path):
    folder = _slice_folder(tmp_path)
    out = tmp_path / "slices.blend"
    r = run_py(["-m", "ptree_addon.batch", "--volume", folder, "--voxel-size", "1", "1", "2",
                "--count", "300", "--orient", "NONE", "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "image slices" in r.stdout and "300 glyphs" in r.stdout and out.exists()


def test_batch_volume_reads_a_map_by_its_content(tmp_path, plume_map):
    out = tmp_path / "map.blend"
    r = run_py(["-m", "ptree_addon.batch", "--volume", plume_map, "--count", "700",
                "--orient", "NONE", "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "MRC/CCP4 map, 16x18x24" in r.stdout and "700 glyphs" in r.stdout
    code = f"""
import bpy, numpy as np, os
bpy.ops.wm.open_mainfile(filepath={str(out)!r})
o = [o for o in bpy.data.objects if o.get("ptree_output")][0]
co = np.empty(3 * len(o.data.vertices), np.float32); o.data.vertices.foreach_get("co", co)
np.save({str(tmp_path / "co.npy")!r}, co.reshape(-1, 3) @ np.array(o.matrix_world)[:3, :3].T
        + np.array(o.matrix_world)[:3, 3])
os._exit(0)
"""
    r = run_py(["-c", code], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    world = np.load(tmp_path / "co.npy").astype(np.float64)
    assert len(world) == 700 and np.all(_in_data(formats.read(plume_map), world))


def test_batch_volume_refuses_an_unknown_file_naming_it(tmp_path):
    junk = tmp_path / "junk.dat"
    junk.write_bytes(b"\x00" * 4096)
    r = run_py(["-m", "ptree_addon.batch", "--volume", str(junk), "--count", "10"], tmp_path)
    assert r.returncode == 1, r.stderr
    assert "junk.dat" in r.stderr and "not a volume file" in r.stderr


_ONLY_BUNDLED = '''
import importlib.abc, importlib.machinery, os, sys
USER = os.environ["BLENDER_USER_RESOURCES"]
LIBS = {"mrcfile", "nibabel", "tifffile", "pydicom"}
class OnlyBundled(importlib.abc.MetaPathFinder):
    """The format libraries may come only from the extension's installed wheels (under the
    Blender user folder), never from this Python's own site-packages."""
    def find_spec(self, name, path, target=None):
        if name in LIBS:
            spec = importlib.machinery.PathFinder.find_spec(
                name, [p for p in sys.path if p.startswith(USER)])
            if spec is None:
                raise ModuleNotFoundError(f"{name} is not installed from the extension")
            return spec
        return None
sys.meta_path.insert(0, OnlyBundled())
'''


def test_extension_zip_reads_a_map_through_its_bundled_wheel(tmp_path, plume_map):
    """Install from Disk (offline) of the built zip; the installed add-on reads an MRC map with
    the mrcfile the zip carries, and scatters it."""
    sys.path.insert(0, os.path.join(ROOT, ".ci"))
    import build_extension
    zip_path = build_extension.build(str(tmp_path / "dist"))
    code = _ONLY_BUNDLED + f"""
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
assert "mrcfile" not in sys.modules
r = bpy.ops.extensions.package_install_files(filepath={zip_path!r}, repo="user_default",
                                              enable_on_install=True)
assert r == {{'FINISHED'}}, r
assert "mrcfile" not in sys.modules       # installed, not imported: nothing read yet
p = bpy.context.scene.ptree
p.source = "FILE"; p.file_path = {plume_map!r}
assert bpy.ops.ptree.scatter_glyphs(count=321, orient="NONE") == {{'FINISHED'}}
import mrcfile
print("MRCFILE", mrcfile.__version__, mrcfile.__file__)
o = [o for o in bpy.data.objects if o.get("ptree_output")][0]
print("GLYPHS", len(o.data.vertices))
sys.stdout.flush()
os._exit(0 if mrcfile.__file__.startswith(USER) else 3)
"""
    r = run_py(["-c", code], tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "GLYPHS 321" in r.stdout and "MRCFILE 1.5.4" in r.stdout
    assert str(tmp_path / "blender-user") in r.stdout


def _real_blender():
    """The real-Blender test module: imported once (its import asks the tool whether Blender
    runs, which takes seconds)."""
    from tests.blender import test_real_blender
    return test_real_blender


def _real_blender_reason():
    rb = _real_blender()
    return rb.REASON, rb.TOOL


def test_real_blender_installs_the_zip_and_reads_every_format(tmp_path, plume_map):
    """Debian's Blender 5.2 (Python 3.14, numpy 2): the zip's wheels install and import there,
    a map scatters with the File source, and a file of every format reads."""
    reason, tool = _real_blender_reason()
    if reason:
        pytest.skip(reason)
    nib = pytest.importorskip("nibabel")
    tifffile = pytest.importorskip("tifffile")
    sys.path.insert(0, os.path.join(ROOT, ".ci"))
    import build_extension
    zip_path = build_extension.build(str(tmp_path / "dist"))
    v = tf.blob((10, 12, 14))
    nii = str(tmp_path / "v.nii.gz")
    nib.save(nib.Nifti1Image(v, tf.sheared_affine()), nii)
    tif = str(tmp_path / "v.ome.tif")
    tifffile.imwrite(tif, (v.transpose(2, 1, 0) * 1000).astype(np.uint16),
                     metadata={"axes": "ZYX", "PhysicalSizeX": 0.5})
    vti = tf.write_vti(tmp_path / "v.vti", v, encoding="base64", compress=True)
    tf.write_series(str(tmp_path / "dcm"), (v.transpose(2, 1, 0) * 1000).astype(np.uint16),
                    *tf.oblique()[:2], 2.0 * tf.oblique()[2], [0, 0, 0], 0.8, 0.8)
    r = subprocess.run([tool, "blender", "-b", "--factory-startup", "-P",
                        "tests/blender/realblender_formats_check.py", "--", zip_path,
                        plume_map, nii, tif, vti, str(tmp_path / "dcm")],
                       cwd=_real_blender().tree(), capture_output=True, text=True, timeout=600)
    print(r.stdout[-4000:])
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "FAILURES []" in r.stdout and "python 3.14" in r.stdout


# ----------------------------------------------------------------- Add volume: see the data too
def _volume_objects():
    from ptree_addon.blender.service import data_volume
    return [o for o in bpy.data.objects if o.get(data_volume.VOLUME_PROP)]


def _world_box(obj):
    import mathutils
    c = np.array([list(obj.matrix_world @ mathutils.Vector(v)) for v in obj.bound_box])
    return c.min(axis=0), c.max(axis=0)


def _grid_box(g, inset=0.0):
    """The world box of the grid's index box [inset, n - inset] (0: its voxels' outer faces;
    0.5: its outermost voxel centres)."""
    n = np.array(g.shape, dtype=np.float64)
    corners = np.array([[i, j, k] for i in (inset, n[0] - inset) for j in (inset, n[1] - inset)
                        for k in (inset, n[2] - inset)])
    w = g.index_to_world_points(corners)
    return w.min(axis=0), w.max(axis=0)


@pytest.fixture
def temp_folder(monkeypatch, tmp_path):
    """An unsaved .blend writes its volume to <temp>/ptree_volumes: here, a test folder."""
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    return tmp_path / "tmp" / "ptree_volumes"


def _sheared_nifti(tmp_path, shape=(8, 16, 24)):
    """A NIfTI with a sheared, rotated sform; dims multiples of 8 (Blender's bound box of a
    volume is its grid's active leaf nodes, 8^3 voxels: a box a leaf multiple is exact) and
    values positive everywhere, so every voxel is active."""
    nib = pytest.importorskip("nibabel")
    raw = (tf.blob(shape) + 0.05).astype(np.float32)
    path = str(tmp_path / "brain.nii")
    nib.save(nib.Nifti1Image(raw, tf.sheared_affine()), path)
    return path


def test_add_volume_places_the_data_where_the_glyphs_are_and_rerun_replaces_it(
        context, tmp_path, temp_folder):
    from ptree_addon.io import vdb_read, vdb_write
    path = _sheared_nifti(tmp_path)
    p = context.scene.ptree
    p.source, p.file_path, p.unit_scale, p.add_volume = "FILE", path, 0.01, True
    assert bpy.ops.ptree.scatter_glyphs(count=400) == {'FINISHED'}
    (vol,) = _volume_objects()
    assert vol.type == 'VOLUME' and vol.get("ptree_volume_of") == "FILE:brain"
    file = bpy.path.abspath(vol.data.filepath)
    assert os.path.dirname(file) == str(temp_folder)       # unsaved .blend: the temp folder
    g = formats.read(path)
    g.index_to_world = np.diag([0.01, 0.01, 0.01, 1.0]) @ g.index_to_world   # the unit scale
    # the grid's index-to-world (Blender's matrix_object, VDB index = voxel centre) in the world
    grid = vol.data.grids["density"]
    m = np.array(vol.matrix_world) @ np.array(grid.matrix_object)
    np.testing.assert_allclose(m, vdb_write.vdb_affine(g.index_to_world), atol=1e-6)
    # Blender's bound box of the volume: 5.0 and 5.2 span the voxels' faces, 4.5 their centres
    lo, hi = _world_box(vol)
    inset = 0.5 if bpy.app.version < (5, 0, 0) else 0.0
    want_lo, want_hi = _grid_box(g, inset)
    np.testing.assert_allclose(lo, want_lo, atol=1e-5)
    np.testing.assert_allclose(hi, want_hi, atol=1e-5)
    # the values read back from the .vdb are the array, on the file's own lattice (no scale)
    back = vdb_read.read_vdb(file, "density")
    np.testing.assert_array_equal(back.values, g.values)
    np.testing.assert_allclose(back.index_to_world, formats.read(path).index_to_world,
                               atol=1e-9)
    # re-run, downsampled: the same object gets the new data (no duplicate), the tree is not
    # rebuilt for a new unit scale, and the stale datablock is gone
    assert bpy.ops.ptree.scatter_glyphs(count=400, downsample=2) == {'FINISHED'}
    (again,) = _volume_objects()
    assert again == vol and len(bpy.data.volumes) == 1
    g2 = formats.read(path, downsample=2)
    np.testing.assert_allclose(np.array(vol.matrix_world) @
                               np.array(vol.data.grids["density"].matrix_object),
                               np.diag([0.01, 0.01, 0.01, 1]) @ vdb_write.vdb_affine(
                                   g2.index_to_world), atol=1e-6)
    shown = vol.data
    p.unit_scale = 0.02
    assert bpy.ops.ptree.scatter_glyphs(count=400, downsample=2) == {'FINISHED'}
    assert p.stat_cached and len(_volume_objects()) == 1
    np.testing.assert_allclose(np.array(vol.matrix_world), np.diag([0.02, 0.02, 0.02, 1]))
    assert vol.data == shown            # the same data: only the object's matrix changed
    # Clear glyphs removes the add-on's volume object with the glyphs, and the unused datablock
    assert bpy.ops.ptree.clear_glyphs() == {'FINISHED'}
    assert _volume_objects() == [] and len(bpy.data.volumes) == 0


def test_add_volume_of_a_4d_nifti_follows_the_timeline(context, tmp_path, temp_folder):
    nib = pytest.importorskip("nibabel")
    v = (tf.blob((8, 8, 8)) + 0.05).astype(np.float32)
    path = str(tmp_path / "seq.nii")
    nib.save(nib.Nifti1Image(np.stack([v, 2 * v, 3 * v], axis=3), np.eye(4)), path)
    p = context.scene.ptree
    p.source, p.file_path, p.add_volume = "FILE", path, True
    context.scene.frame_set(1)
    assert bpy.ops.ptree.scatter_glyphs(count=200, animate=True) == {'FINISHED'}
    (vol,) = _volume_objects()
    first = bpy.path.abspath(vol.data.filepath)
    context.scene.frame_set(3)                # the frame handler re-scatters: volume 2 shown
    (again,) = _volume_objects()
    assert again == vol and bpy.path.abspath(vol.data.filepath) != first
    from ptree_addon.io import vdb_read
    np.testing.assert_array_equal(
        vdb_read.read_vdb(bpy.path.abspath(vol.data.filepath), "density").values, 3 * v)
    assert len(bpy.data.volumes) == 1


def test_add_volume_of_a_saved_blend_is_beside_it_and_relative(context, tmp_path):
    path = _sheared_nifti(tmp_path)
    blend = tmp_path / "scene" / "scene.blend"
    blend.parent.mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    p = context.scene.ptree
    p.source, p.file_path, p.add_volume = "FILE", path, True
    assert bpy.ops.ptree.scatter_glyphs(count=200) == {'FINISHED'}
    (vol,) = _volume_objects()
    assert vol.data.filepath.startswith("//")
    assert os.path.dirname(bpy.path.abspath(vol.data.filepath)) == str(blend.parent)


def test_add_volume_is_undone_when_the_glyphs_fail(context, tmp_path, temp_folder, monkeypatch):
    from ptree_addon.blender.draw import output
    from ptree_addon.core.errors import PTreeError
    path = _sheared_nifti(tmp_path)
    p = context.scene.ptree
    p.source, p.file_path, p.add_volume = "FILE", path, True
    from ptree_addon.blender.draw import glyphs
    glyphs.ensure_glyph(p.glyph)            # the shared glyph is made before any output
    before = set(context.scene.objects.keys())

    def broken(*a, **k):         # the glyphs' write fails after the volume was linked
        raise PTreeError("no glyph node group")
    monkeypatch.setattr(output, "write", broken)
    with pytest.raises(RuntimeError, match="no glyph node group"):
        bpy.ops.ptree.scatter_glyphs(count=200)
    assert set(context.scene.objects.keys()) == before and len(bpy.data.volumes) == 0
    assert not _volume_objects()
    assert not temp_folder.exists() or not any(temp_folder.iterdir())   # its file removed too


def test_add_volume_off_by_default_and_a_cli_option(context, tmp_path):
    from ptree_addon.app import batch
    from ptree_addon.settings import table
    assert table.BY_NAME["add_volume"].default is False
    assert not table.BY_NAME["add_volume"].build            # never rebuilds the tree
    args = batch.parser().parse_args(["--volume", "x.nii", "--add-volume"])
    assert batch.cli_values(args)["add_volume"] is True


def test_real_blender_window_renders_the_added_volume(tmp_path, plume_map):
    """Debian's Blender 5.2 in a window: the add-on's volume object shows in Workbench and EEVEE
    renders (the picture differs with it hidden). Cycles is measured, not asserted: that build's
    Cycles draws no volume at all, a plain .vdb neither."""
    reason, _ = _real_blender_reason()
    if reason:
        pytest.skip(reason)
    res = _real_blender().gui_run("realblender_volume_render_check.py", [plume_map], tmp_path / "vol.json",
                     wait=150)
    print(res)
    assert "error" not in res, res.get("error")
    # 96x72 pictures, mean |difference| over RGB in [0, 1]: a volume that is drawn changes
    # every pixel it covers by ~0.05 or more; 1e-3 is far above a re-render's noise (Workbench
    # and EEVEE at fixed samples are deterministic: 0 between identical renders)
    assert res["diff"]["WORKBENCH"] > 1e-3 and res["diff"]["EEVEE"] > 1e-3, res


def test_batch_add_volume_writes_the_vdb_beside_out(tmp_path, plume_map):
    out = tmp_path / "scene" / "map.blend"
    out.parent.mkdir()
    r = run_py(["-m", "ptree_addon.batch", "--volume", plume_map, "--count", "200",
                "--add-volume", "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    vdbs = [p for p in os.listdir(out.parent) if p.endswith(".ptree.vdb")]
    assert len(vdbs) == 1 and vdbs[0].startswith("plume."), os.listdir(out.parent)
    assert "volume object 'plume Volume'" in r.stdout
    # saved with a relative path: the folder moves with its .blend
    code = ("import bpy; bpy.ops.wm.open_mainfile(filepath=%r); "
            "v = [o for o in bpy.data.objects if o.get('ptree_volume_of')][0]; "
            "print('PATH', v.data.filepath, v.data.grids.load())" % str(out))
    r = run_py(["-c", code], tmp_path)
    assert "PATH //plume." in r.stdout and "True" in r.stdout, r.stdout + r.stderr[-2000:]


def test_add_volume_shows_in_a_cycles_render(context, tmp_path, temp_folder, plume_map):
    """The wheels' Cycles draws the added volume: the picture differs with it hidden (Debian's
    5.2 Cycles draws no volume at all; Workbench and EEVEE are checked there, in a window)."""
    from ptree_addon.blender.service import render
    p = context.scene.ptree
    p.source, p.file_path, p.add_volume, p.unit_scale = "FILE", plume_map, True, 0.1
    assert bpy.ops.ptree.scatter_glyphs(count=200, glyph_size=0.002) == {'FINISHED'}
    (vol,) = _volume_objects()
    glyphs = _outputs()[0]
    pix = []
    for hide in (False, True):
        vol.hide_render = hide
        path = render.workbench(context, glyphs, str(tmp_path / f"h{int(hide)}.png"),
                                resolution=(48, 36), engine="CYCLES", samples=2)
        img = bpy.data.images.load(path)
        pix.append(np.array(img.pixels[:]).reshape(36, 48, 4)[..., :3])
    # mean |difference| over RGB in [0, 1]; the same render twice differs by 0 (fixed seed),
    # a drawn volume by ~0.005-0.02 here: 1e-3 separates them
    assert np.abs(pix[0] - pix[1]).mean() > 1e-3
