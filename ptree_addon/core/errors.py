"""The core's one exception family."""


class PTreeError(ValueError):
    """Bad input to, or an impossible request of, a probability tree.

    A ``ValueError`` so callers that already catch those keep working; the message always names
    the offending value and, where there is one, the way out.
    """


class EmptySlabError(PTreeError):
    """The slab asked of ``ProbabilityTree.slab`` holds no mass; ``axis``, ``lo`` and ``hi`` say
    which (in the tree's coordinates), so a caller can word its own message."""

    def __init__(self, axis: int, lo: float, hi: float):
        super().__init__(f"the slab [{lo!r}, {hi!r}] on axis {axis} holds no mass: move or "
                         "widen it to where the importance is positive")
        self.axis, self.lo, self.hi = axis, lo, hi
