"""Drawing settings rows as the table says: a row is drawn where it applies (its ``sources`` and
its ``applies``, ``settings.table.applies``), so the panel and the redo panels never re-encode
the table's rules."""
from collections.abc import Mapping

from ...settings import table


class Values(Mapping):
    """The settings of a PropertyGroup or an operator, by row name, for a row's ``applies``;
    a name the first does not hold is read from ``fallback`` (an operator's from the scene's)."""

    def __init__(self, data, fallback=None):
        self.data, self.fallback = data, fallback

    def __getitem__(self, name):
        for d in (self.data, self.fallback):
            if d is not None and hasattr(d, name):
                return getattr(d, name)
        return table.BY_NAME[name].default

    def __iter__(self):
        return iter(table.BY_NAME)

    def __len__(self):
        return len(table.BY_NAME)


def draw(col, data, names, fallback=None) -> None:
    """``col.prop`` of each row of ``names`` that applies to ``data``'s settings."""
    v = Values(data, fallback)
    for name in names:
        if table.applies(table.BY_NAME[name], v):
            col.prop(data, name)
