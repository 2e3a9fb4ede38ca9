"""Image and image-stack readers (``ptree_addon.blender.read.image_read`` on the pure parts in
``ptree_addon.io.image``): pixel values, orientation, channels, alpha, placement, stacks, and that
every datablock a reader loads leaves the scene again."""
import importlib.util
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from ptree_addon.io import BudgetError, ReadError
from ptree_addon.io.image import CHANNELS

if importlib.util.find_spec("bpy") is not None:   # the datablock tests skip without it
    from ptree_addon.blender.read.image_read import (image_values, read_image, read_image_file,
                                                     read_stack)

CTHEAD = os.environ.get("PTREE_CTHEAD", "/work/shared/data/cthead-8bit")   # override: other mounts
REC709 = np.array([0.2126, 0.7152, 0.0722])


# --------------------------------------------------------------------------------------------
# helpers

def make_image(bpy, rgba, name="t", float_buffer=False):
    """A generated image whose pixels are ``rgba`` given as (x, y, 4), y = 0 at the bottom."""
    rgba = np.asarray(rgba, dtype=np.float32)
    w, h = rgba.shape[:2]
    im = bpy.data.images.new(name, w, h, alpha=True, float_buffer=float_buffer)
    im.pixels.foreach_set(rgba.transpose(1, 0, 2).ravel())   # Blender: rows bottom-up, x fastest
    return im


def save_png(bpy, rgba, path):
    """Write ``rgba`` (x, y, 4) as an 8-bit PNG through Blender and drop the generated image."""
    im = make_image(bpy, rgba, name="save_tmp")
    im.filepath_raw = str(path)
    im.file_format = "PNG"
    im.save()
    bpy.data.images.remove(im)
    return str(path)


def grey(w, h, value):
    a = np.ones((w, h, 4), np.float32)
    a[..., :3] = value
    return a


def byte_levels(shape, seed=0):
    """Random k/255 values: exact in a byte image."""
    return np.random.default_rng(seed).integers(0, 256, size=shape).astype(np.float32) / 255


def write_png(path, rgba_xy, bits=8):
    """A straight-alpha RGBA PNG of (x, y, 4) values in [0, 1], y = 0 at the bottom, written
    directly (Blender's own save cannot choose 16 bits, and this checks orientation without
    trusting Blender's writer)."""
    import struct
    import zlib
    arr = np.asarray(rgba_xy, np.float64).transpose(1, 0, 2)[::-1]   # top row first
    h, w, _ = arr.shape
    top = (1 << bits) - 1
    q = np.round(np.clip(arr, 0, 1) * top).astype(">u2" if bits == 16 else "u1")
    raw = b"".join(b"\0" + q[r].tobytes() for r in range(h))          # filter 0 per row

    def chunk(tag, data):
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))
    ihdr = struct.pack(">IIBBBBB", w, h, bits, 6, 0, 0, 0)              # colour type 6 = RGBA
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw))
                + chunk(b"IEND", b""))
    return str(path)


# --------------------------------------------------------------------------------------------
# the bpy-free parts (ptree_addon.io.image)

def test_module_imports_without_bpy():
    code = "import sys; sys.modules['bpy'] = None; import ptree_addon.io, ptree_addon.io.image"
    subprocess.run([sys.executable, "-c", code], check=True,
                   cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))


def test_channel_values_from_a_pixel_array():
    from ptree_addon.io.image import channel_values
    px = np.random.default_rng(0).uniform(0, 1, (2, 3, 4)).astype(np.float32)  # (h, w, rgba)
    kw = dict(is_float=False, premultiplied=False, srgb=False, invert=False)
    v = channel_values(px, "LUMINANCE", use_alpha=False, **kw)
    assert v.shape == (3, 2) and v.dtype == np.float32 and v.flags.c_contiguous
    np.testing.assert_allclose(v, (px[..., :3] @ REC709).T, rtol=1e-6)
    np.testing.assert_allclose(channel_values(px, "G", use_alpha=True, **kw),
                               (px[..., 1] * px[..., 3]).T, rtol=1e-6)
    # premultiplied float RGB is divided back by alpha before the alpha product
    pre = px.copy()
    pre[..., :3] *= pre[..., 3:]
    got = channel_values(pre, "R", use_alpha=False, is_float=True, premultiplied=True,
                         srgb=False, invert=False)
    np.testing.assert_allclose(got, px[..., 0].T, rtol=1e-5)
    bad = px.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ReadError, match="non-finite"):
        channel_values(bad, "R", use_alpha=False, is_float=True, premultiplied=False,
                       srgb=False, invert=False)


