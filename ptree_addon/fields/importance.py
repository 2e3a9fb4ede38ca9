"""The importance the probability tree samples: the value (Figure 9), a Gaussian band about an
isovalue (Figure 10) or the gradient magnitude, then the clamp / gamma remap."""
from __future__ import annotations

import numpy as np

from .checks import (FieldError, as_grid, choice, clamp_range, positive, real, slab_rows,
                     spacing_per_axis, where)
from .gradient import gradient_slabs

IMPORTANCE = ("VALUE", "ISOSURFACE", "GRADIENT")
NEGATIVES = ("ABS", "CLIP", "ERROR")


def importance(values, mode: str = "VALUE", *, iso_value=0.5, iso_width=0.1, clamp=None,
               gamma=1.0, negatives: str = "CLIP", spacing=None) -> np.ndarray:
    """The importance to sample: float32, non-negative, finite, of the same shape as ``values``.

    ``mode``:
      * "VALUE": the value itself (Figure 9), after the ``negatives`` policy: "ABS" takes |v|,
        "CLIP" max(v, 0), "ERROR" raises FieldError naming the count, the first negative index and
        the most negative value.
      * "ISOSURFACE": a Gaussian band about the isovalue (Figure 10),
        exp(-((v - iso_value) / iso_width)^2 / 2); ``iso_width`` > 0 in the data's units (the band
        falls to half its peak at iso_value +- iso_width * sqrt(2 ln 2)).
      * "GRADIENT": the magnitude of ``zucker_hummel_gradient(values, spacing)``.
    For ISOSURFACE and GRADIENT the result is non-negative whatever the sign of the data, so
    ``negatives`` does not apply (it is still validated).

    Remap, after the mode: ``clamp=(lo, hi)`` maps [lo, hi] linearly onto [0, 1], clipping outside;
    then ``gamma`` (> 0) raises to x**gamma. Without clamp, and gamma != 1, the gamma is applied
    to x / max(x) so that it shapes the contrast rather than the units. The sampler normalises the
    importance, so its overall scale does not matter.

    An all-zero result is returned as is (float32 zeros); the tree refuses it with its own error.
    """
    grid = as_grid(values)
    mode = choice(mode, IMPORTANCE, "importance mode")
    negatives = choice(negatives, NEGATIVES, "negatives policy")
    iso_value = real(iso_value, "iso_value")
    iso_width = positive(iso_width, "iso_width")
    lohi = clamp_range(clamp)
    gamma = positive(gamma, "gamma")
    h = spacing_per_axis(spacing, grid.ndim)

    if mode == "VALUE" and negatives == "ERROR":
        _refuse_negatives(grid)
    out = np.empty(grid.shape, dtype=np.float32)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        if mode == "GRADIENT":
            _gradient_magnitude_into(out, grid, h, lohi, gamma)
        else:
            _pointwise_into(out, grid, mode, negatives, iso_value, iso_width, lohi, gamma)
        if lohi is None and gamma != 1.0:
            _gamma_of_relative(out, gamma)
    return out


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


def _gradient_magnitude_into(out: np.ndarray, grid: np.ndarray, h: tuple, lohi,
                             gamma: float) -> None:
    for s, e, g in gradient_slabs(grid, h, dst_dtype=np.float64):
        out[s:e] = _remap(np.sqrt(np.einsum("...i,...i->...", g, g)), lohi, gamma)
        _check_slab(out, s, e, f"the gradient magnitude (spacing {h})")


def _pointwise_into(out: np.ndarray, grid: np.ndarray, mode: str, negatives: str,
                    iso_value: float, iso_width: float, lohi, gamma: float) -> None:
    """VALUE (after the negatives policy) or the ISOSURFACE band, remapped, slab by slab."""
    for s, e in slab_rows(grid.shape[0], int(np.prod(grid.shape[1:]))):
        x = grid[s:e].astype(np.float64)
        if mode == "ISOSURFACE":
            x -= iso_value
            x /= iso_width                    # not * (1/w): a tiny w would make 0 * inf
            np.square(x, out=x)
            x *= -0.5
            np.exp(x, out=x)
        elif negatives == "ABS":
            np.abs(x, out=x)
        else:                                 # CLIP; ERROR has passed the check
            np.maximum(x, 0.0, out=x)
        out[s:e] = _remap(x, lohi, gamma)
        _check_slab(out, s, e, "the importance")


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
