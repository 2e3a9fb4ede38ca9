"""The memory budget holds (issue 26): a batch scatter accepted under ``--budget B`` uses at most B,
and the estimate its refusal states is within 25% of what it uses.

Each case runs the real batch in child processes (``tests/benchmarks/bench_memory.py``): the
estimate is read from the build's refusal under a small budget, the budget set 5% above it, and
own use is the child's peak RSS minus the same command's on a 16^3 volume. A dense 192^3 grid
(27 MiB as float32) makes the scatter's own use about 170 MiB, well above the run-to-run noise
of the baseline (a few MiB), so a stage the estimate misses (the whole gradient field, 12 bytes
a voxel = 81 MiB here; a float64 copy of the importance, 54 MiB) shows as a failure.
"""
import os

import pytest

bpy = pytest.importorskip("bpy", reason="the batch needs the bpy wheel (and its openvdb)")

from tests.benchmarks import bench_memory  # noqa: E402

N, COUNT = 192, 20000


@pytest.fixture(scope="module")
def volumes(tmp_path_factory):
    d = tmp_path_factory.mktemp("memory")
    small, big = str(d / "small.vdb"), str(d / "dense.vdb")
    bench_memory.make_volume(small, 16)
    bench_memory.make_volume(big, N)
    return small, big, str(d / "out.blend")


@pytest.mark.parametrize("name, args", bench_memory.CASES, ids=[c[0] for c in bench_memory.CASES])
def test_a_scatter_accepted_under_a_budget_stays_within_it(volumes, name, args):
    small, big, out = volumes
    r = bench_memory.measure(small, big, args, COUNT, out)
    assert r["own"] <= r["budget"], (name, r["own"] / 2**20, r["budget"] / 2**20)
    # not so loose that it refuses what would fit: the use is at least 75% of the estimate
    assert r["own"] >= 0.75 * r["estimate"], (name, r["own"] / 2**20, r["estimate"] / 2**20)
    assert "peak " in r["out"] and " budget" in r["out"]          # the batch line says it


def test_the_whole_gradient_field_is_made_only_where_it_fits(volumes):
    """Under a budget just above the estimate the gradient glyphs are oriented point by point;
    with room to spare the whole field is made and kept (and the use shows it)."""
    small, big, out = volumes
    tight = bench_memory.measure(small, big, [], COUNT, out)
    roomy_peak, code, _, err = bench_memory.run(big, ["--count", str(COUNT), "--out", out], 20.0)
    base_peak, code0, _, _ = bench_memory.run(small, ["--count", str(COUNT), "--out", out], 20.0)
    assert code == code0 == 0, err[-500:]
    field = 12 * N ** 3
    assert roomy_peak - base_peak > tight["own"] + 0.8 * field


def test_each_worker_of_a_pool_gets_its_share_of_the_budget():
    from ptree_addon.app.farm.job import worker_share
    from ptree_addon.io import memory
    assert worker_share({"workers": 4}) == 4
    assert worker_share({"workers": 1}) == 1                       # frames in this process
    assert worker_share({"workers": 1, "blender": "blender"}) == 1
    assert worker_share({"workers": 0}) == (len(os.sched_getaffinity(0)) or 1)
    assert worker_share({"dask": "local:3", "workers": 0}) == 3
    assert worker_share({"dask": "tcp://host:8786", "workers": 0}) == 1   # other machines
    assert memory.share_gib(2.0, 4) == 0.5
    assert memory.share_gib(0, 2) == memory.default_budget() / 2 / 2**30