def test_stack_from_slices_downsamples_and_centres():
    from ptree_addon.io.image import stack_from_slices
    files = [f"{i}.png" for i in range(5)]
    g = stack_from_slices(files, "s", lambda p: np.full((4, 2), float(p[0]), np.float32),
                          "R", voxel_size=(1, 1, 2), downsample=2)
    assert g.shape == (2, 1, 3) and g.meta["size"] == (4, 2, 5)
    np.testing.assert_allclose(g.values[0, 0], [0.5, 2.5, 4.0])
    np.testing.assert_allclose(g.index_to_world[:3, 3], [-2, -1, -5])
    with pytest.raises(ReadError, match="slice 2 of 2"):
        stack_from_slices(["a", "b"], "s", lambda p: np.zeros((2, 2) if p == "a" else (3, 2)),
                          "R")


def test_uv_affine_fit_of_a_plane():
    from ptree_addon.io.image import uv_affine_fit
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    p = np.c_[uv * [4.0, 2.0] + [1, 0], np.full(4, 3.0)]
    m = uv_affine_fit(uv, p, "plane")
    np.testing.assert_allclose(m @ [0.5, 0.5, 0, 1], [3, 1, 3, 1], atol=1e-12)
    np.testing.assert_allclose(m[:3, 2], [0, 0, 1], atol=1e-12)
    with pytest.raises(ReadError, match="degenerate"):
        uv_affine_fit(np.array([[0, 0], [1, 1], [2, 2]], float), p[:3], "line")


# --------------------------------------------------------------------------------------------
# image_values


@pytest.mark.parametrize("float_buffer", [False, True])
def test_generated_exact_and_oriented(bpy, clean_scene, float_buffer):
    w, h = 3, 2
    rgba = grey(w, h, 0.2)
    rgba[2, 1, :3] = 1.0                       # top-right pixel bright
    im = make_image(bpy, rgba, float_buffer=float_buffer)
    v = image_values(im)
    assert v.dtype == np.float32 and v.shape == (w, h) and v.flags.c_contiguous
    assert np.unravel_index(np.argmax(v), v.shape) == (w - 1, h - 1)
    expect = np.full((w, h), 0.2, np.float32)
    expect[2, 1] = 1.0
    tol = 0.5 / 255 if not float_buffer else 1e-6   # 0.2 is not a byte level
    np.testing.assert_allclose(v, expect, atol=tol)


def test_channels_alpha_invert_byte(bpy, clean_scene):
    rgba = byte_levels((4, 3, 4), seed=1)
    im = make_image(bpy, rgba)
    r, g, b, a = (rgba[..., i].astype(np.float64) for i in range(4))
    lum = r * REC709[0] + g * REC709[1] + b * REC709[2]
    close = dict(atol=2e-6, rtol=0)
    np.testing.assert_allclose(image_values(im, "R", use_alpha=False), r, **close)
    np.testing.assert_allclose(image_values(im, "G", use_alpha=False), g, **close)
    np.testing.assert_allclose(image_values(im, "B", use_alpha=False), b, **close)
    np.testing.assert_allclose(image_values(im, "A"), a, **close)
    np.testing.assert_allclose(image_values(im, "A", use_alpha=False), a, **close)
    np.testing.assert_allclose(image_values(im, "LUMINANCE", use_alpha=False), lum, **close)
    np.testing.assert_allclose(image_values(im), lum * a, **close)
    np.testing.assert_allclose(image_values(im, "R"), r * a, **close)
    # invert acts on the colour, then alpha still removes transparent areas
    np.testing.assert_allclose(image_values(im, invert=True), (1 - lum) * a, **close)
    np.testing.assert_allclose(image_values(im, invert=True, use_alpha=False), 1 - lum, **close)
    np.testing.assert_allclose(image_values(im, "A", invert=True), 1 - a, **close)
    assert set(CHANNELS) == {"LUMINANCE", "R", "G", "B", "A"}


def test_transparent_area_has_no_importance(bpy, clean_scene):
    rgba = grey(4, 4, 0.0)
    rgba[:2, :, 3] = 0.0                       # left half transparent (and black)
    im = make_image(bpy, rgba)
    v = image_values(im, invert=True)          # dark -> important, but not where transparent
    assert np.all(v[:2] == 0) and np.all(v[2:] == 1)


