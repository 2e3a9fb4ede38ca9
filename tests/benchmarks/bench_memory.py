"""The memory budget's promise (issue 26), measured: a batch scatter accepted under ``--budget B``
uses at most B. Prints one row a case. Needs a bpy wheel (openvdb comes with it).

    .venv-test-bpy50/bin/python tests/benchmarks/bench_memory.py            # 384^3, 10^5 glyphs
    .venv-test-bpy50/bin/python tests/benchmarks/bench_memory.py --n 256 --count 20000

For each case: the estimate is what the refusal states under a budget far too small ("... 1.27
GiB in all"); the budget is then set 5% above it, and the case runs in a child process. Own use
is the child's peak RSS (``ru_maxrss`` of its waited children, read in a wrapper process so no
other child counts) minus the same command's peak on a 16^3 volume (Blender, numpy and the
add-on themselves). ``tests/blender/test_memory_budget.py`` asserts the same on smaller cases.
"""
import argparse
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
GIB = 1 << 30
UNITS = {"KiB": 1 << 10, "MiB": 1 << 20, "GiB": 1 << 30}

DENSE = ["--sparse", "OFF"]           # the dense path, whatever the budget (AUTO would pick)
CASES = (("--orient NONE", DENSE + ["--orient", "NONE"]),
         ("--orient GRADIENT (the default)", DENSE),
         ("--importance GRADIENT", DENSE + ["--importance", "GRADIENT"]),
         ("--order 1 --orient NONE", DENSE + ["--order", "1", "--orient", "NONE"]),
         ("--order 2", DENSE + ["--order", "2"]),
         ("--slice Z=0.5", DENSE + ["--slice", "Z=0.5"]),
         ("--frames 1 (an animated frame)", DENSE + ["--frames", "1"]),
         ("--sparse ON --orient NONE", ["--sparse", "ON", "--orient", "NONE"]),
         ("--sparse ON --order 1 --slice Z=0.5", ["--sparse", "ON", "--orient", "NONE",
                                                  "--order", "1", "--slice", "Z=0.5"]))

_WRAPPER = """
import resource, subprocess, sys
r = subprocess.run(sys.argv[1:], capture_output=True, text=True)
sys.stdout.write(f"PEAK {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss} {r.returncode}\\n")
sys.stdout.write(r.stdout[-3000:])
sys.stderr.write(r.stderr[-3000:])
"""


def make_volume(path: str, n: int) -> None:
    """A dense n^3 float grid, every voxel active: two blobs over a floor of 0.05."""
    code = (
        "import sys, numpy as np, bpy\n"
        f"sys.path.insert(0, {ROOT!r})\n"
        "from ptree_addon.io import vdb_write\n"
        f"n = {n}\n"
        "x = (np.arange(n, dtype=np.float32) + 0.5) / n\n"
        "X, Y, Z = np.meshgrid(x, x, x, indexing='ij')\n"
        "v = np.exp(-((X - .35)**2 + (Y - .4)**2 + (Z - .45)**2) / 0.02) + "
        "0.6 * np.exp(-((X - .7)**2 + (Y - .65)**2 + (Z - .6)**2) / 0.01)\n"
        f"vdb_write.write_vdb({path!r}, {{'density': (v + 0.05).astype(np.float32)}}, "
        "voxel_size=1.0 / n)\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def run(volume: str, args: list, budget: float) -> tuple:
    """(peak bytes, exit code, stdout, stderr) of one batch run in its own child process."""
    cmd = [sys.executable, "-c", _WRAPPER, sys.executable, "-m", "ptree_addon.batch",
           "--volume", volume, "--budget", repr(budget)] + args
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    head, _, rest = r.stdout.partition("\n")
    _, kib, code = head.split()
    return int(kib) * 1024, int(code), rest, r.stderr


def estimate(volume: str, args: list, small_budget: float = 0.03) -> float:
    """The bytes the scatter's last refusal says it needs: under a tiny budget the first check
    refuses (the reader's dense copy, or a sparse grid's loaded size); the budget is then set
    just above each refusal's figure until a run is accepted, so every check a scatter passes
    (the read, the build with what it holds beside) has had its say."""
    budget, need = small_budget, None
    for _ in range(6):
        _, code, out, err = run(volume, args, budget)
        if code == 0:
            if need is None:
                raise RuntimeError(f"accepted under {budget} GiB: no estimate to read")
            return need
        m = re.search(r"([\d.]+) (KiB|MiB|GiB) in all", err) or \
            re.search(r"(?:need|needs) ([\d.]+) (KiB|MiB|GiB)", err)
        if m is None:
            raise RuntimeError(f"no refusal to read the estimate from: {err[-800:]}")
        need = float(m.group(1)) * UNITS[m.group(2)] * (1 + 5e-3)   # the figure is rounded
        budget = need / GIB
    raise RuntimeError(f"still refused after 6 tries: {err[-800:]}")


def measure(small: str, big: str, args: list, count: int, out_blend: str) -> dict:
    """Estimate, budget 5% above it, own use over the small volume's run."""
    common = args + ["--count", str(count), "--out", out_blend]
    need = estimate(big, common)
    budget = 1.05 * need / GIB
    base, code0, _, err0 = run(small, common, budget)
    peak, code, out, err = run(big, common, budget)
    if code0 or code:
        raise RuntimeError(f"exit {code0}/{code}: {err0[-500:]} {err[-800:]}")
    return {"estimate": need, "budget": budget * GIB, "own": peak - base, "out": out}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=384)
    ap.add_argument("--count", type=int, default=100000)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="ptree_bench_memory_") as d:
        small, big = os.path.join(d, "small.vdb"), os.path.join(d, f"dense{a.n}.vdb")
        make_volume(small, 16)
        make_volume(big, a.n)
        print(f"dense {a.n}^3 VDB (every voxel active, {a.n ** 3 * 4 / GIB:.3f} GiB as float32), "
              f"{a.count:,} glyphs, --out; own use = peak RSS - the same command's on 16^3\n")
        print("| case | estimate | budget | own use | own / budget | own / estimate |")
        print("|---|---|---|---|---|---|")
        for name, args in CASES:
            r = measure(small, big, args, a.count, os.path.join(d, "out.blend"))
            print(f"| `{name}` | {r['estimate'] / GIB:.2f} GiB | {r['budget'] / GIB:.2f} GiB | "
                  f"{r['own'] / GIB:.2f} GiB | {r['own'] / r['budget']:.2f} | "
                  f"{r['own'] / r['estimate']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
