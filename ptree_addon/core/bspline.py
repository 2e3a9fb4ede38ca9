"""The centred cardinal B-splines R_o of ``smooth``: kernel, its CDF and inverse, and the taps.

R_o is the unit-integral centred B-spline of degree o: the box (o = 0), the tent on [-1, 1]
(o = 1) and the quadratic B-spline on [-3/2, 3/2] (o = 2), i.e. o + 1 boxes of width one
convolved. ``taps`` gives the (o + 1) voxels and weights of one axis of ``smooth``'s sum (1).
"""
from __future__ import annotations

import numpy as np

from .voxel_box import fold


def kernel(t, order: int) -> np.ndarray:
    """R_o(t): the unit-integral centred B-spline of degree ``order`` (box, tent, quadratic)."""
    t = np.abs(np.asarray(t, dtype=np.float64))
    if order == 0:
        return np.where(t < 0.5, 1.0, 0.0)
    if order == 1:
        return np.maximum(1.0 - t, 0.0)
    return np.where(t <= 0.5, 0.75 - t * t, np.where(t < 1.5, 0.5 * (1.5 - t) ** 2, 0.0))


def kernel_cdf(t, order: int) -> np.ndarray:
    """The integral of R_o from -inf to t."""
    t = np.asarray(t, dtype=np.float64)
    if order == 0:
        return np.clip(t + 0.5, 0.0, 1.0)
    a = np.abs(t)
    if order == 1:
        tail = 0.5 * np.maximum(1.0 - a, 0.0) ** 2                 # mass beyond |t|
    else:
        tail = np.where(a <= 0.5, 0.5 - 0.75 * a + a ** 3 / 3.0,
                        np.maximum(1.5 - a, 0.0) ** 3 / 6.0)
    return np.where(t < 0, tail, 1.0 - tail)


def kernel_inverse_cdf(c, order: int) -> np.ndarray:
    """t with kernel_cdf(t) = c, for c in [0, 1]: monotone, so it keeps stratification."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    if order == 0:
        return c - 0.5
    low = c < 0.5
    m = np.where(low, c, 1.0 - c)                 # the tail mass, in [0, 1/2]
    if order == 1:
        a = 1.0 - np.sqrt(2.0 * m)
    else:
        outer = 1.5 - np.cbrt(6.0 * m)            # tail (1.5 - a)^3 / 6 for |t| >= 1/2
        # inner: 0.5 - 0.75 a + a^3 / 3 = m, the root in [0, 1/2] of a^3 - 9a/4 + 3(1/2 - m) = 0
        # (trigonometric form), polished by one Newton step
        q = 3.0 * (0.5 - m)
        theta = np.arccos(np.clip(-4.0 * q / (3.0 * np.sqrt(3.0)), -1.0, 1.0))
        inner = np.sqrt(3.0) * np.cos((theta - 2.0 * np.pi) / 3.0)
        f = 0.5 - 0.75 * inner + inner ** 3 / 3.0 - m
        slope = inner * inner - 0.75
        with np.errstate(invalid="ignore", divide="ignore"):
            inner = np.where(slope < 0, inner - f / slope, inner)
        a = np.where(m >= 1.0 / 6.0, np.clip(inner, 0.0, 0.5), np.maximum(outer, 0.5))
    return np.where(low, -a, a)


def taps(s, n: int, order: int):
    """The voxels (folded) and weights of (1) on one axis, at voxel-centre coordinates ``s``
    (s = j at the centre of voxel j): ``order + 1`` pairs (index array, weight array)."""
    s = np.asarray(s, dtype=np.float64)
    if order == 1:
        j0 = np.floor(s)
        t = s - j0
        j0 = j0.astype(np.int64)
        return [(fold(j0, n), 1.0 - t), (fold(j0 + 1, n), t)]
    jc = np.floor(s + 0.5)
    d = s - jc
    jc = jc.astype(np.int64)
    return [(fold(jc - 1, n), 0.5 * (0.5 - d) ** 2), (fold(jc, n), 0.75 - d * d),
            (fold(jc + 1, n), 0.5 * (0.5 + d) ** 2)]
