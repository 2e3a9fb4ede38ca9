"""Expected failures outside the settings, as the one line a user sees (never a traceback): out
of memory, disk full, permissions, Blender refusing to save or render; and output paths checked
for writability before any work. Pure Python."""
from __future__ import annotations

import errno
import os
import shutil
import tempfile

from .memory import SETTING, size_text

#: what the batch CLI and the operators turn into one line (RuntimeError: Blender's operators)
EXPECTED = (MemoryError, OSError)
EXPECTED_BATCH = EXPECTED + (RuntimeError,)

_REASONS = {errno.ENOSPC: "the disk is full", errno.EACCES: "permission denied",
            errno.EPERM: "permission denied", errno.EROFS: "the disk is read-only"}


def failure_text(e: BaseException, doing: str = "") -> str:
    """``e`` as one line with the way out; ``doing`` says what was under way."""
    what = f"{doing}: " if doing else ""
    if isinstance(e, MemoryError):
        detail = f" ({e})" if str(e) else ""
        return (f"{what}out of memory{detail}: lower the count or set Downsample; a smaller "
                f"memory budget ({SETTING}) refuses such requests before the work")
    if isinstance(e, OSError):
        reason = _REASONS.get(e.errno, e.strerror or str(e))
        where = f" ({e.filename})" if e.filename else ""
        return f"{what}{reason}{where}"
    text = " ".join(str(e).split())
    return what + (text[len("Error: "):] if text.startswith("Error: ") else text)


def unwritable(path: str, option: str, need: int = 0) -> str:
    """Why ``path`` (given as ``option``) cannot be written, or "" when it can: the folder must
    exist and take a new file, an existing file must be a regular one (never a device or a fifo:
    saving renames over it) and writable, and the disk must have
    ``need`` bytes free. Checked by creating (and removing) a file beside it."""
    if not path:
        return ""
    full = os.path.abspath(path)
    folder = os.path.dirname(full)
    if os.path.isdir(full):
        return f"{option} {path!r} is a folder; give a file name"
    if os.path.exists(full) and not os.path.isfile(full):
        return (f"{option} {path!r} exists and is not a regular file (a device, a fifo or a "
                "socket); give the name of a new or an ordinary file")
    if not os.path.isdir(folder):
        return f"{option} {path!r}: the folder {folder!r} does not exist; create it first"
    if os.path.exists(full) and not os.access(full, os.W_OK):
        return f"{option} {path!r}: the file exists and is not writable (permission denied)"
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".ptree_write_check_")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        reason = _REASONS.get(e.errno, e.strerror or str(e))
        return f"{option} {path!r}: cannot write in {folder!r}: {reason}"
    free = shutil.disk_usage(folder).free
    if need and free < need:
        return (f"{option} {path!r}: the disk has {size_text(free)} free, the file needs about "
                f"{size_text(need)}")
    return ""
