"""One row of the settings table: a setting's name, group, kind, default, limits and choices,
and the check that refuses a bad value with the limit (never clamps). The rows themselves are
in ``settings/table.py``."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Optional

from ..core.errors import PTreeError

class SettingsError(PTreeError):
    """A scatter setting is out of range or of the wrong kind."""


@dataclass(frozen=True)
class Setting:
    name: str
    group: str
    kind: str
    default: Any
    label: str
    description: str = ""
    items: Any = ()                        # or a registry's items(), read at each use
    cast: Optional[Callable] = None        # enum identifiers -> pipeline values (e.g. int)
    min: Optional[float] = None            # hard limits: refused beyond (and bpy's min/max)
    max: Optional[float] = None
    min_exclusive: bool = False            # "> min" rather than ">= min"
    soft_min: Optional[float] = None       # the slider's range in the panel
    soft_max: Optional[float] = None
    size: int = 0                          # vector length
    subtype: str = ""                      # bpy subtype: FACTOR, DISTANCE, DIR_PATH ...
    precision: Optional[int] = None
    datablock: str = ""                    # IMAGE / OBJECT for kind "datablock"
    build: bool = False                    # the tree depends on it: part of the cache key
    sources: Any = None                    # the source kinds it applies to: names, a test of
                                           # the name, or None (every kind)
    applies: Optional[Callable[[Any], bool]] = None   # only matters when this holds (for the key)
    cli: Optional[tuple] = ()              # option strings; () = derived, None = not in the CLI
    panel: bool = True                     # a property of the scene's PropertyGroup
    operator: bool = True                  # a property of the operators (scripts, redo panel)
    nullable: bool = False                 # the pipeline record accepts None ("not set")

    def for_source(self, kind: str) -> bool:
        """The row is one a source of ``kind`` uses."""
        if callable(self.sources):
            return bool(self.sources(kind))
        return self.sources is None or kind in self.sources

    @property
    def enum_items(self) -> tuple:
        """(identifier, label, description) of an enum: a registry's as it is now, where the
        row takes them from one (importance modes, source kinds)."""
        return tuple(self.items() if callable(self.items) else self.items)

    @property
    def identifiers(self) -> tuple:
        return tuple(i[0] for i in self.enum_items)

    @property
    def choices(self) -> tuple:
        """The values the pipeline sees (identifiers, cast)."""
        c = self.cast or (lambda v: v)
        return tuple(c(i) for i in self.identifiers)

    @property
    def options(self) -> tuple:
        if self.cli is None:
            return ()
        return self.cli or ("--" + self.name.replace("_", "-"),)

    def to_value(self, raw):
        """A value as Blender stores it -> as the pipeline takes it."""
        if self.kind == "enum" and self.cast is not None:
            return self.cast(raw)
        if self.kind == "vector":
            return tuple((self.cast or float)(v) for v in raw)
        return raw

    def to_stored(self, value):
        """A pipeline value -> as Blender stores it (enum identifiers are strings)."""
        if self.kind == "enum" and self.cast is not None:
            return str(value)
        return value

    def check(self, value):
        """``value`` validated (and made the canonical type); a SettingsError naming the
        setting, its limits and the fix otherwise. Never clamps."""
        if value is None and self.nullable:
            return None
        return _CHECKS[self.kind](self, value)


def _range_text(s: Setting) -> str:
    lo = "" if s.min is None else (f"> {s.min:g}" if s.min_exclusive else f">= {s.min:g}")
    hi = "" if s.max is None else f"<= {s.max:g}"
    return " and ".join(t for t in (lo, hi) if t)


def _check_range(s: Setting, v: float):
    bad_lo = s.min is not None and (v <= s.min if s.min_exclusive else v < s.min)
    bad_hi = s.max is not None and v > s.max
    if bad_lo or bad_hi:
        raise SettingsError(f"{s.name} must be {_range_text(s)}, got {v!r}")


def _check_int(s: Setting, v):
    if isinstance(v, bool) or not hasattr(v, "__index__"):
        raise SettingsError(f"{s.name} must be an integer, got {v!r}")
    v = int(v)
    _check_range(s, v)
    return v


def _check_float(s: Setting, v):
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise SettingsError(f"{s.name} must be a number, got {v!r}") from None
    if isinstance(v, bool) or not math.isfinite(f):
        raise SettingsError(f"{s.name} must be a finite number, got {v!r}")
    _check_range(s, f)
    return f


def _check_bool(s: Setting, v):
    if not isinstance(v, bool) and v not in (0, 1):
        raise SettingsError(f"{s.name} must be true or false, got {v!r}")
    return bool(v)


def _check_str(s: Setting, v):
    if not isinstance(v, str):
        raise SettingsError(f"{s.name} must be text, got {v!r}")
    return v


def _check_enum(s: Setting, v):
    # 2.0 == 2 and True == 1 in Python: the type must match the choices' too
    ok_type = hasattr(v, "__index__") if s.cast is int else isinstance(v, str)
    if isinstance(v, bool) or not ok_type or v not in s.choices:
        raise SettingsError(f"{s.name} must be one of {s.choices}, got {v!r}")
    return int(v) if s.cast is int else v


def _check_vector(s: Setting, v):
    try:
        t = tuple(v)
    except TypeError:
        raise SettingsError(f"{s.name} must be {s.size} numbers, got {v!r}") from None
    if len(t) != s.size:
        raise SettingsError(f"{s.name} must be {s.size} numbers, got {v!r}")
    one = _check_int if s.cast is int else _check_float
    return tuple(one(s, c) for c in t)


_CHECKS = {"int": _check_int, "float": _check_float, "bool": _check_bool, "str": _check_str,
           "path": _check_str, "datablock": lambda s, v: v, "enum": _check_enum,
           "vector": _check_vector}
