"""Headless scatter: the same pipeline as the panel, from the command line.

    blender -b [scene.blend] -P ptree_addon/batch.py -- --volume smoke.vdb --count 20000 \\
        --out out.blend --render out.png
    python -m ptree_addon.batch --object Smoke --slice Z=0.4 --out out.blend    # bpy wheel

Sources: ``--volume FILE`` (a .vdb adds a volume object for it; an MRC/CCP4 map, NIfTI, TIFF
stack, DICOM series (a file of it or its folder) or VTK .vti is read by its content, the File
source), ``--object NAME`` (a volume object
of the opened scene), ``--image FILE`` (a 2D importance on the image plane), ``--stack FOLDER``
(a folder of slices as a volume). Exit codes: 0 success, 2 bad arguments, 1 data errors (the
message on stderr).
"""
import argparse
import math
import os
import sys


def _import_addon():
    try:
        import ptree_addon
    except ImportError:      # run as a script (blender -P ptree_addon/batch.py)
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        import ptree_addon
    return ptree_addon


_import_addon()
from ptree_addon import settings as table  # noqa: E402

EXIT_OK, EXIT_DATA, EXIT_ARGS = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"ptree batch: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_ARGS)


def _slice_arg(text):
    axis, sep, pos = text.partition("=")
    axis = axis.strip().upper()
    if not sep or axis not in ("X", "Y", "Z"):
        raise argparse.ArgumentTypeError(f"--slice takes AXIS=POSITION like Z=0.5, got {text!r}")
    try:
        p = float(pos)
    except ValueError:
        raise argparse.ArgumentTypeError(f"slice position must be a number, got {pos!r}") \
            from None
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"slice position is a fraction in [0, 1], got {p}")
    return axis, p


def _number(text: str, integer: bool):
    """A number as people write one: 100000, 1e5, 100_000, 100k, 2M (integers must be whole)."""
    t = text.strip().replace("_", "")
    scale = 1
    if integer and t[-1:].lower() in _SUFFIXES:
        scale, t = _SUFFIXES[t[-1].lower()], t[:-1]
    try:
        v = float(t) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {'a whole number' if integer else 'a number'}, got {text!r}") from None
    if integer:
        if not math.isfinite(v) or v != int(v):
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}")
        return int(v)
    return v


_SUFFIXES = {"k": 10**3, "m": 10**6}


def _typed(row):
    """argparse type for a table row: parse, then the row's own check (its limits, never
    clamped), so a bad value exits 2 with the limit in the message."""
    def parse(text):
        if row.kind in ("int", "float") or (row.kind == "vector"):
            v = _number(text, row.kind == "int" or row.cast is int)
        elif row.kind == "enum":
            v = text if row.name == "pattern" else text.upper()
            if row.cast is not None:
                try:
                    v = row.cast(v)
                except ValueError:
                    raise argparse.ArgumentTypeError(
                        f"{row.options[0]} must be one of {row.choices}, got {text!r}") from None
        else:
            v = text
        if row.kind != "vector":
            try:
                v = row.check(v)
            except table.SettingsError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
        return v
    parse.__name__ = row.kind
    return parse


def _add_row(group, row):
    opts = row.options
    default = row.default if not isinstance(row.default, tuple) else " ".join(map(str, row.default))
    help_ = f"{row.description} (default: {default})" if row.description else None
    if row.kind == "bool":
        # a True default is switched off by its option (--no-alpha), a False one on (--invert)
        action = "store_false" if row.default else "store_true"
        group.add_argument(*opts, dest=row.name, action=action, default=None,
                           help=row.description or None)
        return
    kw = {}
    if row.kind == "enum":
        kw["choices"] = row.choices
        kw["metavar"] = "{" + ",".join(map(str, row.choices)) + "}"
    if row.kind == "vector":
        kw["nargs"] = row.size
        kw["metavar"] = ("X", "Y", "Z")[:row.size] if row.size == 3 else ("W", "H")[:row.size]
    if row.kind == "datablock":
        kw["metavar"] = "NAME"
    group.add_argument(*opts, dest=row.name, type=_typed(row), default=None, help=help_, **kw)


