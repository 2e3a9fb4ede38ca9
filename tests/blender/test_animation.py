"""Glyphs that follow a volume sequence frame by frame (``animate``), bake into the .blend, and
keep each glyph's uniform point: an animated frame is exactly the scatter of that frame."""
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon.sampling import pipeline  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.blender.test_addon import outputs, point_attr, positions  # noqa: E402
from tests.volumes import centres, gaussians  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)

FRAMES = 6


def blob(n, cx):
    v = gaussians(centres(n), ((cx, n / 2, n / 2), 0.02 * n * n))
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
def scene(scene, tmp_path):
    """This module's own ``scene``: the shared one (an empty scene and cache, conftest.py)
    with the sequence's frame range, 1 .. FRAMES, at frame 1."""
    sc = scene
    sc.frame_start, sc.frame_end = 1, FRAMES
    sc.frame_set(1)
    yield sc


def _glyphs():
    return [o for o in outputs() if o.get("ptree_output") == "SCATTER"][0]


def anchored_scatter(path, count, seed):
    """A frame's scatter by the pipeline itself: the file read, padded to its dyadic block
    (frames.anchored, the one lattice), built and sampled with the panel's settings."""
    from ptree_addon.blender.service import scatter
    from ptree_addon.sampling.frames import anchored
    v = scatter.checked(dict(scatter.scene_values(bpy.context.scene), count=count, seed=seed,
                             animate=True))
    g = anchored(vdb.read_vdb(path, "density"))
    built = pipeline.build(g, scatter.build_settings(v))
    return pipeline.scatter(built, scatter.sample_settings(v, "SCATTER"),
                            index_to_world=g.index_to_world)


def test_each_frame_is_exactly_that_frames_scatter(scene, tmp_path):
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=500, seed=3, animate=True) == {'FINISHED'}
    out = _glyphs()
    assert np.array_equal(point_attr(out, "ptree_id").astype(int), np.arange(500))
    by_frame = {}
    for f in (4, 2, 6):
        scene.frame_set(f)
        by_frame[f] = positions(out).copy()
    # the frame's file read, padded to one lattice, built and sampled by the pipeline gives the
    # same points, bit for bit: the animated output is that frame's density, sampled with the
    # same uniform points
    for f, p in by_frame.items():
        sc = anchored_scatter(str(tmp_path / f"seq_{f:04d}.vdb"), 500, 3)
        assert np.array_equal(sc.positions.astype(np.float32), p), f
    # the blob drifts +1 voxel (0.1) per frame along x: so do the glyphs, on average
    mx = {f: p[:, 0].mean() for f, p in by_frame.items()}
    assert mx[6] - mx[4] == pytest.approx(0.2, abs=0.02)
    assert mx[4] - mx[2] == pytest.approx(0.2, abs=0.02)


def test_a_scatter_that_does_not_animate_reads_the_active_box_only(scene, tmp_path):
    """Not animated, nothing changes: the tree is over the file's active box as read."""
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=500, seed=3, animate=False) == {'FINISHED'}
    g = vdb.read_vdb(str(tmp_path / "seq_0001.vdb"), "density")
    from ptree_addon.blender.service import scatter
    v = scatter.checked(dict(scatter.scene_values(bpy.context.scene), count=500, seed=3))
    built = pipeline.build(g, scatter.build_settings(v))
    sc = pipeline.scatter(built, scatter.sample_settings(v, "SCATTER"),
                          index_to_world=g.index_to_world)
    assert np.array_equal(positions(_glyphs()), sc.positions.astype(np.float32))


def growing_blob(n, f):
    """A blob about a fixed centre whose radius grows 4% a frame (its active box grows by a
    voxel every frame or two, so every midpoint of the box moves)."""
    s = 0.12 * n * 1.04 ** f
    v = gaussians(centres(n), ((0.45 * n, 0.55 * n, 0.5 * n), 2 * s * s))
    v[v < 0.05] = 0.0
    return v.astype(np.float32)