def test_float_image_premultiplied(bpy, clean_scene):
    # Blender keeps float RGB premultiplied; the reader divides it back, so use_alpha=False gives
    # the straight colour and use_alpha=True multiplies by alpha exactly once.
    straight = np.array([0.8, 0.4, 0.2])
    alpha = 0.5
    rgba = np.zeros((2, 1, 4), np.float32)
    rgba[0, 0, :3], rgba[0, 0, 3] = straight * alpha, alpha
    rgba[1, 0] = (0.3, 0.3, 0.3, 1.0)
    im = make_image(bpy, rgba, float_buffer=True)
    assert im.colorspace_settings.name != "sRGB"       # linear: no re-encoding
    np.testing.assert_allclose(image_values(im, "R", use_alpha=False)[:, 0], [0.8, 0.3], atol=1e-6)
    np.testing.assert_allclose(image_values(im, "R")[:, 0], [0.4, 0.3], atol=1e-6)
    np.testing.assert_allclose(image_values(im, "R", invert=True)[:, 0], [0.1, 0.7], atol=1e-6)
    lum = straight @ REC709
    np.testing.assert_allclose(image_values(im)[0, 0], lum * alpha, atol=1e-6)


def test_16bit_png_matches_8bit(bpy, clean_scene, tmp_path):
    # Blender linearises and premultiplies a 16-bit PNG, keeps an 8-bit one as stored; both must
    # read as the same picture.
    rgba = byte_levels((5, 4, 4), seed=2)
    rgba[..., 3] = np.where(rgba[..., 3] < 0.2, 1.0, rgba[..., 3])   # no near-zero alpha
    p8 = write_png(tmp_path / "a8.png", rgba, 8)
    p16 = write_png(tmp_path / "a16.png", rgba, 16)
    im8 = bpy.data.images.load(p8)
    im16 = bpy.data.images.load(p16)
    assert not im8.is_float and im16.is_float
    lum = rgba[..., :3] @ REC709 * rgba[..., 3]
    # as colour (16-bit: linearised, premultiplied), then as data (16-bit: the file's values)
    for colorspace in ("sRGB", "Non-Color"):
        im8.colorspace_settings.name = im16.colorspace_settings.name = colorspace
        for ch in CHANNELS:
            for use_alpha in (False, True):
                v8 = image_values(im8, ch, use_alpha=use_alpha)
                v16 = image_values(im16, ch, use_alpha=use_alpha)
                np.testing.assert_allclose(v16, v8, atol=2e-3,
                                           err_msg=f"{colorspace} {ch} {use_alpha}")
        np.testing.assert_allclose(image_values(im8), lum, atol=1e-5)
        np.testing.assert_allclose(image_values(im16), lum, atol=2e-3)


def test_file_orientation(bpy, clean_scene, tmp_path):
    rgba = grey(4, 3, 0.0)
    rgba[3, 2, :3] = 1.0                       # top-right in the picture
    im = bpy.data.images.load(write_png(tmp_path / "o.png", rgba))
    v = image_values(im)
    assert v[3, 2] == 1.0 and v.sum() == 1.0


def test_unknown_channel(bpy, clean_scene):
    im = make_image(bpy, grey(2, 2, 0.5), name="pic")
    with pytest.raises(ReadError, match=r"unknown channel 'H'.*'pic'"):
        image_values(im, "H")
    with pytest.raises(ReadError, match="unknown channel"):
        read_image(im, "luma")


def test_non_finite_float_pixels(bpy, clean_scene):
    rgba = grey(3, 2, 0.5)
    rgba[1, 0, 0] = np.nan
    rgba[2, 1, 3] = np.inf
    im = make_image(bpy, rgba, name="hdr", float_buffer=True)
    match = r"'hdr' has 2 pixels with non-finite.*first at pixel \(1, 0\)"
    with pytest.raises(ReadError, match=match):
        image_values(im)


def test_image_without_pixels(bpy, clean_scene, tmp_path):
    missing = str(tmp_path / "gone.png")
    im = bpy.data.images.new("lost", 4, 4)
    im.source = "FILE"
    im.filepath = missing
    with pytest.raises(ReadError, match=r"image 'lost' has no pixels \(0x0\)") as info:
        read_image(im)
    assert info.value.path == missing and "gone.png" in str(info.value)


# --------------------------------------------------------------------------------------------
# files and packed images

