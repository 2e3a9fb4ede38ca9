"""Reader errors: one family under the core's ``PTreeError`` (a ``ValueError``)."""
from ..core.errors import PTreeError


class ReadError(PTreeError):
    """A source could not be read. The message names the file (or datablock) and the grid."""

    def __init__(self, message: str, path: str = "", grid: str = ""):
        self.path = path
        self.grid = grid
        where = ", ".join(p for p in (f"file {path!r}" if path else "",
                                      f"grid {grid!r}" if grid else "") if p)
        super().__init__(f"{message} ({where})" if where else message)


class BudgetError(ReadError):
    """A dense copy of the source would exceed the memory budget.

    ``factor`` is the smallest integer downsampling factor per axis that fits the budget.
    """

    def __init__(self, message: str, factor: int, path: str = "", grid: str = ""):
        self.factor = int(factor)
        super().__init__(message, path, grid)
