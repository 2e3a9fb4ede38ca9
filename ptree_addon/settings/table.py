"""Every scatter setting, once: the table the panel, the operators, the batch CLI, the pipeline's
settings records and the tree-cache key are all generated from.

Pure Python (no bpy, no numpy of its own): ``blender/ui/props.py`` turns rows into bpy properties,
``settings/cli.py`` into argparse options, ``pipeline`` into frozen records with validation, and
``cache_key`` keeps every build-relevant setting in the key by construction. Adding a setting is
one row here plus the code that uses it.

A row's ``kind`` says how it is stored: ``int``, ``float``, ``bool``, ``str``, ``path`` (a file or
folder), ``vector`` (``size`` floats), ``enum`` (``items`` of (identifier, label, description);
``cast=int`` stores identifiers like "0" in Blender and gives ints to the pipeline) and
``datablock`` (a pointer in the panel, a datablock *name* for operators and the CLI; ``datablock``
names the kind: IMAGE, OBJECT or MATERIAL).
"""
from __future__ import annotations

from dataclasses import field, fields as dc_fields, make_dataclass
from typing import Any, Optional

from ..core.patterns import PATTERNS
from ..fields import modes
from . import kinds, rules
from .row import Setting, SettingsError  # noqa: F401 (re-exported)

GROUPS = ("source", "importance", "sampling", "glyph", "slice", "animation", "output", "farm")
MAX_COUNT = 2**31 - 1       # Blender indexes a mesh's vertices with 32-bit ints; memory: budget


# ------------------------------------------------------------------------------------ the table
def _items(*rows):
    return tuple(rows)


def _animated(kind: str) -> bool:
    return kinds.get(kind).animated         # a sequence or a 4D file: frames to follow


AXIS_ITEMS = (("X", "X", "The volume's own X axis"), ("Y", "Y", "The volume's own Y axis"),
              ("Z", "Z", "The volume's own Z axis"))
# a slice's axis is the volume's own (a Y-up VDB imported rotated has its Z horizontal)
SLICE_AXIS_ITEMS = tuple((i, f"Volume's {i}", d) for i, _, d in AXIS_ITEMS)
CHANNELS = ("LUMINANCE", "R", "G", "B", "A")

