"""Make the bundled examples reproducibly, and their pictures for the README.

    python blend_examples/make_examples.py            # with the bpy wheel (tests/run.sh makes one)
    blender -b -P blend_examples/make_examples.py     # or inside Blender

Writes, beside this script:
  plume.vdb          a rising, swirling smoke plume computed from a formula (density + velocity)
  plume.blend        the plume with 20k arrows along the velocity
  plume_iso.blend    the same volume as an isosurface scatter (Gaussian band, gradient arrows)
  plume_slice.blend  a glyph slice through it by unification
  stipple.png        a shaded-relief picture computed from a formula
  stipple.blend      an image-driven stipple of it (dots where it is dark)
  cthead-8bit/       the real CT head slices (UNC Chapel Hill), copied in
  cthead.blend       the CT stack as a volume, an isosurface scatter of the skull
and docs/example_<name>.png renders of each.
"""
import os
import shutil
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
DOCS = os.path.join(ROOT, "docs")
CTHEAD_SRC = os.path.join(ROOT, "..", "shared", "data", "cthead-8bit")
sys.path.insert(0, ROOT)


def plume_fields(shape=(48, 48, 80)):
    """A smoke plume: a Gaussian cross-section about a wandering centre line that widens and
    fades with height, puffed by a travelling wave; velocity = rise + swirl about the centre.

    Box: x, y in [-1, 1], z in [0, 3.33] (cubic voxels of 2/48)."""
    nx, ny, nz = shape
    h = 2.0 / nx
    x = -1 + h * (np.arange(nx) + 0.5)
    y = -1 + h * (np.arange(ny) + 0.5)
    z = h * (np.arange(nz) + 0.5)
    X, Y, Z = np.meshgrid(x, y, z, indexing="ij")
    cx, cy = 0.25 * np.sin(1.8 * Z), 0.18 * np.cos(1.3 * Z) - 0.18
    dx, dy = X - cx, Y - cy
    r2 = dx * dx + dy * dy
    sigma = 0.08 + 0.12 * Z
    theta = np.arctan2(dy, dx)
    puff = 0.7 + 0.3 * np.cos(7.0 * Z - 9.0 * np.sqrt(r2)) * (1 + 0.3 * np.sin(3 * theta + 4 * Z))
    density = np.exp(-r2 / (2 * sigma ** 2)) * (1 - np.exp(-Z / 0.15)) * np.exp(-Z / 2.2) * puff
    density = np.where(density > 2e-3, density, 0.0).astype(np.float32)   # empty space stays empty
    swirl = 1.2 * np.exp(-r2 / (2 * (1.5 * sigma) ** 2))
    vel = np.stack([0.45 * np.cos(1.8 * Z) - swirl * dy / (sigma),
                    -0.23 * np.sin(1.3 * Z) + swirl * dx / (sigma),
                    np.full_like(Z, 1.0)], axis=-1)
    vel = (vel * (density > 0)[..., None]).astype(np.float32)
    return density, vel, h, (-1 + h / 2, -1 + h / 2, h / 2)


