"""The batch's command line, generated from the settings table: every table row with CLI
options becomes an option (its type, choices, limits and help from the row), plus the few that
are the CLI's own (--volume/--object/--image/--stack, --slice AXIS=POS, --clamp LOW HIGH).
A value beyond its row's limit exits 2 with the limit; nothing is clamped."""
import argparse
import math
import os
import re
import sys

from . import rules, table

EXIT_OK, EXIT_DATA, EXIT_ARGS = 0, 1, 2
DESCRIPTION = "Headless scatter: the same pipeline as the panel, from the command line."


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
    p = _Parser(prog="ptree batch", description=DESCRIPTION)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--volume", metavar="FILE", help="a volume file, its format read from its "
                     "content: OpenVDB .vdb, MRC/CCP4 .map/.mrc, NIfTI .nii/.nii.gz, TIFF/OME-TIFF, "
                     "DICOM (a file of the series, or its folder), VTK .vti; a VDB sequence as "
                     "cache/fluid_data_####.vdb (# = the frame number, padded) or one of its "
                     "files with --sequence")
    src.add_argument("--object", metavar="NAME", help="a volume object or a baked smoke domain "
                     "(its OpenVDB cache) in the opened scene")
    src.add_argument("--image", metavar="FILE", help="an image file: 2D importance")
    src.add_argument("--stack", metavar="FOLDER", help="a folder of image slices: 3D volume")
    # every other option is a row of the settings table (ptree_addon/settings/table.py)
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
    """The table settings the command line gave (others keep the table's defaults), checked
    together (``check_values``). The batch adds the farm's checks between the two
    (``app.batch.cli_values``)."""
    return check_values(given_values(args))


class Given(dict):
    """The settings a command line gave (name -> value, the table's defaults for the rest),
    with what the rules need to word a refusal for it: the names given explicitly, the role
    (a slice or the volume scatter) and the flag that asked for the slice."""
    given: frozenset = frozenset()
    role: str = "SCATTER"
    cut: str = "--slice"

    def flag(self, setting: str) -> str:
        """How this command line writes ``setting`` (a rule's refusal names it so)."""
        if setting == "slice":
            return self.cut
        row = table.BY_NAME.get(setting)
        return row.options[0] if row is not None and row.options else setting


def given_values(args) -> Given:
    """The table settings the command line gave, each checked alone, and what they imply
    (``rules.implied``: --size turns Auto size off, --region-object alone means its box)."""
    v, given = table.defaults(), set()
    for row in table.SETTINGS:
        value = getattr(args, row.name, None) if row.options else None
        if value is not None:
            given.add(row.name)
            v[row.name] = tuple(row.check(value)) if row.kind == "vector" else value
    if args.clamp is not None:
        v.update(use_clamp=True, clamp_low=args.clamp[0], clamp_high=args.clamp[1])
    if args.slice:
        v["slice_axis"], v["slice_position"] = args.slice
    out = Given(rules.implied(v, given))
    out.given = frozenset(given)
    if args.slice or v.get("plane_object"):
        out.role, out.cut = "SLICE", "--slice" if args.slice else "--plane-object"
        if args.scale_by_value is None:
            out["scale_by_value"] = 0.0       # the batch's slice: its glyphs all one size
    if out["frames"]:
        parse_frames(out["frames"])           # refused here (exit 2), before any work
        out["animate"] = True
    return out


def check_values(v: Given) -> Given:
    """The rules that combine settings (a region on a slice, a count over the memory budget),
    refused in the command line's own words: exit 2, before any work."""
    table.check({k: x for k, x in v.items() if table.BY_NAME[k].kind != "datablock"},
                role=v.role, given=v.given, name=v.flag)
    return v


# a setting as a refusal names it for scripts: name='A' (or name='A' or 'B')
_SCRIPT_FORM = re.compile(r"\b([a-z_]+)=('[^']*'(?: or '[^']*')*)")


def cli_text(e) -> str:
    """An error's message with every setting it names in the script form (``negatives='ABS'
    or 'CLIP'``) written as the CLI's flag (``--negatives ABS or CLIP``), from the table."""
    def flag(m):
        row = table.BY_NAME.get(m.group(1))
        if row is None or not row.options:
            return m.group(0)
        return f"{row.options[0]} {m.group(2).replace(chr(39), '')}"
    return _SCRIPT_FORM.sub(flag, str(e))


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
