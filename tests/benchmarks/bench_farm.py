"""The farm's throughput: frames per minute of the batch over a sequence with 1 and 2 workers of
the local pool and with Dask (a LocalCluster of 2 workers), side by side in one run, and what a
task costs besides its frame. Prints markdown tables and the machine's load during each run.

    .venv-test-bpy50/bin/python tests/benchmarks/bench_farm.py          # 16 x 128^3, 10^5, ~35 min
    .venv-test-bpy50/bin/python tests/benchmarks/bench_farm.py --n 64 --count 20000 --resolution 320 240

1. A 16-frame n^3 sequence (default 128^3) of two smooth blobs drifting and swelling, one
   OpenVDB file a frame.
2. Each configuration runs the real CLI (``python -m ptree_addon.batch --frames 1-16 --points
   ... --render ... --redo``) in a fresh process: ``--workers 1`` (the frames in the batch's own
   process), ``--workers 2`` (two kept worker processes), ``--dask local:2``, and ``--workers 1``
   pinned to one core (sched_setaffinity). A single worker's render already spreads over both
   cores (Blender's and the software GL's threads), so on two cores "2 workers against 1" is
   bounded by what that one worker leaves idle; against one core it is the farm's own scaling.
   The order is symmetric (0 1 2 3 3 2 1 0), so a load that drifts evens out. Every frame:
   10^5 glyphs (its velocity from its neighbours), its .npz, a Workbench render (960 x 720).
   The same again without the render (points only), where a task's own cost shows more.
3. Load: the CPU each run's own processes used and what every other process of the machine
   (colleagues' jobs) used meanwhile, in cores: the run's process tree and the others sampled
   from /proc every 0.25 s, checked against getrusage and the machine's busy time (/proc/stat).
4. Per-task overhead: a worker's start-up (Blender, the add-on, the source; the batch reports
   it) paid once per kept worker, then each task's time besides its frames (the batch reports
   it), against a fresh batch process per one-frame task (what a farm that starts Blender for
   every frame pays): the process's wall time minus the frame's own (from the manifest).
"""
import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

HZ = os.sysconf("SC_CLK_TCK")


def plume(n: int, f: int, frames: int) -> np.ndarray:
    """Two blobs drifting along x and swelling over the frames, zero below 1e-3 (empty space)."""
    t = (f - 1) / max(frames - 1, 1)
    c = (np.arange(n, dtype=np.float32) + 0.5) / n
    x, y, z = c[:, None, None], c[None, :, None], c[None, None, :]
    s = 0.07 + 0.03 * t
    a = np.exp(-((x - 0.30 - 0.25 * t) ** 2 + (y - 0.4) ** 2 + (z - 0.5) ** 2) / (2 * s * s))
    b = 0.6 * np.exp(-((x - 0.70 - 0.1 * t) ** 2 + (y - 0.62) ** 2 + (z - 0.45 + 0.1 * t) ** 2)
                     / (2 * 0.06 ** 2))
    v = (a + b).astype(np.float32)
    v[v < 1e-3] = 0
    return v


def write_sequence(folder: str, n: int, frames: int) -> str:
    from ptree_addon.io import vdb
    for f in range(1, frames + 1):
        vdb.write_vdb(os.path.join(folder, f"plume_{f:04d}.vdb"), {"density": plume(n, f, frames)},
                      voxel_size=1.0 / n)
    return os.path.join(folder, "plume_0001.vdb")


def busy_seconds() -> float:
    """CPU seconds this machine has been busy (all cores), from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = (v + [0] * 8)[:8]
    return (user + nice + system + irq + softirq + steal) / HZ


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _procs() -> dict:
    """pid -> (parent pid, CPU seconds so far) of every process, from /proc."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                rest = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[int(d)] = (int(rest[1]), (int(rest[11]) + int(rest[12])) / HZ)
    return out


class CpuSampler(threading.Thread):
    """CPU seconds used, while a run goes, by the run's process tree and by every other
    process of the machine (a colleague's job, the kernel), sampled from /proc every 0.25 s."""

    def __init__(self, root: int):
        super().__init__(daemon=True)
        self.root, self.ours, self.others = root, 0.0, 0.0
        self.stop = threading.Event()
        self.last = _procs()

    def _sample(self):
        now = _procs()
        for pid, (ppid, cpu) in now.items():
            d = cpu - self.last[pid][1] if pid in self.last else cpu
            q, mine = pid, False
            for _ in range(64):                  # is the run an ancestor?
                if q == self.root:
                    mine = True
                    break
                if q not in now or q <= 1:
                    break
                q = now[q][0]
            if mine:
                self.ours += max(d, 0.0)
            else:
                self.others += max(d, 0.0)
        self.last = now

    def run(self):
        while not self.stop.wait(0.25):
            self._sample()
        self._sample()