def stipple_image(w=384, h=256):
    """Shaded relief of a sum of bumps and ripples, lit from the upper left (0..1 grey)."""
    u = (np.arange(w) + 0.5) / h
    v = (np.arange(h) + 0.5) / h
    U, V = np.meshgrid(u, v, indexing="xy")
    height = (np.exp(-((U - 0.5) ** 2 + (V - 0.55) ** 2) / 0.02)
              + 0.7 * np.exp(-((U - 1.05) ** 2 + (V - 0.4) ** 2) / 0.05)
              + 0.05 * np.sin(18 * np.hypot(U - 1.2, V - 0.7)))
    gy, gx = np.gradient(height, 1.0 / h)
    n = np.stack([-gx, -gy, np.full_like(gx, 4.0)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    light = np.array([-0.5, 0.5, 0.7])
    light /= np.linalg.norm(light)
    shade = np.clip(n @ light, 0, 1) ** 1.5
    return shade[::-1].astype(np.float32)   # row 0 = top, as image files store it


def write_png(path, grey):
    import bpy
    h, w = grey.shape
    img = bpy.data.images.new("stipple_src", w, h, alpha=False)
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = grey[::-1, :, None]        # Blender's row 0 is the bottom
    img.pixels.foreach_set(rgba.ravel())
    img.filepath_raw = path
    img.file_format = 'PNG'
    img.save()
    bpy.data.images.remove(img)


def batch(argv):
    import bpy
    from ptree_addon.app import batch as b
    bpy.ops.wm.read_factory_settings(use_empty=True)
    code = b.main(argv)
    if code != 0:
        raise SystemExit(f"example failed ({code}): {' '.join(argv)}")


def main():
    import bpy  # noqa: F401  (the wheel or Blender)
    from ptree_addon.io import vdb
    os.makedirs(DOCS, exist_ok=True)
    density, vel, h, origin = plume_fields()
    plume = os.path.join(HERE, "plume.vdb")
    vdb.write_vdb(plume, {"density": density, "velocity": vel}, voxel_size=h, origin=origin)
    out = lambda name: os.path.join(HERE, name)   # noqa: E731
    pic = lambda name: os.path.join(DOCS, f"example_{name}.png")   # noqa: E731
    look = ["--engine", "CYCLES", "--resolution", "640", "480"]
    batch(["--volume", plume, "--count", "8000", "--orient", "VECTOR", "--glyph", "ARROW",
           "--scale-by-value", "0.6", "--out", out("plume.blend"), "--render", pic("plume")]
          + look)
    batch(["--volume", plume, "--count", "12000", "--importance", "ISOSURFACE",
           "--iso-value", "0.3", "--iso-width", "0.04", "--orient", "GRADIENT",
           "--glyph", "CONE", "--scale-by-value", "0", "--out", out("plume_iso.blend"),
           "--render", pic("plume_iso")] + look)
    batch(["--volume", plume, "--count", "2500", "--slice", "Y=0.45", "--orient", "VECTOR",
           "--glyph", "ARROW", "--scale-by-value", "0.3", "--out", out("plume_slice.blend"),
           "--render", pic("plume_slice")] + look)
    stipple = os.path.join(HERE, "stipple.png")
    write_png(stipple, stipple_image())
    batch(["--image", stipple, "--invert", "--gamma", "2", "--count", "9000", "--orient", "NONE",
           "--glyph", "ELLIPSOID", "--scale-by-value", "0", "--out", out("stipple.blend"),
           "--render", pic("stipple"), "--resolution", "720", "480"])
    ct = os.path.join(HERE, "cthead-8bit")
    if os.path.isdir(CTHEAD_SRC) and not os.path.isdir(ct):
        os.makedirs(ct)
        for name in sorted(os.listdir(CTHEAD_SRC)):   # files only, writable copies
            shutil.copyfile(os.path.join(CTHEAD_SRC, name), os.path.join(ct, name))
    batch(["--stack", ct, "--voxel-size", "1", "1", "2", "--top-down", "--view", "SIDE",
           "--count", "30000", "--size", "3.5",
           "--importance", "ISOSURFACE", "--iso-value", "0.45", "--iso-width", "0.05",
           "--orient", "GRADIENT", "--glyph", "CONE", "--scale-by-value", "0",
           "--out", out("cthead.blend"), "--render", pic("cthead")] + look)
    smoothing_pair(pic)
    print("examples written to", HERE)


def smoothing_pair(pic):
    """The same coarse 24^3 volume, 10^5 glyphs in a slab one voxel thick, at order 0 (the
    voxel blocks show) and order 1 (tent B-spline: they do not). Writes docs/example_order*.png."""
    import tempfile
    from ptree_addon.io import vdb
    n = 24
    i = (np.arange(n) + 0.5) / n
    X, Y, Z = np.meshgrid(i, i, i, indexing="ij")
    v = (np.exp(-((X - 0.35) ** 2 + (Y - 0.5) ** 2 + (Z - 0.4) ** 2) / 0.02)
         + 0.7 * np.exp(-((X - 0.7) ** 2 + (Y - 0.5) ** 2 + (Z - 0.65) ** 2) / 0.01))
    path = os.path.join(tempfile.mkdtemp(), "coarse.vdb")
    vdb.write_vdb(path, {"density": v.astype(np.float32)}, voxel_size=1.0 / n)
    for order in (0, 1):
        batch(["--volume", path, "--count", "100000", "--slice", "Y=0.5", "--slab", str(1 / n),
               "--order", str(order), "--orient", "NONE", "--glyph", "CUBE", "--size", "0.004",
               "--scale-by-value", "0", "--view", "FRONT", "--render", pic(f"order{order}"),
               "--resolution", "480", "480"])


if __name__ == "__main__":
    main()
