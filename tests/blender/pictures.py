"""Reading the add-on's rendered pictures back in tests (through Blender's own image loader)."""
import numpy as np


def png_rgb(path) -> np.ndarray:
    """(h, w, 3) float32 RGB of a picture, bottom row first (Blender's order); the image
    datablock it loads is removed again."""
    import bpy
    img = bpy.data.images.load(str(path))
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    return px.reshape(h, w, 4)[..., :3]


def glyph_mask(rgb: np.ndarray, threshold: float = 0.05) -> np.ndarray:
    """Pixels that differ from the flat background (the corner pixel's colour)."""
    return np.abs(rgb - rgb[0, 0]).max(axis=-1) > threshold