SETTINGS: tuple = (
    # -- source: what is read (the tree depends on all of it)
    Setting("source", "source", "enum", "VOLUME", "Source", "Where the glyphs are scattered",
            items=kinds.items,                    # the registry (settings.kinds)
            build=True, cli=None),      # the CLI chooses by --volume / --object / --image / --stack
    Setting("grid", "source", "str", "density", "Grid", "The float grid to scatter from",
            build=True, sources=("VOLUME",)),
    Setting("vector_grid", "source", "str", "velocity", "Vector grid",
            "The vec3 grid glyphs follow (orientation Vector grid)", build=True,
            sources=("VOLUME",), applies=lambda v: v["orient"] == "VECTOR"),
    Setting("image", "source", "datablock", None, "Image", "The image glyphs are scattered on",
            datablock="IMAGE", build=True, sources=("IMAGE",), cli=None),   # CLI: --image FILE
    Setting("channel", "source", "enum", "LUMINANCE", "Channel",
            "Which channel of the image gives the importance",
            items=tuple((c, c.title() if len(c) > 1 else c, "") for c in CHANNELS),
            build=True, sources=("IMAGE", "STACK")),
    Setting("use_alpha", "source", "bool", True, "Alpha", "Transparent pixels get no glyphs",
            build=True, sources=("IMAGE",), cli=("--no-alpha",)),
    Setting("invert", "source", "bool", False, "Invert",
            "Glyphs where the image is dark (stippling)", build=True, sources=("IMAGE",)),
    Setting("image_plane", "source", "enum", "IMAGE", "Place on", "Where the image's glyphs lie",
            items=_items(("IMAGE", "Image plane", "The XY plane at the origin, 2 units high, "
                          "in the image's aspect"),
                         ("UV", "Object UVs", "Where the image is textured on a mesh object "
                          "(its UV rectangle)")),
            build=True, sources=("IMAGE",)),
    Setting("image_object", "source", "datablock", None, "Object",
            "The mesh object the image is textured on (Place on: Object UVs)",
            datablock="OBJECT", build=True, sources=("IMAGE",),
            applies=lambda v: v["image_plane"] == "UV"),
    Setting("stack_folder", "source", "path", "", "Folder",
            "A folder of equally sized image slices", subtype="DIR_PATH", build=True,
            sources=("STACK",), cli=None),                                   # CLI: --stack FOLDER
    Setting("voxel_size", "source", "vector", (1.0, 1.0, 1.0), "Voxel size",
            "Slice stack voxel size (x, y, slice spacing)", size=3, min=0.0, min_exclusive=True,
            build=True, sources=("STACK",)),
    Setting("top_down", "source", "bool", False, "First slice on top",
            "The first slice is the top of the volume (scanners often run head to foot)",
            build=True, sources=("STACK",)),
    Setting("file_path", "source", "path", "", "File", "The volume file (MRC/CCP4 .map/.mrc, "
            "NIfTI .nii/.nii.gz, TIFF/OME-TIFF, DICOM, VTK .vti, .vdb) or a DICOM series' "
            "folder; the format is read from the file's content", subtype="FILE_PATH",
            build=True, sources=("FILE",), cli=None),                        # CLI: --volume FILE
    Setting("downsample", "source", "int", 1, "Downsample",
            "Average blocks of this many voxels per axis (for grids over the memory budget)",
            min=1, max=64, build=True),
    Setting("sparse", "source", "enum", "AUTO", "Sparse",
            "Build the tree brick by brick from the VDB's own nodes, with no dense copy "
            "(issue 22)",
            items=_items(("AUTO", "Auto", "Sparse when the dense copy would not fit the memory "
                          "budget"),
                         ("ON", "On", "Always brick by brick (order-0 glyphs as the dense "
                          "tree's, bit for bit)"),
                         ("OFF", "Off", "Always a dense copy of the active box")),
            build=True, sources=("VOLUME",)),
    # -- importance: the density the tree is built over
    Setting("importance", "importance", "enum", "VALUE", "Importance",
            "What the glyph density follows",
            items=modes.items, build=True),               # the registry (fields.modes)
    Setting("iso_value", "importance", "float", 0.5, "Iso value",
            "The value whose isosurface the glyphs show", precision=4, build=True,
            applies=modes.uses("iso_value")),
    Setting("iso_width", "importance", "float", 0.1, "Band width",
            "Standard deviation of the Gaussian band about the iso value", min=0.0,
            min_exclusive=True, soft_min=1e-4, precision=4, build=True,
            applies=modes.uses("iso_width")),
    Setting("contour_sigma", "importance", "float", 1.0, "Level (sigma)", "The contour level in "
            "standard deviations of the map above its mean: glyphs fill what lies above "
            "mean + k sigma", soft_min=-3.0, soft_max=10.0, precision=2, build=True,
            applies=modes.uses("contour_sigma")),
    Setting("use_clamp", "importance", "bool", False, "Clamp",
            "Map [low, high] to [0, 1] before the gamma", build=True, cli=None),  # CLI: --clamp
    Setting("clamp_low", "importance", "float", 0.0, "Low", "Values at or below get importance 0",
            build=True, applies=lambda v: v["use_clamp"], cli=None),
    Setting("clamp_high", "importance", "float", 1.0, "High",
            "Values at or above get importance 1", build=True, applies=lambda v: v["use_clamp"],
            cli=None),
    Setting("gamma", "importance", "float", 1.0, "Gamma", "Importance = value ^ gamma",
            min=0.0, min_exclusive=True, soft_min=1e-3, soft_max=8.0, build=True),
    Setting("negatives", "importance", "enum", "CLIP", "Negatives",
            "What negative values mean",
            items=_items(("CLIP", "Clip", "Negative values have no importance"),
                         ("ABS", "Absolute", "Importance is |value| (e.g. signed fields)"),
                         ("ERROR", "Error", "Refuse grids with negative values")), build=True),
    Setting("tolerance", "importance", "float", 0.0, "Tolerance",
            "Relative L1 error the tree may make to save leaves (0 = exact)", min=0.0,
            soft_max=0.5, precision=3, build=True),
    # -- sampling: what is drawn from a built tree
    Setting("unit_scale", "sampling", "float", 1.0, "Unit scale", "World units per unit of "
            "a File source (its voxel sizes and origin: Angstrom for maps, mm for NIfTI and "
            "DICOM), e.g. 0.001 for mm to m; it places the glyphs, the tree is kept", min=0.0,
            min_exclusive=True, soft_min=1e-6, soft_max=10.0, precision=6, sources=("FILE",)),
    Setting("add_volume", "sampling", "bool", False, "Add volume", "Also add the volume read "
            "to the scene as a Blender volume object (a .vdb beside the saved .blend, in a "
            "temporary folder while it is unsaved), placed where the glyphs are, so Blender's "
            "own volume rendering shows the data behind them; a re-scatter replaces it, the "
            "tree is kept", sources=("FILE",)),
    Setting("count", "sampling", "int", 5000, "Count", "Exact number of glyphs", min=1,
            max=MAX_COUNT, soft_max=1_000_000),
    Setting("budget", "sampling", "float", 0.0, "Memory budget", "GiB a scatter may use: grids "
            "and counts over it are refused with what fits (0 = automatic: a quarter of this "
            "machine's memory)", min=0.0, soft_max=64.0, precision=1),
    Setting("seed", "sampling", "int", 0, "Seed", "Seed of the point pattern", min=0),
    Setting("pattern", "sampling", "enum", "sobol", "Pattern", "The uniform point pattern warped "
            "onto the density",
            items=_items(("sobol", "Sobol'", "Scrambled Sobol' points: stratified, fewest clumps"),
                         ("jitter", "Jittered", "One random point per equal-volume stratum"),
                         ("random", "Random", "Independent uniform points"),
                         ("curve", "Hilbert curve", "One Sobol' coordinate along a Hilbert "
                          "curve through the volume's box: counts closest to the density, "
                          "more clumps than Sobol'"))),
    Setting("relax", "sampling", "bool", False, "Relax", "Remove clumps: keep Count glyphs "
            "of 3 x Count candidates by sample elimination (Yuksel 2015). The glyphs then follow "
            "the density only approximately: ptree_pdf is the density they targeted. Slower "
            "(about 0.6 s for 10^4, 8 s for 10^5); not for animations"),
    Setting("order", "sampling", "enum", 0, "Smoothing", "Reconstruction the glyph density "
            "follows",
            items=_items(("0", "Voxels", "Constant per voxel: exact to the grid (glyphs show "
                          "the voxel blocks)"),
                         ("1", "Linear", "Tent (linear B-spline) through the voxel centres: "
                          "no voxel steps"),
                         ("2", "Quadratic", "Quadratic B-spline: smoother still")), cast=int),
    Setting("orient", "sampling", "enum", "GRADIENT", "Orientation", "What glyphs point along",
            items=_items(("GRADIENT", "Gradient", "Glyphs point along the grid's gradient "
                          "(Zucker-Hummel)"),
                         ("VECTOR", "Vector grid", "Glyphs point along a vec3 grid "
                          "(e.g. velocity)"),
                         ("NONE", "None", "Glyphs keep their own orientation")),
            build=True),        # VECTOR reads the vector grid with the values
    Setting("scale_by", "sampling", "enum", "VALUE", "Scale by", "What the glyph size follows",
            items=_items(("VALUE", "Value", "Glyph size follows the grid value"),
                         ("IMPORTANCE", "Importance", "Glyph size follows the importance"),
                         ("MAGNITUDE", "Magnitude", "Glyph size follows the gradient or "
                          "vector magnitude"))),
    Setting("region", "sampling", "enum", "VOLUME", "Region", "Where glyphs are scattered; the "
            "count is exact inside it and the rest of the volume costs nothing",
            items=_items(("VOLUME", "Whole volume", "Everywhere the density is"),
                         ("OBJECT", "Object's box", "Inside the region object's bounding box"),
                         ("CAMERA", "Camera view", "Inside the active camera's view, between "
                          "Near and Far"))),
    Setting("region_object", "sampling", "datablock", None, "Region object",
            "The object whose bounding box holds the glyphs (Region: Object's box)",
            datablock="OBJECT"),
    Setting("region_near", "sampling", "float", 0.0, "Near", "Nearest distance from the camera "
            "(Region: Camera view; 0 = the camera's clip start)", min=0.0, subtype="DISTANCE"),
    Setting("region_far", "sampling", "float", 0.0, "Far", "Farthest distance from the camera "
            "(Region: Camera view; 0 = the camera's clip end)", min=0.0, subtype="DISTANCE"),
    # -- glyph: the modifier's inputs (no re-sampling needed)
    Setting("glyph", "glyph", "enum", "ARROW", "Glyph", "The mesh instanced at every point",
            items=_items(("ARROW", "Arrow", ""), ("CONE", "Cone", ""),
                         ("ELLIPSOID", "Ellipsoid", ""), ("CUBE", "Cube", ""),
                         ("OBJECT", "Object", "A mesh object of your own"))),
    Setting("glyph_object", "glyph", "datablock", None, "Glyph object",
            "Your own mesh object as the glyph (Glyph: Object)", datablock="OBJECT",
            applies=lambda v: v["glyph"] == "OBJECT"),
    Setting("glyph_size_auto", "glyph", "bool", True, "Auto size",
            "Size the glyphs from their spacing (the volume or plane they fill over the count), "
            "so they read at any scale; off: the Size below", cli=None),  # CLI: auto unless --size
    Setting("glyph_size", "glyph", "float", 0.05, "Size", "Glyph size in world units (setting "
            "it turns Auto size off)", min=0.0, min_exclusive=True, soft_min=1e-6, soft_max=1.0,
            subtype="DISTANCE", precision=4,
            cli=("--size", "--glyph-size")),
    Setting("scale_by_value", "glyph", "float", 1.0, "Scale by value",
            "How much the size follows the Scale by attribute (0 = all glyphs the same size; "
            "the batch's --slice takes 0 unless given)",
            min=0.0, max=1.0, subtype="FACTOR"),
    Setting("align_axis", "glyph", "enum", "Z", "Align axis",
            "The glyph's own axis that points along the orientation", items=AXIS_ITEMS),
    Setting("glyph_material", "glyph", "datablock", None, "Material", "The glyphs' material "
            "(empty = the add-on's \"PTree Glyph Value\": viridis by value); changing it "
            "recolours the output at once", datablock="MATERIAL", cli=("--material",)),
    # -- slice: glyphs on a plane or slab by unification
    Setting("slice_axis", "slice", "enum", "Z", "Axis",
            "The volume's own axis the plane is normal to", items=SLICE_AXIS_ITEMS,
            nullable=True, cli=None),               # CLI: --slice AXIS=POSITION
    Setting("slice_position", "slice", "float", 0.5, "Position",
            "Where the plane lies, as a fraction of the volume's extent", min=0.0, max=1.0,
            subtype="FACTOR", cli=None),
    Setting("plane_object", "slice", "datablock", None, "Plane object",
            "Glyphs on this object's local XY plane (a Plane, an Empty) at any angle, where it "
            "cuts the volume, following it when it moves; none = the volume axis above",
            datablock="OBJECT"),
    Setting("slab", "slice", "float", 0.0, "Slab", "Thickness about the plane, as a fraction of "
            "the extent (0 = glyphs exactly on the plane)", min=0.0, max=1.0, subtype="FACTOR"),
    Setting("slice_live", "slice", "bool", True, "Live",
            "Redraw the slice while the sliders move", operator=False, cli=None),
    # -- animation: glyphs that follow the timeline through a volume sequence
    Setting("animate", "animation", "bool", False, "Follow the timeline",
            "The output follows the scene frame through the volume's sequence (each glyph "
            "keeps its own uniform point: it moves little between frames)", cli=None,
            build=True, sources=_animated),   # frames read on one lattice (sampling/frames.py)
    Setting("frames", "animation", "str", "", "Frames", "Frames A-B[:STEP] to scatter (and "
            "render or bake), e.g. 1-48 or 1-48:2", panel=False, operator=False),
    Setting("sequence", "animation", "bool", False, "Sequence", "--volume is one file of a "
            "numbered sequence (fluid_data_0001.vdb): read the frame's file", panel=False,
            operator=False),
    # -- output: what the batch CLI writes (not scene settings)
    Setting("out", "output", "path", "", "Save as", "Save the scene to this .blend",
            panel=False, operator=False, cli=("--out",)),
    Setting("render", "output", "path", "", "Render", "Render a picture (PNG) here",
            panel=False, operator=False),
    Setting("usd", "output", "path", "", "USD", "Write the glyph outputs as USD point "
            "instancers (.usd, .usda or .usdc) here; with --frames, one file of time samples "
            "(needs Blender's bundled pxr)", panel=False, operator=False),
    Setting("engine", "output", "enum", "WORKBENCH", "Engine", "Cycles colours glyphs by value",
            items=_items(("WORKBENCH", "Workbench", ""), ("CYCLES", "Cycles", "")),
            panel=False, operator=False),
    Setting("view", "output", "enum", "ISO", "View", "Camera direction for the render",
            items=tuple((v, v.title(), "") for v in ("ISO", "FRONT", "BACK", "SIDE", "LEFT",
                                                     "TOP")),
            panel=False, operator=False),
    Setting("resolution", "output", "vector", (960, 720), "Resolution",
            "Render width and height in pixels", size=2, cast=int, min=1, max=16384,
            panel=False, operator=False),
    Setting("legend", "output", "bool", False, "Legend",
            "Draw the colour legend beside the render: the colour map glyphs get by value, its "
            "value range and the grid's name (needs --engine CYCLES)",
            panel=False, operator=False),
    # -- farm: a frame range on many processes or machines (ptree_addon/app/farm; CLI only)
    Setting("points", "farm", "path", "", "Points", "Write each frame's points and point "
            "attributes (positions, value, pdf, direction, scale, velocity, ptree_id) as named "
            "arrays in this numpy .npz, # = the frame's digits (with --frames)",
            panel=False, operator=False),
    Setting("workers", "farm", "int", 0, "Workers", "Processes running the frames on this "
            "machine (0 = one per core; 1 = in this process)", min=0, max=1024,
            panel=False, operator=False),
    Setting("dask", "farm", "str", "", "Dask", "Run the frames on a Dask cluster: its scheduler "
            "tcp://HOST:PORT, or local:N to start N local Dask workers (needs distributed)",
            panel=False, operator=False),
    Setting("blender", "farm", "str", "", "Blender", "Run each worker as this Blender binary "
            "(blender -b -P ptree_addon/app/farm/worker.py) instead of this Python's bpy",
            panel=False, operator=False),
    Setting("chunk", "farm", "int", 0, "Chunk", "Frames per task: a worker runs a chunk's "
            "frames in a row (0 = about four chunks per worker)", min=0,
            panel=False, operator=False),
    Setting("retries", "farm", "int", 2, "Retries", "Times a frame is given to another worker "
            "when its worker died", min=0, max=100, panel=False, operator=False),
    Setting("redo", "farm", "bool", False, "Redo", "Redo every frame, even those the manifest "
            "has complete", panel=False, operator=False),
    Setting("velocity_frames", "farm", "str", "", "Velocity frames", "The whole animation's "
            "frames A-B[:STEP] when --frames is one chunk of it (a farm task): a frame's velocity "
            "differences against its neighbours in these, so the glyphs do not depend on the "
            "chunking (default: --frames)", panel=False, operator=False),
)

