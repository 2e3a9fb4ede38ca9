"""The farm's pure parts, no Blender: the points file (reproducible bytes, read back without
pickle, damaged files refused), outputs written whole or not at all, the manifest that resumes a
run, the job's settings hash, chunks, the frame lists Flamenco writes, and the option checks
(exit 2 before any work)."""
import json
import os
import zipfile

import numpy as np
import pytest

from ptree_addon.app import batch
from ptree_addon.sampling import pipeline
from ptree_addon.app.farm import job as jobmod, manifest, run as farmrun
from ptree_addon.io import outputs, points


def _scatter(n=50, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s: rng.random(s).astype(np.float32)     # noqa: E731
    sc = pipeline.Scatter(positions=f(n, 3), value=f(n), pdf=f(n), direction=f(n, 3),
                          scale=f(n))
    sc.meta["velocity"] = f(n, 3)
    return sc


def test_points_round_trip_without_pickle_and_reproducible_bytes(tmp_path):
    sc = _scatter()
    arrays = points.arrays_of(sc, 7, 0.05, {"values": {"count": 50}})
    p1, p2 = str(tmp_path / "a_0007.npz"), str(tmp_path / "b_0007.npz")
    h1 = points.write(p1, arrays)
    h2 = points.write(p2, points.arrays_of(sc, 7, 0.05, {"values": {"count": 50}}))
    assert h1 == h2 == outputs.sha256(p1)                    # the same bytes, any time
    with open(p1, "rb") as a, open(p2, "rb") as b:
        assert a.read() == b.read()
    with np.load(p1, allow_pickle=False) as z:                # numpy's own reader
        assert set(z.files) >= set(points.POINT_ARRAYS) | {"frame", "glyph_size", "settings"}
        assert np.array_equal(z["positions"], sc.positions)
        assert np.array_equal(z["velocity"], sc.meta["velocity"])
        assert np.array_equal(z["ptree_id"], np.arange(50))
        assert int(z["frame"]) == 7 and float(z["glyph_size"]) == 0.05
    data = points.read(p1)
    assert points.settings_of(data) == {"values": {"count": 50}}
    assert not outputs.temps(p1)                              # no temporary file left


def test_points_without_velocity_get_zeros():
    sc = _scatter()
    del sc.meta["velocity"]
    a = points.arrays_of(sc, 1, 0.1, {})
    assert a["velocity"].shape == (50, 3) and not a["velocity"].any()


@pytest.mark.parametrize("damage", ["truncate", "not a zip", "pickled", "foreign npz",
                                    "short array"])
def test_damaged_points_files_are_refused_with_the_reason(tmp_path, damage):
    p = str(tmp_path / "g.npz")
    points.write(p, points.arrays_of(_scatter(), 1, 0.1, {}))
    if damage == "truncate":
        data = open(p, "rb").read()
        open(p, "wb").write(data[: len(data) // 2])
    elif damage == "not a zip":
        open(p, "wb").write(b"\x89PNG not points")
    elif damage == "pickled":
        np.savez(p, positions=np.array([object()], dtype=object))
    elif damage == "foreign npz":
        np.savez(p, x=np.zeros(3))
    else:
        a = points.arrays_of(_scatter(), 1, 0.1, {})
        a["value"] = a["value"][:-1]
        points.write(p, a)
    with pytest.raises(points.PointsError, match="g.npz"):
        points.read(p)


def test_a_write_that_fails_leaves_neither_a_partial_file_nor_a_temp(tmp_path, monkeypatch):
    p = str(tmp_path / "g_0001.npz")
    monkeypatch.setattr(outputs, "publish", lambda t, f: (_ for _ in ()).throw(OSError(28, "full")))
    with pytest.raises(OSError):
        points.write(p, points.arrays_of(_scatter(), 1, 0.1, {}))
    assert not os.path.exists(p) and not outputs.temps(p)


def test_temps_of_dead_processes_are_cleared_and_the_living_kept(tmp_path):
    final = str(tmp_path / "r_0003.png")
    mine = outputs.temp_path(final)
    dead = outputs.temp_path(final, pid=2 ** 22 + 12345)     # above any pid this host gives
    for t in (mine, dead):
        open(t, "w").close()
    assert mine.endswith(".png") and os.path.basename(mine).startswith(".")
    assert outputs.clear_temps([final]) == 1                  # the dead one only
    assert os.path.exists(mine) and not os.path.exists(dead)
    assert outputs.clear_temps([final], pid=os.getpid()) == 1
    assert not outputs.temps(final)


def test_a_zombie_writer_counts_as_dead(tmp_path):
    # An orphaned worker that nothing reaps stays a zombie (CI containers whose pid 1 does not
    # reap): it can write no more, so its temporary file must go like a dead process's.
    import subprocess
    import time
    child = subprocess.Popen(["true"])
    try:
        deadline = time.monotonic() + 10
        while open(f"/proc/{child.pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z":
            assert time.monotonic() < deadline, "the child did not end"
            time.sleep(0.01)
        final = str(tmp_path / "g_0002.npz")
        zombie = outputs.temp_path(final, pid=child.pid)
        open(zombie, "w").close()
        assert outputs.clear_temps([final]) == 1
        assert not os.path.exists(zombie)
    finally:
        child.wait()


def test_manifest_says_complete_only_for_the_same_settings_files_and_inputs(tmp_path):
    out = str(tmp_path / "g_0001.npz")
    src = tmp_path / "seq_0001.vdb"
    src.write_bytes(b"vdb")
    h = points.write(out, points.arrays_of(_scatter(), 1, 0.1, {}))
    m = manifest.Manifest(manifest.path_for(str(tmp_path / "g_####.npz")))
    assert m.path.endswith("g.ptree.json")
    entry = {"settings": "S", "outputs": {"points": {"path": out, "sha256": h}},
             "inputs": {str(src): manifest.stamp(str(src))}}
    m.record({1: entry})
    got = manifest.Manifest(m.path).frames()[1]
    assert manifest.complete(got, "S", {"points": out})
    assert not manifest.complete(got, "T", {"points": out})                 # other settings
    assert not manifest.complete(got, "S", {"points": out, "render": out})  # an output more
    assert not manifest.complete(None, "S", {"points": out})
    src.write_bytes(b"vdb, baked again")                                     # input changed
    assert not manifest.complete(got, "S", {"points": out})
    got["inputs"] = {str(src): manifest.stamp(str(src))}
    assert manifest.complete(got, "S", {"points": out})
    with open(out, "r+b") as f:                                              # output damaged
        f.seek(100)
        f.write(b"\0\0\0\0")
    assert not manifest.complete(got, "S", {"points": out})


def test_manifest_updates_merge_and_a_damaged_manifest_means_redo(tmp_path):
    path = str(tmp_path / "g.ptree.json")
    a, b = manifest.Manifest(path), manifest.Manifest(path)
    a.record({1: {"settings": "S"}})
    b.record({2: {"settings": "S"}})                 # another task, same file: both kept
    assert sorted(manifest.Manifest(path).frames()) == [1, 2]
    open(path, "w").write("{not json")
    m = manifest.Manifest(path)
    assert m.frames() == {} and "redone" in m.warning


def _job(**kw):
    values = jobmod.plain(dict(batch.cli_values(batch.parser().parse_args(
        ["--volume", "/s/seq_0001.vdb", "--sequence", "--frames", "1-4",
         "--points", "/o/g_####.npz"] + kw.pop("argv", [])))))
    return jobmod.Job(source={"volume": "/s/seq_0001.vdb"}, values=values,
                      frames=(1, 2, 3, 4), **kw)


def test_settings_hash_follows_what_shapes_the_frames_and_nothing_else():
    base = _job()
    assert base.settings_hash == _job().settings_hash
    assert base.settings_hash == _job(argv=["--workers", "3", "--chunk", "2"]).settings_hash
    from dataclasses import replace
    assert base.settings_hash == replace(base, frames=(2, 3)).settings_hash   # any range
    for other in (["--count", "6000"], ["--seed", "1"], ["--render", "/o/r_##.png"],
                  ["--resolution", "64", "48"]):
        assert _job(argv=other).settings_hash != base.settings_hash, other
    assert jobmod.Job.from_json(base.to_json()) == base
    assert base.outputs(7) == {"points": "/o/g_0007.npz"}
    assert "points" not in base.made_with["values"] and "workers" not in base.made_with["values"]


def test_chunks_are_consecutive_and_cover_every_frame_once():
    frames = list(range(1, 17))
    assert farmrun.chunks_of(frames, 0, 2) == [frames[i:i + 2] for i in range(0, 16, 2)]
    assert farmrun.chunks_of(frames, 5, 2) == [frames[0:5], frames[5:10], frames[10:15], [16]]
    assert farmrun.chunks_of([3], 0, 8) == [[3]]


@pytest.mark.parametrize("text, frames", [("2-6:2", [2, 4, 6]), ("9,10,20,21", [9, 10, 20, 21]),
                                          ("1-3,2-4", [1, 2, 3, 4]), ("5..7", [5, 6, 7]),
                                          ("47", [47])])
def test_frame_lists_as_flamenco_chunks_write_them(text, frames):
    assert batch.parse_frames(text) == frames


@pytest.mark.parametrize("argv, match", [
    (["--points", "o/g_####.npz"], "--frames"),
    (["--frames", "1-4", "--workers", "2", "--out", "a.blend"], "--out bakes"),
    (["--frames", "1-4", "--points", "o/g_####.txt"], ".npz"),
    (["--frames", "1-4", "--points", "o/g.npz", "--dask", "local:2", "--workers", "2"],
     "--workers sizes"),
    (["--frames", "1-4", "--points", "o/g.npz", "--workers", "-1"], "workers must be >= 0"),
    (["--frames", "3-6", "--velocity-frames", "1-4", "--points", "o/g.npz"], "lacks [5, 6]"),
])
def test_farm_options_refused_before_any_work(argv, match, capsys):
    with pytest.raises(SystemExit) as e:
        batch.main(["--volume", "x.vdb"] + argv)
    assert e.value.code == batch.EXIT_ARGS
    assert match in capsys.readouterr().err


def test_dask_without_distributed_is_one_clear_line(monkeypatch):
    import builtins
    real = builtins.__import__

    def no_distributed(name, *a, **k):
        if name == "distributed" or name.startswith("distributed."):
            raise ImportError(name)
        return real(name, *a, **k)
    monkeypatch.setattr(builtins, "__import__", no_distributed)
    from ptree_addon.app.farm import FarmError, dask_backend
    with pytest.raises(FarmError, match="pip install"):
        dask_backend.connect("tcp://127.0.0.1:1")
