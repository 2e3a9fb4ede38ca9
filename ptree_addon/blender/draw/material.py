"""The default glyph material: colour from the instance attribute ``ptree_value_norm``.

Attribute node (type Instancer: the geometry-nodes instance attribute, not the glyph mesh's own)
-> Color Ramp (viridis) -> Principled BSDF base colour. Cycles and EEVEE read instancer
attributes. Workbench does not evaluate material nodes: with shading color type 'MATERIAL' it
shows the material's viewport colour (``diffuse_color``, set here to mid-viridis), and its
'VERTEX' ("Attribute") type reads a colour attribute of the glyph mesh itself, not a per-instance
float, so per-value colour needs Cycles or EEVEE.
"""
import bpy

from .nodes import VALUE_NORM_ATTR

MATERIAL_NAME = "PTree Glyph Value"
MATERIAL_PROP = "ptree_material_version"
MATERIAL_VERSION = 1

# matplotlib's viridis at 9 evenly spaced stops, sRGB display values.
VIRIDIS = (
    (0.000, (0.2670, 0.0049, 0.3294)),
    (0.125, (0.2788, 0.1755, 0.4834)),
    (0.250, (0.2297, 0.3224, 0.5457)),
    (0.375, (0.1727, 0.4488, 0.5579)),
    (0.500, (0.1276, 0.5669, 0.5506)),
    (0.625, (0.1579, 0.6838, 0.5017)),
    (0.750, (0.3692, 0.7889, 0.3829)),
    (0.875, (0.6785, 0.8637, 0.1895)),
    (1.000, (0.9932, 0.9062, 0.1439)),
)


def srgb_to_linear(c):
    """The sRGB transfer function inverted: colour ramps and diffuse_color are scene linear."""
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def _linear(rgb):
    return tuple(srgb_to_linear(c) for c in rgb) + (1.0,)


def _socket(sockets, identifier):
    return next(s for s in sockets if s.identifier == identifier)


def _build(mat):
    if mat.node_tree is None:
        mat.use_nodes = True           # 4.5: a new material has no tree (5.0+: always has one)
    tree = mat.node_tree
    tree.nodes.clear()
    attr = tree.nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "INSTANCER"
    attr.attribute_name = VALUE_NORM_ATTR
    attr.location = (-700, 0)
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    ramp.location = (-450, 0)
    ramp.label = "Viridis"
    elements = ramp.color_ramp.elements
    while len(elements) > 1:
        elements.remove(elements[len(elements) - 1])
    elements[0].position, elements[0].color = VIRIDIS[0][0], _linear(VIRIDIS[0][1])
    for position, rgb in VIRIDIS[1:]:
        elements.new(position).color = _linear(rgb)
    bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.location = (-150, 0)
    _socket(bsdf.inputs, "Roughness").default_value = 0.45
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    out.location = (200, 0)
    # Identifiers, not names: 5.0 renamed the 'Fac' sockets to 'Factor' (identifier kept).
    tree.links.new(_socket(attr.outputs, "Fac"), _socket(ramp.inputs, "Fac"))
    tree.links.new(_socket(ramp.outputs, "Color"), _socket(bsdf.inputs, "Base Color"))
    tree.links.new(_socket(bsdf.outputs, "BSDF"), _socket(out.inputs, "Surface"))
    mat.diffuse_color = _linear(VIRIDIS[4][1])    # what Workbench and solid view show
    mat[MATERIAL_PROP] = MATERIAL_VERSION


def ensure_material():
    """The shared "PTree Glyph Value" material, created once and rebuilt if outdated."""
    mat = bpy.data.materials.get(MATERIAL_NAME)
    if mat is None or MATERIAL_PROP not in mat or mat.library is not None:
        mat = next((m for m in bpy.data.materials
                    if MATERIAL_PROP in m and m.library is None), None)
    if mat is None:
        mat = bpy.data.materials.new(MATERIAL_NAME)
    if mat.get(MATERIAL_PROP) != MATERIAL_VERSION or mat.node_tree is None:
        _build(mat)
    return mat