BY_NAME = {s.name: s for s in SETTINGS}
assert len(BY_NAME) == len(SETTINGS), "duplicate setting names"
assert all(s.group in GROUPS for s in SETTINGS)
assert set(BY_NAME["pattern"].choices) == set(PATTERNS)


def group(*names: str) -> tuple:
    """The rows of the given groups, in table order."""
    return tuple(s for s in SETTINGS if s.group in names)


RELAX_CANDIDATES = rules.RELAX_CANDIDATES


def defaults(rows=SETTINGS) -> dict:
    return {s.name: s.default for s in rows}


def check(values: dict, rows=None, drawn=None, role=None, given=(), name=None) -> dict:
    """``values`` (name -> pipeline value) validated row by row, then by the rules that
    combine settings (``rules.RULES``: ``role``, ``given`` and ``name`` as they take them);
    returns the canonical values. Unknown names are refused. ``drawn``: the glyphs will be
    shown in a viewport or rendered (their memory per glyph is far more); None = when a
    ``render`` is asked."""
    unknown = set(values) - set(BY_NAME)
    if unknown:
        raise SettingsError(f"unknown setting(s) {sorted(unknown)}; known: {sorted(BY_NAME)}")
    out = {name_: BY_NAME[name_].check(v) for name_, v in values.items()}
    rules.check(out, role, given, name, drawn)
    return out