def still_fraction(p0, p1, pdf0, n):
    """Glyphs (matched by ptree_id) that moved less than half their local spacing."""
    spacing = (n * pdf0.astype(np.float64)) ** (-1.0 / 3.0)
    return float(np.mean(np.linalg.norm(p1.astype(np.float64) - p0, axis=1) < 0.5 * spacing))


def test_an_animated_tree_is_on_the_dyadic_block_and_glyphs_stay_put(scene, tmp_path):
    """A blob growing about a fixed centre: the animated frames' trees are over the dyadic
    block of their active box (one lattice), and glyphs stay put from frame to frame.

    The bound: the blob's own scaling moves a glyph at distance r from the centre by
    0.04 r a frame, under 0.1 of its local spacing everywhere in the blob, so a glyph that
    moves more than half a spacing jumped (crossed a split whose side the mass changed).
    The goal (issue 13) is 0.8 on every pair; the fraction of N glyphs varies from seed to seed
    by at most 0.5 / sqrt(N) (a Bernoulli standard deviation), so a true coherence of 0.9
    shows as >= 0.9 - 4 * 0.5 / sqrt(N) with any seed. The active box alone (the tree over
    the box as read, every split plane moving as it grows) must do worse on the same frames:
    that is what the lattice is for."""
    from ptree_addon.blender.time import animation
    from ptree_addon.sampling.frames import dyadic_block
    n, frames, count = 24, 8, 4000
    for f in range(1, frames + 1):
        vdb.write_vdb(str(tmp_path / f"grow_{f:04d}.vdb"), {"density": growing_blob(n, f)},
                      voxel_size=0.1)
    scene.frame_end = frames
    sequence_object(str(tmp_path / "grow_0001.vdb"), frames)
    assert bpy.ops.ptree.scatter_glyphs(count=count, seed=5, animate=True) == {'FINISHED'}
    out = _glyphs()
    got, shapes = [], set()
    for f in range(1, frames + 1):
        s = animation.frame_sample(bpy.context, out, f)
        g = s.built.grid
        lo, hi = g.meta["bbox_min"], g.meta["bbox_max"]
        block = tuple(dyadic_block(a, b) for a, b in zip(lo, hi))
        assert g.meta["anchored_box"] == tuple(zip(*block)), f
        assert g.values.shape == tuple(size for _, size in block), f
        shapes.add(tuple(int(b) - int(a) + 1 for a, b in zip(lo, hi)))
        got.append((s.points.positions.astype(np.float64), s.points.pdf))
    assert len(shapes) >= 3                     # the active box did grow
    lattice = [still_fraction(got[i][0], got[i + 1][0], got[i][1], count)
               for i in range(frames - 1)]
    floor = 0.9 - 4 * 0.5 / np.sqrt(count)
    assert min(lattice) >= floor, lattice
    box = []
    for f in range(1, frames + 1):
        g = vdb.read_vdb(str(tmp_path / f"grow_{f:04d}.vdb"), "density")
        built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
        sc = pipeline.scatter(built, pipeline.SampleSettings(count=count, seed=5))
        box.append((sc.positions.astype(np.float64), sc.pdf))
    box = [still_fraction(box[i][0], box[i + 1][0], box[i][1], count)
           for i in range(frames - 1)]
    assert np.mean(lattice) > np.mean(box), (lattice, box)