def batch(args, env=None, cores=None):
    """(wall seconds, CPU seconds of the run, others' CPU seconds meanwhile, stdout); the run
    and its processes on ``cores`` only (a set of CPU numbers) when given."""
    env = dict(os.environ, PYTHONPATH=ROOT, **(env or {}))
    t0, b0, c0 = time.perf_counter(), busy_seconds(), children_cpu()
    pin = (lambda: os.sched_setaffinity(0, cores)) if cores else None
    p = subprocess.Popen([sys.executable, "-m", "ptree_addon.batch"] + args, cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=pin)
    sampler = CpuSampler(p.pid)
    sampler.start()
    stdout, stderr = p.communicate()
    wall = time.perf_counter() - t0
    sampler.stop.set()
    sampler.join()
    r = subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)
    # the sampler misses what processes used after its last look before they ended; the
    # run's waited-for processes are all in getrusage: the larger of the two is the run's,
    # and the rest of the machine's busy time is the others'
    ours = max(sampler.ours, children_cpu() - c0)
    others = max(sampler.others, busy_seconds() - b0 - ours, 0.0)
    if r.returncode != 0:
        sys.exit(f"batch failed ({r.returncode}): {' '.join(args)}\n{r.stdout[-2000:]}\n"
                 f"{r.stderr[-3000:]}")
    return wall, ours, others, r.stdout


def manifest_seconds(folder: str, stem: str) -> dict:
    with open(os.path.join(folder, f"{stem}.ptree.json")) as f:
        return {int(k): e["seconds"] for k, e in json.load(f)["frames"].items()}


# (name, options, the cores the run may use: None = all)
CONFIGS = (("pool, 1 worker", ["--workers", "1"], None),
           ("pool, 2 workers", ["--workers", "2"], None),
           ("Dask, 2 workers", ["--dask", "local:2"], None),
           ("1 worker on 1 core", ["--workers", "1"], {0}))


def one_run(first, work, frames, common, render: bool, name: str, opts, cores) -> dict:
    out = tempfile.mkdtemp(dir=work, prefix="out-")
    args = ["--volume", first, "--sequence", "--frames", f"1-{frames}", "--redo",
            "--points", os.path.join(out, "g_####.npz")] + common + opts
    if render:
        args += ["--render", os.path.join(out, "r_####.png")]
    la0 = os.getloadavg()[0]
    wall, ours, others, stdout = batch(args, cores=cores)
    start = re.search(r"worker start-up ([\d.]+) s each", stdout)
    task = re.search(r"a task's overhead besides its frames ([\d.]+) ms", stdout)
    secs = manifest_seconds(out, "g")
    shutil.rmtree(out)
    r = {"name": name, "wall": wall, "frames": frames, "frame_s": list(secs.values()),
         "startup": float(start.group(1)) if start else float("nan"),
         "task_ms": float(task.group(1)) if task else float("nan"),
         "ours": ours, "others": others, "load": (la0, os.getloadavg()[0])}
    print(f"  {name}: {wall:.1f} s, {60.0 * frames / wall:.2f} frames/min (the run used "
          f"{ours / wall:.2f} cores, others {others / wall:.2f} meanwhile)", flush=True)
    return r


def throughput(first, work, frames, common, render: bool, order) -> list:
    """The configurations in ``order`` (indices into CONFIGS; a symmetric order such as
    0 1 2 1 0 evens out a load that drifts), then one row per configuration: its runs pooled."""
    runs = [one_run(first, work, frames, common, render, *CONFIGS[i]) for i in order]
    rows = []
    for name, _, _ in CONFIGS:
        mine = [r for r in runs if r["name"] == name]
        if not mine:
            continue
        wall = sum(r["wall"] for r in mine)
        rows.append({"name": name, "runs": len(mine), "wall": wall / len(mine),
                     "fpm": 60.0 * sum(r["frames"] for r in mine) / wall,
                     "frame_s": float(np.median([x for r in mine for x in r["frame_s"]])),
                     "startup": float(np.mean([r["startup"] for r in mine])),
                     "task_ms": float(np.mean([r["task_ms"] for r in mine])),
                     "ours": sum(r["ours"] for r in mine) / wall,
                     "cpu_per_frame": sum(r["ours"] for r in mine)
                     / sum(r["frames"] for r in mine),
                     "others": sum(r["others"] for r in mine) / wall,
                     "load": (min(r["load"][0] for r in mine), max(r["load"][1] for r in mine))})
    return rows


