"""``Levels``: the one record of a built tree's levels, made by ``build`` and by ``restrict``.

The node arrays are breadth first (see ``build`` for what ``threshold``, ``child`` and ``value``
hold); the per-level schedule says which axis level L splits and how big its cells are. A
restricted (plane) tree is the same record over the free splits only, so ``descend`` needs one
kind of input. The record is frozen and its arrays are read-only: a tree never changes once built.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True, eq=False)
class Levels:
    """Flat node arrays and the per-level schedule of a tree.

    ``axes[L]`` and ``half[L]`` are the axis split at level L and half the cell size there
    (voxels); ``sizes[L]`` the (k,) cell size at level L; ``offsets[L]`` the first node of level L
    (``offsets[-1]`` the node count). ``half`` defaults to what ``axes`` and ``sizes`` imply.
    """

    threshold: np.ndarray
    child: np.ndarray
    value: np.ndarray
    offsets: np.ndarray
    axes: np.ndarray
    sizes: np.ndarray
    half: np.ndarray | None = None

    def __post_init__(self):
        axes = np.asarray(self.axes, dtype=np.intp)
        half = self.half
        if half is None:
            half = self.sizes[np.arange(len(axes)) + 1, axes] if len(axes) else np.zeros(0)
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "half", np.asarray(half, dtype=np.int64))
        for name in self.__dataclass_fields__:
            getattr(self, name).setflags(write=False)

    @property
    def depth(self) -> int:
        """Levels of splits (the root alone is depth 0)."""
        return int(len(self.axes))

    @property
    def nbytes(self) -> int:
        return int(self.threshold.nbytes + self.child.nbytes + self.value.nbytes
                   + self.offsets.nbytes + self.sizes.nbytes)

    def level_of(self, node) -> np.ndarray:
        """The level of each node index in ``node``."""
        return np.searchsorted(self.offsets, node, side="right") - 1