def test_an_over_budget_padding_is_refused_naming_it():
    from ptree_addon.sampling.frames import anchored, dyadic_block
    from ptree_addon.io.errors import BudgetError
    from ptree_addon.io.grid import Grid
    assert dyadic_block(5, 20) == (0, 32)
    assert dyadic_block(-50, 50) == (-64, 128)     # holds -1 and 0: split at 0
    assert dyadic_block(-50, -3) == (-64, 64)
    assert dyadic_block(7, 7) == (7, 1)
    # straddling 1024: the block is aligned to half its size (splits at 1024, 960, 1088 ...),
    # not [0, 2048)
    assert dyadic_block(1000, 1100) == (896, 256)
    for lo, hi in ((0, 0), (3, 90), (-7, 5), (1023, 1024), (100, 150), (-300, -290)):
        start, size = dyadic_block(lo, hi)
        assert start <= lo and hi < start + size < start + 4 * (hi - lo + 1) + 1
        assert size & (size - 1) == 0 and (size == 1 or start % (size // 2) == 0)
    g = Grid(values=np.ones((40, 40, 40), np.float32), index_to_world=np.eye(4),
             meta={"bbox_min": (30, 30, 30), "bbox_max": (69, 69, 69)})
    with pytest.raises(BudgetError, match="padded from its active box 40x40x40 to the block "
                                          "128x128x128"):
        anchored(g, budget=5 * 4 * 100 ** 3)
    a = anchored(g, budget=None)
    assert a.values.shape == (128, 128, 128) and a.values.sum() == g.values.sum()
    assert np.allclose(a.index_to_world_points(np.array([[30.0, 30, 30]])), 0.0)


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
    from ptree_addon.blender.time import animation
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


def test_unbaked_frames_are_cached_under_the_memory_budget(scene, tmp_path):
    """Scrubbing an unbaked animation keeps frames' trees by bytes under the budget setting:
    all six when they fit (more than the four scatter trees the cache keeps), and never more
    bytes than the budget when it is small (the newest frame always stays)."""
    from ptree_addon.io import memory
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=200, animate=True) == {'FINISHED'}
    cache = pipeline.CACHE
    for f in range(1, FRAMES + 1):
        scene.frame_set(f)
    frames = [k for k in cache._items if cache.is_frame(k)]
    assert len(frames) == FRAMES
    each = max(b.nbytes for b in cache._items.values())
    # room for two frames and a half beside what the scatter holds besides its trees (issue
    # 26: Blender's own copy of the volume and the glyphs count in the budget too)
    from ptree_addon.blender.service import scatter
    held = scatter.plan(bpy.context, scatter.scene_values(scene), "SCATTER").held[0]
    gib = (2.5 * each + held) / memory.GIB
    cache.clear()
    bpy.context.view_layer.objects.active = bpy.data.objects["Seq"]
    assert bpy.ops.ptree.scatter_glyphs(count=200, animate=True, budget=gib) == {'FINISHED'}
    for f in range(1, FRAMES + 1):
        scene.frame_set(f)
        assert cache.nbytes <= memory.budget_bytes(gib), f
        assert len(_glyphs().data.vertices) == 200, f
    assert 1 <= len(cache) <= 2


def test_batch_takes_a_hash_pattern_for_a_sequence(tmp_path):
    """--volume seq_####.vdb: the run of # is the frame number (frame f reads seq_000f.vdb, as
    Blender names a sequence's files); the in-process frames and the farm's --points agree with
    --sequence on the same files; a missing frame is named; no matching file is refused."""
    from tests.blender.test_batch import batch
    seq = tmp_path / "seq"
    seq.mkdir()
    for f in range(3, 9):                                  # numbered 3..8: frame f = file f
        vdb.write_vdb(str(seq / f"seq_{f:04d}.vdb"), {"density": blob(16, 4.8 + f)},
                      voxel_size=0.1)
    os.remove(str(seq / "seq_0006.vdb"))
    pattern = str(seq / "seq_####.vdb")
    r = batch(["--volume", pattern, "--frames", "4-7", "--count", "100"], tmp_path)
    assert r.returncode == 1, r.stderr[-3000:]
    assert "frame 6:" in r.stderr and "seq_0006.vdb" in r.stderr and "[6]" in r.stderr
    assert "frame 7: 100 glyphs" in r.stdout and "frame 4: 100 glyphs" in r.stdout
    r = batch(["--volume", pattern, "--frames", "4-5", "--count", "100",
               "--points", str(tmp_path / "pat_####.npz")], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    # --sequence on the first file: frame 1 reads seq_0003, so frame 2 reads seq_0004
    r = batch(["--volume", str(seq / "seq_0003.vdb"), "--sequence", "--frames", "2-3",
               "--count", "100", "--points", str(tmp_path / "seq_####.npz")], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    for mine, theirs in ((4, 2), (5, 3)):
        a = np.load(str(tmp_path / f"pat_{mine:04d}.npz"))["positions"]
        b = np.load(str(tmp_path / f"seq_{theirs:04d}.npz"))["positions"]
        assert np.array_equal(a, b), (mine, theirs)
    r = batch(["--volume", str(seq / "none_####.vdb"), "--frames", "1-2"], tmp_path)
    assert r.returncode == 1 and "no frame file matches" in r.stderr, r.stderr[-2000:]
    r = batch(["--volume", str(seq / "seq_##_x.vdb"), "--frames", "1-2"], tmp_path)
    assert r.returncode == 1 and "just before the extension" in r.stderr, r.stderr[-2000:]


def test_velocities_read_only_the_frames_asked_for(scene, tmp_path, monkeypatch):
    """A bake of frames 2-5 samples 2, 3, 4, 5 once each (one-sided differences at 2 and 5,
    never frames 1 or 6); with a step of 2 the differences span 2 frames and give the same
    speed; the frame handler under motion blur stays inside the scene's frame range."""
    from ptree_addon.blender.time import animation
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=300, seed=2, animate=True) == {'FINISHED'}
    out = _glyphs()
    asked = []
    real = animation.frame_sample

    def recording(context, obj, frame):
        asked.append(int(frame))
        return real(context, obj, frame)
    monkeypatch.setattr(animation, "frame_sample", recording)
    fps = scene.render.fps / scene.render.fps_base
    bake = animation.Bake(bpy.context, out, range(2, 6)).run()
    assert sorted(asked) == [2, 3, 4, 5] and not bake.failed
    for f in (2, 5):                          # the ends: one-sided, still the blob's speed
        vx = point_attr(_mesh_obj(bake.meshes[f]), "velocity", 3)[:, 0]
        assert np.median(vx[vx != 0]) == pytest.approx(0.1 * fps, rel=0.25), f
    asked.clear()
    bake = animation.Bake(bpy.context, out, [2, 4, 6]).run()
    assert sorted(asked) == [2, 4, 6]
    vx = point_attr(_mesh_obj(bake.meshes[4]), "velocity", 3)[:, 0]
    assert np.median(vx[vx != 0]) == pytest.approx(0.1 * fps, rel=0.25)
    animation.clear_bake(out)
    scene.render.use_motion_blur = True
    scene.frame_start, scene.frame_end = 2, 4
    asked.clear()
    scene.frame_set(4)
    assert sorted(asked) == [3, 4]            # 5 is past the scene's range: not read


def _mesh_obj(mesh):
    """A throwaway object showing ``mesh`` (point_attr reads an object's data)."""
    o = bpy.data.objects.get("_probe") or bpy.data.objects.new("_probe", mesh)
    o.data = mesh
    return o


def _mesh_state():
    return sorted((m.name, m.use_fake_user, len(m.vertices)) for m in bpy.data.meshes)


def _frame_bytes(mesh):
    """Every point attribute of a mesh, as bytes (positions included), by name."""
    out = {}
    for a in mesh.attributes:
        if a.domain != 'POINT':
            continue
        width = {'FLOAT_VECTOR': 3, 'FLOAT': 1, 'INT': 1, 'FLOAT_COLOR': 4,
                 'BOOLEAN': 1}.get(a.data_type)
        assert width is not None, (a.name, a.data_type)
        field = {'FLOAT_VECTOR': "vector", 'FLOAT_COLOR': "color"}.get(a.data_type, "value")
        if a.name == "position":
            field = "vector"
        dt = {'INT': np.int32, 'BOOLEAN': bool}.get(a.data_type, np.float32)
        buf = np.empty(len(a.data) * width, dt)
        a.data.foreach_get(field, buf)
        out[a.name] = buf.tobytes()
    return out


def test_a_bake_cancelled_after_some_frames_writes_nothing(scene, tmp_path):
    """The Bake operator's modal run: two frames baked, then Esc: no baked mesh is left, the
    output shows what it showed, the report says nothing was written."""
    from types import SimpleNamespace
    from ptree_addon.blender.time import animation
    from ptree_addon.blender.ui import operators
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=200, animate=True) == {'FINISHED'}
    out = _glyphs()
    before_mesh, before_points = out.data.name, positions(out).copy()
    before = _mesh_state()
    reports = []
    op = SimpleNamespace(_job=animation.Bake(bpy.context, out, range(1, FRAMES + 1)),
                         _end=lambda context: None,
                         report=lambda kind, msg: reports.append((kind, msg)))
    modal = operators.PTREE_OT_bake_glyph_animation.modal
    for _ in range(2):
        assert modal(op, bpy.context, SimpleNamespace(type='TIMER')) == {'RUNNING_MODAL'}
    assert len(op._job.meshes) == 2                       # two frames were made, off-scene
    assert modal(op, bpy.context, SimpleNamespace(type='ESC')) == {'CANCELLED'}
    assert reports == [({'WARNING'}, "Bake cancelled: nothing was written")]
    assert not [m for m in bpy.data.meshes if m.get(animation.BAKED_OF)]
    assert _mesh_state() == before
    assert out.data.name == before_mesh and np.array_equal(positions(out), before_points)


def test_corrupt_and_gridless_frames_get_no_glyphs_and_a_reason(scene, tmp_path):
    """Frame 3's file is torn, frame 4's has no density grid: each gets no glyphs and a
    reason naming the frame, the file and why; the bake reports both; frames 2 and 5 are
    exactly what they were."""
    from ptree_addon.blender.time import animation
    obj = sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=200, seed=4, animate=True) == {'FINISHED'}
    out = _glyphs()
    good = {}
    for f in (2, 5):
        scene.frame_set(f)
        good[f] = positions(out).copy()
    # a torn file, cut short after its header. Blender's own reader, which loads a shown
    # volume's frame at frame_set before the add-on sees it, allocates 18 GB on this file (bpy
    # 4.5 and 5.0; docs/reliability.md): the volume is hidden, so only the add-on reads frames
    # (and the output names its volume rather than pointing at it, which would load it anyway)
    obj.hide_viewport = True
    with open(tmp_path / "seq_0003.vdb", "r+b") as fh:
        fh.truncate(400)
    vdb.write_vdb(str(tmp_path / "seq_0004.vdb"), {"heat": blob(16, 8.8)}, voxel_size=0.1)
    pipeline.CACHE.clear()
    for f, why in ((3, "seq_0003.vdb"), (4, "'density'")):
        scene.frame_set(f)
        assert len(out.data.vertices) == 0, f
        err = out["ptree_frame_error"]
        assert err.startswith(f"frame {f}: ") and why in err, err
    assert "heat" in out["ptree_frame_error"] or "no grid" in out["ptree_frame_error"]
    for f in (2, 5):
        scene.frame_set(f)
        assert np.array_equal(positions(out), good[f]), f
        assert "ptree_frame_error" not in out
    bake = animation.Bake(bpy.context, out, range(1, FRAMES + 1)).run()
    assert sorted(bake.failed) == [3, 4] and sorted(bake.meshes) == [1, 2, 5, 6]
    assert "seq_0003.vdb" in bake.failed[3] and "'density'" in bake.failed[4]