def test_png_file_roundtrip_leaves_scene(bpy, clean_scene, tmp_path):
    rgba = byte_levels((6, 4, 4), seed=3)
    path = save_png(bpy, rgba, tmp_path / "pic.png")
    n = len(bpy.data.images)
    g = read_image_file(path, "R")
    assert len(bpy.data.images) == n
    assert g.source == path and g.name == "R" and g.shape == (6, 4)
    np.testing.assert_allclose(g.values, rgba[..., 0] * rgba[..., 3], atol=2e-6)


def test_file_already_loaded_is_kept(bpy, clean_scene, tmp_path):
    path = save_png(bpy, grey(2, 2, 0.6), tmp_path / "kept.png")
    im = bpy.data.images.load(path)
    n = len(bpy.data.images)
    read_image_file(path)
    assert len(bpy.data.images) == n and im.name in bpy.data.images


def test_packed_image(bpy, clean_scene, tmp_path):
    rgba = byte_levels((3, 5, 4), seed=4)
    path = save_png(bpy, rgba, tmp_path / "packed.png")
    im = bpy.data.images.load(path)
    im.pack()
    os.remove(path)
    im.reload()                                # now only the packed copy can provide pixels
    assert im.packed_file is not None
    g = read_image(im, "G", use_alpha=False)
    np.testing.assert_allclose(g.values, rgba[..., 1], atol=2e-6)


@pytest.mark.parametrize("content", [None, b"not an image at all", b""])
def test_bad_files(bpy, clean_scene, tmp_path, content):
    path = tmp_path / "bad.png"
    if content is not None:
        path.write_bytes(content)
    n = len(bpy.data.images)
    with pytest.raises(ReadError, match="bad.png") as info:
        read_image_file(path)
    assert info.value.path == str(path)
    assert len(bpy.data.images) == n


# --------------------------------------------------------------------------------------------
# placement

def test_image_plane_corners(bpy, clean_scene):
    im = make_image(bpy, grey(8, 4, 0.5))        # aspect 2
    g = read_image(im)
    corners = np.array([[0, 0], [8, 0], [8, 4], [0, 4], [4, 2]])
    np.testing.assert_allclose(g.index_to_world_points(corners),
                               [[-2, -1, 0], [2, -1, 0], [2, 1, 0], [-2, 1, 0], [0, 0, 0]])
    # downsampled: fewer, bigger pixels over the same rectangle
    g2 = read_image(im, downsample=2)
    assert g2.shape == (4, 2)
    np.testing.assert_allclose(g2.index_to_world_points(np.array([[0, 0], [4, 2]])),
                               [[-2, -1, 0], [2, 1, 0]])


def make_uv_plane(bpy, name="plane", distort=False):
    """A 2x2-face plane, 3 x 2 units in object XY, textured with UVs covering the sub-rectangle
    [0.25, 0.75] x [0.2, 0.6] of the image, with u along object -y and v along +x (rotated in UV).
    Object space point for (u, v): x = (v - 0.2) / 0.4 * 3, y = -(u - 0.25) / 0.5 * 2."""
    import bmesh
    me = bpy.data.meshes.new(name)
    bm = bmesh.new()
    uv_layer = bm.loops.layers.uv.new("UVMap")
    grid = {}
    for a in range(3):
        for b in range(3):
            grid[a, b] = bm.verts.new((1.5 * a, -1.0 * b, 0.0))
    for a in range(2):
        for b in range(2):
            f = bm.faces.new([grid[a, b], grid[a + 1, b], grid[a + 1, b + 1], grid[a, b + 1]])
            for loop in f.loops:
                x, y, _ = loop.vert.co
                loop[uv_layer].uv = (0.25 + (-y) / 2 * 0.5, 0.2 + x / 3 * 0.4)
    if distort:
        bm.faces.ensure_lookup_table()
        f = bm.faces[0]
        f.loops[0][uv_layer].uv = (0.3, 0.25)     # one corner moved: no affine map fits
    bm.to_mesh(me)
    bm.free()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = (1.0, -2.0, 0.5)
    obj.rotation_euler = (0.3, -0.2, 1.1)
    obj.scale = (2.0, 0.5, 1.5)
    bpy.context.view_layer.update()
    return obj


def uv_to_object(u, v):
    return np.array([(v - 0.2) / 0.4 * 3.0, -(u - 0.25) / 0.5 * 2.0, 0.0])


