"""The add-on in a real Blender binary (Debian's 5.2, Python 3.14, numpy 2): the packaged
extension installed and used, and the batch CLI as `blender -b -P batch.py`. These skip, with
the reason, where ../shared/tools/real-blender is absent or not set up."""
import os
import shutil
import subprocess
import sys

import pytest

from tests.blender.pictures import glyph_mask, png_rgb

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
_CANDIDATES = [os.environ.get("REAL_BLENDER_TOOL", ""),
               os.path.join(ROOT, "..", "shared", "tools", "real-blender"),
               "/work/shared/tools/real-blender"]
TOOL = next((c for c in _CANDIDATES if c and os.path.exists(c)), _CANDIDATES[1])
_TREE = []


def tree() -> str:
    """A copy of the add-on, the tests and the examples under /tmp, made once per test process
    and removed at its exit: the directory every real-Blender run starts in and takes its scripts
    from. The tool bind-mounts the current directory into its chroot once and keeps that mount;
    a clone deleted and made again at the same path (as CI does) then shows the chroot an empty,
    deleted directory ("Could not get the current working directory", no script found). /tmp is
    mounted whole, so a fresh directory under it is always seen."""
    if not _TREE:
        import atexit
        import tempfile
        d = tempfile.mkdtemp(prefix="ptree-real-blender-", dir="/tmp")
        atexit.register(shutil.rmtree, d, True)
        skip = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
        for sub in ("ptree_addon", "tests", "blend_examples"):
            shutil.copytree(os.path.join(ROOT, sub), os.path.join(d, sub), ignore=skip)
        _TREE.append(d)
    return _TREE[0]


