"""The rules that combine settings, written once for every caller (the panel, the operators,
scripts, the batch, the farm): ``RULES`` refuse a combination with what to change
(``table.check`` runs them after each row's own check), ``implied`` fills in what a given
setting implies, and ``for_role`` gives the settings a scatter or a slice actually uses.

Each rule sees the values, the ``role`` asked (``SCATTER`` or ``SLICE``; None where the caller
does not say), the names the caller was given explicitly, and ``name``: how the caller's user
writes a setting (a script's keyword, the batch's flag), so one rule words its refusal for each.
Pure Python.
"""
from __future__ import annotations

from typing import Callable, Optional

from ..io import memory
from .row import SettingsError

RELAX_CANDIDATES = 3     # candidates drawn per kept glyph by the relax (pipeline, memory)


def _clamp(v, role, given, name) -> Optional[str]:
    if v.get("use_clamp") and not v.get("clamp_low", 0.0) < v.get("clamp_high", 1.0):
        return (f"clamp must have low < high, got low {v['clamp_low']!r}, "
                f"high {v['clamp_high']!r}")
    return None


def _relax(v, role, given, name) -> Optional[str]:
    if v.get("relax") and (v.get("animate") or v.get("frames")):
        return ("relax picks glyphs by their neighbours anew in every frame, so they would "
                "flicker: turn relax off for an animation or --frames")
    return None


def _slice_region(v, role, given, name) -> Optional[str]:
    """A region restricts the volume scatter; a slice already lies where its plane cuts."""
    if role != "SLICE":
        return None
    for setting in ("region", "region_object"):
        restricts = v.get(setting, "VOLUME") != "VOLUME" if setting == "region" else True
        if setting in given and restricts:
            n, cut = name(setting), name("slice")
            return (f"{n} restricts the volume scatter, not a slice: a slice ({cut}) already "
                    f"lies where its plane cuts the volume; drop {n}, or drop {cut} to scatter "
                    "inside the region")
    return None


def _render(v, role, given, name) -> Optional[str]:
    if v.get("render") and not v["render"].lower().endswith(".png"):
        return (f"{name('render')} writes a PNG picture: give a file name ending in .png, got "
                f"{v['render']!r}")
    if v.get("legend") and not v.get("render"):
        return f"{name('legend')} is drawn beside the picture: give {name('render')} FILE.png"
    if v.get("legend") and v.get("engine", "CYCLES") != "CYCLES":
        return (f"{name('legend')} needs {name('engine')} CYCLES: Workbench draws every glyph "
                "in one colour, so a colour legend would not match the picture")
    return None


SPARSE_IMPORTANCE = ("VALUE", "ISOSURFACE")   # a voxel's importance from its value alone


def sparse_refusal(v, name=lambda s: s) -> Optional[str]:
    """Why the sparse path (issue 22, ``sampling.sparse``) cannot build or scatter settings
    ``v``, or None: it reads each voxel's importance from its value alone and nothing around a
    glyph (yet)."""
    sp = name("sparse")
    imp = v.get("importance", "VALUE")
    if imp not in SPARSE_IMPORTANCE:
        return (f"the sparse path reads a voxel's importance from its value alone: importance "
                f"{imp} needs its neighbours or the whole grid and is not supported sparse yet; "
                f"choose VALUE or ISOSURFACE, or {sp} OFF")
    if float(v.get("gamma", 1.0)) != 1.0 and not v.get("use_clamp", False):
        return (f"{name('gamma')} without a clamp is relative to the whole grid's maximum, "
                f"which the sparse path does not read: set a clamp ({name('use_clamp')}), "
                f"{name('gamma')} 1, or {sp} OFF")
    if v.get("orient", "NONE") == "VECTOR":
        return (f"orientation VECTOR reads a vector grid, which the sparse path does not read "
                f"yet: use {name('orient')} NONE or GRADIENT, or {sp} OFF")
    if float(v.get("tolerance", 0.0)) > 0.0:
        return (f"the sparse tree is exact: {name('tolerance')} > 0 is not supported sparse; "
                f"use {name('tolerance')} 0, or {sp} OFF")
    if v.get("pattern") == "curve":
        return (f"the Hilbert curve pattern ({name('pattern')} curve) is not supported sparse: "
                f"choose {name('pattern')} sobol, or {sp} OFF")
    if v.get("relax"):
        return f"the relax is not supported sparse: turn {name('relax')} off, or {sp} OFF"
    return None


def _sparse(v, role, given, name) -> Optional[str]:
    if v.get("sparse") == "ON" and v.get("source", "VOLUME") == "VOLUME":
        return sparse_refusal(v, name)
    return None


def _budget(v, role, given, name, drawn=None) -> Optional[str]:
    if "count" in v and "budget" in v:       # refused before any work, with what fits
        return memory.count_refusal(v["count"], v["budget"],
                                    RELAX_CANDIDATES if v.get("relax") else 1,
                                    bool(v.get("render")) if drawn is None else drawn) or None
    return None


USD_EXTENSIONS = (".usd", ".usda", ".usdc")     # = io.usd.EXTENSIONS (tests/io/test_usd_math)


def _usd(v, role, given, name) -> Optional[str]:
    path = v.get("usd") or ""
    if path and not path.lower().endswith(USD_EXTENSIONS):
        return (f"{name('usd')} writes a USD file: give a name ending in "
                f"{', '.join(USD_EXTENSIONS)}, got {path!r}")
    return None


RULES: tuple = (_clamp, _relax, _slice_region, _render, _usd, _sparse)


def check(v: dict, role: Optional[str] = None, given=(), name: Optional[Callable] = None,
          drawn: Optional[bool] = None) -> None:
    """Refuse the first combination of ``v`` a rule refuses (``SettingsError``)."""
    name = name or (lambda setting: setting)
    for rule in RULES:
        why = rule(v, role, frozenset(given), name)
        if why:
            raise SettingsError(why)
    why = _budget(v, role, given, name, drawn)
    if why:
        raise SettingsError(why)


def implied(v: dict, given) -> dict:
    """``v`` with what the explicitly ``given`` settings imply: a typed glyph size is kept as
    given (Auto size off), a region object alone means its box."""
    v = dict(v)
    if "glyph_size" in given and "glyph_size_auto" not in given:
        v["glyph_size_auto"] = False
    if "region_object" in given and v.get("region_object") and "region" not in given:
        v["region"] = "OBJECT"
    return v


def for_role(v: dict, role: str) -> dict:
    """The settings a scatter (``SCATTER``) or a slice (``SLICE``) uses: a scatter has no
    slice plane; the panel's region is the volume scatter's, so a slice never takes it."""
    if role == "SCATTER":
        return dict(v, slice_axis=None, plane_object=None)
    return dict(v, region="VOLUME")
