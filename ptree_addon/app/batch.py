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
    except ImportError:      # run as a script (blender -P ptree_addon/app/batch.py)
        here = os.path.dirname(os.path.abspath(__file__))
        sys.path.insert(0, os.path.dirname(os.path.dirname(here)))
        import ptree_addon
    return ptree_addon


_import_addon()
from ptree_addon.settings import table  # noqa: E402
# the command line itself, generated from the settings table (re-exported: batch.parser(), ...)
from ptree_addon.settings import cli  # noqa: E402
from ptree_addon.settings.cli import (EXIT_ARGS, EXIT_DATA, EXIT_OK, cli_text,  # noqa: E402,F401
                                      frame_path, parse_frames, parser)
from ptree_addon.app.scene_source import is_pattern, pattern_files, set_source  # noqa: E402,F401


def cli_values(args) -> dict:
    """The settings the command line gave, checked alone, then the farm's options (--points,
    --workers, --dask: exit 2), then the checks that need two settings."""
    from ptree_addon.app.farm import run as farm
    v = cli.given_values(args)
    farm.check(args, v)
    return cli.check_values(v)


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
    from ptree_addon.io import failures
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
    from ptree_addon.io import failures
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
    why = _usd_refusal(values)
    if why:                     # a bad --usd is a bad argument: exit 2, nothing done
        print(f"ptree batch: error: {why}", file=sys.stderr)
        return EXIT_ARGS
    from ptree_addon.app.farm import run as farm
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
    from ptree_addon.blender.service import figures, scatter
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


def _usd_refusal(values) -> str:
    """Why --usd cannot be written (the path, or no pxr in this Blender), or ""."""
    if not values.get("usd"):
        return ""
    from ptree_addon.io import usd
    frames = len(parse_frames(values["frames"])) if values["frames"] else 1
    why = usd.refusal(values["usd"], "--usd", usd.need_bytes(values["count"], frames,
                                                             values["usd"]))
    if why:
        return why
    import bpy  # noqa: F401  (the wheels expose their bundled pxr once bpy is loaded)
    try:
        usd.import_pxr()
    except usd.UsdError as e:
        return f"--usd: {e}"
    return ""


def _write_usd(bpy, values) -> int:
    """The scene's glyph outputs to --usd (an animation: its baked frames as time samples)."""
    from ptree_addon.blender.time import usd_export
    from ptree_addon.core.errors import PTreeError
    try:
        f = usd_export.export(bpy.context, os.path.abspath(values["usd"]))
    except PTreeError as e:
        print(f"ptree batch: error: {cli_text(e)}", file=sys.stderr)
        return EXIT_DATA
    samples = max(f["samples"].values(), default=0)
    print(f"ptree batch: wrote {f['path']} ({f['instancers']} point instancer(s), "
          f"{samples} time samples, {f['prims']} prims, {f['size']})")
    return EXIT_OK


def _render_and_save(bpy, scene, obj, values) -> int:
    """The one frame's --render picture and --out .blend, in that order."""
    from ptree_addon.blender.service import render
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
    if values["usd"] and _write_usd(bpy, values) != EXIT_OK:
        return EXIT_DATA
    if values["out"]:
        out = os.path.abspath(values["out"])
        p = scene.ptree
        if table.BY_NAME["stack_folder"].for_source(p.source):   # portable, like Blender's paths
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
    from ptree_addon.blender.service import data_volume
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
    from ptree_addon.blender.time import animation
    from ptree_addon.blender.service import render
    failed = {}
    bake = None
    if values["out"] or values["usd"] or scene.render.use_motion_blur:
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
    if values["usd"] and _write_usd(bpy, values) != EXIT_OK:
        return EXIT_DATA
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


def run_as_script() -> None:
    """``main`` as a process: its exit code, and no teardown after it."""
    try:
        code = main()
    except SystemExit as e:          # argparse's exit 2, passed on as it is
        code = e.code if isinstance(e.code, int) else EXIT_ARGS
    sys.stdout.flush()
    sys.stderr.flush()
    # everything is written by now; os._exit gives Blender (which would otherwise carry on and
    # exit 0) our code, and skips a teardown the bpy wheel can hang in after a render
    os._exit(code)


if __name__ == "__main__":
    run_as_script()
