"""Images and image stacks to ``Grid``: a Blender image datablock (file, packed or generated), an
image file, or a folder / list / sequence of slices read as a volume.

bpy is used only for ``bpy.types.Image`` datablocks (Blender decodes every format it knows, and
the readers see exactly what the user sees in Blender); it is imported inside the functions so
``import ptree_addon.io`` works in a plain CPython.

What ``Image.pixels`` holds (checked on the bpy 4.5 and 5.0 wheels):

* Byte images (8-bit PNG, BMP, JPEG, generated non-float): the stored 8-bit values / 255,
  *not* linearised: for an sRGB image these are the display-encoded values, whatever the
  colour-space setting. Alpha is straight.
* Float images (EXR, float TIFF, 16-bit PNG, generated float): scene-linear values. Blender
  linearises on load from the file's colour space (a 16-bit sRGB PNG arrives as linear light), and
  premultiplies RGB by alpha (non-colour data keeps the file's straight or premultiplied state;
  alpha mode Channel Packed / None leaves the channels independent).

What we do: return the values *as the image encodes them*, so an 8-bit and a 16-bit PNG of the
same picture give the same grid. Byte images are used as stored; float images in the 'sRGB'
colour space are re-encoded with the sRGB curve (undoing Blender's linearisation); other float
images (EXR, 'Linear Rec.709', non-colour) stay linear. Premultiplied float RGB is divided back
by alpha, so ``invert`` and ``use_alpha`` mean the same for every image. Luminance is the
Rec. 709 weighted sum of those R, G, B values.
"""
from __future__ import annotations

import os
import re
import struct
from typing import Optional, Sequence

import numpy as np

from .errors import ReadError
from .grid import Grid, check_budget, downsample as _downsample

CHANNELS = ("LUMINANCE", "R", "G", "B", "A")
PLANES = ("IMAGE", "UV")

_REC709 = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)

# Extensions Blender reads as still images; anything else in a slice folder (README, .txt,
# dimensions files) is skipped rather than failing the whole stack.
IMAGE_EXTENSIONS = frozenset((
    ".bmp", ".png", ".jpg", ".jpeg", ".jp2", ".j2c", ".tga", ".tif", ".tiff", ".exr", ".hdr",
    ".webp", ".dpx", ".cin", ".sgi", ".rgb", ".rgba", ".bw", ".psd", ".pdd", ".psb",
))


# --------------------------------------------------------------------------------------------
# Pixels of one datablock

def _image_path(image) -> str:
    """The image's file as an absolute path ('' for generated images)."""
    fp = getattr(image, "filepath", "") or ""
    if not fp:
        return ""
    try:
        import bpy
        return bpy.path.abspath(fp, library=image.library)
    except Exception:  # pragma: no cover - bpy always has path.abspath
        return fp


# --------------------------------------------------------------------------------------------
# Files Blender's own loader must not see (found by fuzzing, see docs/reliability.md)

# bpy 5.0.1 aborts the process (std::bad_alloc) loading a BMP some million pixels wide: it
# allocates ~800 bytes per pixel of width (8.4M wide failed under a 4 GiB limit, 16.7M under 12).
_MAX_BMP_SIDE = 1 << 20


def _check_header(head: bytes, size: int, where: str) -> None:
    """Refuse a BMP whose header would crash Blender's loader: bpy 5.0.1 segfaults on a pixel
    offset past the end of the file and aborts the process on a width of millions of pixels,
    even a valid one (4.5 and 5.2 refuse both). So the offset must lie inside the file, the
    sides must be at most 2^20 and, uncompressed, the rows must fit in the file. Other formats
    go to Blender as they are (its PNG reader held up to the same fuzzing)."""
    if not head.startswith(b"BM"):
        return
    bad = "not a readable BMP file: "
    if len(head) < 26 or size < 26:
        raise ReadError(bad + f"it is truncated ({size} bytes)", where)
    off, dib = struct.unpack_from("<II", head, 10)
    if dib < 12 or 14 + dib > size or (dib > 12 and len(head) < 34):
        raise ReadError(bad + f"its header is truncated or corrupt (header size {dib})", where)
    if not 14 + dib <= off < size:
        raise ReadError(bad + f"its pixel data offset ({off}) lies outside the file ({size} "
                        "bytes)", where)
    if dib == 12:                                       # OS/2 core header: 16-bit sides
        w, h, _, bpp = struct.unpack_from("<HHHH", head, 18)
        comp = 0
    else:
        w, h, _, bpp, comp = struct.unpack_from("<iiHHI", head, 18)
    if w <= 0 or h == 0 or w > _MAX_BMP_SIDE or abs(h) > _MAX_BMP_SIDE:
        raise ReadError(bad + f"its declared size {w} x {h} is implausible (corrupt?)", where)
    if comp in (0, 3, 6) and bpp in (1, 2, 4, 8, 16, 24, 32):   # uncompressed rows
        row = (w * bpp + 31) // 32 * 4
        need = off + row * (abs(h) - 1) + (w * bpp + 7) // 8    # the last row unpadded
        if need > size:
            raise ReadError(bad + f"{w} x {abs(h)} pixels of {bpp} bits need {need} bytes but "
                            f"the file has {size} (truncated or corrupt)", where)


