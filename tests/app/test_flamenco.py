"""The Flamenco job type (``ptree_addon/app/farm/flamenco/ptree_glyphs.js``) compiled by Node against
a stand-in of Flamenco's job-author API (``flamenco_standin.js``: author.Task, author.Command,
frameChunker as Flamenco defines them), for several ranges and chunk sizes: one task per chunk,
every frame in exactly one task, each task a ``blender-render`` command whose arguments the
batch parses; then the compiled commands are run, and they write the frames the batch writes."""
import json
import os
import shutil
import subprocess
import sys

import pytest

from ptree_addon.app import batch
from ptree_addon.app.farm import flamenco

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STANDIN = os.path.join(ROOT, "tests", "app", "flamenco_standin.js")
NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None, reason="needs Node.js to run the job type")


def compile_job(settings: dict, tmp_path) -> list:
    f = tmp_path / "settings.json"
    f.write_text(json.dumps(settings))
    r = subprocess.run([NODE, STANDIN, flamenco.JOB_TYPE, str(f)], capture_output=True,
                       text=True, timeout=60)
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip())
    return json.loads(r.stdout)


BASE = {"blendfile": "/shots/smoke.blend", "volume_object": "Smoke",
        "points_output": "/farm/out/glyphs_####.npz"}


@pytest.mark.parametrize("frames, chunk, want", [
    ("1-10", 4, ["1-4", "5-8", "9,10"]),
    ("1-10", 1, [str(f) for f in range(1, 11)]),
    ("1-10", 20, ["1-10"]),
    ("1..10,20..25,40", 4, ["1-4", "5-8", "9,10,20,21", "22-25", "40"]),
    ("5", 3, ["5"]),
])
def test_one_task_per_chunk_each_frame_once(frames, chunk, want, tmp_path):
    tasks = compile_job(dict(BASE, frames=frames, chunk_size=chunk), tmp_path)
    assert [t["name"] for t in tasks] == [f"ptree-glyphs-{c}" for c in want]
    seen = []
    for t in tasks:
        assert t["type"] == "blender" and len(t["commands"]) == 1
        cmd = t["commands"][0]
        assert cmd["type"] == "blender-render"
        p = cmd["parameters"]
        assert p["exe"] == "{blender}" and p["exeArgs"] == "{blenderArgs}"
        assert p["blendfile"] == BASE["blendfile"] and p["argsBefore"] == []
        args = p["args"]
        assert args[:5] == ["--python-exit-code", "1", "-P", "{ptree_addon}/batch.py", "--"]
        ns = batch.parser().parse_args(args[5:])          # the batch takes the arguments
        v = batch.cli_values(ns)
        assert ns.object == "Smoke" and v["workers"] == 1 and v["count"] == 100000
        assert v["points"] == BASE["points_output"]
        chunk_frames = batch.parse_frames(v["frames"])
        assert len(chunk_frames) <= chunk
        seen += chunk_frames
    assert sorted(seen) == batch.parse_frames(frames) and len(seen) == len(set(seen))


def test_sequence_file_extra_arguments_and_refusals(tmp_path):
    tasks = compile_job(dict(BASE, frames="1-2", volume="/sim/fluid_data_0001.vdb",
                             render_output="/farm/out/r_####.png",
                             extra_args="--orient VECTOR --glyph 'CONE' --seed 3"), tmp_path)
    args = tasks[0]["commands"][0]["parameters"]["args"]
    ns = batch.parser().parse_args(args[args.index("--") + 1:])
    v = batch.cli_values(ns)
    assert ns.volume == "/sim/fluid_data_0001.vdb" and v["sequence"] and ns.object is None
    assert v["orient"] == "VECTOR" and v["glyph"] == "CONE" and v["seed"] == 3
    assert v["render"] == "/farm/out/r_####.png"
    with pytest.raises(RuntimeError, match="writes nothing"):
        compile_job(dict(BASE, frames="1-2", points_output=""), tmp_path)
    with pytest.raises(RuntimeError, match="needs a volume"):
        compile_job(dict(BASE, frames="1-2", volume_object=""), tmp_path)
    with pytest.raises(RuntimeError, match="blendfile"):
        compile_job({"frames": "1-2", "volume_object": "Smoke"}, tmp_path)


