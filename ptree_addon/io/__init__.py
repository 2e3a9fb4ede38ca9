"""Readers: a source in (VDB file, Blender volume object, image, slice stack), a ``Grid`` out.

Nothing here builds trees or touches the scene; ``openvdb`` is imported only when a VDB is read.
"""
from .errors import BudgetError, ReadError
from .grid import Grid, check_budget, downsample
from .memory import default_budget

__all__ = ["Grid", "ReadError", "BudgetError", "check_budget", "default_budget", "downsample"]
