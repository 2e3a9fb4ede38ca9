"""Headless scatter: the same pipeline as the panel, from the command line.

    blender -b [scene.blend] -P ptree_addon/batch.py -- --volume smoke.vdb --count 20000 \\
        --out out.blend --render out.png
    python -m ptree_addon.batch --object Smoke --slice Z=0.4 --out out.blend    # bpy wheel

Sources: ``--volume FILE.vdb`` (adds a volume object for it), ``--object NAME`` (a volume object
of the opened scene), ``--image FILE`` (a 2D importance on the image plane), ``--stack FOLDER``
(a folder of slices as a volume). Exit codes: 0 success, 2 bad arguments, 1 data errors (the
message on stderr).
"""
import argparse
import os
import sys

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


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {v}")
    return v


def parser():
    p = _Parser(prog="ptree batch", description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--volume", metavar="FILE.vdb", help="an OpenVDB file")
    src.add_argument("--object", metavar="NAME", help="a volume object in the opened scene")
    src.add_argument("--image", metavar="FILE", help="an image file: 2D importance")
    src.add_argument("--stack", metavar="FOLDER", help="a folder of image slices: 3D volume")
    p.add_argument("--grid", default="density", help="float grid (default: density)")
    p.add_argument("--vector-grid", default="velocity", help="vec3 grid for --orient VECTOR")
    p.add_argument("--count", type=_positive_int, default=5000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pattern", choices=("sobol", "jitter", "random"), default="sobol")
    p.add_argument("--order", type=int, choices=(0, 1, 2), default=0,
                   help="smoothing: 0 voxels, 1 linear, 2 quadratic B-spline")
    p.add_argument("--importance", choices=("VALUE", "ISOSURFACE", "GRADIENT"),
                   type=str.upper, default="VALUE")
    p.add_argument("--iso-value", type=float, default=0.5)
    p.add_argument("--iso-width", type=float, default=0.1)
    p.add_argument("--gamma", type=float, default=1.0)
    p.add_argument("--negatives", choices=("CLIP", "ABS", "ERROR"), type=str.upper,
                   default="CLIP")
    p.add_argument("--tolerance", type=float, default=0.0)
    p.add_argument("--downsample", type=_positive_int, default=1)
    p.add_argument("--orient", choices=("GRADIENT", "VECTOR", "NONE"), type=str.upper,
                   default="GRADIENT")
    p.add_argument("--scale-by", choices=("VALUE", "IMPORTANCE", "MAGNITUDE"), type=str.upper,
                   default="VALUE")
    p.add_argument("--glyph", choices=("ARROW", "CONE", "ELLIPSOID", "CUBE"), type=str.upper,
                   default="ARROW")
    p.add_argument("--size", type=float, default=None, help="glyph size in world units "
                   "(default: 1/60 of the source's largest extent)")
    p.add_argument("--scale-by-value", type=float, default=1.0)
    p.add_argument("--channel", choices=("LUMINANCE", "R", "G", "B", "A"), type=str.upper,
                   default="LUMINANCE")
    p.add_argument("--invert", action="store_true", help="image: glyphs where it is dark")
    p.add_argument("--voxel-size", type=float, nargs=3, default=(1.0, 1.0, 1.0),
                   metavar=("X", "Y", "Z"), help="slice stack voxel size")
    p.add_argument("--top-down", action="store_true",
                   help="slice stack: the first slice is the top of the volume")
    p.add_argument("--slice", type=_slice_arg, metavar="AXIS=POS",
                   help="a glyph slice by unification instead of the whole volume")
    p.add_argument("--slab", type=float, default=0.0, help="slice thickness (fraction)")
    p.add_argument("--out", metavar="OUT.blend", help="save the scene here")
    p.add_argument("--render", metavar="OUT.png", help="render a Workbench picture here")
    p.add_argument("--engine", choices=("WORKBENCH", "CYCLES"), type=str.upper,
                   default="WORKBENCH", help="Cycles colours glyphs by value")
    p.add_argument("--view", choices=("ISO", "FRONT", "BACK", "SIDE", "LEFT", "TOP"),
                   type=str.upper, default="ISO", help="camera direction for --render")
    p.add_argument("--resolution", type=int, nargs=2, default=(960, 720), metavar=("W", "H"))
    return p


def _argv(argv):
    if argv is not None:
        return list(argv)
    # inside Blender, our arguments follow "--"
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return sys.argv[1:]


def _import_addon():
    try:
        import ptree_addon
    except ImportError:
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        import ptree_addon
    return ptree_addon


def main(argv=None) -> int:
    args = parser().parse_args(_argv(argv))
    for path, what in ((args.volume, "volume"), (args.image, "image"), (args.stack, "stack")):
        if path is not None and not os.path.exists(path):
            print(f"ptree batch: error: {what} {path!r} does not exist", file=sys.stderr)
            return EXIT_DATA
    import bpy
    if not bpy.data.filepath:
        # no scene given: start from an empty one, not the startup file's cube and lamp
        bpy.ops.wm.read_factory_settings(use_empty=True)
    addon = _import_addon()
    from ptree_addon.core.errors import PTreeError
    if not hasattr(bpy.types.Scene, "ptree"):
        addon.register()
    from ptree_addon.blender import operators, render
    scene = bpy.context.scene
    p = scene.ptree
    try:
        extent = _set_source(bpy, scene, args)
        for name, value in (("grid", args.grid), ("vector_grid", args.vector_grid),
                            ("count", args.count), ("seed", args.seed),
                            ("pattern", args.pattern), ("importance", args.importance),
                            ("iso_value", args.iso_value), ("iso_width", args.iso_width),
                            ("gamma", args.gamma), ("negatives", args.negatives),
                            ("tolerance", args.tolerance), ("downsample", args.downsample),
                            ("orient", args.orient), ("scale_by", args.scale_by),
                            ("glyph", args.glyph), ("scale_by_value", args.scale_by_value),
                            ("order", str(args.order))):
            setattr(p, name, value)
        if args.size is not None:
            p.glyph_size = args.size
        if args.slice:
            p.slice_live = False
            p.slice_axis, p.slice_position = args.slice
            p.slab = args.slab
            obj, f = operators.run(bpy.context, p, "SLICE", slice_settings=dict(
                slice_axis=args.slice[0], slice_position=args.slice[1], slab=args.slab))
        else:
            obj, f = operators.run(bpy.context, p, "SCATTER")
    except PTreeError as e:
        print(f"ptree batch: error: {e}", file=sys.stderr)
        return EXIT_DATA
    except (TypeError, ValueError) as e:    # a setting Blender itself refused
        print(f"ptree batch: error: {e}", file=sys.stderr)
        return EXIT_ARGS
    if args.size is None:
        from ptree_addon.blender import nodes
        p.glyph_size = _auto_size(obj, extent)
        nodes.attach_modifier(obj, size=p.glyph_size)
    print(f"ptree batch: {obj.name}: {operators.summary(f)}")
    if args.render:
        try:
            path = render.workbench(bpy.context, obj, os.path.abspath(args.render),
                                    resolution=tuple(args.resolution), engine=args.engine,
                                    view=args.view)
        except PTreeError as e:
            print(f"ptree batch: error: {e}", file=sys.stderr)
            return EXIT_DATA
        print(f"ptree batch: rendered {path}")
    if args.out:
        out = os.path.abspath(args.out)
        if p.source == "STACK":      # keep the scene portable, like Blender's own paths
            try:
                p.stack_folder = bpy.path.relpath(p.stack_folder, start=os.path.dirname(out))
            except ValueError:       # another drive: stays absolute
                pass
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        print(f"ptree batch: saved {out}")
    return EXIT_OK


def _auto_size(obj, extent) -> float:
    """A glyph size that reads at any scale: about the mean spacing of the glyphs over the box
    they fill (cube root of volume per glyph; square root of area on a plane)."""
    import numpy as np
    n = len(obj.data.vertices)
    co = np.empty(3 * n, np.float32)
    obj.data.vertices.foreach_get("co", co)
    span = np.ptp(co.reshape(-1, 3), axis=0).astype(np.float64) if n else np.zeros(3)
    span = span[span > 1e-6 * max(span.max(), 1e-30)]
    if n < 2 or span.size == 0:
        return max(extent / 60.0, 1e-6)
    return float(1.5 * (np.prod(span) / n) ** (1.0 / span.size))


def _set_source(bpy, scene, args) -> float:
    """Point the scene settings at the requested source; returns its largest world extent."""
    from ptree_addon.blender.sources import SourceError
    import numpy as np
    p = scene.ptree
    if args.volume or args.object:
        p.source = "VOLUME"
        if args.volume:
            path = os.path.abspath(args.volume)
            name = os.path.splitext(os.path.basename(path))[0]
            vol = bpy.data.volumes.new(name)
            vol.filepath = path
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
        corners = np.array([obj.matrix_world @ __import__("mathutils").Vector(c)
                            for c in obj.bound_box])
        return float(np.ptp(corners, axis=0).max()) or 1.0
    if args.image:
        p.source = "IMAGE"
        try:
            img = bpy.data.images.load(os.path.abspath(args.image), check_existing=True)
        except RuntimeError as e:
            raise SourceError(f"cannot read image {args.image!r}: {e}") from None
        p.image = img
        p.channel = args.channel
        p.invert = args.invert
        w, h = img.size
        return 2.0 * max(w / max(h, 1), 1.0)
    p.source = "STACK"
    p.stack_folder = os.path.abspath(args.stack)
    p.channel = args.channel
    p.voxel_size = args.voxel_size
    p.top_down = args.top_down
    return 256.0 * max(args.voxel_size)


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
