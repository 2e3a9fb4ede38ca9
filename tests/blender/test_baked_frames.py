"""Baked glyph animations play in a Blender without the add-on: each baked frame is an object
that the output's "PTree Baked Frames" modifier picks by Scene Time (Blender's own nodes), so
with the add-on unregistered (no frame handler) every frame still evaluates to that frame's
baked points, bit for bit, saved and reopened; with the add-on the same points (the handler
swaps in the same mesh). The real renders, with and without the add-on, are compared in
tests/blender/test_real_blender_travel.py."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import ptree_addon  # noqa: E402
from ptree_addon.blender.draw import baked  # noqa: E402
from ptree_addon.blender.time import animation  # noqa: E402
from ptree_addon.sampling import pipeline  # noqa: E402
from tests.blender.test_addon import outputs  # noqa: E402
from tests.blender.test_animation import FRAMES, sequence_object, write_sequence  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")


@pytest.fixture
def scene(scene):
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.frame_set(1)
    yield scene


def _glyphs():
    return [o for o in outputs() if o.get("ptree_output") == "SCATTER"][0]


def _coords(mesh):
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def _evaluated_points(obj):
    """The points the glyph modifier instances: the object evaluated with it switched off."""
    glyph = obj.modifiers["PTree Glyphs"]
    glyph.show_viewport = False
    try:
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = ev.to_mesh()
        p = _coords(mesh)
        ids = np.empty(len(mesh.vertices), np.int32)
        if len(mesh.vertices):
            mesh.attributes["ptree_id"].data.foreach_get("value", ids)
        ev.to_mesh_clear()
    finally:
        glyph.show_viewport = True
    return p, ids


def _instances(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    return np.array([np.array(i.matrix_world.translation) for i in dg.object_instances
                     if i.is_instance and i.parent and i.parent.original == obj])


def _bake(count=300, seed=1, frames=None):
    assert bpy.ops.ptree.scatter_glyphs(count=count, seed=seed, animate=True) == {'FINISHED'}
    out = _glyphs()
    if frames is None:
        assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    else:
        animation.Bake(bpy.context, out, frames).run()
    return out


def test_a_baked_animation_plays_without_the_add_on(scene, tmp_path):
    """Baked, saved, the add-on unregistered, the file reopened: every frame (in any order)
    evaluates to its baked points and the glyphs sit on them; the modifier is first, the frame
    objects never draw themselves, and the object says how it plays."""
    sequence_object(write_sequence(tmp_path))
    out = _bake()
    want = {f: _coords(animation.baked_mesh(out, f)).copy() for f in range(1, FRAMES + 1)}
    assert len({w.tobytes() for w in want.values()}) == FRAMES          # the frames differ
    assert [m.name for m in out.modifiers] == ["PTree Baked Frames", "PTree Glyphs"]
    assert out[baked.NOTE_PROP].startswith("Baked frames 1-6: they play in any Blender")
    path = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    ptree_addon.unregister()
    try:
        assert animation.on_frame_change not in bpy.app.handlers.frame_change_post
        bpy.ops.wm.open_mainfile(filepath=path)
        pipeline.CACHE.clear()
        out = _glyphs()
        shown = out.data.name                         # nobody swaps the mesh now
        for f in (4, 1, 6, 2, 5, 3):
            bpy.context.scene.frame_set(f)
            p, ids = _evaluated_points(out)
            assert np.array_equal(p, want[f]), f
            assert np.array_equal(ids, np.arange(300)), f
            key = lambda a: a[np.lexsort(np.round(a, 4).T)]           # noqa: E731
            np.testing.assert_allclose(key(_instances(out)), key(want[f].astype(float)),
                                       atol=1e-5)
            assert out.data.name == shown
        layer = bpy.context.view_layer.layer_collection.children[baked.LIBRARY_NAME]
        assert layer.exclude                          # the frame objects are not drawn
        bpy.context.scene.frame_set(FRAMES + 3)       # past the bake: the object's own mesh
        assert np.array_equal(_evaluated_points(out)[0], _coords(out.data))
    finally:
        ptree_addon.register()


def test_with_the_add_on_the_frames_are_the_same_points(scene, tmp_path):
    """The add-on's handler swaps in each frame's baked mesh and the modifier picks the same
    frame: the evaluated points are the mesh the handler shows, at whole frames and at a
    motion-blur sub-frame (which holds the frame, as the handler does)."""
    sequence_object(write_sequence(tmp_path))
    out = _bake(seed=4)
    for f in (2, 5, 3):
        scene.frame_set(f)
        assert out.data == animation.baked_mesh(out, f)
        assert np.array_equal(_evaluated_points(out)[0], _coords(out.data)), f
    scene.frame_set(3, subframe=0.5)
    assert np.array_equal(_evaluated_points(out)[0], _coords(animation.baked_mesh(out, 3)))


def test_steps_lists_and_failed_frames(scene, tmp_path):
    """A bake of 1-5:2 is one run of step 2; a bake of 1, 2, 3, 6 two runs (1-3 and 6), a
    picker each; frames the bake skipped pass the object's own points on (the add-on samples
    them); a frame whose file is gone is baked as no glyphs, with or without the add-on."""
    import os
    assert baked.runs([1, 3, 5]) == [(1, 2, 3)]
    assert baked.runs([6, 1, 2, 3]) == [(1, 1, 3), (6, 1, 1)]
    assert baked.runs([4]) == [(4, 1, 1)] and baked.runs([]) == []
    first = write_sequence(tmp_path)
    sequence_object(first)
    out = _bake(frames=[1, 3, 5])
    assert len(baked.modifiers(out)) == 1 and "every 2" in out[baked.NOTE_PROP]
    animation.unregister()
    try:
        for f in (1, 3, 5):
            scene.frame_set(f)
            assert np.array_equal(_evaluated_points(out)[0],
                                  _coords(animation.baked_mesh(out, f))), f
        scene.frame_set(2)                            # not baked: the object's own points
        assert np.array_equal(_evaluated_points(out)[0], _coords(out.data))
        os.remove(str(tmp_path / "seq_0006.vdb"))
        pipeline.CACHE.clear()
        out = _bake(frames=[1, 2, 3, 6])
        assert [m.name for m in out.modifiers][-1] == "PTree Glyphs"
        assert len(baked.modifiers(out)) == 2
        assert sorted(baked.baked_frames(out)) == [1, 2, 3, 6]
        scene.frame_set(6)
        assert len(_evaluated_points(out)[0]) == 0    # the failed frame: no glyphs
        scene.frame_set(2)
        assert np.array_equal(_evaluated_points(out)[0], _coords(animation.baked_mesh(out, 2)))
    finally:
        animation.register()
    scene.frame_set(6)                                # with the add-on: no glyphs either
    assert len(out.data.vertices) == 0 and "frame 6" in out[animation.ERROR_PROP]
    assert len(_evaluated_points(out)[0]) == 0


def test_the_object_says_whether_it_plays_without_the_add_on(scene, tmp_path):
    """Saved unbaked: what a user without the add-on sees and how to bake; baked: the frames;
    cleared: unbaked again; a scatter that does not animate carries no note. Clear glyphs
    removes the frame objects and their collections with the output."""
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=100, animate=True) == {'FINISHED'}
    out = _glyphs()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "unbaked.blend"))
    assert out[baked.NOTE_PROP] == baked.UNBAKED_NOTE
    assert "shows the glyphs of the frame it was saved at on every frame" in out[baked.NOTE_PROP]
    assert "Bake glyph animation" in out[baked.NOTE_PROP]
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    assert out[baked.NOTE_PROP].startswith("Baked frames 1-6")
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}      # a re-bake replaces
    assert len(baked.modifiers(out)) == 1 and len(baked.frames_collections(out)) == 1
    assert len([o for o in bpy.data.objects if o.get(baked.FRAMES_OF) == out.name]) == FRAMES
    animation.clear_bake(out)
    assert out[baked.NOTE_PROP] == baked.UNBAKED_NOTE and not baked.modifiers(out)
    assert not [o for o in bpy.data.objects if o.get(baked.FRAMES_OF)]
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    assert bpy.ops.ptree.clear_glyphs() == {'FINISHED'}
    assert not [o for o in bpy.data.objects if o.get(baked.FRAMES_OF)]
    assert not [c for c in bpy.data.collections if c.get(baked.FRAMES_OF)]
    assert bpy.ops.ptree.scatter_glyphs(count=100, animate=True) == {'FINISHED'}
    assert bpy.ops.ptree.scatter_glyphs(count=100, animate=False) == {'FINISHED'}
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "static.blend"))
    assert baked.NOTE_PROP not in _glyphs()