def _check_file(path: str) -> None:
    try:
        with open(path, "rb") as f:
            head = f.read(64)
        size = os.path.getsize(path)
    except OSError as exc:
        raise ReadError(f"cannot read the image file: {exc}", path) from None
    _check_header(head, size, path)


def _check_datablock_file(image) -> None:
    """Before Blender first loads a file (or packed) image datablock's pixels, check the file."""
    if getattr(image, "source", "") != "FILE" or getattr(image, "has_data", True):
        return
    packed = getattr(image, "packed_file", None)
    if packed is not None:
        data = bytes(packed.data)
        _check_header(data[:64], len(data), image.name)
        return
    path = _image_path(image)
    if path and os.path.isfile(path):
        _check_file(path)


def _check_channel(channel: str, image_name: str = "", path: str = "") -> str:
    ch = str(channel).upper()
    if ch not in CHANNELS:
        which = f" for image {image_name!r}" if image_name else ""
        raise ReadError(f"unknown channel {channel!r}{which}; use one of {', '.join(CHANNELS)}",
                        path, str(channel))
    return ch


def _float_premultiplied(image) -> bool:
    """Whether this image's float RGB is premultiplied by alpha (found empirically on 4.5/5.0:
    colour images end premultiplied whether the file was straight or premultiplied; non-colour
    data keeps the file's own state; channel-packed and alpha 'None' are independent channels)."""
    if not image.is_float or image.alpha_mode in ("CHANNEL_PACKED", "NONE"):
        return False
    if image.colorspace_settings.is_data:
        return image.alpha_mode == "PREMUL"
    return True


def _srgb_encode(x: np.ndarray) -> np.ndarray:
    """Linear to sRGB-encoded (IEC 61966-2-1), in place; values outside [0, 1] follow the curve's
    linear segment below 0 and the power segment above 1."""
    lo = x <= 0.0031308
    hi = ~lo
    x[lo] *= 12.92
    x[hi] = 1.055 * np.power(x[hi], 1.0 / 2.4) - 0.055
    return x


def _pixel_buffer(image) -> np.ndarray:
    """The image's pixels as float32 (height, width, channels), row 0 = bottom."""
    name = image.name
    path = _image_path(image)
    _check_datablock_file(image)
    # A datablock from a .blend (or one whose file changed) has no buffer until asked; reading
    # ``size`` makes Blender try to load it, after which has_data tells us whether that worked.
    w, h = (int(s) for s in image.size)
    if not image.has_data or w == 0 or h == 0:
        why = "its file is missing or unreadable" if path else "it has no pixel data"
        raise ReadError(f"image {name!r} has no pixels ({w}x{h}): {why}", path)
    c = int(image.channels)
    px = np.empty(w * h * c, dtype=np.float32)
    try:
        image.pixels.foreach_get(px)
    except (RuntimeError, TypeError) as exc:  # buffer vanished or size changed under us
        raise ReadError(f"cannot read the pixels of image {name!r}: {exc}", path) from exc
    return px.reshape(h, w, c)


