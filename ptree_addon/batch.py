"""Headless scatter: the same pipeline as the panel, from the command line.

    blender -b [scene.blend] -P ptree_addon/batch.py -- --volume smoke.vdb --count 20000 \\
        --out out.blend --render out.png
    python -m ptree_addon.batch --object Smoke --slice Z=0.4 --out out.blend    # bpy wheel

Sources: ``--volume FILE`` (a .vdb adds a volume object for it; with ``--sequence`` or a
``####`` pattern, ``--volume cache/fluid_data_####.vdb``, the numbered sequence it belongs to;
an MRC/CCP4 map, NIfTI, TIFF stack, DICOM series (a file of it or its folder) or VTK .vti is
read by its content, the File source), ``--object NAME`` (a volume object
of the opened scene), ``--image FILE`` (a 2D importance on the image plane), ``--stack FOLDER``
(a folder of slices as a volume). Exit codes: 0 success, 2 bad arguments, 1 data errors (the
message on stderr).
"""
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
# the command line itself, generated from the settings table (re-exported: batch.parser(), ...)
from ptree_addon.cli import (EXIT_ARGS, EXIT_DATA, EXIT_OK, cli_text,  # noqa: E402,F401
                             cli_values, frame_path, parse_frames, parser)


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
        print(f"ptree batch: error: {cli_text(e)}", file=sys.stderr)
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
        if what == "volume" and path is not None and is_pattern(path):
            try:
                pattern_files(path)          # at least one frame's file, or why not
            except table.SettingsError as e:
                print(f"ptree batch: error: {e}", file=sys.stderr)
                return EXIT_DATA
            continue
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
    from ptree_addon.blender import figures, scatter
    scene = bpy.context.scene
    role = "SLICE" if args.slice or values.get("plane_object") else "SCATTER"
    try:
        set_source(bpy, scene, args, values)
        for row in table.SETTINGS:            # --glyph-object NAME and the like
            if row.kind == "datablock" and isinstance(values[row.name], str):
                values[row.name] = scatter.datablock(row, values[row.name])
        frames = parse_frames(values["frames"]) if values["frames"] else None
        if frames:
            scene.frame_set(frames[0])
        obj, f = scatter.scatter(bpy.context, values, role)
    except PTreeError as e:
        print(f"ptree batch: error: {cli_text(e)}", file=sys.stderr)
        return EXIT_DATA
    print(f"ptree batch: {obj.name}: {figures.summary(f)}")
    if frames:
        return _run_frames(bpy, scene, obj, values, frames)
    return _render_and_save(bpy, scene, obj, values)


def _render_and_save(bpy, scene, obj, values) -> int:
    """The one frame's --render picture and --out .blend, in that order."""
    from ptree_addon.blender import render
    from ptree_addon.core.errors import PTreeError
    if values["render"]:
        try:
            path = render.workbench(bpy.context, obj, os.path.abspath(values["render"]),
                                    resolution=tuple(values["resolution"]),
                                    engine=values["engine"], view=values["view"],
                                    legend=values["legend"])
        except PTreeError as e:
            print(f"ptree batch: error: {cli_text(e)}", file=sys.stderr)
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
        _relative_volumes(bpy, out)
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        print(f"ptree batch: saved {out}")
    return EXIT_OK


def _relative_volumes(bpy, out: str) -> None:
    """An added volume's .vdb (written beside --out) stored relative to it, like the stack."""
    from ptree_addon.blender import data_volume
    for o in bpy.data.objects:
        if o.get(data_volume.VOLUME_PROP) and o.type == 'VOLUME':
            try:
                o.data.filepath = bpy.path.relpath(o.data.filepath, start=os.path.dirname(out))
            except ValueError:      # another drive: stays absolute
                pass


def _run_frames(bpy, scene, obj, values, frames) -> int:
    """Each frame: its glyphs, rendered when asked. With --out (or a scene that renders with
    motion blur, which needs the velocities) the frames are baked first, each sampled once, its
    velocity from the asked neighbours only, and the renders then swap the baked meshes in;
    otherwise the frame handler gives each frame its glyphs. A frame that fails gets no glyphs
    and is listed; the others go on; exit 1 if any failed."""
    from ptree_addon.core.errors import PTreeError
    from ptree_addon.blender import animation, render
    failed = {}
    bake = None
    if values["out"] or scene.render.use_motion_blur:
        bake = animation.Bake(bpy.context, obj, frames).run()
        failed.update(bake.failed)
    for fr in frames:
        scene.frame_set(fr)                  # animation.on_frame_change runs here
        if fr in failed:
            continue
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
        out = os.path.abspath(values["out"])
        _relative_volumes(bpy, out)
        bpy.ops.wm.save_as_mainfile(filepath=out, check_existing=False)
        print(f"ptree batch: saved {out} ({len(bake.meshes)} baked frames)")
    for fr in sorted(failed):
        print(f"ptree batch: error: frame {fr}: {failed[fr]}", file=sys.stderr)
    if failed:
        print(f"ptree batch: error: {len(failed)} of {len(frames)} frames failed: "
              f"{sorted(failed)}", file=sys.stderr)
        return EXIT_DATA
    return EXIT_OK


