"""Read time and peak memory of each scientific volume reader on a 256^3-class volume.

    .venv-test-np1/bin/python tests/benchmarks/formats.py [--n 256] [--keep DIR] [--only MRC]

Each file is written by the format's own library (as in tests/io/format_files.py), then read
by ``ptree_addon.io.formats.read`` in a fresh child process, three times; the table gives the
median wall time and the child's peak resident memory above what it held before the read
(the libraries imported), in MiB and in multiples of the float32 grid (n^3 x 4 bytes).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

CHILD = r"""
import json, sys, time
sys.path.insert(0, {root!r})


def status(key):         # KiB; VmHWM is this process's own (ru_maxrss would carry the parent's)
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(key + ":"))

from ptree_addon.io import formats
import mrcfile, nibabel, tifffile, pydicom        # imported before the baseline
path = {path!r}
base = status("VmRSS")
t = time.perf_counter()
g = formats.read(path)
dt = time.perf_counter() - t
peak = status("VmHWM")
print(json.dumps({{"seconds": dt, "peak_kib": peak - base, "shape": list(g.shape),
                   "format": g.meta["format"]}}))
"""


def volume(n):
    i = np.indices((n, n, n), dtype=np.float32) / n - 0.5
    r2 = (i ** 2).sum(axis=0)
    return np.where(r2 < 0.16, 1000.0 * (0.16 - r2), 0.0).astype(np.float32)


def write_all(d, n):
    import mrcfile
    import nibabel as nib
    import tifffile
    from tests.io import format_files as tf
    v = volume(n)
    out = {}
    p = os.path.join(d, "v.mrc")
    with mrcfile.new(p, overwrite=True) as m:
        m.set_data(np.ascontiguousarray(v.transpose(2, 1, 0)))
        m.voxel_size = 1.1
    out["MRC float32 (.mrc)"] = p
    p = os.path.join(d, "v.map.gz")
    with mrcfile.new(p, overwrite=True, compression="gzip") as m:
        m.set_data(np.ascontiguousarray(v.transpose(2, 1, 0)))
        m.voxel_size = 1.1
    out["MRC float32 (.map.gz)"] = p
    img = nib.Nifti1Image(v.astype(np.int16), np.diag([1.0, 1.0, 2.0, 1.0]))
    img.header.set_slope_inter(0.5, 0.0)
    out["NIfTI int16 + scl_slope (.nii)"] = os.path.join(d, "v.nii")
    nib.save(img, out["NIfTI int16 + scl_slope (.nii)"])
    out["NIfTI float32 (.nii.gz)"] = os.path.join(d, "v.nii.gz")
    nib.save(nib.Nifti1Image(v, np.eye(4)), out["NIfTI float32 (.nii.gz)"])
    out["OME-TIFF uint16"] = os.path.join(d, "v.ome.tif")
    tifffile.imwrite(out["OME-TIFF uint16"], v.transpose(2, 1, 0).astype(np.uint16),
                     metadata={"axes": "ZYX", "PhysicalSizeX": 0.5, "PhysicalSizeY": 0.5,
                               "PhysicalSizeZ": 1.0})
    out[f"DICOM series ({n} files, uint16)"] = os.path.join(d, "dcm")
    row, col, normal = tf.oblique()
    tf.write_series(out[f"DICOM series ({n} files, uint16)"],
                    v.transpose(2, 1, 0).astype(np.uint16), row, col, normal, [0, 0, 0],
                    1.0, 1.0, order=list(range(n)))
    out[".vti float32 appended raw"] = tf.write_vti(os.path.join(d, "raw.vti"), v,
                                                    encoding="raw")
    out[".vti float32 zlib"] = tf.write_vti(os.path.join(d, "zlib.vti"), v, encoding="raw",
                                            compress=True)
    return out


def measure(path, reps=3):
    runs = []
    for _ in range(reps):
        r = subprocess.run([sys.executable, "-c", CHILD.format(root=ROOT, path=path)],
                           capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            raise SystemExit(r.stderr[-2000:])
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    runs.sort(key=lambda x: x["seconds"])
    return runs[len(runs) // 2], max(x["peak_kib"] for x in runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--keep", default="")
    ap.add_argument("--only", default="", help="rows whose name holds this text")
    a = ap.parse_args()
    d = a.keep or tempfile.mkdtemp(prefix="ptree-formats-")
    os.makedirs(d, exist_ok=True)
    try:
        files = write_all(d, a.n)
        grid_mib = a.n ** 3 * 4 / 2 ** 20
        print(f"| format | file | read | peak memory above baseline |")
        print("|---|---|---|---|")
        for name, path in files.items():
            if a.only not in name:
                continue
            size = sum(os.path.getsize(os.path.join(path, f)) for f in os.listdir(path)) \
                if os.path.isdir(path) else os.path.getsize(path)
            run, peak = measure(path)
            mib = peak / 1024
            print(f"| {name} | {size / 2**20:.0f} MiB | {run['seconds']:.2f} s | "
                  f"{mib:.0f} MiB ({mib / grid_mib:.1f}x the float32 grid) |", flush=True)
    finally:
        if not a.keep:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
