"""``VoxelBox``: the tree's world box cut into the grid's voxels, and every map in and out of it.

On axis i, voxel j is the half-open interval [b_j, b_{j+1}) with b_j = low_i + j * w_i, w_i =
(high_i - low_i) / n_i, and b_0 = low_i, b_n = high_i exactly. Every world coordinate is mapped to
its voxel by those same boundaries (``axis_index``), so a sample drawn in voxel j is in voxel j when
looked up again, to the last bit. A coordinate exactly on a voxel boundary (a split plane) belongs
to the upper voxel; ``high`` itself belongs to the last voxel (the box is closed there).

The smoothing code works in voxel-centre coordinates (``centre_coordinate``: s = j at the centre of
voxel j) and mirrors at the faces: ``fold`` takes a voxel index of the grid mirrored at both faces
back into it, ``mirror`` a world coordinate that left the box back inside.
"""
from __future__ import annotations

import numpy as np

from .errors import PTreeError

_TABLE_MAX = 1 << 16      # axes up to this many voxels keep their voxel ends as a table


def fold(j, n: int) -> np.ndarray:
    """Voxel index j of the grid mirrored at both faces (period 2n) back to 0 .. n-1."""
    j = np.asarray(j)
    if j.size and n >= 2 and j.min() >= -n and j.max() < 2 * n:
        # within one mirror of the grid (the taps of a point in the box): no division
        m = np.where(j < 0, -1 - j, j)
        return np.where(m >= n, 2 * n - 1 - m, m)
    m = np.mod(j, 2 * n)
    return np.where(m < n, m, 2 * n - 1 - m)