def is_pattern(path: str) -> bool:
    """Whether a --volume path names a sequence by a run of ``#`` in its file name."""
    return "#" in os.path.basename(os.fspath(path))


def pattern_files(pattern: str) -> dict:
    """The files of a ``####`` sequence, frame number -> path: as Blender names frames, the run
    of ``#`` is the frame number zero-padded to that many digits (more digits where the number
    needs them), just before the extension (where Blender's volume sequences keep it). Refused
    (a ``SettingsError``, a ValueError) for a pattern Blender could not read as a sequence or
    one that matches no file."""
    import re
    pattern = os.fspath(pattern)
    d, base = os.path.split(pattern)
    runs = list(re.finditer(r"#+", base))
    stem, ext = os.path.splitext(base)
    if len(runs) != 1 or runs[0].end() != len(stem):
        raise table.SettingsError(
            f"--volume {pattern!r}: a sequence pattern has one run of # just before the "
            "extension (the frame number, as Blender numbers a sequence's files), e.g. "
            "cache/data/fluid_data_####.vdb")
    r = runs[0]
    width = r.end() - r.start()
    want = re.compile(re.escape(base[:r.start()]) + r"(-?\d{%d,})" % width + re.escape(ext)
                      + r"$")
    try:
        names = os.listdir(d or ".")
    except OSError as e:
        raise table.SettingsError(f"--volume {pattern!r}: cannot list the folder {d or '.'!r}: "
                                  f"{e.strerror or e}") from None
    found = {int(m.group(1)): os.path.join(d, name) for name in names
             for m in [want.match(name)] if m}
    if not found:
        raise table.SettingsError(
            f"--volume {pattern!r}: no frame file matches it (looked for "
            f"{base[:r.start()]}{'0' * (width - 1)}1{ext} and the like in {d or '.'!r})")
    return dict(sorted(found.items()))


def _pattern_sequence(vol, pattern: str) -> str:
    """Make ``vol`` read the ``####`` sequence ``pattern``: scene frame f reads the file
    numbered f (start 1, offset 0, as long as the last file's number). The first file's path."""
    found = pattern_files(pattern)
    first = next(iter(found.values()))
    vol.filepath = first
    vol.is_sequence = True
    vol.frame_start = 1
    vol.frame_offset = 0
    vol.frame_duration = max(max(found), 1)
    return first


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
    read. A folder of image slices is read as --stack reads it (its --voxel-size applies)."""
    from ptree_addon.io import formats
    fmt = formats.detect(path)
    if fmt != "vdb":
        print(f"ptree batch: {path}: {formats.describe(formats.inspect(path, fmt))}")
    return fmt


def set_source(bpy, scene, args, v) -> None:
    """Point the settings ``v`` at the requested source (adding a volume object for a file)."""
    from ptree_addon.blender.sources import SourceError
    pattern = args.volume if args.volume and is_pattern(args.volume) else None
    if pattern:
        first = next(iter(pattern_files(pattern).values()))
        if _volume_format(first) != "vdb":
            raise SourceError(f"--volume {pattern!r}: a #### pattern names a VDB sequence; "
                              f"{first!r} is not a .vdb file")
    elif args.volume and _volume_format(args.volume) != "vdb":
        v["source"] = "FILE"                 # read by io.formats, placed by the file's affine
        v["file_path"] = os.path.abspath(args.volume)
        return
    if args.volume or args.object:
        v["source"] = "VOLUME"
        if args.volume:
            path = os.path.abspath(args.volume)
            name = os.path.splitext(os.path.basename(path))[0]
            if pattern:                           # fluid_data_####.vdb -> fluid_data
                name = name.rstrip("#_-.") or "volume"
            vol = bpy.data.volumes.new(name)
            if pattern:
                _pattern_sequence(vol, path)
            else:
                vol.filepath = path
                if v["sequence"]:
                    _sequence(bpy, vol, path)
            obj = bpy.data.objects.new(name, vol)
            scene.collection.objects.link(obj)
        else:
            from ptree_addon.blender.fluid_domain import is_volume_source
            obj = bpy.data.objects.get(args.object)
            if not is_volume_source(obj):
                names = [o.name for o in bpy.data.objects if is_volume_source(o)]
                raise SourceError(f"no volume object or smoke domain {args.object!r} in the "
                                  f"scene (there are: {names or 'none'})")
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