def fresh_process_overhead(first, work, common, render: bool, frame: int = 2, repeat: int = 2):
    """Seconds a one-frame task costs besides its frame when it starts its own batch process."""
    best = None
    for _ in range(repeat):
        out = tempfile.mkdtemp(dir=work, prefix="one-")
        args = ["--volume", first, "--sequence", "--frames", str(frame), "--workers", "1",
                "--points", os.path.join(out, "g_####.npz")] + common
        if render:
            args += ["--render", os.path.join(out, "r_####.png")]
        wall, _, _, _ = batch(args)
        own = manifest_seconds(out, "g")[frame]
        shutil.rmtree(out)
        best = min(best, wall - own) if best is not None else wall - own
    return best


def table(rows, title):
    by = {r["name"]: r for r in rows}
    base = by.get(CONFIGS[0][0], rows[0])["fpm"]
    core = by.get(CONFIGS[3][0])
    print(f"\n### {title}\n")
    print("| run | runs | wall (s) | frames/min | vs 1 worker | vs 1 worker on 1 core | median "
          "frame (s) | worker start-up (s) | task overhead (ms) | CPU of the run (cores) | CPU "
          "per frame (s) | others meanwhile (cores) | load avg |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        vs_core = f"{r['fpm'] / core['fpm']:.2f}x" if core else "-"
        print(f"| {r['name']} | {r['runs']} | {r['wall']:.1f} | {r['fpm']:.2f} | "
              f"{r['fpm'] / base:.2f}x | {vs_core} | {r['frame_s']:.2f} | {r['startup']:.2f} | "
              f"{r['task_ms']:.1f} | {r['ours']:.2f} | {r['cpu_per_frame']:.2f} | "
              f"{r['others']:.2f} | {r['load'][0]:.2f}-{r['load'][1]:.2f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--count", default="100000")
    ap.add_argument("--resolution", type=int, nargs=2, default=(960, 720))
    ap.add_argument("--no-render", action="store_true", help="the points-only table only")
    ap.add_argument("--order", default="0 1 2 3 3 2 1 0", help="configurations to run, in "
                    "order (0: 1 worker, 1: 2 workers, 2: Dask with 2, 3: 1 worker pinned to "
                    "one core); default 0 1 2 3 3 2 1 0")
    a = ap.parse_args()
    import bpy  # noqa: F401  (the bpy wheel: openvdb to write the sequence)
    cores = len(os.sched_getaffinity(0))
    print(f"machine: {cores} cores, {os.cpu_count()} CPUs; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    work = tempfile.mkdtemp(prefix="ptree-bench-farm-")
    try:
        t = time.perf_counter()
        first = write_sequence(work, a.n, a.frames)
        print(f"sequence: {a.frames} frames of {a.n}^3 in {time.perf_counter() - t:.1f} s")
        common = ["--count", a.count, "--resolution", str(a.resolution[0]), str(a.resolution[1])]
        print("points only:")
        order = [int(i) for i in a.order.split()]
        pts = throughput(first, work, a.frames, common, False, order)
        ren = None
        if not a.no_render:
            print("points and a Workbench render per frame:")
            ren = throughput(first, work, a.frames, common, True, order)
        print("per-task overhead of a fresh process:")
        fresh_pts = fresh_process_overhead(first, work, common, render=False)
        fresh_ren = None if a.no_render else fresh_process_overhead(first, work, common, True)
        print(f"\n{a.frames} frames of {a.n}^3, {a.count} glyphs a frame"
              + ("" if a.no_render else f", Workbench {a.resolution[0]} x {a.resolution[1]}"))
        table(pts, "Points only (.npz per frame)")
        if ren:
            table(ren, "Points and a Workbench render per frame")
        print("\n### What a task costs besides its frame\n")
        by = {r["name"]: r for r in pts}
        pool2, dask2 = by.get(CONFIGS[1][0]), by.get(CONFIGS[2][0])
        if pool2 or dask2:
            print("- a kept worker's start-up (Blender, the add-on, the source), paid once per "
                  "worker: " + ", ".join(f"{r['startup']:.2f} s ({what})" for r, what in
                                         ((pool2, "pool"), (dask2, "a Dask worker's frame "
                                                            "process")) if r))
            print("- then a task (a chunk of frames sent to a kept worker) costs besides its "
                  "frames: " + ", ".join(f"{r['task_ms']:.1f} ms ({what})" for r, what in
                                         ((pool2, "pool"), (dask2, "inside the Dask task"))
                                         if r))
        one = by.get(CONFIGS[0][0]) or pts[0]
        print(f"- a fresh batch process per one-frame task (points only): {fresh_pts:.2f} s, "
              f"i.e. {fresh_pts / one['frame_s']:.1f}x the frame itself "
              f"({one['frame_s']:.2f} s)")
        if ren:
            one = {r["name"]: r for r in ren}.get(CONFIGS[0][0]) or ren[0]
            print(f"- the same with the render: {fresh_ren:.2f} s, "
                  f"{100 * fresh_ren / one['frame_s']:.0f}% of the frame "
                  f"({one['frame_s']:.2f} s)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
