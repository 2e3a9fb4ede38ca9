"""The batch over a sequence on this process and on the local pool, with the faults a farm
meets: 1 and 3 workers write the same bytes; a worker killed mid-frame (SIGKILL) has its frame
retried and never leaves a partial file under the final name; an interrupted run resumes with
only what is missing; a corrupt frame is reported with its number while the others finish; the
points file loads back as a glyph object. Each run is a fresh batch process, as a user's is.
"""
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy wheel (tests/run.sh makes "
                                        ".venv-test-bpy45/50)")

from ptree_addon.app.farm import manifest
from ptree_addon.io import outputs, points  # noqa: E402
from tests.blender.test_animation import write_sequence  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
FRAMES = 6
COUNT = "300"


def env(pause=0.0, root=ROOT):
    e = dict(os.environ, PYTHONPATH=root)
    e.pop("PTREE_FARM_TEST_PAUSE", None)
    if pause:
        e["PTREE_FARM_TEST_PAUSE"] = str(pause)
    return e


def batch_args(seq, out, *more, render=True):
    a = ["--volume", seq, "--sequence", "--frames", f"1-{FRAMES}", "--count", COUNT,
         "--points", str(out / "g_####.npz")]
    if render:
        a += ["--render", str(out / "r_####.png"), "--resolution", "64", "48"]
    return a + list(more)


def run(args, pause=0.0, timeout=300, root=ROOT):
    """The batch as a fresh process; ``root``: the tree it runs from (for real-Blender workers
    that of ``test_real_blender.tree()``, whose worker script the chroot can see)."""
    return subprocess.run([sys.executable, "-m", "ptree_addon.batch"] + args, cwd=root,
                          env=env(pause, root), capture_output=True, text=True, timeout=timeout)


