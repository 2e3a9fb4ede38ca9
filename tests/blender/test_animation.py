"""Glyphs that follow a volume sequence frame by frame (``animate``), bake into the .blend, and
keep each glyph's uniform point: an animated frame is exactly the scatter of that frame."""
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon import pipeline  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.blender.test_addon import addon, outputs, point_attr, positions  # noqa: E402,F401

FRAMES = 6


def blob(n, cx):
    i, j, k = np.meshgrid(*(np.arange(n) + 0.5,) * 3, indexing="ij")
    v = np.exp(-((i - cx) ** 2 + (j - n / 2) ** 2 + (k - n / 2) ** 2) / (0.02 * n * n))
    v[v < 0.05] = 0.0
    return v.astype(np.float32)


def write_sequence(folder, n=16, frames=FRAMES):
    """A blob drifting along x, one file per frame: seq_0001.vdb ... (Blender's numbering)."""
    for f in range(1, frames + 1):
        vdb.write_vdb(str(folder / f"seq_{f:04d}.vdb"), {"density": blob(n, 0.3 * n + f)},
                      voxel_size=0.1)
    return str(folder / "seq_0001.vdb")


def sequence_object(path, frames=FRAMES):
    vol = bpy.data.volumes.new("Seq")
    vol.filepath = path
    vol.is_sequence = True
    vol.frame_duration = frames
    vol.frame_start = 1
    vol.frame_offset = 0
    obj = bpy.data.objects.new("Seq", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


@pytest.fixture
def scene(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pipeline.CACHE.clear()
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, FRAMES
    sc.frame_set(1)
    yield sc


def _glyphs():
    return [o for o in outputs() if o.get("ptree_output") == "SCATTER"][0]


def test_each_frame_is_exactly_that_frames_scatter(scene, tmp_path):
    obj = sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=500, seed=3, animate=True) == {'FINISHED'}
    out = _glyphs()
    assert np.array_equal(point_attr(out, "ptree_id").astype(int), np.arange(500))
    by_frame = {}
    for f in (4, 2, 6):
        scene.frame_set(f)
        by_frame[f] = positions(out).copy()
    # the same frame scattered directly (not animated) gives the same points, bit for bit:
    # the animated output is that frame's density, sampled with the same uniform points
    for f, p in by_frame.items():
        scene.frame_set(f)
        bpy.context.view_layer.objects.active = obj
        tmp = bpy.ops.ptree.scatter_glyphs(count=500, seed=3, animate=False)
        assert tmp == {'FINISHED'}
        assert np.array_equal(positions(_glyphs()), p), f
    # the blob drifts +1 voxel (0.1) per frame along x: so do the glyphs, on average
    mx = {f: p[:, 0].mean() for f, p in by_frame.items()}
    assert mx[6] - mx[4] == pytest.approx(0.2, abs=0.02)
    assert mx[4] - mx[2] == pytest.approx(0.2, abs=0.02)


def test_bake_renders_without_the_files_and_survives_save(scene, tmp_path):
    first = write_sequence(tmp_path)
    sequence_object(first)
    bpy.ops.ptree.scatter_glyphs(count=300, seed=1, animate=True)
    out = _glyphs()
    live = {}
    for f in range(1, FRAMES + 1):
        scene.frame_set(f)
        live[f] = positions(out).copy()
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    for f in range(1, FRAMES + 1):                       # the files are gone: no disk at all
        os.remove(str(tmp_path / f"seq_{f:04d}.vdb"))
    pipeline.CACHE.clear()
    for f in (3, 1, 6):
        scene.frame_set(f)
        assert np.array_equal(positions(out), live[f]), f
        v = point_attr(out, "velocity", 3)
        assert v.shape == (300, 3) and np.isfinite(v).all()
    # velocity: the blob moves 0.1 per frame along x at the scene's fps
    fps = scene.render.fps / scene.render.fps_base
    scene.frame_set(3)
    vx = point_attr(out, "velocity", 3)[:, 0]
    moving = vx != 0
    assert moving.mean() > 0.5
    assert np.median(vx[moving]) == pytest.approx(0.1 * fps, rel=0.25)
    path = str(tmp_path / "anim.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    out = _glyphs()
    for f in (5, 2):
        bpy.context.scene.frame_set(f)
        assert np.array_equal(positions(out), live[f]), f


def test_a_missing_frame_gets_no_glyphs_and_a_reason(scene, tmp_path):
    sequence_object(write_sequence(tmp_path))
    bpy.ops.ptree.scatter_glyphs(count=200, animate=True)
    out = _glyphs()
    os.remove(str(tmp_path / "seq_0004.vdb"))
    scene.frame_set(4)
    assert len(out.data.vertices) == 0
    assert "frame 4" in out["ptree_frame_error"] and "seq_0004.vdb" in out["ptree_frame_error"]
    scene.frame_set(5)                                   # the others are untouched
    assert len(out.data.vertices) == 200 and "ptree_frame_error" not in out


def test_bake_of_a_range_with_a_bad_frame_reports_it(scene, tmp_path):
    sequence_object(write_sequence(tmp_path))
    bpy.ops.ptree.scatter_glyphs(count=100, animate=True)
    os.remove(str(tmp_path / "seq_0003.vdb"))
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    from ptree_addon.blender import animation
    out = _glyphs()
    baked = sorted(m["ptree_frame"] for m in bpy.data.meshes if m.get(animation.BAKED_OF) == out.name)
    assert baked == [1, 2, 4, 5, 6]


def test_batch_frames_render_each_frame_and_bake(tmp_path):
    from tests.blender.test_batch import batch
    first = write_sequence(tmp_path)
    os.remove(str(tmp_path / "seq_0005.vdb"))               # one frame is missing
    out, png = tmp_path / "anim.blend", tmp_path / "shot_##.png"
    r = batch(["--volume", first, "--sequence", "--frames", "2-6:2", "--count", "200",
               "--render", str(png), "--resolution", "64", "48", "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]              # frames 2, 4, 6: 5 is skipped
    assert [p.name for p in sorted(tmp_path.glob("shot_*.png"))] == \
        ["shot_02.png", "shot_04.png", "shot_06.png"]
    assert "3 baked frames" in r.stdout
    r = batch(["--volume", first, "--sequence", "--frames", "4-6", "--count", "200"], tmp_path)
    assert r.returncode == 1
    assert "frame 5:" in r.stderr and "seq_0005.vdb" in r.stderr and "[5]" in r.stderr
    assert "frame 6: 200 glyphs" in r.stdout                # the rest still ran


@pytest.mark.parametrize("bad", ["6-2", "1-4:0", "a-b", "1-"])
def test_batch_refuses_a_bad_frame_range(tmp_path, bad):
    from tests.blender.test_batch import batch
    r = batch(["--volume", "x.vdb", "--frames", bad], tmp_path)
    assert r.returncode == 2 and "--frames" in r.stderr


def test_an_animated_slice_follows_the_frames(scene, tmp_path):
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.glyph_slice(slice_axis="Z", slice_position=0.5, count=300,
                                     animate=True) == {'FINISHED'}
    out = [o for o in outputs() if o.get("ptree_output") == "SLICE"][0]
    xs = {}
    for f in (2, 5):
        scene.frame_set(f)
        p = positions(out)
        assert len(p) == 300
        assert np.ptp(p[:, 2]) < 1e-6                     # still on the plane
        xs[f] = p[:, 0].mean()
    assert xs[5] - xs[2] == pytest.approx(0.3, abs=0.03)  # the blob drifted 3 voxels of 0.1


def test_a_4d_nifti_animates_frame_by_frame(scene, tmp_path):
    nib = pytest.importorskip("nibabel")
    n = 16
    data = np.stack([blob(n, 0.3 * n + f) for f in range(1, FRAMES + 1)], axis=-1)
    path = str(tmp_path / "drift.nii.gz")
    nib.save(nib.Nifti1Image(data, np.diag([0.1, 0.1, 0.1, 1.0])), path)
    p = scene.ptree
    p.source = "FILE"
    p.file_path = path
    assert bpy.ops.ptree.scatter_glyphs(count=300, animate=True) == {'FINISHED'}
    out = _glyphs()
    xs = {}
    for f in (2, 5):
        scene.frame_set(f)
        xs[f] = positions(out)[:, 0].mean()
    assert xs[5] - xs[2] == pytest.approx(0.3, abs=0.03)   # the blob drifts 0.1 per frame
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    os.remove(path)
    scene.frame_set(5)
    assert positions(out)[:, 0].mean() == pytest.approx(xs[5], abs=1e-6)