def image_values(image, channel: str = "LUMINANCE", *, use_alpha: bool = True,
                 invert: bool = False) -> np.ndarray:
    """One channel of a ``bpy.types.Image`` as float32 (width, height): axis 0 = x, column 0 of
    axis 1 = the bottom row (Blender's pixel order).

    ``channel``: 'LUMINANCE' (Rec. 709 weights on R, G, B), 'R', 'G', 'B' or 'A'. Values are those
    the image encodes (see the module docstring for byte vs float images), clipped below at 0.
    ``invert``: 1 - value (dots where the picture is dark), on the value clipped to [0, 1].
    ``use_alpha``: multiply by alpha afterwards, so transparent areas get no importance; for
    channel 'A' the result is the alpha itself either way (inverted if asked).
    Raises ``ReadError`` for an image without pixels, non-finite float pixels or an unknown
    channel, and when there is not enough memory for the full-resolution pixels (a huge image).
    """
    try:
        return _image_values(image, channel, use_alpha, invert)
    except MemoryError:
        raise _no_memory(image) from None


def _no_memory(image) -> ReadError:
    # Found by fuzzing: a valid 20000 x 20000 PNG of zeros is 50 KB on disk; Blender decodes it,
    # and then the float pixel buffer (16 bytes a pixel) may not fit.
    w, h = (int(s) for s in image.size)
    c = int(image.channels)
    return ReadError(f"not enough memory to read image {image.name!r}: Blender hands its {w}x{h} "
                     f"pixels over only at full resolution, {c} float channels "
                     f"({w * h * c * 4 / 2**20:.0f} MiB); scale the image down first",
                     _image_path(image))


