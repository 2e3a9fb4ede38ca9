"""openvdb itself: importing it, and running its native calls so that whatever they raise comes
back as ``ReadError``.

``openvdb`` is imported only when ``import_openvdb`` is called, never when this module is
imported, so the add-on loads where there is no openvdb at all.

Compatibility (the three openvdb builds this runs with: 12.0 in the bpy 4.5 and 5.0 wheels, 13.0
from Debian with Blender 5.2): the API used by the reader and the writer is common to all of
them; the differences handled are listed by ``OPENVDB_NOTES`` below.
"""
from __future__ import annotations

import contextlib
import os
import re
import sys

from .errors import ReadError
from .vdb_header import KINDS

__all__ = ["OPENVDB_NOTES", "import_openvdb", "native_errors", "eager_load", "native_call",
           "binding_attr", "quiet_call", "quiet_attr", "grid_kind", "openvdb_version"]

OPENVDB_NOTES = """
- Debian's openvdb 13 binds only FloatGrid, BoolGrid and Vec3SGrid: double, vec3d and integer
  grids come back as an opaque GridBase without copyToArray, so they cannot be read densely there.
  The bpy wheels' openvdb 12 binds all types.
- Error types and messages differ (a missing file: OSError "could not open file" in 12, "could not
  get size of file" in 13); callers never see them, only ReadError.
- 12 writes file format 224, 13 writes 225 (12 reads 225 files, with a warning on stderr), so
  the file check accepts any format from 221 (the oldest openvdb still reads) to 299.
- Delayed loading: in Debian's 13 a corrupt leaf surfaced only when touched, and the half-read
  tree then segfaulted; see eager_load. The wheels' 12 raised at read time.
- Vec3 grids' copyFromArray takes a Vec3 tolerance, float grids' a float (both versions).
- The older boost-python ``pyopenvdb`` (OpenVDB <= 10) is tried as a fallback; it has the same
  calls used here, but transform properties may be methods there (handled by binding_attr).
"""


def import_openvdb():
    """Import and return the openvdb module; ``ReadError`` if there is none.

    Blender 4.x/5.x bundles openvdb but keeps it off ``sys.path`` until
    ``bpy.utils.expose_bundled_modules()``; older builds ship ``pyopenvdb``. This layer never
    imports bpy: a process that has loaded it (the Blender layer, the batch, a bpy-wheel script)
    is asked to put its bundled modules on the path; no Blender data is read here.
    """
    expose = getattr(getattr(sys.modules.get("bpy"), "utils", None), "expose_bundled_modules",
                     None)
    if expose is not None:
        try:
            expose()
        except Exception:   # a bpy that cannot expose: try the plain imports anyway
            pass
    errors = []
    for name in ("openvdb", "pyopenvdb"):
        try:
            return __import__(name)
        except ImportError as e:
            errors.append(f"{name}: {e}")
    raise ReadError("OpenVDB's Python module is not available here (" + "; ".join(errors)
                    + "); run inside Blender 4.4+ or install openvdb's Python bindings")


def native_errors(vdb) -> tuple:
    """The exception types a native openvdb call may raise: the builtins its bindings translate
    C++ exceptions to, plus any exception classes the module defines itself."""
    own = tuple(v for v in vars(vdb).values()
                if isinstance(v, type) and issubclass(v, Exception))
    return (RuntimeError, OSError, MemoryError, ValueError, LookupError, TypeError,
            ArithmeticError) + own


@contextlib.contextmanager
def eager_load():
    """Turn off OpenVDB's delayed loading for the reads inside.

    Builds with delayed loading (Debian's openvdb 13; not the bpy wheels') memory-map the file and
    decompress leaves only when first touched; a corrupt leaf then raises mid-traversal and leaves
    a half-built tree whose destructor segfaults (seen in Blender 5.2). Reading eagerly raises
    while the tree is still consistent. It costs nothing here (every leaf in the box is copied
    anyway) and also avoids the private temporary copy delayed loading makes of smaller files.
    openvdb reads the variable at each File::open; it is restored at once, so Blender's own
    volume loading keeps its setting (a load racing with ours would merely be eager too).
    """
    key = "OPENVDB_DISABLE_DELAYED_LOAD"
    old = os.environ.get(key)
    os.environ[key] = "1"
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


def native_call(vdb, what: str, path: str, grid: str, fn, *args):
    """Run one native call, turning whatever openvdb raises into ``ReadError``."""
    try:
        with eager_load():
            return fn(*args)
    except native_errors(vdb) as e:
        raise ReadError(f"openvdb could not {what} (is the file corrupt?): {type(e).__name__}: {e}",
                        path, grid) from e


def binding_attr(obj, name):
    """A property in the nanobind bindings, a method in some older ones."""
    v = getattr(obj, name)
    return v() if callable(v) else v


def quiet_call(obj, name, *args):
    """``obj.name(*args)``, or ``None`` if that raises anything."""
    try:
        return getattr(obj, name)(*args)
    except Exception:
        return None


def quiet_attr(obj, name):
    """``binding_attr(obj, name)``, or ``None`` if that raises anything."""
    try:
        return binding_attr(obj, name)
    except Exception:
        return None


def grid_kind(g) -> str:
    """FLOAT/VECTOR/OTHER for an openvdb grid object, whatever the binding knows of its type."""
    vt = getattr(g, "valueTypeName", None)
    if not isinstance(vt, str):    # an opaque GridBase (openvdb 13 for unbound types)
        m = re.search(r"Type:\s*Tree_([A-Za-z0-9]+)_", quiet_call(g, "info", 3) or "")
        vt = m.group(1) if m else ""
    return KINDS.get(vt, "OTHER")


def openvdb_version(vdb) -> str:
    """'openvdb 12.0.0' for the module ``vdb`` (as recorded in a grid's meta)."""
    v = getattr(vdb, "LIBRARY_VERSION", None)
    return "openvdb " + (".".join(str(x) for x in v) if isinstance(v, tuple) else str(v))