def parser():
    p = _Parser(prog="ptree batch", description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--volume", metavar="FILE", help="a volume file, its format read from its "
                     "content: OpenVDB .vdb, MRC/CCP4 .map/.mrc, NIfTI .nii/.nii.gz, TIFF/OME-TIFF, "
                     "DICOM (a file of the series, or its folder), VTK .vti")
    src.add_argument("--object", metavar="NAME", help="a volume object in the opened scene")
    src.add_argument("--image", metavar="FILE", help="an image file: 2D importance")
    src.add_argument("--stack", metavar="FOLDER", help="a folder of image slices: 3D volume")
    # every other option is a row of the settings table (ptree_addon/settings.py)
    for name in table.GROUPS:
        rows = [r for r in table.group(name) if r.options]
        if not rows:
            continue
        group = p.add_argument_group(f"{name} settings")
        for row in rows:
            _add_row(group, row)
        if name == "importance":
            group.add_argument("--clamp", type=float, nargs=2, metavar=("LOW", "HIGH"),
                               help="map [LOW, HIGH] to [0, 1] before the gamma")
        if name == "slice":
            group.add_argument("--slice", type=_slice_arg, metavar="AXIS=POS",
                               help="a glyph slice by unification instead of the whole volume "
                               "(the volume's own axis, position as a fraction)")
    return p


def cli_values(args) -> dict:
    """The table settings the command line gave (others keep the table's defaults)."""
    v = table.defaults()
    for row in table.SETTINGS:
        given = getattr(args, row.name, None) if row.options else None
        if given is not None:
            v[row.name] = tuple(row.check(given)) if row.kind == "vector" else given
    if args.clamp is not None:
        v.update(use_clamp=True, clamp_low=args.clamp[0], clamp_high=args.clamp[1])
    if v["region_object"] and args.region is None:
        v["region"] = "OBJECT"                # --region-object NAME: inside its box
    if args.slice:
        v["slice_axis"], v["slice_position"] = args.slice
    if (args.slice or v.get("plane_object")) and args.scale_by_value is None:
        v["scale_by_value"] = 0.0             # a slice's glyphs all one size: readable
    if v["legend"] and not v["render"]:
        raise table.SettingsError("--legend is drawn beside the picture: give --render FILE.png")
    if v["legend"] and v["engine"] != "CYCLES":
        raise table.SettingsError("--legend needs --engine CYCLES: Workbench draws every "
                                  "glyph in one colour, so a colour legend would not match "
                                  "the picture")
    if args.glyph_size is not None:
        v["glyph_size_auto"] = False          # --size is kept as given; otherwise auto
    if v["frames"]:
        parse_frames(v["frames"])             # refused here (exit 2), before any work
        v["animate"] = True
    from ptree_addon.farm import run as farm
    farm.check(args, v)                       # --points, --workers, --dask ... (exit 2)
    # the checks that need two settings (a count over the memory budget): exit 2, before any work
    table.check({k: x for k, x in v.items() if table.BY_NAME[k].kind != "datablock"})
    return v


def parse_frames(text: str) -> list:
    """``A-B[:STEP]`` (or one frame ``A``) as the list of frames, in order; several such parts
    separated by commas (``1-4,9,20-25``, as Flamenco's chunks are written; Blender's ``A..B``
    too) give each of their frames once, in order."""
    if "," in text or ".." in text:
        parts = [_frame_range(p, text) for p in text.replace("..", "-").split(",")]
        return sorted({f for part in parts for f in part})
    return _frame_range(text, text)


def _frame_range(part: str, text: str) -> list:
    body, _, step = part.strip().partition(":")
    a, dash, b = body.partition("-")
    try:
        lo = int(a)
        hi = int(b) if dash else lo
        st = int(step) if step else 1
    except ValueError:
        raise table.SettingsError(f"--frames takes A-B[:STEP] like 1-48 or 1-48:2 (or a "
                                  f"comma list like 1-4,9), got {text!r}") from None
    if hi < lo or st < 1:
        raise table.SettingsError(f"--frames {text!r}: the range must run forward (A <= B) "
                                  "with a step >= 1")
    return list(range(lo, hi + 1, st))


def frame_path(pattern: str, frame: int) -> str:
    """An output path for ``frame``, as Blender names frames: the last run of ``#`` becomes
    the zero-padded frame number; without one, four digits go before the extension."""
    import re
    runs = list(re.finditer(r"#+", pattern))
    if runs:
        r = runs[-1]
        return pattern[:r.start()] + f"{frame:0{len(r.group())}d}" + pattern[r.end():]
    stem, ext = os.path.splitext(pattern)
    return f"{stem}{frame:04d}{ext}"


def _argv(argv):
    if argv is not None:
        return list(argv)
    # inside Blender, our arguments follow "--"
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return sys.argv[1:]


