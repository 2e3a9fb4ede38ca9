"""A baked smoke domain (a mesh with a Fluid modifier of type Domain) as the Volume source: its
cache files are read frame by frame and placed in the domain's cells, wherever the object is
moved, turned or scaled. The bpy wheels cannot bake Mantaflow, so the cache here is written as
Mantaflow writes it (a voxel size, cell ijk at VDB index ijk, nothing else); the real Blender
5.2's own bakes are checked in tests/blender/test_real_blender.py."""
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon.blender.read import fluid_domain  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.blender.test_addon import outputs, positions  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)

RES = 32
SIZE = np.array([2.0, 2.0, 2.0])           # the cube mesh, object space
SCALE = np.array([1.0, 1.25, 1.5])
BASE = np.array([21, 27, 32])              # Blender's cells: 32 along the longest (z: 3.0)
DX = 3.0 / RES


def cell_blob(cell):
    """A cache frame whose density is one base cell: Mantaflow's layout (index ijk = cell ijk)."""
    d = np.zeros(tuple(BASE), np.float32)
    d[tuple(cell)] = 1.0
    return d


def domain(tmp_path, cells, offset=0, adaptive=False, fmt='OPENVDB'):
    """A domain cube at (3, -1, 1), turned and scaled, whose cache holds ``cells`` (a cell per
    frame, from frame 1)."""
    bpy.ops.mesh.primitive_cube_add(size=2, location=(3, -1, 1), rotation=(0.2, 0.1, 0.7))
    obj = bpy.context.active_object
    obj.scale = tuple(SCALE)
    m = obj.modifiers.new("Fluid", 'FLUID')
    m.fluid_type = 'DOMAIN'
    # the wheel's Mantaflow cannot simulate (and aborts the process at exit once it tried): the
    # modifier stays off, so a frame change never runs it; the add-on reads its settings only
    m.show_viewport = m.show_render = False
    d = m.domain_settings
    d.cache_type = 'ALL'
    d.resolution_max = RES
    d.cache_directory = str(tmp_path / "cache")
    d.cache_data_format = fmt
    d.cache_frame_start, d.cache_frame_end = 1, len(cells)
    d.cache_frame_offset = offset
    d.use_adaptive_domain = adaptive
    bpy.context.view_layer.update()
    # after the settings: Blender frees (deletes) a domain's cache when they change
    data = tmp_path / "cache" / "data"
    data.mkdir(parents=True, exist_ok=True)
    for f, c in enumerate(cells, start=1):
        vdb.write_vdb(str(data / f"fluid_data_{f:04d}.vdb"), {"density": cell_blob(c)},
                      voxel_size=DX)
    return obj


def in_cells(obj, world):
    """World points as the domain's cell coordinates (cell ijk spans [ijk, ijk + 1))."""
    m = np.array(obj.matrix_world)
    local = (np.c_[world, np.ones(len(world))] @ np.linalg.inv(m).T)[:, :3]
    return (local + SIZE / 2) / (SIZE / BASE)


def glyph_world(out):
    return positions(out).astype(np.float64) @ np.array(out.matrix_world)[:3, :3].T + \
        np.array(out.matrix_world)[:3, 3]


def test_blenders_resolution_per_axis():
    assert list(fluid_domain.base_resolution(SIZE * SCALE, RES)) == list(BASE)
    # the shortest side never has fewer than 4 cells
    assert list(fluid_domain.base_resolution(np.array([10.0, 0.1, 5.0]), 16)) == [16, 4, 8]


def test_a_smoke_domain_scatters_in_its_own_cells_frame_by_frame(addon, scene, tmp_path):
    """Every glyph lies in the one cell with density, in the domain turned, scaled and moved;
    scene frame f reads cache frame f minus the offset."""
    cells = [(4, 20, 7), (15, 3, 26), (10, 10, 30)]
    obj = domain(tmp_path, cells, offset=1)
    for frame, cell in ((2, cells[0]), (3, cells[1]), (4, cells[2])):
        scene.frame_set(frame)
        assert bpy.ops.ptree.scatter_glyphs(count=300, orient="NONE") == {'FINISHED'}
        (out,) = [o for o in outputs() if o.get("ptree_output") == "SCATTER"]
        c = in_cells(obj, glyph_world(out))
        assert len(c) == 300
        assert np.all(np.floor(c + 1e-6).astype(int) == cell) or \
            np.all((c >= np.array(cell) - 1e-5) & (c <= np.array(cell) + 1 + 1e-5)), \
            (frame, c.min(axis=0), c.max(axis=0))
    # the domain moved: the next scatter follows it (its placement, not a stale tree's)
    obj.location.x += 5.0
    bpy.context.view_layer.update()
    assert bpy.ops.ptree.scatter_glyphs(count=300, orient="NONE") == {'FINISHED'}
    (out,) = [o for o in outputs() if o.get("ptree_output") == "SCATTER"]
    c = in_cells(obj, glyph_world(out))
    assert np.all((c >= np.array(cells[2]) - 1e-5) & (c <= np.array(cells[2]) + 1 + 1e-5))