def _image_values(image, channel, use_alpha, invert) -> np.ndarray:
    path = _image_path(image)
    ch = _check_channel(channel, image.name, path)
    px = _pixel_buffer(image)
    h, w, c = px.shape

    if image.is_float:
        bad = ~np.isfinite(px).all(axis=2)
        if bad.any():
            rows, cols = np.nonzero(bad)
            raise ReadError(f"image {image.name!r} has {int(bad.sum())} pixels with non-finite "
                            f"(NaN/inf) values, the first at pixel ({int(cols[0])}, "
                            f"{int(rows[0])})", path, ch)

    if c >= 3:
        rgb = px[..., :3]
    else:  # grey (+ alpha) float buffers
        rgb = np.repeat(px[..., :1], 3, axis=2)
    alpha = px[..., 3] if c == 4 else (px[..., 1] if c == 2 else None)

    if ch == "A":
        v = np.ones((h, w), np.float32) if alpha is None else alpha.copy()
    else:
        if image.is_float and alpha is not None and _float_premultiplied(image):
            # Back to straight colour so invert and the alpha product below are the same
            # operations as for byte images; fully transparent pixels stay 0.
            with np.errstate(divide="ignore", invalid="ignore"):
                rgb = np.where(alpha[..., None] > 0, rgb / alpha[..., None], 0.0)
            rgb = rgb.astype(np.float32, copy=False)
        if ch != "LUMINANCE":
            rgb = rgb[..., "RGB".index(ch):"RGB".index(ch) + 1]
        if image.is_float and image.colorspace_settings.name == "sRGB":
            # Encode before weighting, so luminance is the same sum as for the byte image.
            rgb = _srgb_encode(np.maximum(rgb, 0.0))
        v = rgb @ _REC709 if ch == "LUMINANCE" else rgb[..., 0].copy()
    np.maximum(v, 0.0, out=v)
    if invert:
        v = 1.0 - np.minimum(v, 1.0)
    if use_alpha and alpha is not None and ch != "A":
        v = v * np.clip(alpha, 0.0, 1.0)
    # (height, width) with row 0 at the bottom -> (x, y) C-order.
    return np.ascontiguousarray(v.T, dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Placement

def _image_plane_matrix(w: int, h: int, pixel_aspect: float) -> np.ndarray:
    """Pixel index -> the XY plane, centred, 2 units high and 2*aspect wide."""
    a = (w / h) * pixel_aspect
    m = np.eye(4)
    m[0, 0] = 2.0 * a / w
    m[1, 1] = 2.0 / h
    m[0, 3] = -a
    m[1, 3] = -1.0
    return m


def _uv_affine(obj, image_name: str = "") -> np.ndarray:
    """4x4 taking (u, v, n, 1) to the object's space, fitted by least squares to its UV map;
    the third column is the unit normal of the UV plane (so the matrix stays invertible)."""
    name = getattr(obj, "name", str(obj))
    mesh = getattr(obj, "data", None)
    if getattr(obj, "type", None) != "MESH" or mesh is None:
        raise ReadError(f"plane 'UV' needs a mesh object; {name!r} is "
                        f"{getattr(obj, 'type', type(obj).__name__)}", "", image_name)
    uv_layer = mesh.uv_layers.active
    if uv_layer is None:
        raise ReadError(f"mesh object {name!r} has no UV map to place image {image_name!r} on",
                        "", image_name)
    n_loops = len(mesh.loops)
    if n_loops < 3:
        raise ReadError(f"mesh object {name!r} has too few faces to place an image on", "",
                        image_name)
    uv = np.empty(n_loops * 2, np.float64)
    uv_layer.data.foreach_get("uv", uv)
    uv = uv.reshape(-1, 2)
    vi = np.empty(n_loops, np.int64)
    mesh.loops.foreach_get("vertex_index", vi)
    co = np.empty(len(mesh.vertices) * 3, np.float64)
    mesh.vertices.foreach_get("co", co)
    p = co.reshape(-1, 3)[vi]

    a_mat = np.column_stack([uv, np.ones(n_loops)])
    if np.linalg.matrix_rank(a_mat) < 3:
        raise ReadError(f"the UV map of {name!r} is degenerate (its UVs lie on a line)", "",
                        image_name)
    coef, *_ = np.linalg.lstsq(a_mat, p, rcond=None)      # (3, 3): rows u, v, 1
    resid = np.abs(a_mat @ coef - p).max()
    size = float(np.ptp(p, axis=0).max())
    if size <= 0 or resid > 1e-4 * size:
        raise ReadError(f"the UV map of {name!r} isn't a single planar affine rectangle (the "
                        f"best affine fit misses by {resid:.3g}, object size {size:.3g}); use "
                        f"plane 'IMAGE' or a flat, undistorted UV layout", "", image_name)
    eu, ev, t = coef
    n = np.cross(eu, ev)
    nn = np.linalg.norm(n)
    if nn == 0:
        raise ReadError(f"the UV map of {name!r} is degenerate", "", image_name)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = eu, ev, n / nn, t
    return m


def _placement(image, w: int, h: int, plane: str, obj) -> np.ndarray:
    """Full-resolution pixel index -> world."""
    plane = str(plane).upper()
    if plane == "IMAGE":
        da = tuple(getattr(image, "display_aspect", (1.0, 1.0)))
        pixel_aspect = float(da[0]) / float(da[1]) if da[1] else 1.0
        return _image_plane_matrix(w, h, pixel_aspect)
    if plane == "UV":
        if obj is None:
            raise ReadError(f"plane 'UV' needs an object for image {image.name!r}",
                            _image_path(image))
        mw = np.array(obj.matrix_world, dtype=np.float64)
        return mw @ _uv_affine(obj, image.name) @ np.diag([1.0 / w, 1.0 / h, 1.0, 1.0])
    raise ReadError(f"unknown plane {plane!r}; use one of {', '.join(PLANES)}",
                    _image_path(image))


# --------------------------------------------------------------------------------------------
# Readers

def read_image(image, channel: str = "LUMINANCE", *, use_alpha: bool = True,
               invert: bool = False, budget: Optional[int] = None, downsample: int = 1,
               plane: str = "IMAGE", obj=None) -> Grid:
    """A ``bpy.types.Image`` as a 2D ``Grid`` of shape (width, height) / ``downsample``.

    ``plane='IMAGE'``: the XY plane centred at the origin, 2 units high and 2*aspect wide
    (aspect = width/height times the pixel aspect). ``plane='UV'``: where the image is textured
    on the mesh object ``obj`` through its active UV map (which must be one affine rectangle,
    e.g. an 'Images as Planes' plane). The budget is checked on the downsampled grid; the
    full-resolution pixel buffer is held briefly while reading.
    """
    path = _image_path(image)
    ch = _check_channel(channel, image.name, path)
    k = max(int(downsample), 1)
    _check_datablock_file(image)          # before image.size makes Blender load it
    w, h = (int(s) for s in image.size)
    if w and h:
        check_budget((-(-w // k), -(-h // k)), 4, budget, path or image.name, ch)
    # Placement first: a bad UV map should fail before the pixel work.
    m = _placement(image, w, h, plane, obj) if (w and h) else None
    values = image_values(image, ch, use_alpha=use_alpha, invert=invert)
    if m is None:  # size became known only once the buffer loaded
        w, h = values.shape
        m = _placement(image, w, h, plane, obj)
    if k > 1:
        try:
            values = _downsample(values, k)
        except MemoryError:
            raise _no_memory(image) from None
        m = m @ np.diag([float(k), float(k), 1.0, 1.0])
    return Grid(values=values, index_to_world=m, source=image.name, name=ch,
                meta={"path": path, "size": (w, h), "downsample": k, "plane": str(plane).upper(),
                      "is_float": bool(image.is_float),
                      "colorspace": image.colorspace_settings.name})


class _LoadedImage:
    """``bpy.data.images.load`` as a context manager that removes the datablock on exit if this
    load created it (so the file's data leaves the scene as it was)."""

    def __init__(self, path: str, check_existing: bool = True):
        self.path = path
        self.check_existing = check_existing
        self.image = None
        self.created = False

    def __enter__(self):
        import bpy
        if not os.path.isfile(self.path):
            raise ReadError("image file not found" if not os.path.exists(self.path)
                            else "not a file", self.path)
        _check_file(self.path)
        before = {im.as_pointer() for im in bpy.data.images} if self.check_existing else None
        try:
            self.image = bpy.data.images.load(self.path, check_existing=self.check_existing)
        except RuntimeError as exc:
            raise ReadError(f"Blender cannot read the image: {str(exc).strip()}",
                            self.path) from exc
        self.created = before is None or self.image.as_pointer() not in before
        return self.image

    def __exit__(self, *exc):
        if self.created and self.image is not None:
            import bpy
            bpy.data.images.remove(self.image)
        self.image = None
        return False


def read_image_file(path: str, channel: str = "LUMINANCE", *, use_alpha: bool = True,
                    invert: bool = False, budget: Optional[int] = None, downsample: int = 1,
                    plane: str = "IMAGE") -> Grid:
    """An image file as a 2D ``Grid`` (see ``read_image``), loaded through Blender. An image
    already loaded from this file is reused; a datablock this call loads is removed again.
    Missing, unreadable or non-image files raise ``ReadError`` naming the file."""
    path = os.path.abspath(os.fspath(path))
    with _LoadedImage(path) as image:
        grid = read_image(image, channel, use_alpha=use_alpha, invert=invert, budget=budget,
                          downsample=downsample, plane=plane)
    grid.source = path
    return grid


# --------------------------------------------------------------------------------------------
# Stacks

def _natural_key(s: str):
    """'2.bmp' before '10.bmp': digit runs compare as numbers."""
    return [(0, int(t), t) if t.isdigit() else (1, 0, t.lower())
            for t in re.split(r"(\d+)", s) if t]


def _is_image_file(path: str) -> bool:
    return os.path.splitext(path)[1].lower() in IMAGE_EXTENSIONS and os.path.isfile(path)


def _sequence_files(image) -> list:
    """The numbered siblings on disk of a 'SEQUENCE' image's file (same prefix and suffix,
    any number in place of its last digit run), in numeric order."""
    path = _image_path(image)
    folder, base = os.path.split(path)
    m = None
    for m in re.finditer(r"\d+", base):
        pass
    if m is None:
        raise ReadError(f"image sequence {image.name!r} has no frame number in its file name",
                        path)
    prefix, suffix = base[:m.start()], base[m.end():]
    pat = re.compile(re.escape(prefix) + r"(\d+)" + re.escape(suffix) + r"\Z")
    try:
        names = os.listdir(folder or ".")
    except OSError as exc:
        raise ReadError(f"cannot list the folder of image sequence {image.name!r}: {exc}",
                        path) from exc
    found = [(int(mm.group(1)), n) for n in names if (mm := pat.match(n))]
    found.sort()
    return [os.path.join(folder, n) for _, n in found]


def _stack_files(source) -> tuple:
    """(files, label) for a folder, a list of paths or a SEQUENCE image."""
    if isinstance(source, (str, os.PathLike)):
        folder = os.path.abspath(os.fspath(source))
        if not os.path.isdir(folder):
            if os.path.isfile(folder):
                return [folder], folder
            raise ReadError("image stack folder not found", folder)
        files = [os.path.join(folder, n) for n in sorted(os.listdir(folder), key=_natural_key)]
        files = [f for f in files if _is_image_file(f)]
        if not files:
            raise ReadError("no image files in the folder (looked for "
                            f"{', '.join(sorted(IMAGE_EXTENSIONS))})", folder)
        return files, folder
    if hasattr(source, "pixels") and hasattr(source, "source"):
        if source.source != "SEQUENCE":
            raise ReadError(f"image {source.name!r} is a {source.source!r} image, not an image "
                            f"sequence", _image_path(source))
        files = _sequence_files(source)
        if not files:
            raise ReadError(f"no files found for image sequence {source.name!r}",
                            _image_path(source))
        return files, source.name
    files = [os.path.abspath(os.fspath(p)) for p in source]
    if not files:
        raise ReadError("the list of slice files is empty")
    return files, files[0]


def read_stack(source, *, channel: str = "LUMINANCE",
               voxel_size: Sequence[float] = (1.0, 1.0, 1.0), budget: Optional[int] = None,
               downsample: int = 1, center: bool = True,
               use_alpha: bool = True, invert: bool = False, top_down: bool = False) -> Grid:
    """A stack of equally sized slices as a 3D ``Grid`` of shape (width, height, n_slices)
    / ``downsample``, slice index = z.

    ``source``: a folder (its image files in natural order, other files ignored), a list of
    paths (in the order given), or a ``bpy.types.Image`` of source 'SEQUENCE' (the numbered
    siblings of its file on disk). ``voxel_size`` scales index space to world; the volume is
    centred at the origin if ``center``, else its corner sits there. The budget is checked on
    the downsampled grid (from the first slice's size) before the other slices load; slices are
    then read and downsampled a block of ``downsample`` slices at a time, so the full-resolution
    volume is never held. Every datablock loaded is removed again. ``top_down``: the first
    slice is the top of the volume (scanners often run head to foot), so it goes to the
    largest z and the volume stands upright.
    """
    ch = _check_channel(channel)
    files, label = _stack_files(source)
    if top_down:
        files = list(reversed(files))
    k = max(int(downsample), 1)
    vs = np.asarray(voxel_size, dtype=np.float64).reshape(-1)
    if vs.shape != (3,) or not np.all(np.isfinite(vs)) or np.any(vs <= 0):
        raise ReadError(f"voxel_size must be three positive numbers, got {voxel_size!r}",
                        str(label), ch)
    n = len(files)

    def read_slice(path):
        # A fresh datablock per slice (not check_existing): the file on disk is the truth, and
        # a slice the user already has open must not be removed.
        with _LoadedImage(path, check_existing=False) as im:
            return image_values(im, ch, use_alpha=use_alpha, invert=invert)

    first = read_slice(files[0])
    w, h = first.shape
    out_shape = (-(-w // k), -(-h // k), -(-n // k))
    check_budget(out_shape, 4, budget, str(label), ch)
    out = np.empty(out_shape, dtype=np.float32)
    block = np.empty((w, h, min(k, n)), dtype=np.float32)
    fill = 0
    for idx, path in enumerate(files):
        sl = first if idx == 0 else read_slice(path)
        if sl.shape != (w, h):
            raise ReadError(f"slice {idx + 1} of {n} is {sl.shape[0]}x{sl.shape[1]}, but the "
                            f"stack's first slice {os.path.basename(files[0])!r} is {w}x{h}",
                            path, ch)
        block[:, :, fill] = sl
        fill += 1
        if fill == block.shape[2] or idx == n - 1:
            out[:, :, idx // k] = _downsample(block[:, :, :fill], k)[:, :, 0] if k > 1 \
                else block[:, :, 0]
            fill = 0

    m = np.diag([vs[0] * k, vs[1] * k, vs[2] * k, 1.0])
    if center:
        # Centre the full-resolution extent, so downsampling keeps the volume where it was.
        m[:3, 3] = -0.5 * vs * np.array([w, h, n], dtype=np.float64)
    return Grid(values=out, index_to_world=m, source=str(label), name=ch,
                meta={"files": list(files), "size": (w, h, n), "voxel_size": tuple(vs.tolist()),
                      "downsample": k})
