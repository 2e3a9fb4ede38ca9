"""The batch's source: the settings pointed at the file, image, folder or object the command
line names (a volume object added for a file, a numbered sequence for a ``####`` pattern).
Used by the batch and by each farm worker's scene (``farm.frames``)."""
import os
import re

from ..settings import table


def is_pattern(path: str) -> bool:
    """Whether a --volume path names a sequence by a run of ``#`` in its file name."""
    return "#" in os.path.basename(os.fspath(path))


def pattern_files(pattern: str) -> dict:
    """The files of a ``####`` sequence, frame number -> path: as Blender names frames, the run
    of ``#`` is the frame number zero-padded to that many digits (more digits where the number
    needs them), just before the extension (where Blender's volume sequences keep it). Refused
    (a ``SettingsError``, a ValueError) for a pattern Blender could not read as a sequence or
    one that matches no file."""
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
    from ..blender.read.sources import SourceError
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
    from ..io import formats
    fmt = formats.detect(path)
    if fmt != "vdb":
        print(f"ptree batch: {path}: {formats.describe(formats.inspect(path, fmt))}")
    return fmt


def set_source(bpy, scene, args, v) -> None:
    """Point the settings ``v`` at the requested source (adding a volume object for a file)."""
    from ..blender.read.sources import SourceError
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
            from ..blender.read.fluid_domain import is_volume_source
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