def main(argv=None) -> int:
    """Exit codes as the module says; an expected failure (memory, disk, permissions, Blender
    refusing to save or render) is one line on stderr and exit 1, never a traceback."""
    from ptree_addon import failures
    from ptree_addon.core.errors import PTreeError
    try:
        return _main(argv)
    except PTreeError as e:
        print(f"ptree batch: error: {e}", file=sys.stderr)
    except failures.EXPECTED_BATCH as e:
        print(f"ptree batch: error: {failures.failure_text(e)}", file=sys.stderr)
    return EXIT_DATA


def _outputs_refusal(values) -> str:
    """Why --out or --render cannot be written (checked before any work), or ""."""
    from ptree_addon import failures
    frames = len(parse_frames(values["frames"])) if values["frames"] else 1
    w, h = values["resolution"]
    for opt, need in (("out", (values["count"] * 64 * frames) + (1 << 20)),
                      ("render", w * h * 4 + (1 << 16))):
        path = values[opt] if opt == "out" or not values["frames"] \
            else frame_path(values[opt], 0)
        why = failures.unwritable(path, f"--{opt}", need)
        if why:
            return why
    return ""


def _main(argv=None) -> int:
    p = parser()
    args = p.parse_args(_argv(argv))
    try:
        values = cli_values(args)
    except table.SettingsError as e:
        p.error(str(e))
    for path, what in ((args.volume, "volume"), (args.image, "image"), (args.stack, "stack")):
        if path is not None and not os.path.exists(path):
            print(f"ptree batch: error: {what} {path!r} does not exist", file=sys.stderr)
            return EXIT_DATA
    why = _outputs_refusal(values)
    if why:
        print(f"ptree batch: error: {why}", file=sys.stderr)
        return EXIT_DATA
    from ptree_addon.farm import run as farm
    if farm.wanted(values):       # frames to files: this process, a local pool or Dask
        return farm.run(args, values, parse_frames(values["frames"]))
    import bpy
    if not bpy.data.filepath:
        # no scene given: start from an empty one, not the startup file's cube and lamp
        bpy.ops.wm.read_factory_settings(use_empty=True)
    addon = _import_addon()
    from ptree_addon.core.errors import PTreeError
    if not hasattr(bpy.types.Scene, "ptree"):
        addon.register()
    from ptree_addon.blender import render, scatter
    scene = bpy.context.scene
    role = "SLICE" if args.slice or values.get("plane_object") else "SCATTER"
    try:
        _set_source(bpy, scene, args, values)
        for row in table.SETTINGS:            # --glyph-object NAME and the like
            if row.kind == "datablock" and isinstance(values[row.name], str):
                values[row.name] = scatter.datablock(row, values[row.name])
        frames = parse_frames(values["frames"]) if values["frames"] else None
        if frames:
            scene.frame_set(frames[0])
        obj, f = scatter.scatter(bpy.context, values, role)
    except PTreeError as e:
        print(f"ptree batch: error: {e}", file=sys.stderr)
        return EXIT_DATA
    print(f"ptree batch: {obj.name}: {scatter.summary(f)}")
    if frames:
        return _run_frames(bpy, scene, obj, values, frames)
    if values["render"]:
        try:
            path = render.workbench(bpy.context, obj, os.path.abspath(values["render"]),
                                    resolution=tuple(values["resolution"]),
                                    engine=values["engine"], view=values["view"],
                                    legend=values["legend"])
        except PTreeError as e:
            print(f"ptree batch: error: {e}", file=sys.stderr)
            return EXIT_DATA
        print(f"ptree batch: rendered {path}")
    if values["out"]:
        out = os.path.abspath(values["out"])
        p = scene.ptree
        if p.source == "STACK":      # keep the scene portable, like Blender's own paths
            try:
                p.stack_folder = bpy.path.relpath(p.stack_folder, start=os.path.dirname(out))
            except ValueError:       # another drive: stays absolute
                pass
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        print(f"ptree batch: saved {out}")
    return EXIT_OK


