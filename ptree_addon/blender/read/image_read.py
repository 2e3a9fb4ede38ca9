"""Images and image stacks to ``Grid`` through Blender: an image datablock (file, packed or
generated), an image file, or a folder / list / sequence of slices read as a volume.

Blender decodes every format it knows, and the readers see exactly what the user sees in
Blender. This module reads the datablocks (``Image.pixels``, ``bpy.data.images.load``, packed
files, a mesh's UV map); what needs no Blender (the file checks run before Blender loads a file,
the pixel values' meaning, placement math, stack assembly) is in ``ptree_addon.io.image``, whose
docstring says what ``Image.pixels`` holds and which values are returned.
"""
from __future__ import annotations

import os
from typing import Optional, Sequence

import bpy
import numpy as np

from ...io.errors import ReadError
from ...io.grid import Grid, check_budget, downsample as _downsample
from ...io.image import (PLANES, channel_values, check_channel, check_file, check_header,
                         image_plane_matrix, numbered_files, stack_files, stack_from_slices,
                         uv_affine_fit)

__all__ = ["image_values", "read_image", "read_image_file", "read_stack"]


# --------------------------------------------------------------------------------------------
# Pixels of one datablock

def _image_path(image) -> str:
    """The image's file as an absolute path ('' for generated images)."""
    fp = getattr(image, "filepath", "") or ""
    if not fp:
        return ""
    try:
        return bpy.path.abspath(fp, library=image.library)
    except Exception:  # pragma: no cover - bpy always has path.abspath
        return fp


def _check_datablock_file(image) -> None:
    """Before Blender first loads a file (or packed) image datablock's pixels, check the file."""
    if getattr(image, "source", "") != "FILE" or getattr(image, "has_data", True):
        return
    packed = getattr(image, "packed_file", None)
    if packed is not None:
        data = bytes(packed.data)
        check_header(data[:64], len(data), image.name)
        return
    path = _image_path(image)
    if path and os.path.isfile(path):
        check_file(path)


def _float_premultiplied(image) -> bool:
    """Whether this image's float RGB is premultiplied by alpha (found empirically on 4.5/5.0:
    colour images end premultiplied whether the file was straight or premultiplied; non-colour
    data keeps the file's own state; channel-packed and alpha 'None' are independent channels)."""
    if not image.is_float or image.alpha_mode in ("CHANNEL_PACKED", "NONE"):
        return False
    if image.colorspace_settings.is_data:
        return image.alpha_mode == "PREMUL"
    return True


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
    the image encodes (see ``ptree_addon.io.image`` for byte vs float images), clipped below at 0.
    ``invert``: 1 - value (dots where the picture is dark), on the value clipped to [0, 1].
    ``use_alpha``: multiply by alpha afterwards, so transparent areas get no importance; for
    channel 'A' the result is the alpha itself either way (inverted if asked).
    Raises ``ReadError`` for an image without pixels, non-finite float pixels or an unknown
    channel, and when there is not enough memory for the full-resolution pixels (a huge image).
    """
    try:
        path = _image_path(image)
        ch = check_channel(channel, image.name, path)
        px = _pixel_buffer(image)
        return channel_values(px, ch, is_float=bool(image.is_float),
                              premultiplied=_float_premultiplied(image),
                              srgb=image.colorspace_settings.name == "sRGB",
                              use_alpha=use_alpha, invert=invert, name=image.name, path=path)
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


# --------------------------------------------------------------------------------------------
# Placement

def _uv_affine(obj, image_name: str = "") -> np.ndarray:
    """4x4 taking (u, v, n, 1) to the object's space, fitted to its active UV map
    (``io.image.uv_affine_fit``)."""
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
    return uv_affine_fit(uv, p, name, image_name)


def _placement(image, w: int, h: int, plane: str, obj) -> np.ndarray:
    """Full-resolution pixel index -> world."""
    plane = str(plane).upper()
    if plane == "IMAGE":
        da = tuple(getattr(image, "display_aspect", (1.0, 1.0)))
        pixel_aspect = float(da[0]) / float(da[1]) if da[1] else 1.0
        return image_plane_matrix(w, h, pixel_aspect)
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
    ch = check_channel(channel, image.name, path)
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
        if not os.path.isfile(self.path):
            raise ReadError("image file not found" if not os.path.exists(self.path)
                            else "not a file", self.path)
        check_file(self.path)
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

def _stack_files(source) -> tuple:
    """(files, label) for a folder, a list of paths or a SEQUENCE image."""
    if not isinstance(source, (str, os.PathLike)) and hasattr(source, "pixels") \
            and hasattr(source, "source"):
        if source.source != "SEQUENCE":
            raise ReadError(f"image {source.name!r} is a {source.source!r} image, not an image "
                            f"sequence", _image_path(source))
        files = numbered_files(_image_path(source), source.name)
        if not files:
            raise ReadError(f"no files found for image sequence {source.name!r}",
                            _image_path(source))
        return files, source.name
    return stack_files(source)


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
    volume is never held (``io.image.stack_from_slices``). Every datablock loaded is removed
    again. ``top_down``: the first slice is the top of the volume (scanners often run head to
    foot), so it goes to the largest z and the volume stands upright.
    """
    ch = check_channel(channel)
    files, label = _stack_files(source)
    if top_down:
        files = list(reversed(files))

    def read_slice(path):
        # A fresh datablock per slice (not check_existing): the file on disk is the truth, and
        # a slice the user already has open must not be removed.
        with _LoadedImage(path, check_existing=False) as im:
            return image_values(im, ch, use_alpha=use_alpha, invert=invert)

    return stack_from_slices(files, label, read_slice, ch, voxel_size=voxel_size,
                             budget=budget, downsample=downsample, center=center)