def test_uv_placement(bpy, clean_scene):
    w, h = 10, 5
    im = make_image(bpy, grey(w, h, 0.5))
    obj = make_uv_plane(bpy)
    g = read_image(im, plane="UV", obj=obj)
    mw = np.array(obj.matrix_world)
    pix = np.array([[0, 0], [w, 0], [w, h], [0, h], [w / 2, h / 2], [2.5, 1.0]])
    expect = [(mw @ np.append(uv_to_object(x / w, y / h), 1.0))[:3] for x, y in pix]
    np.testing.assert_allclose(g.index_to_world_points(pix), expect, atol=1e-5)
    # the textured part of the plane: its mesh corners are where UVs (0.25, 0.2) etc. land
    me = obj.data
    corner = mw @ np.append(np.array(me.vertices[0].co), 1.0)     # object (0, 0) = uv (0.25, 0.2)
    np.testing.assert_allclose(g.index_to_world_points(np.array([[0.25 * w, 0.2 * h]]))[0],
                               corner[:3], atol=1e-5)


def test_uv_not_affine_raises(bpy, clean_scene):
    im = make_image(bpy, grey(4, 4, 0.5))
    obj = make_uv_plane(bpy, distort=True)
    with pytest.raises(ReadError, match="isn't a single planar affine rectangle"):
        read_image(im, plane="UV", obj=obj)


def test_uv_needs_mesh_with_uvs(bpy, clean_scene):
    im = make_image(bpy, grey(4, 4, 0.5))
    empty = bpy.data.objects.new("empty", None)
    with pytest.raises(ReadError, match="needs a mesh object"):
        read_image(im, plane="UV", obj=empty)
    with pytest.raises(ReadError, match="needs an object"):
        read_image(im, plane="UV")
    obj = make_uv_plane(bpy)
    obj.data.uv_layers.remove(obj.data.uv_layers[0])
    with pytest.raises(ReadError, match="no UV map"):
        read_image(im, plane="UV", obj=obj)
    with pytest.raises(ReadError, match="unknown plane"):
        read_image(im, plane="XZ")