def _run_frames(bpy, scene, obj, values, frames) -> int:
    """Each frame: the handler gives the output that frame's glyphs; render it when asked;
    with --out, bake every frame into the saved .blend. A frame that fails gets no glyphs and
    is listed; the others go on; exit 1 if any failed."""
    from ptree_addon.core.errors import PTreeError
    from ptree_addon.blender import animation, render
    failed = {}
    for fr in frames:
        scene.frame_set(fr)                  # animation.on_frame_change runs here
        if obj.get(animation.ERROR_PROP):
            failed[fr] = obj[animation.ERROR_PROP]
            continue
        print(f"ptree batch: frame {fr}: {len(obj.data.vertices)} glyphs")
        if values["render"]:
            try:
                path = render.workbench(bpy.context, obj,
                                        os.path.abspath(frame_path(values["render"], fr)),
                                        resolution=tuple(values["resolution"]),
                                        engine=values["engine"], view=values["view"],
                                        legend=values["legend"])
            except PTreeError as e:
                failed[fr] = str(e)
                continue
            print(f"ptree batch: rendered {path}")
    if values["out"]:
        scene.frame_set(frames[0])
        bake = animation.Bake(bpy.context, obj, frames).run()
        failed.update({fr: why for fr, why in bake.failed.items() if fr not in failed})
        out = os.path.abspath(values["out"])
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        print(f"ptree batch: saved {out} ({len(bake.meshes)} baked frames)")
    for fr in sorted(failed):
        print(f"ptree batch: error: frame {fr}: {failed[fr]}", file=sys.stderr)
    if failed:
        print(f"ptree batch: error: {len(failed)} of {len(frames)} frames failed: "
              f"{sorted(failed)}", file=sys.stderr)
        return EXIT_DATA
    return EXIT_OK


def _sequence(bpy, vol, path: str) -> None:
    """Make ``vol`` read the numbered sequence ``path`` belongs to, as Blender's own import
    does: frame 1 reads the first file, as many frames as there are files."""
    from ptree_addon.blender.sources import SourceError
    import re
    d, base = os.path.split(path)
    stem, ext = os.path.splitext(base)
    m = re.search(r"(\d+)$", stem)
    if not m:
        raise SourceError(f"--sequence needs a numbered file such as fluid_data_0001.vdb, got "
                          f"{base!r}")
    prefix = stem[:m.start()]
    numbers = sorted(int(mm.group(1)) for name in os.listdir(d or ".")
                     for mm in [re.fullmatch(re.escape(prefix) + r"(\d+)" + re.escape(ext),
                                             name)] if mm)
    vol.is_sequence = True
    vol.frame_start = 1
    vol.frame_offset = numbers[0] - 1
    vol.frame_duration = numbers[-1] - numbers[0] + 1


def _volume_format(path: str) -> str:
    """The format of a --volume file, from its content (io.formats.detect); says which it
    read. A folder of image slices belongs to --stack."""
    from ptree_addon.blender.sources import SourceError
    from ptree_addon.io import formats
    fmt = formats.detect(path)
    if fmt == "stack":
        raise SourceError(f"{path!r} is a folder of image slices: give it as --stack FOLDER")
    if fmt != "vdb":
        print(f"ptree batch: {path}: {formats.describe(formats.inspect(path, fmt))}")
    return fmt


def _set_source(bpy, scene, args, v) -> None:
    """Point the settings ``v`` at the requested source (adding a volume object for a file)."""
    from ptree_addon.blender.sources import SourceError
    if args.volume and _volume_format(args.volume) != "vdb":
        v["source"] = "FILE"                 # read by io.formats, placed by the file's affine
        v["file_path"] = os.path.abspath(args.volume)
        return
    if args.volume or args.object:
        v["source"] = "VOLUME"
        if args.volume:
            path = os.path.abspath(args.volume)
            name = os.path.splitext(os.path.basename(path))[0]
            vol = bpy.data.volumes.new(name)
            vol.filepath = path
            if v["sequence"]:
                _sequence(bpy, vol, path)
            obj = bpy.data.objects.new(name, vol)
            scene.collection.objects.link(obj)
        else:
            obj = bpy.data.objects.get(args.object)
            if obj is None or obj.type != 'VOLUME':
                names = [o.name for o in bpy.data.objects if o.type == 'VOLUME']
                raise SourceError(f"no volume object {args.object!r} in the scene "
                                  f"(volume objects: {names or 'none'})")
        for o in scene.objects:
            o.select_set(False)
        bpy.context.view_layer.objects.active = obj
        obj.select_set(True)
        bpy.context.view_layer.update()
        return
    if args.image:
        v["source"] = "IMAGE"
        try:
            img = bpy.data.images.load(os.path.abspath(args.image), check_existing=True)
        except RuntimeError as e:
            raise SourceError(f"cannot read image {args.image!r}: {e}") from None
        v["image"] = img
        return
    v["source"] = "STACK"
    v["stack_folder"] = os.path.abspath(args.stack)


if __name__ == "__main__":
    try:
        code = main()
    except SystemExit as e:          # argparse's exit 2, passed on as it is
        code = e.code if isinstance(e.code, int) else EXIT_ARGS
    sys.stdout.flush()
    sys.stderr.flush()
    # everything is written by now; os._exit gives Blender (which would otherwise carry on and
    # exit 0) our code, and skips a teardown the bpy wheel can hang in after a render
    os._exit(code)
