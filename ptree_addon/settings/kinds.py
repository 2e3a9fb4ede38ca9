"""The source kinds: each one registered object saying what a kind of data is to the settings,
the panel, the operators, the batch and the farm (the Blender side that reads it registers its
reader in ``blender.read.sources``).

Pure Python. ``KINDS`` is the registry the settings table's Source list, ``Setting.sources``
(the rows a kind uses), the cache key, the panel's sub-panels and the operators' polls read; a
new kind is one ``register(SourceKind(...))`` plus its reader, in one module.
"""
from __future__ import annotations

from dataclasses import dataclass

from .row import SettingsError


@dataclass(frozen=True)
class SourceKind:
    name: str                  # the identifier the settings use ("VOLUME")
    label: str                 # the panel's
    description: str           # the tooltip's
    dims: int = 3              # 2: glyphs on a plane (an image): no slices, no regions
    animated: bool = False     # can follow the timeline (a sequence, a 4D file)
    active_object: bool = False   # reads the active object (a volume object, a smoke domain)
    frames_hint: str = ""      # how to give an animated kind its frames


KINDS: dict = {}


def register(kind: SourceKind) -> SourceKind:
    if not isinstance(kind, SourceKind):
        raise SettingsError(f"register takes a SourceKind, got {type(kind).__name__}")
    KINDS[kind.name] = kind
    return kind


def unregister(name: str) -> None:
    KINDS.pop(name, None)


def get(name) -> SourceKind:
    try:
        return KINDS[name]
    except (KeyError, TypeError):
        raise SettingsError(f"source must be one of {names()}, got {name!r}") from None


def names() -> tuple:
    return tuple(KINDS)


def items() -> tuple:
    """(identifier, label, description) of every kind, for the settings table's enum."""
    return tuple((k.name, k.label, k.description) for k in KINDS.values())


register(SourceKind("VOLUME", "Volume", "The active volume object (an OpenVDB grid)",
                    animated=True, active_object=True,
                    frames_hint="File > Import > OpenVDB all its frame files, or tick Sequence "
                    "in its volume data"))
register(SourceKind("IMAGE", "Image", "An image as a 2D importance on a plane", dims=2))
register(SourceKind("STACK", "Slice stack", "A folder of image slices as a 3D volume "
                    "(CT, microscopy)"))
register(SourceKind("FILE", "File", "A scientific volume file, read by its content: an "
                    "MRC/CCP4 map, NIfTI, a TIFF stack, a DICOM series (a file of it, or its "
                    "folder), VTK .vti, or a .vdb", animated=True,
                    frames_hint="choose a 4D file"))