def _blender_like(cmd, blender, variables) -> list:
    """A compiled command as a Flamenco Worker runs it: variables expanded, then
    ``{exe} {exeArgs} {argsBefore} {blendfile} {args}``."""
    import shlex
    p = cmd["parameters"]

    def expand(s):
        for k, v in variables.items():
            s = s.replace("{" + k + "}", v)
        return s
    exe = shlex.split(expand(p["exe"])) if p["exe"] != "{blender}" else list(blender)
    return exe + shlex.split(expand(p["exeArgs"])) + [expand(a) for a in p["argsBefore"]] + \
        [expand(p["blendfile"])] + [expand(a) for a in p["args"]]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    """A saved .blend with a volume object "Seq" reading a 6-frame sequence (as the Flamenco
    add-on would submit it)."""
    pytest.importorskip("bpy", reason="needs the bpy wheel to save a .blend")
    from tests.blender.test_animation import write_sequence
    d = tmp_path_factory.mktemp("shot")
    first = write_sequence(d, n=16, frames=6)
    code = f"""
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
vol = bpy.data.volumes.new("Seq"); vol.filepath = {first!r}
vol.is_sequence = True; vol.frame_start = 1; vol.frame_offset = 0; vol.frame_duration = 6
obj = bpy.data.objects.new("Seq", vol); bpy.context.scene.collection.objects.link(obj)
bpy.ops.wm.save_as_mainfile(filepath={str(d / 'shot.blend')!r})
import os; os._exit(0)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return d / "shot.blend", first


def _run_tasks(tasks, blender, tmp_path, timeout=300, root=ROOT):
    """Run each task's command; ``root``: the tree the add-on is taken from (for the real
    Blender that of ``test_real_blender.tree()``, which its chroot can see)."""
    env = dict(os.environ, PYTHONPATH=root)
    for t in tasks:
        argv = _blender_like(t["commands"][0], blender,
                             {"blenderArgs": "-b -y", "ptree_addon": os.path.join(root,
                                                                                  "ptree_addon")})
        r = subprocess.run(argv, cwd=root, env=env, capture_output=True, text=True,
                           timeout=timeout)
        assert r.returncode == 0, f"{argv}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"


def _reference(first, out, frames="1-6"):
    """The same frames in one local run: the chunks must not change a frame's glyphs (its
    velocity differences against the job's neighbouring frames, not the chunk's)."""
    r = subprocess.run([sys.executable, "-m", "ptree_addon.batch", "--volume", first,
                        "--sequence", "--frames", frames, "--count", "200", "--points",
                        str(out / "g_####.npz"), "--workers", "1"], cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


def _same_points(a_dir, b_dir, frames):
    import numpy as np
    from ptree_addon.io import points
    for f in frames:
        a = points.read(str(a_dir / f"g_{f:04d}.npz"))
        b = points.read(str(b_dir / f"g_{f:04d}.npz"))
        for k in points.POINT_ARRAYS:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-6, err_msg=f"{k} {f}")


@pytest.mark.parametrize("frames, chunk", [("1-6", 4), ("2-5", 1)])
def test_compiled_commands_run_the_batch(scene_file, frames, chunk, tmp_path):
    """The commands as a worker runs them, with the bpy wheel standing in for `blender`
    (tests/app/blender_like.py takes Blender's command line: -b, -y, the .blend,
    --python-exit-code, -P script -- args)."""
    blend, first = scene_file
    out = tmp_path / "out"
    out.mkdir()
    tasks = compile_job(dict(BASE, blendfile=str(blend), volume_object="Seq", frames=frames,
                             chunk_size=chunk, count=200,
                             points_output=str(out / "g_####.npz")), tmp_path)
    _run_tasks(tasks, [sys.executable, os.path.join(ROOT, "tests", "app", "blender_like.py")],
               tmp_path)
    want = batch.parse_frames(frames)
    assert sorted(p.name for p in out.glob("g_*.npz")) == [f"g_{f:04d}.npz" for f in want]
    ref = tmp_path / "ref"
    ref.mkdir()
    _reference(first, ref, frames)
    _same_points(out, ref, want)
    # re-queued, the job redoes nothing: the manifest has every frame
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("g_*.npz")}
    _run_tasks(tasks, [sys.executable, os.path.join(ROOT, "tests", "app", "blender_like.py")],
               tmp_path)
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("g_*.npz")} == before


def test_compiled_commands_in_the_real_blender(scene_file, tmp_path):
    from tests.blender import test_real_blender as real
    if real.REASON:
        pytest.skip(real.REASON)
    blend, first = scene_file
    out = tmp_path / "out"
    out.mkdir()
    tasks = compile_job(dict(BASE, blendfile=str(blend), volume_object="Seq", frames="1-3",
                             chunk_size=2, count=200,
                             points_output=str(out / "g_####.npz")), tmp_path)
    _run_tasks(tasks, [real.TOOL, "blender"], tmp_path, timeout=600, root=real.tree())
    ref = tmp_path / "ref"
    ref.mkdir()
    _reference(first, ref, "1-3")
    _same_points(out, ref, [1, 2, 3])
