"""The importance the probability tree samples: the value (Figure 9), a Gaussian band about an
isovalue (Figure 10), the gradient magnitude or the density above a contour level in standard
deviations (signed maps, cryo-EM), then the clamp / gamma remap."""
from __future__ import annotations

import numpy as np

from . import modes
from .checks import (FieldError, as_grid, choice, clamp_range, positive, real, slab_rows,
                     spacing_per_axis, where)

NEGATIVES = ("ABS", "CLIP", "ERROR")


def importance(values, mode: str = "VALUE", *, iso_value=0.5, iso_width=0.1, clamp=None,
               gamma=1.0, negatives: str = "CLIP", spacing=None,
               contour_sigma=1.0, **params) -> np.ndarray:
    """The importance to sample: float32, non-negative, finite, of the same shape as ``values``.

    ``mode``:
      * "VALUE": the value itself (Figure 9), after the ``negatives`` policy: "ABS" takes |v|,
        "CLIP" max(v, 0), "ERROR" raises FieldError naming the count, the first negative index and
        the most negative value.
      * "ISOSURFACE": a Gaussian band about the isovalue (Figure 10),
        exp(-((v - iso_value) / iso_width)^2 / 2); ``iso_width`` > 0 in the data's units (the band
        falls to half its peak at iso_value +- iso_width * sqrt(2 ln 2)).
      * "GRADIENT": the magnitude of ``zucker_hummel_gradient(values, spacing)``.
      * "CONTOUR": the density above the contour level ``mean + contour_sigma * sigma`` of the
        whole grid (population standard deviation, as EM viewers count contour levels in units
        of the map's sigma): max(v - level, 0), so glyphs fill what a surface drawn at that
        level encloses, denser where the map rises further above it (``contour_level``).
    For ISOSURFACE, GRADIENT and CONTOUR the result is non-negative whatever the sign of the data,
    so ``negatives`` does not apply (it is still validated).

    Remap, after the mode: ``clamp=(lo, hi)`` maps [lo, hi] linearly onto [0, 1], clipping outside;
    then ``gamma`` (> 0) raises to x**gamma. Without clamp, and gamma != 1, the gamma is applied
    to x / max(x) so that it shapes the contrast rather than the units. The sampler normalises the
    importance, so its overall scale does not matter.

    An all-zero result is returned as is (float32 zeros); the tree refuses it with its own error.
    ``mode`` is any registered ``modes.ImportanceMode``; ``params`` are the settings a mode
    registered later reads.
    """
    grid = as_grid(values)
    m = modes.get(mode)
    negatives = choice(negatives, NEGATIVES, "negatives policy")
    p = dict(params, negatives=negatives, iso_value=real(iso_value, "iso_value"),
             iso_width=positive(iso_width, "iso_width"),
             contour_sigma=real(contour_sigma, "contour_sigma"))
    lohi = clamp_range(clamp)
    gamma = positive(gamma, "gamma")
    h = spacing_per_axis(spacing, grid.ndim)
    p = m.prepare(grid, p)

    if m.signed and negatives == "ERROR":
        _refuse_negatives(grid)
    out = np.empty(grid.shape, dtype=np.float32)
    what = m.what.format(h=h)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        for s, e, x in m.raw(grid, h, p):
            out[s:e] = _remap(x, lohi, gamma)
            _check_slab(out, s, e, what)
        if lohi is None and gamma != 1.0:
            _gamma_of_relative(out, gamma)
    return out


def contour_level(values, k_sigma: float = 1.0):
    """(level, mean, sigma): the contour level ``mean + k_sigma * sigma`` of a grid, with its mean
    and population standard deviation over every voxel (float64, two passes, slab by slab)."""
    return modes.contour_level(as_grid(values), k_sigma)


def clipped_negatives(values) -> dict:
    """What the CLIP policy drops: ``voxels`` (negative voxels), ``fraction`` (of all voxels)
    and ``mass`` (their share of the total |value|, the mass negatives ABS would keep)."""
    grid = as_grid(values)
    count, neg, total = 0, 0.0, 0.0
    for s, e in slab_rows(grid.shape[0], int(np.prod(grid.shape[1:]))):
        x = grid[s:e].astype(np.float64)
        below = x < 0
        count += int(np.count_nonzero(below))
        neg -= float(x[below].sum())
        total += float(np.abs(x).sum())
    return {"voxels": count, "fraction": count / grid.size,
            "mass": neg / total if total > 0 else 0.0}


def _refuse_negatives(grid: np.ndarray) -> None:
    neg = grid < 0
    count = int(np.count_nonzero(neg))
    if count:
        first = int(np.argmax(neg.reshape(-1)))
        low = int(np.argmin(grid.reshape(-1)))
        raise FieldError(
            f"values has {count} negative entries; the first is at index "
            f"{where(first, grid.shape)}, the most negative is {float(grid.flat[low])!r} at "
            f"{where(low, grid.shape)}; use negatives='ABS' or 'CLIP', or shift the data")


def _remap(x: np.ndarray, lohi, gamma: float) -> np.ndarray:
    """The clamp and, with it, the gamma (float64 in, float64 out)."""
    if lohi is not None:
        lo, hi = lohi
        x = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
        if gamma != 1.0:
            x = x ** gamma
    return x


def _gamma_of_relative(out: np.ndarray, gamma: float) -> None:
    """out = (out / max(out)) ** gamma in place (an all-zero out is left as is)."""
    top = float(out.max())
    if top > 0:
        for s, e in slab_rows(out.shape[0], int(np.prod(out.shape[1:]))):
            x = out[s:e].astype(np.float64)
            x /= top
            out[s:e] = x ** gamma


def _check_slab(out: np.ndarray, s: int, e: int, what: str) -> None:
    # only float64 data beyond float32's range (or a tiny spacing) can get here
    if not np.isfinite(out[s:e]).all():
        raise FieldError(f"{what} exceeds the float32 range in rows {s}:{e}; rescale the values "
                         "or give clamp=(lo, hi)")