# what the operators' redo panels show, in this order (``redo_rows``)
REDO = {"SCATTER": ("count", "seed", "pattern", "order", "importance", "tolerance", "orient",
                    "scale_by", "glyph", "glyph_size", "scale_by_value", "align_axis"),
        "SLICE": ("plane_object", "slice_axis", "slice_position", "slab", "count", "seed",
                  "pattern", "order")}


def build_rows(kind: str) -> tuple:
    """The settings a tree of this source kind depends on."""
    return tuple(s for s in SETTINGS if s.build and s.for_source(kind))


def applies(row: Setting, values, kind: Optional[str] = None) -> bool:
    """Whether ``row`` matters for these settings: the source kind (``kind``, else theirs)
    uses it, and its ``applies`` holds (the panel draws it, the cache key holds its value)."""
    return row.for_source(kind or values["source"]) and (row.applies is None or
                                                         row.applies(values))


def redo_rows(role: str, values) -> tuple:
    """The rows the redo panel of a scatter (``SCATTER``) or a slice (``SLICE``) shows: its
    ``REDO`` list with, after the importance, the rows its mode reads, where they apply."""
    out = []
    for name in REDO[role]:
        out.append(name)
        if name == "importance":
            out.extend(modes.get(values["importance"]).params)
    return tuple(n for n in out if applies(BY_NAME[n], values))