def test_save_and_reopen_keeps_every_frame_and_attribute_bit_for_bit(scene, tmp_path):
    from ptree_addon.blender.time import animation
    sequence_object(write_sequence(tmp_path))
    scene.render.use_motion_blur = True
    assert bpy.ops.ptree.scatter_glyphs(count=300, seed=7, animate=True) == {'FINISHED'}
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    out = _glyphs()
    baked = {f: _frame_bytes(animation.baked_mesh(out, f)) for f in range(1, FRAMES + 1)}
    assert all({"position", "ptree_id", "velocity", "ptree_pdf", "ptree_value"} <= set(b)
               for b in baked.values())
    path = str(tmp_path / "anim.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    for f in range(1, FRAMES + 1):
        os.remove(str(tmp_path / f"seq_{f:04d}.vdb"))
    pipeline.CACHE.clear()
    bpy.ops.wm.open_mainfile(filepath=path)
    out = _glyphs()
    for f in range(1, FRAMES + 1):
        bpy.context.scene.frame_set(f)
        assert "ptree_frame_error" not in out, f
        assert _frame_bytes(out.data) == baked[f], f            # every attribute, bit for bit


def _instance_positions(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    got = [np.array(inst.matrix_world.translation) for inst in dg.object_instances
           if inst.is_instance and inst.parent and inst.parent.original == obj]
    return np.array(got)


def test_between_frames_glyphs_move_along_their_velocity(scene, tmp_path):
    """Motion blur's sub-frames: at frame 3 + 0.5 (the handler holds frame 3's points) the
    glyph instances sit at position + velocity * 0.5 / fps; at a whole frame, at the position."""
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=100, seed=1, animate=True) == {'FINISHED'}
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    out = _glyphs()
    fps = scene.render.fps / scene.render.fps_base
    scene.frame_set(3)
    p, v = positions(out).astype(np.float64), point_attr(out, "velocity", 3)
    assert np.abs(v).max() > 0
    key = lambda a: a[np.lexsort(np.round(a, 4).T)]            # noqa: E731 (instance order)
    np.testing.assert_allclose(key(_instance_positions(out)), key(p), atol=1e-5)
    scene.frame_set(3, subframe=0.5)
    assert np.array_equal(positions(out), p.astype(np.float32))   # still frame 3's points
    np.testing.assert_allclose(key(_instance_positions(out)), key(p + v * 0.5 / fps),
                               atol=1e-5)


def test_the_farm_frames_are_the_animated_outputs_frames(scene, tmp_path):
    """The batch's --frames (through the farm's workers) and the panel's animated output read
    every frame on the same lattice: the same points, bit for bit."""
    from tests.blender.test_batch import batch
    first = write_sequence(tmp_path)
    r = batch(["--volume", first, "--sequence", "--frames", "2-4", "--count", "300",
               "--seed", "6", "--points", str(tmp_path / "g_####.npz")], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    sequence_object(first)
    assert bpy.ops.ptree.scatter_glyphs(count=300, seed=6, animate=True) == {'FINISHED'}
    out = _glyphs()
    for f in (2, 3, 4):
        scene.frame_set(f)
        farm = np.load(str(tmp_path / f"g_{f:04d}.npz"))["positions"]
        assert np.array_equal(positions(out), farm), f


def test_following_the_timeline_on_one_file_says_there_is_nothing_to_follow(scene, tmp_path):
    """A volume imported from one file of a bake is no sequence (Blender's import of a single
    file): Follow the timeline then warns in the status bar, naming the volume and how to load
    its frames; a real sequence gets no such warning."""
    from ptree_addon.blender.service import scatter
    from ptree_addon.blender.read import sources
    path = write_sequence(tmp_path)
    obj = sequence_object(path)
    obj.data.is_sequence = False
    v = scatter.checked(scatter.scene_values(scene))
    v["animate"] = True
    note = sources.static_note(sources.resolve(bpy.context, v), v)
    assert note is not None and "Seq is one frame, not a sequence" in note
    assert "File > Import > OpenVDB" in note
    assert bpy.ops.ptree.scatter_glyphs(count=200, animate=True) == {'FINISHED'}
    _, f = scatter.scatter(bpy.context, v)
    assert f["static"] == note
    obj.data.is_sequence = True
    _, f = scatter.scatter(bpy.context, v)
    assert f["static"] is None
    v["animate"] = False
    obj.data.is_sequence = False
    assert sources.static_note(sources.resolve(bpy.context, v), v) is None
