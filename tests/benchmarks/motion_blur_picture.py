"""The README's motion-blur picture: an animated, baked scatter over a drifting blob rendered by
Cycles with and without motion blur (the glyphs' ``velocity`` attribute, moved by the node
group at the shutter's sub-frames), side by side.

    .venv-test-bpy50/bin/python tests/benchmarks/motion_blur_picture.py write SEQ_DIR
    ../shared/tools/real-blender blender -b --factory-startup \\
        -P tests/benchmarks/motion_blur_picture.py -- render ZIP SEQ_DIR OUT.png

``write`` makes the sequence with the wheel (a blob drifting 2.5 voxels of 0.1 a frame, 12
frames); ``render`` installs the extension from ZIP in a real Blender, scatters with *Follow the
timeline*, bakes, and renders frame 6 (shutter 1 frame) still and blurred into OUT.png (left:
no motion blur; right: motion blur).
"""
import os
import sys

FRAMES, N, DRIFT = 12, 32, 2.5


def write(folder):
    import numpy as np
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))
    import bpy  # noqa: F401  (the wheel's openvdb)
    from ptree_addon.io import vdb
    from tests.volumes import centres, gaussians
    os.makedirs(folder, exist_ok=True)
    ijk = centres(N)
    for f in range(1, FRAMES + 1):
        cx = 0.2 * N + DRIFT * (f - 1)
        v = gaussians(ijk, ((cx, N / 2, N / 2), 0.012 * N * N))
        v[v < 0.05] = 0.0
        vdb.write_vdb(os.path.join(folder, f"blob_{f:04d}.vdb"),
                      {"density": v.astype(np.float32)}, voxel_size=0.1)


def render(zip_path, folder, out):
    import bpy
    import numpy as np
    bpy.ops.wm.read_factory_settings(use_empty=True)
    r = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                  enable_on_install=True)
    assert r == {'FINISHED'}, r
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = 1, FRAMES
    sc.frame_set(1)
    vol = bpy.data.volumes.new("Blob")
    vol.filepath = os.path.join(folder, "blob_0001.vdb")
    vol.is_sequence = True
    vol.frame_duration, vol.frame_start, vol.frame_offset = FRAMES, 1, 0
    obj = bpy.data.objects.new("Blob", vol)
    sc.collection.objects.link(obj)
    obj.hide_render = True
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.ptree.scatter_glyphs(count=120, seed=2, animate=True, glyph="ELLIPSOID",
                                        glyph_size=0.09, scale_by_value=0.0) == {'FINISHED'}
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    sc.collection.objects.link(cam)
    cam.location = (1.55, -3.4, 1.6)
    cam.rotation_euler = (1.5708, 0.0, 0.0)
    sc.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.6, 0.3, 0.2)
    sc.collection.objects.link(sun)
    world = bpy.data.worlds.new("W")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    sc.world = world
    sc.render.engine = 'CYCLES'
    sc.cycles.device = 'CPU'
    sc.cycles.samples = 64
    sc.render.resolution_x, sc.render.resolution_y = 400, 240
    sc.render.motion_blur_shutter = 1.0
    halves = []
    for blur in (False, True):
        sc.render.use_motion_blur = blur
        sc.frame_set(6)
        path = out + (".blur.png" if blur else ".still.png")
        sc.render.filepath = path
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(path)
        px = np.empty(len(img.pixels), np.float32)
        img.pixels.foreach_get(px)
        halves.append(px.reshape(img.size[1], img.size[0], 4))
        bpy.data.images.remove(img)
        os.remove(path)
    h, w = halves[0].shape[:2]
    both = np.ones((h, 2 * w + 6, 4), np.float32)
    both[:, :w], both[:, w + 6:] = halves
    img = bpy.data.images.new("both", 2 * w + 6, h)
    img.pixels.foreach_set(both.ravel())
    img.filepath_raw = out
    img.file_format = 'PNG'
    img.save()
    print("WROTE", out)


if __name__ == "__main__":
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    if args[0] == "write":
        write(args[1])
    else:
        render(*args[1:4])
    sys.stdout.flush()
    os._exit(0)