def cache_key(kind: str, values: dict) -> tuple:
    """The build-relevant part of ``values`` for a source of ``kind``: every build setting that
    applies to the kind, by construction, as (name, value) pairs. A setting whose ``applies``
    does not hold enters as None, so e.g. changing the iso value of a VALUE tree reuses it.
    Datablock values enter by their identity (``name_full`` where they have one)."""
    kinds.get(kind)                          # refused unless registered
    full = dict(defaults(), **values)
    key = []
    for s in build_rows(kind):
        v = full[s.name]
        if not applies(s, full, kind):
            v = None
        elif s.kind == "datablock" and v is not None:
            v = getattr(v, "name_full", v)
        elif s.kind == "vector":
            v = tuple(float(c) for c in v)
        key.append((s.name, v))
    return (kind,) + tuple(key)


# ------------------------------------------------------------------------ pipeline records
def record(name: str, rows, doc: str, extra: Optional[dict] = None):
    """A frozen dataclass with one field per row (defaults from the table) and ``validate()``
    checking every field against its row. ``extra`` adds methods/properties."""
    spec = []
    for s in rows:
        default = None if s.nullable else s.default
        spec.append((s.name, Any, field(default=default)))

    def validate(self, k: int = 3):
        check({f.name: getattr(self, f.name) for f in dc_fields(self)})
        return self

    ns = {"validate": validate, "__doc__": doc, **(extra or {})}
    return make_dataclass(name, spec, frozen=True, namespace=ns)
