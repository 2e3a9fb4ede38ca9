"""The colour legend beside a batch picture (``--render --legend``): a column at the right of
the PNG with the ramp's colours passed through the scene's own view transform (so they match the
rendered glyphs' colour management), the values and the name drawn with ``blf``. What the legend
says (``legend.Spec``) comes from ``legend.spec``; the in-scene legend is ``legend.add``."""
import math
import os
import shutil
import tempfile

import bpy
import numpy as np

from .framing import RenderError
from .legend import LegendError, Spec  # noqa: F401  (Spec: the type composite takes)

def _font_px(resolution) -> int:
    return max(9, int(round(resolution[1] / 30)))


def _text_px(text: str, px: int) -> float:
    import blf
    blf.size(0, px)
    return blf.dimensions(0, text)[0]


def column_width(s: Spec, resolution) -> int:
    """Pixels at the right of a picture the legend column takes."""
    f = _font_px(resolution)
    labels = max(_text_px(s.top, f), _text_px(s.bottom, f))
    return int(math.ceil(f / 2 + f + f / 2 + labels + f / 2))


def _load_pixels(path):
    img = bpy.data.images.load(path, check_existing=False)
    try:
        w, h = img.size
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    return px.reshape(h, w, 4)


def _display(scene, linear: np.ndarray, tmp: str) -> np.ndarray:
    """Scene-linear colours (n, 4) as the scene's view transform shows them (n, 3), 0..1."""
    img = bpy.data.images.new("ptree legend ramp", len(linear), 1, float_buffer=True)
    try:
        img.pixels.foreach_set(np.ascontiguousarray(linear, np.float32).ravel())
        path = os.path.join(tmp, "ramp.png")
        img.save_render(path, scene=scene)
    finally:
        bpy.data.images.remove(img)
    return _load_pixels(path)[0, :, :3]


def _text_layer(size, items, ink, px, tmp) -> np.ndarray:
    """(h, w) coverage of ``items`` ((text, x, y, align)) drawn with blf, 0..1."""
    import blf
    import imbuf
    w, h = size
    buf = imbuf.new((w, h))
    with blf.bind_imbuf(0, buf):
        blf.size(0, px)
        blf.color(0, ink, ink, ink, 1.0)
        for text, x, y, align in items:
            tw = blf.dimensions(0, text)[0]
            blf.position(0, x - tw if align == 'RIGHT' else x, y, 0)
            blf.draw_buffer(0, text)
    path = os.path.join(tmp, "text.png")
    imbuf.write(buf, filepath=path)
    buf.free()
    return _load_pixels(path)[..., 3]


def composite(path: str, scene, s: Spec) -> str:
    """Draw the legend of ``s`` into the picture at ``path`` (its right column, see
    ``column_width``), in place."""
    px = _load_pixels(path)
    h, w = px.shape[:2]
    f = _font_px((w, h))
    col = column_width(s, (w, h))
    x_bar = w - col + f // 2
    bar_w = f
    y0, y1 = int(round(0.18 * h)), int(round(0.78 * h))      # rows from the bottom
    ground = np.median(px[:, w - col:, :3].reshape(-1, 3), axis=0)
    ink = 0.0 if float(ground @ np.array([0.2126, 0.7152, 0.0722])) > 0.5 else 1.0
    tmp = tempfile.mkdtemp(prefix="ptree_legend_")
    try:
        colours = _display(scene, s.colours(max(y1 - y0, 2)), tmp)
        px[y0:y1, x_bar:x_bar + bar_w, :3] = colours[:y1 - y0, None, :]
        for rows, cols in (((y0 - 1, y0), (x_bar - 1, x_bar + bar_w + 1)),
                           ((y1, y1 + 1), (x_bar - 1, x_bar + bar_w + 1)),
                           ((y0 - 1, y1 + 1), (x_bar - 1, x_bar)),
                           ((y0 - 1, y1 + 1), (x_bar + bar_w, x_bar + bar_w + 1))):
            px[max(rows[0], 0):rows[1], max(cols[0], 0):min(cols[1], w), :3] = ink
        lx = x_bar + bar_w + f // 2
        items = [(s.top, lx, y1 - f * 0.35, 'LEFT'), (s.bottom, lx, y0 - f * 0.35, 'LEFT'),
                 (s.name, w - f // 2, y1 + f * 1.3, 'RIGHT')]
        a = _text_layer((w, h), items, ink, f, tmp)[..., None]
        px[..., :3] = px[..., :3] * (1.0 - a) + ink * a
        px[..., 3] = 1.0
        out = bpy.data.images.new("ptree legend picture", w, h, alpha=False)
        try:
            out.pixels.foreach_set(px.ravel())
            out.filepath_raw = path
            out.file_format = 'PNG'
            out.save()
        except RuntimeError as e:
            raise RenderError(f"could not write the legend into {path!r}: {e}") from None
        finally:
            bpy.data.images.remove(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