def test_image_budget(bpy, clean_scene):
    im = make_image(bpy, grey(64, 32, 0.5))
    with pytest.raises(BudgetError) as info:
        read_image(im, budget=64 * 32 * 4 // 5)
    k = info.value.factor
    assert k >= 2
    assert read_image(im, budget=64 * 32 * 4 // 5, downsample=k).shape == (-(-64 // k), -(-32 // k))


# --------------------------------------------------------------------------------------------
# stacks

needs_cthead = pytest.mark.skipif(not os.path.isdir(CTHEAD), reason=f"no {CTHEAD}")


@needs_cthead
def test_cthead_stack(bpy, clean_scene):
    n = len(bpy.data.images)
    t = time.perf_counter()
    g = read_stack(CTHEAD, voxel_size=(1, 1, 2))
    dt = time.perf_counter() - t
    assert len(bpy.data.images) == n
    assert dt < 10.0                           # ~0.15 s measured; loose for shared machines
    assert g.shape == (256, 256, 99) and g.values.dtype == np.float32
    assert g.values.min() >= 0 and g.values.max() <= 1 and g.values.sum() > 1000
    lo, hi = g.index_to_world_points(np.array([[0, 0, 0], [256, 256, 99]]))
    np.testing.assert_allclose(hi - lo, [256, 256, 198])
    np.testing.assert_allclose((hi + lo) / 2, 0)
    assert [os.path.basename(f) for f in g.meta["files"][:3]] == ["001.bmp", "002.bmp", "003.bmp"]
    # the slices are the files' own luminance, in order
    np.testing.assert_array_equal(g.values[:, :, 49], read_image_file(CTHEAD + "/050.bmp").values)

    corner = read_stack(CTHEAD, voxel_size=(1, 1, 2), center=False)
    np.testing.assert_allclose(corner.index_to_world_points(np.array([[0, 0, 0]])), [[0, 0, 0]])
    half = read_stack(CTHEAD, voxel_size=(1, 1, 2), downsample=2)
    assert half.shape == (128, 128, 50)
    np.testing.assert_allclose(half.index_to_world_points(np.array([[0, 0, 0]])), [lo])
    assert len(bpy.data.images) == n


def numbered_folder(bpy, folder, numbers, size=(4, 3)):
    folder.mkdir(exist_ok=True)
    for k in numbers:
        save_png(bpy, grey(*size, k / 255), folder / f"{k}.png")
    return folder


def test_natural_order_and_non_images_ignored(bpy, clean_scene, tmp_path):
    folder = numbered_folder(bpy, tmp_path / "s", [10, 2, 1])
    (folder / "README").write_text("slices")
    (folder / "notes.txt").write_text("x")
    n = len(bpy.data.images)
    g = read_stack(folder, center=False)
    assert len(bpy.data.images) == n
    assert g.shape == (4, 3, 3)
    np.testing.assert_allclose(g.values[0, 0] * 255, [1, 2, 10], atol=1e-4)
    # a list is read in the order given
    g2 = read_stack([folder / "10.png", folder / "1.png"])
    np.testing.assert_allclose(g2.values[0, 0] * 255, [10, 1], atol=1e-4)


def test_sequence_image(bpy, clean_scene, tmp_path):
    folder = numbered_folder(bpy, tmp_path / "seq", [1, 2, 10])
    save_png(bpy, grey(4, 3, 0.5), folder / "other.png")     # not part of the sequence
    im = bpy.data.images.load(str(folder / "1.png"))
    im.source = "SEQUENCE"
    n = len(bpy.data.images)
    g = read_stack(im, voxel_size=(0.5, 0.5, 3.0))
    assert len(bpy.data.images) == n
    np.testing.assert_allclose(g.values[0, 0] * 255, [1, 2, 10], atol=1e-4)
    lo, hi = g.index_to_world_points(np.array([[0, 0, 0], [4, 3, 3]]))
    np.testing.assert_allclose(hi - lo, [2, 1.5, 9])


def test_mismatched_slices(bpy, clean_scene, tmp_path):
    folder = numbered_folder(bpy, tmp_path / "m", [1, 2])
    save_png(bpy, grey(4, 2, 0.5), folder / "3.png")
    n = len(bpy.data.images)
    with pytest.raises(ReadError, match=r"slice 3 of 3 is 4x2.*'1.png' is 4x3") as info:
        read_stack(folder)
    assert info.value.path.endswith("3.png")
    assert len(bpy.data.images) == n


def test_bad_stacks(bpy, clean_scene, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ReadError, match="no image files"):
        read_stack(empty)
    texts = tmp_path / "texts"
    texts.mkdir()
    (texts / "README.md").write_text("# not slices")
    (texts / "data.csv").write_text("1,2")
    with pytest.raises(ReadError, match="no image files"):
        read_stack(texts)
    with pytest.raises(ReadError, match="not found"):
        read_stack(tmp_path / "nowhere")
    junk = numbered_folder(bpy, tmp_path / "junk", [1])
    (junk / "2.png").write_bytes(b"garbage")
    n = len(bpy.data.images)
    with pytest.raises(ReadError, match="2.png"):
        read_stack(junk)
    assert len(bpy.data.images) == n
    with pytest.raises(ReadError, match="missing.png"):
        read_stack([junk / "1.png", junk / "missing.png"])
    with pytest.raises(ReadError, match="voxel_size"):
        read_stack(junk / "1.png", voxel_size=(1, 0, 1))


def test_stack_budget(bpy, clean_scene, tmp_path):
    folder = numbered_folder(bpy, tmp_path / "b", range(1, 7), size=(8, 6))
    need = 8 * 6 * 6 * 4
    n = len(bpy.data.images)
    with pytest.raises(BudgetError) as info:
        read_stack(folder, budget=need // 3)
    assert len(bpy.data.images) == n
    k = info.value.factor
    assert k >= 2 and "downsample by" in str(info.value)
    g = read_stack(folder, budget=need // 3, downsample=k)
    assert g.shape == tuple(-(-s // k) for s in (8, 6, 6))
    np.testing.assert_allclose(g.values.mean(), np.mean(np.arange(1, 7)) / 255, rtol=1e-5)


def test_stack_top_down_reverses_the_slices(clean_scene, tmp_path):
    from ptree_addon.blender.read import image_read
    bpy = pytest.importorskip("bpy")
    paths = []
    for i in range(3):
        img = bpy.data.images.new(f"s{i}", 4, 2, alpha=False)
        px = np.ones((2, 4, 4), np.float32)
        px[..., :3] = i / 2.0
        img.pixels.foreach_set(px.ravel())
        p = str(tmp_path / f"{i + 1}.png")
        img.filepath_raw = p
        img.file_format = 'PNG'
        img.save()
        bpy.data.images.remove(img)
        paths.append(p)
    up = image_read.read_stack(str(tmp_path))
    down = image_read.read_stack(str(tmp_path), top_down=True)
    np.testing.assert_allclose(up.values[0, 0], [0, 0.5, 1], atol=1 / 255)
    np.testing.assert_allclose(down.values[..., ::-1], up.values)