def _available():
    if not os.path.exists(TOOL):
        return f"no real-blender tool at {TOOL}"
    try:
        r = subprocess.run([TOOL, "blender", "--version"], cwd="/tmp", capture_output=True,
                           text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"real-blender did not run: {e}"
    if r.returncode != 0 or "Blender" not in r.stdout:
        return "real-blender is not set up (run `real-blender setup` as root)"
    return ""


def _reason():
    # they test the real binary, not this Python's bpy: run them once, from the newest wheel
    try:
        import bpy
        if bpy.app.version < (5, 0, 0):
            return "real-Blender tests run once, in the bpy 5.0 environment"
    except ImportError:
        return "needs a bpy wheel to write the test volumes"
    return _available()


REASON = _reason()
pytestmark = pytest.mark.skipif(bool(REASON), reason=REASON or "available")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _reserve_display():
    """A display number that no X server holds (no /tmp/.X<N>-lock, no /tmp/.X11-unix/X<N>) and
    no other run of these tests holds: each run takes an exclusive lock (flock) on
    /tmp/ptree-test-display-<N>, released when the run closes it or ends in any way, so there is
    nothing stale to clean up. Returns (N, the open lock file)."""
    import fcntl
    for n in range(100, 200):
        if os.path.exists(f"/tmp/.X{n}-lock") or os.path.exists(f"/tmp/.X11-unix/X{n}"):
            continue
        f = open(f"/tmp/ptree-test-display-{n}", "a")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        # an X server may have taken it between the check and the lock
        if os.path.exists(f"/tmp/.X{n}-lock") or os.path.exists(f"/tmp/.X11-unix/X{n}"):
            f.close()
            continue
        return n, f
    pytest.skip("no free X display number in :100-:199")


def _read_pid(path):
    try:
        with open(path) as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def _born(pid):
    """When process ``pid`` started, in clock ticks since boot (/proc/<pid>/stat, field 22), or
    None. With the pid it names one process: a pid reused later has a later start."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])   # fields from the 3rd on
    except (OSError, ValueError, IndexError):
        return None


def _ticks_at(t: float) -> int:
    """``time.time()`` t as clock ticks since boot (btime is whole seconds: within a second)."""
    with open("/proc/stat") as f:
        btime = next(int(line.split()[1]) for line in f if line.startswith("btime "))
    return int((t - btime - 1.0) * os.sysconf("SC_CLK_TCK"))


def _ours(pid_file: str, since: float):
    """(pid, start) from a pid file that ``gui-start`` wrote during this test (modified after
    ``since``) for a process started after ``since``; None for anything else (no file, a stale
    one, a pid that names another process)."""
    pid = _read_pid(pid_file)
    try:
        fresh = os.path.getmtime(pid_file) >= since - 1.0
    except OSError:
        return None
    born = _born(pid) if pid else None
    if not fresh or born is None or born < _ticks_at(since):
        return None
    return pid, born


def _end(pid, marker: str, born=None) -> None:
    """End one process this test started, by its pid, if it is still there and is still that
    process: the one started at ``born`` (see ``_ours``), or, without that, one whose command
    line holds ``marker`` (so a pid reused by someone else's process is left alone)."""
    if pid is None or not _alive(pid):
        return
    if born is None or _born(pid) != born:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            return
        if marker not in cmd:
            return
    import signal
    import time
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            return
        for _ in range(50):
            if not _alive(pid):
                return
            time.sleep(0.1)


def gui_run(script, args, out, flags=(), wait=90):
    """Run ``script`` in a real Blender window (Xvfb) with ``args`` after "--"; it writes JSON to
    ``out`` and quits. Returns the parsed JSON.

    The window gets a display number of its own (``REAL_BLENDER_DISPLAY``), so two runs never
    share one. ``gui-stop`` ends the Blender and the Xvfb that ``gui-start`` started; whichever
    of those two pids is still alive after it is ended here, by pid: a pid from a pid file
    written during this call, whose process started during it and is still the same process
    (its start time), or else whose command line names it. Nothing else is touched."""
    import json
    import time
    path = os.path.join(tree(), "tests", "blender", script)
    display, lock = _reserve_display()
    since = time.time()
    env = dict(os.environ, REAL_BLENDER_DISPLAY=str(display))
    pid_files = {f"/tmp/real-blender-xvfb-{display}.pid": f"Xvfb :{display}",
                 f"/tmp/real-blender-gui-{display}.pid": path}
    try:
        # no pipes: the GUI outlives this call
        subprocess.run([TOOL, "gui-start", *flags, "-P", path, "--", *map(str, args), str(out)],
                       cwd=tree(), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       timeout=180)
        for _ in range(wait):
            if out.exists():
                break
            time.sleep(1)
    finally:
        # the pids gui-start wrote (gui-stop removes the files)
        started = [(_read_pid(f), marker, _ours(f, since)) for f, marker in pid_files.items()]
        subprocess.run([TOOL, "gui-stop"], cwd=tree(), env=env, capture_output=True, timeout=60)
        for pid, marker, ours in started:
            if ours is not None:
                _end(ours[0], marker, born=ours[1])
            else:
                _end(pid, marker)
        lock.close()
    return json.loads(out.read_text())


def blender(args, timeout=600):
    return subprocess.run([TOOL, "blender"] + args, cwd=tree(), capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A plume VDB and the extension zip under /tmp (which the chroot shares)."""
    d = tmp_path_factory.mktemp("real")
    import bpy  # noqa: F401  (the wheel writes the test VDB)
    sys.path.insert(0, ROOT)
    from ptree_addon.io import vdb
    from blend_examples.make_examples import plume_fields
    dens, vel, h, o = plume_fields((24, 24, 40))
    vdb.write_vdb(str(d / "plume.vdb"), {"density": dens, "velocity": vel}, voxel_size=h,
                  origin=o)
    sys.path.insert(0, os.path.join(ROOT, ".ci"))
    import build_extension
    z = build_extension.build(str(d))
    return d, z


def test_extension_in_real_blender(work):
    d, z = work
    r = blender(["-b", "--factory-startup", "-P", "tests/blender/realblender_addon_check.py",
                 "--", z, str(d / "plume.vdb"), str(d)])
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    for name in ("install", "scatter", "slice", "auto_size", "plane_slice", "region",
                 "legend_contour", "save_reopen", "bad_file"):
        assert f"PASS {name}" in r.stdout


def test_batch_in_real_blender(work):
    d, _ = work
    out = d / "batch.blend"
    r = blender(["-b", "--factory-startup", "-P", "ptree_addon/batch.py", "--",
                 "--volume", str(d / "plume.vdb"), "--count", "1500", "--orient", "VECTOR",
                 "--out", str(out)])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "1500 glyphs" in r.stdout and out.exists()
    r = blender(["-b", "--factory-startup", "-P", "ptree_addon/batch.py", "--",
                 "--volume", str(d / "plume.vdb"), "--count", "-3"])
    assert r.returncode == 2, r.stderr[-2000:]
    r = blender(["-b", "--factory-startup", "-P", "ptree_addon/batch.py", "--",
                 "--volume", str(d / "plume.vdb"), "--grid", "heat"])
    assert r.returncode == 1 and "heat" in r.stderr, r.stderr[-2000:]


def test_undo_in_a_real_window(work):
    """Undo needs a window (the bpy wheel has none): scatter in Blender's GUI under Xvfb, undo
    must remove exactly what the scatter added, redo must bring it back."""
    d, _ = work
    r = gui_run("realblender_undo_check.py", [d / "plume.vdb"], d / "undo.json")
    assert "error" not in r, r.get("error")
    assert r["scatter"] == ["FINISHED"]
    assert "plume Glyphs" in r["after"] and "plume Glyphs" not in r["before"]
    assert r["undone"] == r["before"], r
    assert r["redone"] == r["after"], r


def test_escape_cancels_a_build_and_leaves_nothing(work):
    """A panel click builds in a worker thread; Esc during it must cancel with the scene as it
    was, and a second click must then run to the end (real window, simulated Esc)."""
    d, _ = work
    import numpy as np
    from ptree_addon.io import vdb
    big = d / "big.vdb"
    if not big.exists():
        from tests.volumes import centres, gaussians
        n = 192            # dense: a build of a few seconds, long enough to press Esc
        v = gaussians(centres(n, unit=True), ((0.5, 0.5, 0.5), 0.05))
        vdb.write_vdb(str(big), {"density": v.astype(np.float32)}, voxel_size=1.0 / n)
    r = gui_run("realblender_cancel_check.py", [big], d / "cancel.json",
                flags=("--enable-event-simulate",))
    assert "error" not in r, r.get("error")
    assert r["invoke"] == ["RUNNING_MODAL"], r
    assert r["after_cancel"] == r["before"], r
    assert "big Glyphs" in r["after_finish"], r
    assert r["figures"]["count"] == 500 and not r["figures"]["cached"], r


def _glyph_centres(paths):
    """Per picture, the mean column of the pixels that differ from the background."""
    import numpy as np
    centre = {}
    for key, path in paths.items():
        glyph = glyph_mask(png_rgb(path))
        assert glyph.mean() > 0.005, f"{path}: no glyphs in the picture"
        centre[key] = np.nonzero(glyph)[1].mean()
    return centre


def test_animation_renders_two_frames_in_real_blender(work):
    """An animated scatter of a 12-frame sequence saved by the installed extension; a second
    Blender renders the file with `-f 3 -f 9` (the issue's ask) and the add-on enabled: two
    pictures, the glyphs where each frame's blob is (it drifts +0.1 along x per frame: 0.6
    units, about 25 px at this camera); then `-s 1 -e 12 -j 4 -a` renders frames 1, 5, 9, in
    that order along x."""
    d, z = work
    from tests.blender.test_animation import write_sequence
    seq = d / "seq12"
    seq.mkdir(exist_ok=True)
    first = write_sequence(seq, n=24, frames=12)
    blend = d / "anim12.blend"
    r = blender(["-b", "--factory-startup", "-P", "tests/blender/realblender_anim_check.py",
                 "--", z, first, str(blend), "12"])
    assert r.returncode == 0 and blend.exists(), r.stdout[-3000:] + r.stderr[-2000:]
    r = blender(["-b", str(blend), "--addons", "bl_ext.user_default.ptree_addon",
                 "-o", str(d / "frame_#"), "-f", "3", "-f", "9"])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    centre = _glyph_centres({f: d / f"frame_{f}.png" for f in (3, 9)})
    assert centre[9] - centre[3] > 15, centre
    r = blender(["-b", str(blend), "--addons", "bl_ext.user_default.ptree_addon",
                 "-o", str(d / "all_##"), "-s", "1", "-e", "12", "-j", "4", "-a"])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    centre = _glyph_centres({f: d / f"all_{f:02d}.png" for f in (1, 5, 9)})
    assert centre[1] < centre[5] < centre[9], centre


def test_mantaflow_bake_reads_the_same_here_and_scatters_by_its_density(work):
    """A real Mantaflow bake (Blender 5.2 writes VDB version 225; the wheels' openvdb 12 says
    it expects 224): the wheel's reader must give exactly what Blender 5.2's own gives, and an
    animated scatter of a frame must follow that frame's density (chi-square over 4^3 bins)."""
    d, _ = work
    import hashlib
    import json
    import numpy as np
    from ptree_addon.sampling import pipeline
    from ptree_addon.sampling.frames import anchored
    from ptree_addon.io import vdb
    cache = d / "manta"
    r = blender(["-b", "--factory-startup", "-P", "tests/benchmarks/mantaflow_bake.py", "--",
                 str(cache), "24", "0.5"])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    files = sorted(str(p) for p in (cache / "data").glob("fluid_data_*.vdb"))
    assert len(files) == 24
    picked = files[8::5]
    r = blender(["-b", "--factory-startup", "-P", "tests/blender/realblender_read_check.py",
                 "--", str(d / "read.json")] + picked)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    theirs = json.loads((d / "read.json").read_text())
    for f in picked:
        g = vdb.read_vdb(f, "density")
        assert list(g.values.shape) == theirs[f]["shape"], f
        assert hashlib.sha256(g.values.tobytes()).hexdigest() == theirs[f]["sha"], f
        np.testing.assert_allclose(g.index_to_world, theirs[f]["index_to_world"], atol=1e-9)
    # the frame's glyphs against the frame's own density, over 4^3 bins of its lattice
    g = anchored(vdb.read_vdb(picked[-1], "density"))
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    n = 20000
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=5, pattern="random"))
    x = sc.meta["index_points"]
    shape = np.array(g.values.shape)
    bins = np.minimum((x / shape * 4).astype(int), 3)
    counts = np.zeros((4, 4, 4))
    np.add.at(counts, tuple(bins.T), 1)
    v = built.importance.astype(np.float64)
    s = [v.shape[a] // 4 for a in range(3)]
    mass = v.reshape(4, s[0], 4, s[1], 4, s[2]).sum(axis=(1, 3, 5))
    expected = n * mass / mass.sum()
    keep = expected > 5
    chi2 = float(((counts[keep] - expected[keep]) ** 2 / expected[keep]).sum())
    dof = int(keep.sum()) - 1
    # independent points: chi-square with dof degrees of freedom; mean dof, sd sqrt(2 dof).
    # 6 sd above the mean is a p-value far below 1e-6 for any dof here
    assert chi2 < dof + 6 * np.sqrt(2 * dof), (chi2, dof)
    assert counts[~keep].sum() <= expected[~keep].sum() + 6 * np.sqrt(expected[~keep].sum() + 1)


def test_motion_blur_follows_the_velocity_in_real_blender(work):
    """Cycles in the real 5.2 with motion blur (shutter 1 frame) on a baked animation: the node
    group moves the glyphs along ``velocity`` at the shutter's sub-frames, so the picture is
    streaked along the drift (x) and centred where the still frame's glyphs are (without the
    offset the handler's whole frames would smear it back towards the previous frame)."""
    d, z = work
    import bpy
    import numpy as np
    from tests.benchmarks import motion_blur_picture as mb
    seq = d / "mbseq"
    mb.write(str(seq))
    out = d / "mb.png"
    r = blender(["-b", "--factory-startup", "-P", "tests/benchmarks/motion_blur_picture.py",
                 "--", "render", z, str(seq), str(out)])
    assert r.returncode == 0 and out.exists(), r.stdout[-3000:] + r.stderr[-2000:]
    a = png_rgb(out)
    h, w = a.shape[:2]
    half = (w - 6) // 2
    got = {}
    for name, part in (("still", a[:, :half]), ("blur", a[:, half + 6:])):
        lum = part.mean(axis=-1)
        diff = np.abs(part - part[0, 0]).max(axis=-1)
        wt = diff * (diff > 0.02)
        cols = wt.sum(axis=0)
        x = (cols * np.arange(half)).sum() / cols.sum()
        # a streak along x: edges across x fade, edges across y stay
        gx = np.abs(np.diff(lum, axis=1)).sum()
        gy = np.abs(np.diff(lum, axis=0)).sum()
        got[name] = (x, gx / gy)
    (x0, r0), (x1, r1) = got["still"], got["blur"]
    assert abs(x1 - x0) < 2.0, got                   # centred on the frame
    assert r1 < 0.8 * r0, got        # streaked along x, the drift (measured: 0.62 against 0.89)


def test_a_baked_smoke_domain_scatters_where_its_smoke_is(work):
    """Select a real Mantaflow domain (turned, scaled 1.2 x 2 x 1.5, its mesh off its origin)
    and scatter from its cache: at frame 1, the glyphs' mean lies on the emitter across the
    direction the smoke rises in (measured: 0.024 and 0.027 cells off). Bound: the density's own centroid is within 0.03
    cells of the emitter (measured on such bakes), and the mean of N = 20000 glyphs spread over
    about two cells has a standard error of about 0.014 cells: 0.03 + 5 x 0.014 = 0.1 cells.
    Both mistakes the placement could make are larger: a half-cell shift (0.5 cells) and the
    longest side's cell size on every axis (0.12 to 0.25 cells here). Following the timeline,
    frame 3 reads its own file (the smoke has risen)."""
    import json
    import numpy as np
    d, z = work
    out = d / "domain.json"
    r = blender(["-b", "--factory-startup", "-P", "tests/blender/realblender_domain_check.py",
                 "--", z, str(d / "domain_cache"), str(out)])
    assert r.returncode == 0 and out.exists(), r.stdout[-4000:] + r.stderr[-2000:]
    res = json.loads(out.read_text())
    base, e = np.array(res["base"]), np.array(res["emitter"])
    one, three = res["frame1"], res["frame3"]
    assert one["count"] == three["count"] == 20000
    err = (np.array(one["mean"]) - e) * base           # in cells
    assert np.all(np.abs(err[:2]) < 0.1), err
    assert np.all(np.array(one["min"]) >= 0) and np.all(np.array(one["max"]) <= 1)
    # frame 3's file: its smoke has spread past the emitter's cells (about 1.9 cells wider
    # along x than at frame 1 on such bakes; half a cell asked)
    def width(f):
        return (np.array(f["max"]) - np.array(f["min"])) * base
    assert (width(three) - width(one))[0] > 0.5, (width(one), width(three))
