"""Where a grid sits: index space -> the object's space -> the world, as one affine pair.

Every reader makes one (``Grid.placement``): ``index_to_object`` is the data's own map (a VDB
file's transform, an MRC map's voxel size and origin, an image's plane), ``object_to_world``
the object the data sits in (a volume object's matrix, a File source's unit scale; the
identity where the data has no object). The object's matrix is applied once, here, and
``moved`` swaps it for the object's current one, so a moved object reuses its tree (the tree
lives in index space). The point maps below are the one implementation of the 4x4 arithmetic
the pipeline, slices and regions share.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ReadError

IDENTITY = np.eye(4)


class PlacementError(ReadError):
    """A placement that is not an invertible 4x4 affine."""


def affine(m, what: str = "placement") -> np.ndarray:
    """``m`` as a float64 4x4 affine (last row 0 0 0 1), refused otherwise."""
    a = np.array(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.isfinite(a).all() or \
            not np.allclose(a[3], (0.0, 0.0, 0.0, 1.0)):
        raise PlacementError(f"{what} must be a finite 4x4 affine matrix (last row 0 0 0 1), "
                             f"got {np.shape(m)}")
    return a


@dataclass(frozen=True)
class Placement:
    index_to_object: np.ndarray
    object_to_world: np.ndarray = field(default_factory=lambda: IDENTITY.copy())

    def __post_init__(self):
        object.__setattr__(self, "index_to_object", affine(self.index_to_object,
                                                           "index_to_object"))
        object.__setattr__(self, "object_to_world", affine(self.object_to_world,
                                                           "object_to_world"))

    @property
    def index_to_world(self) -> np.ndarray:
        return self.object_to_world @ self.index_to_object

    @property
    def world_to_index(self) -> np.ndarray:
        """The inverse map (a 2D grid's plane map has a zero third column: pseudo-inverse)."""
        m = self.index_to_world
        return np.linalg.inv(m) if abs(np.linalg.det(m)) > 0 else np.linalg.pinv(m)

    def moved(self, object_to_world) -> "Placement":
        """The same data in its object, the object now at ``object_to_world``."""
        return Placement(self.index_to_object, object_to_world)

    def shifted(self, index_shift) -> "Placement":
        """The same world for index coordinates that start ``index_shift`` (a 4x4 map of the new
        index space into the old) further on: a grid padded or cropped in index space."""
        return Placement(self.index_to_object @ affine(index_shift, "index shift"),
                         self.object_to_world)


def to_world(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N, k) index points -> (N, 3) float32 world points under 4x4 ``m``: float64 arithmetic,
    rounded once, no (N, 4) homogeneous copy and no float64 result kept."""
    m = np.asarray(m, dtype=np.float64)
    p = x @ np.ascontiguousarray(m[:3, :x.shape[1]].T)       # (a contiguous 3x3: 2x faster)
    out = np.empty((x.shape[0], 3), dtype=np.float32)
    for j in range(3):                  # the translation added column by column, cast on the way
        np.add(p[:, j], m[j, 3], out=out[:, j])
    return out


def to_world64(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N, k) index points -> (N, 3) float64 world points (for placement checks)."""
    m = np.asarray(m, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    return x @ m[:3, :x.shape[1]].T + m[:3, 3]


def measure(m: np.ndarray, axes) -> float:
    """World measure (length, area or volume) of one index-space unit cell over ``axes``."""
    a = np.asarray(m, dtype=np.float64)[:3, list(axes)]
    if a.shape[1] == 1:
        return float(np.linalg.norm(a[:, 0]))
    if a.shape[1] == 2:
        return float(np.linalg.norm(np.cross(a[:, 0], a[:, 1])))
    return float(abs(np.linalg.det(a)))


def spacing(m: np.ndarray, k: int) -> np.ndarray:
    """World length of one index step along each of the first ``k`` axes."""
    return np.linalg.norm(np.asarray(m, dtype=np.float64)[:3, :k], axis=0)