class VoxelBox:
    """A (k, 2) world box over a grid of ``shape``: bounds, voxel widths, index <-> world.

    Attributes: ``k``, ``shape``, ``n`` (the shape as an int64 array), ``bounds`` (k, 2,
    read-only), ``width`` (k,) voxel widths. Build it with :meth:`from_bounds`, which checks.
    """

    __slots__ = ("k", "shape", "n", "bounds", "width", "_tables")

    def __init__(self, bounds: np.ndarray, shape):
        self.shape = tuple(int(n) for n in shape)
        self.k = len(self.shape)
        self.n = np.array(self.shape, dtype=np.int64)
        self.bounds = bounds
        self.bounds.setflags(write=False)
        self.width = (bounds[:, 1] - bounds[:, 0]) / self.n
        self._tables = [None] * self.k         # per axis: voxel ends, made on first use

    @classmethod
    def from_bounds(cls, bounds, shape) -> "VoxelBox":
        """Check ``bounds`` ((k, 2) numbers, or None for the unit box) against ``shape``."""
        k = len(shape)
        if bounds is None:
            b = np.zeros((k, 2))
            b[:, 1] = 1.0
            return cls(b, shape)
        try:
            b = np.array(bounds, dtype=np.float64)
        except (TypeError, ValueError):
            raise PTreeError(f"bounds must be a (k, 2) array of numbers, got {bounds!r}") from None
        if b.shape != (k, 2):
            raise PTreeError(f"bounds must have shape ({k}, 2) for a {k}-D grid, got {b.shape}")
        if not np.isfinite(b).all():
            raise PTreeError(f"bounds must be finite, got {b.tolist()}")
        bad = np.flatnonzero(b[:, 1] <= b[:, 0])
        if bad.size:
            a = int(bad[0])
            raise PTreeError(f"bounds on axis {a} have high <= low "
                             f"({float(b[a, 1])!r} <= {float(b[a, 0])!r})")
        width = (b[:, 1] - b[:, 0]) / np.array(shape, dtype=np.float64)
        ulp = np.spacing(np.maximum(np.abs(b[:, 0]), np.abs(b[:, 1])))
        bad = np.flatnonzero(width < 8 * ulp)
        if bad.size:
            a = int(bad[0])
            raise PTreeError(f"bounds on axis {a} are too narrow for {shape[a]} voxels: a voxel "
                             f"would be {float(width[a])!r} wide, under 8 float64 ulps; widen "
                             "the box")
        return cls(b, shape)

    @property
    def voxel_volume(self) -> float:
        return float(np.prod(self.width))

    @property
    def size(self) -> int:
        """Number of voxels."""
        return int(np.prod(self.n))

    def below_high(self, a: int) -> float:
        """The largest coordinate below ``high`` on axis a (the top of the last voxel)."""
        return float(np.nextafter(self.bounds[a, 1], -np.inf))

    # ------------------------------------------------------------------- index <-> world
    def boundary(self, a: int, j):
        """World coordinate of the lower boundary of voxel j on axis a (b_0 = low, b_n = high)."""
        low, high = self.bounds[a]
        j = np.asarray(j)
        b = low + j * self.width[a]
        return np.where(j >= self.n[a], high, np.where(j <= 0, low, b))

    def axis_index(self, a: int, xa):
        """Voxel index on axis a of world coordinates ``xa``, clipped to the grid."""
        n = int(self.n[a])
        low = self.bounds[a, 0]
        with np.errstate(invalid="ignore"):
            j = np.floor((np.asarray(xa, dtype=np.float64) - low) / self.width[a])
        j = np.clip(np.nan_to_num(j), 0, n - 1).astype(np.int64)
        # The division may round across a boundary: correct against the boundaries themselves.
        for _ in range(2):
            j = np.where((xa < self.boundary(a, j)) & (j > 0), j - 1, j)
            j = np.where((xa >= self.boundary(a, j + 1)) & (j < n - 1), j + 1, j)
        return j

    def voxel_index(self, x: np.ndarray) -> np.ndarray:
        """(N, k) voxel indices of checked world points ``x`` (N, k), clipped to the grid."""
        out = np.empty(x.shape, dtype=np.int64)
        for a in range(self.k):
            out[:, a] = self.axis_index(a, x[:, a])
        return out

    def inside(self, x: np.ndarray) -> np.ndarray:
        """(N,) bool: is the point in the closed box."""
        return np.all((x >= self.bounds[:, 0]) & (x <= self.bounds[:, 1]), axis=1)

    def centre_coordinate(self, a: int, xa):
        """Voxel-centre coordinate s on axis a of world coordinates ``xa`` (s = j at the centre of
        voxel j, -1/2 at ``low``)."""
        return (np.asarray(xa, dtype=np.float64) - self.bounds[a, 0]) / self.width[a] - 0.5

    def near_end(self, a: int) -> float:
        """A y in [0, 1) below which ``place`` (corner + y, scaled) cannot round onto the next
        voxel's start: every rounding on the way is below 64 ulps of the box's coordinates and
        a relative 2^-45 of the index, so 1 - y larger than that leaves room."""
        ulp = float(np.spacing(np.max(np.abs(self.bounds[a]))))
        return 1.0 - 64.0 * ulp / float(self.width[a]) - (float(self.n[a]) + 1.0) * 2.0 ** -45

    def voxel_below_end(self, a: int, target):
        """The last coordinate of voxels ``target`` on axis a (a sample in voxel j is clipped
        to it, so it is in voxel j when looked up again); a table for short axes."""
        table = self._tables[a]
        if table is None and self.n[a] <= _TABLE_MAX:
            table = self._tables[a] = self._below_end(a, np.arange(self.n[a]))
        if table is not None:
            return table.take(target)
        return self._below_end(a, target)

    def place(self, a: int, corner, y, size=None) -> np.ndarray:
        """World coordinates on axis a of the in-leaf positions ``y`` in [0, 1) of leaves whose
        corner is voxel ``corner`` and that are ``size`` voxels wide (None: 1). Each lands in the
        leaf's voxel to the bit (clipped to its boundaries)."""
        if size is None:
            xi = corner + y
            target = corner
        else:
            xi = corner + y * size
            target = np.clip(np.floor(xi).astype(np.int64), corner, corner + size - 1)
            target = np.minimum(target, self.n[a] - 1)
        xa = self.bounds[a, 0] + xi * self.width[a]
        # xi >= target, so xa >= the voxel's lower boundary already (rounding is monotone):
        # only the upper one can be crossed, when rounding carries y to 1
        return np.minimum(xa, self.voxel_below_end(a, target), out=xa)

    def _below_end(self, a: int, target):
        hi = np.nextafter(self.boundary(a, target + 1), -np.inf)
        return hi