def test_the_panel_lists_the_cache_grids_and_scripts_name_the_domain(addon, scene, tmp_path):
    from ptree_addon.blender.ui import source_panels
    obj = domain(tmp_path, [(4, 20, 7)])
    scene.frame_set(1)
    assert source_panels._domain_grids(obj, 1) == [("density", "FLOAT")]
    assert source_panels._domain_grids(obj, 5) is None          # not baked: the scatter says why
    assert bpy.ops.ptree.scatter_glyphs.poll()


@pytest.mark.parametrize("change, message", [
    (dict(frame=7), "frame 7 of the smoke is not baked (its cache is frames 1-1"),
    (dict(adaptive=True), "adaptive domain"),
    (dict(fmt='UNI'), "set Cache > Format Volumes to OpenVDB"),
])
def test_an_unreadable_cache_is_refused_and_leaves_the_scene(addon, scene, tmp_path, change,
                                                             message):
    obj = domain(tmp_path, [(4, 20, 7)], adaptive=change.get("adaptive", False),
                 fmt=change.get("fmt", 'OPENVDB'))
    scene.frame_set(change.get("frame", 1))
    before = set(bpy.data.objects.keys())
    with pytest.raises(RuntimeError, match=message.replace("(", r"\(").replace(">", ".")):
        bpy.ops.ptree.scatter_glyphs(count=100)
    assert set(bpy.data.objects.keys()) == before
    assert obj.name in bpy.data.objects


def test_batch_object_names_a_smoke_domain(tmp_path):
    """--object DOMAIN in a saved scene, --frames over its cache: one points file per frame,
    each frame's glyphs in its own cell."""
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cells = [(4, 20, 7), (15, 3, 26)]
    obj = domain(tmp_path, cells)
    blend = str(tmp_path / "smoke.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    m = np.array(obj.matrix_world)
    code = f"""
import bpy, os, sys
bpy.ops.wm.open_mainfile(filepath={blend!r})
from ptree_addon.app import batch
code = batch.main(["--object", {obj.name!r}, "--frames", "1-2", "--count", "200", "--orient",
                   "NONE", "--points", {str(tmp_path / "g_####.npz")!r}])
sys.stdout.flush()
os._exit(code)
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=root,
                       env=dict(os.environ, PYTHONPATH=root), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    from ptree_addon.io import points
    for f, cell in zip((1, 2), cells):
        p = points.read(str(tmp_path / f"g_{f:04d}.npz"))["positions"].astype(np.float64)
        local = (np.c_[p, np.ones(len(p))] @ np.linalg.inv(m).T)[:, :3]
        c = (local + SIZE / 2) / (SIZE / BASE)
        assert np.all((c >= np.array(cell) - 1e-4) & (c <= np.array(cell) + 1 + 1e-4)), f


def test_follow_the_timeline_over_a_smoke_cache(addon, scene, tmp_path):
    """animate=True on a domain: a frame change puts that frame's glyphs in its cell, with the
    same ptree_id per glyph (the cache is a sequence by construction)."""
    cells = [(4, 20, 7), (15, 3, 26), (10, 10, 30)]
    obj = domain(tmp_path, cells)
    scene.frame_set(1)
    assert bpy.ops.ptree.scatter_glyphs(count=200, orient="NONE", animate=True) == {'FINISHED'}
    (out,) = [o for o in outputs() if o.get("ptree_output") == "SCATTER"]
    for frame in (2, 3, 1):
        scene.frame_set(frame)
        c = in_cells(obj, glyph_world(out))
        cell = np.array(cells[frame - 1])
        assert len(c) == 200 and np.all((c >= cell - 1e-5) & (c <= cell + 1 + 1e-5)), frame


def test_an_unsaved_blend_finds_a_relative_cache_where_blender_writes_it(addon, scene, tmp_path):
    """Unsaved, Blender resolves a "//" cache folder against its session temp folder (and puts
    a new domain's default cache there): the add-on reads it there too."""
    import shutil
    obj = domain(tmp_path, [(4, 20, 7)])
    d = obj.modifiers["Fluid"].domain_settings
    rel = f"ptree_test_cache_{os.getpid()}"
    where = os.path.join(bpy.app.tempdir, rel)
    d.cache_directory = "//" + rel          # frees (deletes) the cache: written again below
    try:
        shutil.copytree(tmp_path / "cache", where)
        assert not bpy.data.filepath
        assert fluid_domain.frame_file(obj, 1)[0] == os.path.join(where, "data",
                                                                  "fluid_data_0001.vdb")
        assert bpy.ops.ptree.scatter_glyphs(count=100, orient="NONE") == {'FINISHED'}
    finally:
        shutil.rmtree(where, ignore_errors=True)