def start(args, pause=0.0):
    return subprocess.Popen([sys.executable, "-m", "ptree_addon.batch"] + args, cwd=ROOT,
                            env=env(pause), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def files(folder):
    """{name: bytes} of the outputs (not the manifest, nor hidden files)."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())
            if p.suffix in (".npz", ".png") and not p.name.startswith(".")}


def wait_for(cond, timeout=120.0, what="it"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def worker_pids(coordinator: int) -> list:
    """Worker processes (of the bpy wheel) whose parent is ``coordinator``, from /proc."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = open(f"/proc/{d}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if b"ptree_addon.app.farm.worker" in cmd and str(coordinator).encode() in cmd:
                out.append(int(d))
    return out


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    return write_sequence(tmp_path_factory.mktemp("seq"), n=16, frames=FRAMES)


@pytest.fixture(scope="module")
def reference(seq, tmp_path_factory):
    """The frames written by one worker (this batch process itself)."""
    out = tmp_path_factory.mktemp("ref")
    r = run(batch_args(seq, out, "--workers", "1"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "on this process" in r.stdout
    return out


def test_one_and_three_workers_write_the_same_bytes(seq, reference, tmp_path):
    ref = files(reference)
    assert sorted(ref) == [f"g_{f:04d}.npz" for f in range(1, FRAMES + 1)] + \
        [f"r_{f:04d}.png" for f in range(1, FRAMES + 1)]
    r = run(batch_args(seq, tmp_path, "--workers", "3", "--chunk", "1"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "a pool of 3 bpy worker(s)" in r.stdout
    assert re.search(rf"{FRAMES}/{FRAMES} frames done, 0 failed, [\d.]+ frames/min, ETA",
                     r.stdout)
    got = files(tmp_path)
    assert sorted(got) == sorted(ref)
    for name in ref:
        assert got[name] == ref[name], name                  # byte for byte
    # what a frame holds, read back with numpy alone
    with np.load(str(tmp_path / "g_0003.npz"), allow_pickle=False) as z:
        assert z["positions"].shape == (int(COUNT), 3) and int(z["frame"]) == 3
        assert np.array_equal(z["ptree_id"], np.arange(int(COUNT)))
        assert np.isfinite(z["velocity"]).all() and np.abs(z["velocity"]).max() > 0
    # the manifest has every frame, with the files' hashes
    m = manifest.Manifest(str(tmp_path / "g.ptree.json")).frames()
    assert sorted(m) == list(range(1, FRAMES + 1))
    assert m[2]["outputs"]["points"]["sha256"] == outputs.sha256(str(tmp_path / "g_0002.npz"))


def test_a_worker_killed_mid_frame_is_retried_and_no_partial_file_is_left(seq, reference,
                                                                           tmp_path):
    # each finished temp file is held 1.5 s before its rename: the kill lands mid-frame
    p = start(batch_args(seq, tmp_path, "--workers", "2", "--chunk", "1", render=False),
              pause=1.5)
    try:
        temp = wait_for(lambda: [t for t in os.listdir(tmp_path) if outputs.TAG in t],
                        what="a frame being written")[0]
        victim = int(re.search(r"-(\d+)\.npz$", temp).group(1))
        final = tmp_path / temp[1:temp.index(outputs.TAG)]
        os.kill(victim, signal.SIGKILL)
        assert not final.exists()                 # the frame was not complete: no file yet
        stdout, stderr = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, stderr[-3000:]
    assert "retrying it" in stdout and "killed by SIGKILL" in stdout
    assert not [t for t in os.listdir(tmp_path) if outputs.TAG in t]     # nothing left
    ref = {k: v for k, v in files(reference).items() if k.endswith(".npz")}
    assert files(tmp_path) == ref                 # every frame, the same bytes as one worker


def test_an_interrupted_run_resumes_with_only_what_is_missing(seq, reference, tmp_path):
    args = batch_args(seq, tmp_path, "--workers", "2", "--chunk", "1", render=False)
    p = start(args, pause=0.4)
    mpath = str(tmp_path / "g.ptree.json")
    try:
        wait_for(lambda: len(manifest.Manifest(mpath).frames()) >= 2, what="two frames")
        workers = worker_pids(p.pid)
        assert workers
        p.send_signal(signal.SIGKILL)               # the coordinator goes, mid-run
        p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    # its workers end by themselves (their parent is gone)
    wait_for(lambda: not any(os.path.exists(f"/proc/{w}") and
                             open(f"/proc/{w}/stat").read().split()[2] != "Z"
                             for w in workers), timeout=30, what="the workers to end")
    done = sorted(manifest.Manifest(mpath).frames())
    assert 2 <= len(done) < FRAMES
    r = run(args)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"{len(done)} already complete" in r.stdout
    redone = sorted(int(f) for f in re.findall(r"frame (\d+): \d+ glyphs", r.stdout))
    assert redone == sorted(set(range(1, FRAMES + 1)) - set(done))   # only what was missing
    ref = {k: v for k, v in files(reference).items() if k.endswith(".npz")}
    assert files(tmp_path) == ref
    assert not [t for t in os.listdir(tmp_path) if outputs.TAG in t]
    # and a third run has nothing to do
    r = run(args)
    assert r.returncode == 0 and f"{FRAMES} already complete" in r.stdout
    assert not re.findall(r"frame (\d+): \d+ glyphs", r.stdout)


def test_a_corrupt_frame_is_reported_with_its_number_and_the_others_finish(tmp_path):
    d = tmp_path / "seq"
    d.mkdir()
    first = write_sequence(d, n=16, frames=FRAMES)
    # damaged: the magic, then the same 300 seeded bytes every run (never os.urandom: a test
    # that passes must pass again)
    (d / "seq_0003.vdb").write_bytes(b"\x20\x42\x44\x56" + np.random.default_rng(3).bytes(300))
    out = tmp_path / "out"
    out.mkdir()
    r = run(batch_args(first, out, "--workers", "2", render=False))
    assert r.returncode == 1, r.stdout[-2000:] + r.stderr[-2000:]
    assert "frame 3:" in r.stderr and "seq_0003.vdb" in r.stderr
    assert f"1 of {FRAMES} frames failed: [3]" in r.stderr
    assert "Traceback" not in r.stderr
    assert sorted(files(out)) == [f"g_{f:04d}.npz" for f in range(1, FRAMES + 1) if f != 3]


def test_bad_farm_inputs_are_one_line(seq, tmp_path):
    r = run(batch_args(seq, tmp_path / "missing", render=False))
    assert r.returncode == 1 and "does not exist" in r.stderr and "Traceback" not in r.stderr
    r = run(batch_args(seq, tmp_path, "--blender", str(tmp_path / "no-blender"),
                       render=False))
    assert r.returncode == 1 and "cannot start a worker" in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in r.stderr


def test_a_points_file_loads_as_a_glyph_object(reference):
    import ptree_addon
    from ptree_addon.blender.ui import points_import
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if not hasattr(bpy.types.Scene, "ptree"):
        ptree_addon.register()
    path = str(reference / "g_0004.npz")
    assert bpy.ops.ptree.load_points(filepath=path) == {'FINISHED'}
    obj = bpy.context.view_layer.objects.active
    data = points.read(path)
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    assert np.array_equal(co.reshape(-1, 3), data["positions"])
    for name, width in (("velocity", 3), ("ptree_direction", 3), ("ptree_value", 1)):
        a = obj.data.attributes[name]
        got = np.empty(len(a.data) * width, np.float32)
        a.data.foreach_get("vector" if width == 3 else "value", got)
        key = {"ptree_direction": "direction", "ptree_value": "value"}.get(name, name)
        assert np.array_equal(got.reshape(data[key].shape), data[key]), name
    ids = np.empty(len(obj.data.vertices), np.int32)
    obj.data.attributes["ptree_id"].data.foreach_get("value", ids)
    assert np.array_equal(ids, data["ptree_id"])
    assert obj["ptree_frame"] == 4 and obj.modifiers
    with pytest.raises(RuntimeError, match="not a .npz points file"):
        bpy.ops.ptree.load_points(filepath=str(reference / "r_0004.png"))


def test_workers_as_the_real_blender(seq, reference, tmp_path):
    """``--blender``: the workers are the real Blender 5.2 (Python 3.14, numpy 2), each
    `blender -b -P ptree_addon/app/farm/worker.py`; the points match the wheel's."""
    from tests.blender import test_real_blender as real
    if real.REASON:
        pytest.skip(real.REASON)
    r = run(batch_args(seq, tmp_path, "--workers", "2", "--blender",
                       f"{real.TOOL} blender", render=False), timeout=600, root=real.tree())
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "Blender (" in r.stdout
    for f in range(1, FRAMES + 1):
        a, b = points.read(str(tmp_path / f"g_{f:04d}.npz")), \
            points.read(str(reference / f"g_{f:04d}.npz"))
        for k in points.POINT_ARRAYS:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-6, err_msg=f"{k} {f}")


def test_a_mantaflow_bake_on_real_blender_workers(tmp_path):
    """A real simulation: a Mantaflow smoke baked by the real Blender 5.2, its frames done by
    two real-Blender workers and by the wheel in the batch's own process: the same points."""
    from tests.blender import test_real_blender as real
    if real.REASON:
        pytest.skip(real.REASON)
    cache = tmp_path / "manta"
    r = real.blender(["-b", "--factory-startup", "-P", "tests/benchmarks/mantaflow_bake.py",
                      "--", str(cache), "24", "0.5"])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    first = str(cache / "data" / "fluid_data_0001.vdb")
    outs = {}
    for name, opts, root in (
            ("real", ["--workers", "2", "--blender", f"{real.TOOL} blender"], real.tree()),
            ("wheel", ["--workers", "1"], ROOT)):
        outs[name] = tmp_path / name
        outs[name].mkdir()
        r = run(["--volume", first, "--sequence", "--frames", "4-12", "--count", "2000",
                 "--points", str(outs[name] / "g_####.npz")] + opts, timeout=900, root=root)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    moving = []
    for f in range(4, 13):
        a, b = (points.read(str(outs[k] / f"g_{f:04d}.npz")) for k in ("real", "wheel"))
        for k in points.POINT_ARRAYS:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-6, err_msg=f"{k} {f}")
        moving.append(np.mean(np.linalg.norm(a["velocity"], axis=1) > 0))
    assert np.median(moving) > 0.5          # the smoke moves: most glyphs have a velocity
