"""The batch on a real Dask cluster: a scheduler and two workers started here on 127.0.0.1 (free
ports; stopped at the end; every wait bounded), a 16-frame sequence submitted with
``--dask tcp://...``, and one worker killed (SIGKILL) while it runs: the frames it held are
done by the other, every frame is written once, whole, and the same bytes as one worker writes.
Also ``--dask local:N`` (a LocalCluster of the run's own).
"""
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("bpy", reason="needs the bpy wheel (tests/run.sh makes .venv-test-bpy50)")
pytest.importorskip("distributed", reason="needs distributed (pip install 'ptree_addon[farm]'; "
                                          "tests/run.sh installs it in the bpy50 environment)")

from ptree_addon.app.farm import manifest
from ptree_addon.io import outputs  # noqa: E402
from tests.blender.test_animation import blob  # noqa: E402
from tests.app.test_pool import ROOT, env, files, run, wait_for, worker_pids  # noqa: E402

FRAMES = 16


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


@pytest.fixture
def cluster(tmp_path):
    """(scheduler address, [worker processes]): a real `dask scheduler` and two `dask worker`
    processes (no nanny: a killed worker stays dead), each frame held 0.4 s."""
    port = free_port()
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = []

    def spawn(name, args, e):
        log = open(logs / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, "-m"] + args, cwd=ROOT, env=e, stdout=log,
                             stderr=subprocess.STDOUT)
        procs.append(p)
        return p
    try:
        spawn("scheduler", ["distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                            "--port", str(port), "--no-dashboard"], env())
        wait_for(lambda: _listening(port), timeout=60, what="the scheduler")
        address = f"tcp://127.0.0.1:{port}"
        workers = [spawn(f"worker{i}", ["distributed.cli.dask_worker", address, "--nthreads",
                                        "1", "--no-nanny", "--no-dashboard", "--host",
                                        "127.0.0.1", "--name", f"w{i}", "--death-timeout",
                                        "60"], env(pause=0.4))
                   for i in range(2)]
        from distributed import Client
        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=90)
        yield address, workers
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)


@pytest.fixture(scope="module")
def seq16(tmp_path_factory):
    """A blob drifting half a voxel a frame through 16^3, 16 frames (seq_0001.vdb ...)."""
    from ptree_addon.io import vdb
    folder = tmp_path_factory.mktemp("seq16")
    for f in range(1, FRAMES + 1):
        vdb.write_vdb(str(folder / f"seq_{f:04d}.vdb"), {"density": blob(16, 4.0 + 0.5 * f)},
                      voxel_size=0.1)
    return str(folder / "seq_0001.vdb")


def _args(seq, out, *more):
    return ["--volume", seq, "--sequence", "--frames", f"1-{FRAMES}", "--count", "300",
            "--points", str(out / "g_####.npz")] + list(more)


def test_a_real_cluster_losing_a_worker_still_writes_every_frame_once(seq16, cluster,
                                                                      tmp_path):
    address, workers = cluster
    ref = tmp_path / "ref"
    ref.mkdir()
    r = run(_args(seq16, ref, "--workers", "1"))
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "out"
    out.mkdir()
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "ptree_addon.batch"] +
                         _args(seq16, out, "--dask", address, "--chunk", "2"),
                         cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        mpath = str(out / "g.ptree.json")
        # both workers have done frames (each holds a chunk): kill one mid-run
        wait_for(lambda: len({e["worker"] for e in manifest.Manifest(mpath).frames().values()})
                 >= 2, timeout=180, what="both workers' first frames")
        victim = workers[0]
        frame_procs = worker_pids(victim.pid)
        victim.send_signal(signal.SIGKILL)           # a Dask worker lost mid-run
        stdout, stderr = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, stdout[-2000:] + stderr[-3000:]
    assert f"{FRAMES}/{FRAMES} frames done, 0 failed" in stdout
    assert victim.wait(timeout=10) == -signal.SIGKILL and workers[1].poll() is None
    assert files(out) == files(ref)                 # every frame, whole, the same bytes
    assert not [t for t in os.listdir(out) if outputs.TAG in t]
    m = manifest.Manifest(mpath).frames()
    assert sorted(m) == list(range(1, FRAMES + 1))
    assert len({e["worker"] for e in m.values()}) >= 2      # both workers did frames
    # the killed worker's frame process went with it
    wait_for(lambda: not [q for q in frame_procs if os.path.exists(f"/proc/{q}") and
                          open(f"/proc/{q}/stat").read().split()[2] != "Z"],
             timeout=30, what="the killed worker's frame process to end")
    assert time.monotonic() - t0 < 300


def test_a_local_dask_cluster(seq16, tmp_path):
    r = run(_args(seq16, tmp_path, "--frames", "3-6", "--dask", "local:2"), timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "Dask (local:2)" in r.stdout and "4/4 frames done" in r.stdout
    assert sorted(files(tmp_path)) == [f"g_{f:04d}.npz" for f in range(3, 7)]


def test_an_unreachable_scheduler_is_one_line(seq16, tmp_path):
    r = run(_args(seq16, tmp_path, "--dask", f"tcp://127.0.0.1:{free_port()}"), timeout=120)
    assert r.returncode == 1 and "cannot reach the Dask scheduler" in r.stderr
    assert "Traceback" not in r.stderr
