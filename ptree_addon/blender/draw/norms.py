"""The glyph group's per-point normalisations, written with the points rather than computed by
the node group: ``ptree_value_norm = ptree_value / max`` (the material's colour) and
``ptree_scale_norm = ptree_scale / max`` (the glyph size). Computed in the node group (Attribute
Statistic, Math, Store Named Attribute) they cost 8-9 ms of Blender's evaluation per 10^5 glyphs,
at every redraw that re-evaluates the group; here about 0.3 ms, once per scatter.

A divide by a zero maximum gives 0, as the Math node's Divide did, so all-zero values stay
finite. Meshes that came without them (older .blend files, points made by a script) get them
when the modifier is attached or the group is rebuilt: ``ensure``.
"""
import numpy as np

VALUE_ATTR = "ptree_value"
SCALE_ATTR = "ptree_scale"
VALUE_NORM_ATTR = "ptree_value_norm"
SCALE_NORM_ATTR = "ptree_scale_norm"
PAIRS = ((VALUE_ATTR, VALUE_NORM_ATTR), (SCALE_ATTR, SCALE_NORM_ATTR))


def normalised(a) -> np.ndarray:
    """``a / max(a)`` in float32, 0 where the maximum is 0 (or there is none)."""
    a = np.asarray(a, dtype=np.float32).reshape(-1)
    top = float(a.max()) if a.size else 0.0
    if top == 0.0 or not np.isfinite(top):
        return np.zeros_like(a)
    return a / np.float32(top)


def write(mesh, name: str, data) -> None:
    """Store ``normalised(data)`` as the point attribute ``name`` (replacing one there)."""
    old = mesh.attributes.get(name)
    if old is not None:
        mesh.attributes.remove(old)
    attr = mesh.attributes.new(name, 'FLOAT', 'POINT')
    attr.data.foreach_set("value", normalised(data))


def ensure(mesh) -> bool:
    """Add the norms a points mesh lacks, from its ``ptree_value`` / ``ptree_scale`` point
    attributes (a mesh without those gets nothing: the group then uses the plain Size and the
    material's low colour). True when something was added."""
    added = False
    if mesh is None or not hasattr(mesh, "attributes"):
        return False
    for source, norm in PAIRS:
        if mesh.attributes.get(norm) is not None:
            continue
        src = mesh.attributes.get(source)
        if src is None or src.domain != 'POINT' or src.data_type != 'FLOAT':
            continue
        data = np.empty(len(src.data), dtype=np.float32)
        src.data.foreach_get("value", data)
        write(mesh, norm, data)
        added = True
    if added:
        mesh.update()
    return added
