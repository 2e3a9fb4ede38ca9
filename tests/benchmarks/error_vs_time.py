"""Error against time: the probability tree (random, jitter, sobol), Blender's Distribute Points
in Volume node and a flat inverse-CDF baseline, on the same volumes and the same N.

    .venv-test-bpy50/bin/python tests/benchmarks/error_vs_time.py            # full: ~8 min on 2 cores
    .venv-test-bpy50/bin/python tests/benchmarks/error_vs_time.py --quick    # ~1 min, smaller volumes

The full run writes docs/error_vs_time.md and docs/error_vs_time_*.png; --quick writes to
/tmp/error_vs_time_quick unless --out is given. --save-raw FILE keeps the measurements (a
pickle) and --from-raw FILE rewrites the report from them without measuring again. One process,
bpy imported as a module (the bpy 5.0.1 wheel; 4.5 works too); dev-only needs: matplotlib, scipy.

Methods. ``tree <pattern>``: ProbabilityTree.sample(N, seed, pattern, return_pdf=True) on the grid
the add-on reads (the active box of the VDB, index space). ``native``: Blender's Distribute
Points in Volume (Random), evaluated through the depsgraph on a volume object of the same file,
its Density set so the expected count is N (Density * sum(value * voxel volume) = N); its world
points are read back and mapped to index space with the grid's transform. ``flat``: inverse CDF
over all voxels (np.searchsorted on the cumulative sum) with uniform jitter inside the voxel.

Metrics. Distribution error: TV distance between the sample histogram and the exact target mass
on bins^k equal bins (8 and 32 per axis; ptree_addon.sampling.convergence). Integration error: RMS over
seeds of the relative error of the MC estimate of the integral of f*g, g = 1 + 0.5 sin(2 pi x)
cos(2 pi y) z on the unit box: mean(f g / pdf) with the returned pdf, and for the native node
(1/E[N]) sum g(x_i) * integral(f). Collisions: fraction of glyphs whose nearest neighbour is closer
than half the expected local spacing (pdf(x) N)^(-1/k). Times are medians over the seeds of one
call; ratios to the native node are taken seed by seed (same loop iteration), then the median.
Also: the native node's count statistics, a 256^3 timing (tree sample alone and the add-on's
Scatter operator, tree cached), slices (exact unify against the paper's one-pass unify), a tree
tolerance sweep, and the power-law fits recorded in ptree_addon/sampling/convergence.py.
"""
import argparse
import gc
import math
import os
import pickle
import platform
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from ptree_addon.sampling import convergence  # noqa: E402
from ptree_addon.core import ProbabilityTree  # noqa: E402
from ptree_addon.blender.read import image_read  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.benchmarks.native import native_group  # noqa: E402
from tests.volumes import blobs, stiff  # noqa: E402

PATTERNS = ("sobol", "curve", "jitter", "random")
GOAL_PATTERNS = ("sobol", "curve")
TREE = tuple(f"tree {p}" for p in PATTERNS)
METHODS = TREE + ("native", "flat")
BINS = (8, 32)
COLORS = {"tree sobol": "tab:blue", "tree curve": "tab:green", "tree jitter": "tab:cyan",
          "tree random": "tab:purple",
          "native": "tab:red", "flat": "tab:gray"}
T_START = time.perf_counter()


def log(msg):
    print(f"[{time.perf_counter() - T_START:7.1f}s] {msg}", file=sys.stderr, flush=True)


def timed(fn, *a, **kw):
    gc.collect()
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t0


def median_time(fn, runs):
    return statistics.median(timed(fn)[1] for _ in range(runs))


# ------------------------------------------------------------------------------ configuration
def config(quick: bool) -> dict:
    if quick:
        return dict(quick=True, blobs=64, stiff=32, timing=128, profile=64,
                    N=[10**3, 3162, 10**4, 31623, 10**5], seeds=6, seeds_big=6,
                    timing_N=[10**4, 10**5], timing_runs=3,
                    slice_N=10**4, slice_planes=2, tol=[0.0, 1e-2, 0.1], tol_N=10**5,
                    coll_seeds=1)
    return dict(quick=False, blobs=128, stiff=64, timing=256, profile=128,
                N=[10**3, 3162, 10**4, 31623, 10**5, 316228, 10**6], seeds=16, seeds_big=8,
                timing_N=[10**4, 10**5, 10**6], timing_runs=5,
                slice_N=10**5, slice_planes=5, tol=[0.0, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3],
                tol_N=10**6, coll_seeds=2)


# ---------------------------------------------------------------------------------- volumes
class Volume:
    """A grid in the add-on's index space (voxel i on an axis spans [i, i+1)), the exact target
    quantities, and for 3D volumes the VDB file and transform the native node sees."""

    def __init__(self, key, label, values, path=None, index_to_world=None, note=""):
        self.key, self.label, self.note = key, label, note
        self.values = np.ascontiguousarray(values, dtype=np.float32)
        self.shape = self.values.shape
        self.k = self.values.ndim
        self.path, self.index_to_world = path, index_to_world
        v = self.values.astype(np.float64)
        self.total = float(v.sum())
        self.flat_values = v.ravel()
        self.bounds = np.array([[0.0, float(n)] for n in self.shape])
        self.masses = {b: convergence.bin_masses(v, b) for b in BINS}
        self.integral = exact_integral(v)
        self.active = int(np.count_nonzero(v))

    @property
    def has_native(self):
        return self.path is not None


def g_of(x, shape):
    u = x / np.asarray(shape, dtype=np.float64)
    g = 0.5 * np.sin(2 * np.pi * u[:, 0])
    if u.shape[1] >= 2:
        g = g * np.cos(2 * np.pi * u[:, 1])
    if u.shape[1] >= 3:
        g = g * u[:, 2]
    return 1.0 + g


def exact_integral(v):
    """Integral of f g over the index box, f constant per voxel: separable per-voxel integrals."""
    factors = []
    for a, n in enumerate(v.shape):
        i = np.arange(n, dtype=np.float64)
        if a == 0:
            f = n / (2 * np.pi) * (np.cos(2 * np.pi * i / n) - np.cos(2 * np.pi * (i + 1) / n))
        elif a == 1:
            f = n / (2 * np.pi) * (np.sin(2 * np.pi * (i + 1) / n) - np.sin(2 * np.pi * i / n))
        else:
            f = (2 * i + 1) / (2 * n)
        factors.append(f)
    t = v
    for f in reversed(factors):
        t = t @ f
    return float(v.sum() + 0.5 * t)


def separable(n):
    c = (np.arange(n) + 0.5) / n
    a = np.exp(-0.5 * ((c - 0.4) / 0.12) ** 2) + 0.5 * np.exp(-0.5 * ((c - 0.72) / 0.05) ** 2)
    a[a < 1e-3] = 0
    b = 1.0 + 0.8 * np.sin(3 * np.pi * c)
    b = np.clip(b, 0.05, None)
    z = np.exp(-0.5 * ((c - 0.5) / 0.15) ** 2)
    return (a[:, None, None] * b[None, :, None] * z[None, None, :]).astype(np.float32)


def vdb_volume(key, label, values, tmp, note=""):
    """Write ``values`` to a VDB (zeros stay inactive) and read it back as the add-on does."""
    path = os.path.join(tmp, f"{key}.vdb")
    n = max(values.shape)
    vdb.write_vdb(path, {"density": values}, voxel_size=1.0 / n)
    g = vdb.read_vdb(path)
    return Volume(key, label, g.values, path, g.index_to_world, note)


def make_volumes(cfg, tmp):
    vols = []
    n = cfg["blobs"]
    vols.append(vdb_volume(f"blobs{n}", f"blobs {n}^3", blobs(n), tmp,
                           "two Gaussian blobs cut to 0 below 1e-3 of the peak"))
    n = cfg["stiff"]
    vols.append(vdb_volume(f"stiff{n}", f"stiff {n}^3", stiff(n), tmp,
                           "8 hot voxels (1.0) over fog 1e-6..1e-3"))
    path = os.path.join(ROOT, "blend_examples", "plume.vdb")
    g = vdb.read_vdb(path)
    vols.append(Volume("plume", "plume.vdb", g.values, path, g.index_to_world,
                       "the bundled plume, grid 'density'"))
    ct = image_read.read_image_file(os.path.join(ROOT, "blend_examples", "cthead-8bit", "050.bmp"))
    vols.append(Volume("ct050", "CT slice 050 (2D)", ct.values,
                       note="cthead-8bit/050.bmp, luminance; tree and flat only"))
    n = cfg["profile"]
    prof = blobs(n).astype(np.float64).sum(axis=(1, 2))
    vols.append(Volume(f"profile{n}", f"1D profile {n}", prof,
                       note="blobs summed over y, z; tree and flat only (for the 1D fit)"))
    return vols


# -------------------------------------------------------------------------------- samplers
class Native:
    """Distribute Points in Volume (Random) on a volume object, through the depsgraph."""

    def __init__(self, vol: Volume, name):
        self.vol = vol
        v = bpy.data.volumes.new(name)
        v.filepath = vol.path
        self.obj = bpy.data.objects.new(name, v)
        bpy.context.scene.collection.objects.link(self.obj)
        group, dist = native_group(f"{name} native")
        self.group, self.dist = group, dist
        self.mod = self.obj.modifiers.new("native", 'NODES')
        self.mod.node_group = group
        self.voxel_volume = abs(float(np.linalg.det(vol.index_to_world[:3, :3])))
        self.inv = np.linalg.inv(np.asarray(vol.index_to_world, dtype=np.float64))
        self.set_count(1000)
        self.cold = timed(self.evaluate, 0)[1]       # first evaluation loads the VDB

    def set_count(self, n):
        self.n = n
        self.dist.inputs["Density"].default_value = n / (self.vol.total * self.voxel_volume)

    def evaluate(self, seed):
        self.dist.inputs["Seed"].default_value = int(seed) % (2**31 - 1)
        dg = bpy.context.evaluated_depsgraph_get()
        dg.update()
        self._geometry = self.obj.evaluated_get(dg).evaluated_geometry()  # keep it alive
        cloud = self._geometry.pointcloud
        return len(cloud.points) if cloud is not None else 0

    def read(self):
        cloud = self._geometry.pointcloud
        m = len(cloud.points) if cloud is not None else 0
        co = np.empty(3 * m, np.float32)
        if m:
            cloud.attributes["position"].data.foreach_get("vector", co)
        return co.reshape(-1, 3)

    def to_index(self, co):
        p = np.c_[co.astype(np.float64), np.ones(len(co))]
        return (p @ self.inv.T)[:, :3]

    def remove(self):
        vol = self.obj.data
        bpy.data.objects.remove(self.obj)
        bpy.data.volumes.remove(vol)
        bpy.data.node_groups.remove(self.group)


def flat_sample(cdf, shape, n, seed):
    rng = np.random.default_rng(seed)
    idx = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    idx = np.minimum(idx, cdf.size - 1)
    x = np.stack(np.unravel_index(idx, shape), axis=1) + rng.random((n, len(shape)))
    return x, idx


# -------------------------------------------------------------------------------- metrics
def voxel_of(x, shape):
    j = np.floor(x).astype(np.int64)
    return np.clip(j, 0, np.asarray(shape) - 1)


def metrics(vol, x, pdf, n_expected, collisions):
    """TVs, the integration estimate's relative error, zero-voxel hits and (optionally) the
    collision fraction of index-space points ``x`` (pdf None: a Poisson-like count, the native
    estimator)."""
    x = np.clip(x, vol.bounds[:, 0], np.nextafter(vol.bounds[:, 1], 0))
    out = {}
    for b in BINS:
        out[f"tv{b}"] = convergence.total_variation(
            convergence.histogram(x, vol.bounds, b), vol.masses[b])
    j = voxel_of(x, vol.shape)
    val = vol.values[tuple(j.T)].astype(np.float64)
    g = g_of(x, vol.shape)
    if pdf is not None:
        est = float(np.mean(val * g / pdf))
    else:
        est = float(g.sum()) * vol.total / n_expected
        # the same with the count it actually drew (self-normalised): no count noise
        out["rel_sn"] = float(np.mean(g)) * vol.total / vol.integral - 1.0
    out["rel"] = est / vol.integral - 1.0
    out["zero"] = float(np.mean(val <= 0))
    if collisions and vol.k >= 2:
        from scipy.spatial import cKDTree
        d = cKDTree(x).query(x, k=2)[0][:, 1]
        spacing = (val / vol.total * len(x)) ** (-1.0 / vol.k)
        out["coll"] = float(np.mean(d < 0.5 * spacing))
    return out


# ----------------------------------------------------------------------------- main study
def study_volume(vol, cfg, raw):
    log(f"{vol.label}: shape {vol.shape}, {vol.active} non-zero voxels")
    rec = raw.setdefault("volumes", {}).setdefault(vol.key, {})
    rec.update(label=vol.label, note=vol.note, shape=vol.shape, k=vol.k, active=vol.active,
               masses={b: vol.masses[b] for b in BINS})
    tree = None

    def build():
        nonlocal tree
        tree = ProbabilityTree.from_grid(vol.values, bounds=vol.bounds)
    rec["build_tree"] = median_time(build, 3)
    rec["tree"] = dict(leaves=tree.n_leaves, bytes=tree.nbytes, depth=tree.depth)
    cdf = None

    def build_flat():
        nonlocal cdf
        cdf = np.cumsum(vol.flat_values)
    rec["build_flat"] = median_time(build_flat, 3)
    native = Native(vol, vol.key) if vol.has_native else None
    if native is not None:
        rec["native_cold"] = native.cold
    methods = [m for m in METHODS if m != "native" or native is not None]
    rows = rec.setdefault("runs", [])
    counts = rec.setdefault("native_counts", {})
    for iN, n in enumerate(cfg["N"]):
        seeds = cfg["seeds"] if n <= 10**5 else cfg["seeds_big"]
        if native is not None:
            native.set_count(n)
            native.evaluate(10**6)                  # settle the new density (untimed)
        for s in range(seeds):
            seed = 101 * iN + s
            coll = s < (cfg["coll_seeds"] if n <= 10**5 else 1)
            order = methods[s % len(methods):] + methods[:s % len(methods)]
            for m in order:
                extra = {}
                if m.startswith("tree"):
                    (x, pdf), t = timed(tree.sample, n, seed=seed, pattern=m.split()[1],
                                        return_pdf=True)
                elif m == "flat":
                    (x, idx), t = timed(flat_sample, cdf, vol.shape, n, seed)
                    pdf = vol.flat_values[idx] / vol.total
                else:
                    got, t = timed(native.evaluate, seed)
                    co, t_read = timed(native.read)
                    x, pdf = native.to_index(co), None
                    extra = dict(count=got, read=t_read)
                    counts.setdefault(n, []).append(got)
                r = metrics(vol, x, pdf, n, coll)
                r.update(extra, method=m, n=n, seed=s, t=t)
                rows.append(r)
        log(f"  N={n}: done ({seeds} seeds)")
    if native is not None:
        native.remove()


def study_timing(cfg, tmp, raw):
    """A larger blobs volume: sampling times per update, and the add-on's operator."""
    n = cfg["timing"]
    vol = vdb_volume(f"blobs{n}", f"blobs {n}^3", blobs(n), tmp)
    log(f"timing on {vol.label}: box {vol.shape}, {vol.active} non-zero voxels")
    rec = raw["timing"] = dict(label=vol.label, shape=vol.shape, active=vol.active, n=n)
    tree = None

    def build():
        nonlocal tree
        tree = ProbabilityTree.from_grid(vol.values, bounds=vol.bounds)
    rec["build_tree"] = median_time(build, 3)
    rec["tree"] = dict(leaves=tree.n_leaves, bytes=tree.nbytes)
    cdf = np.cumsum(vol.flat_values)
    native = Native(vol, "timing")
    rec["native_cold"] = native.cold
    rows = rec["runs"] = []
    for n_pts in cfg["timing_N"]:
        native.set_count(n_pts)
        native.evaluate(10**6)
        runs = cfg["timing_runs"] if n_pts <= 10**5 else 3
        for s in range(runs):
            row = dict(n=n_pts, seed=s)
            row["native"] = timed(native.evaluate, s)[1]
            row["native read"] = timed(native.read)[1]
            for p in PATTERNS:
                row[f"tree {p}"] = timed(tree.sample, n_pts, seed=s, pattern=p,
                                         return_pdf=True)[1]
            row["flat"] = timed(flat_sample, cdf, vol.shape, n_pts, s)[1]
            rows.append(row)
        log(f"  timing N={n_pts} done")
    # the add-on's own update path on the same volume object, the tree cached
    native.mod.show_viewport = False
    obj = native.obj
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    p = bpy.context.scene.ptree
    p.pattern = "sobol"
    addon = rec["addon"] = {}
    for orient in ("GRADIENT", "NONE"):
        p.orient = orient
        from ptree_addon.sampling import pipeline
        pipeline.CACHE.clear()
        addon[(orient, "cold 1000")] = timed(bpy.ops.ptree.scatter_glyphs, count=1000)[1]
        for n_pts in cfg["timing_N"]:
            runs = cfg["timing_runs"] if n_pts <= 10**5 else 3
            op, full, samp = [], [], []
            for s in range(runs):
                op.append(timed(bpy.ops.ptree.scatter_glyphs, count=n_pts, seed=s)[1])
                samp.append(p.stat_sample_ms / 1000.0)
                t0 = time.perf_counter()
                bpy.ops.ptree.scatter_glyphs(count=n_pts, seed=s + 100)
                bpy.context.evaluated_depsgraph_get().update()     # glyph instancing evaluated
                full.append(time.perf_counter() - t0)
            addon[(orient, n_pts)] = dict(op=statistics.median(op), full=statistics.median(full),
                                          scatter=statistics.median(samp))
        log(f"  add-on path ({orient}) done")
    bpy.ops.ptree.clear_glyphs()
    native.remove()


def study_slices(cfg, vols, raw):
    """Exact unify (restricted plane tree) against the paper's one-pass unify, on z planes."""
    out = raw["slices"] = []
    blob = vols[0]
    n = cfg["blobs"]
    cases = [(blob.label, blob.values), (f"separable {n}^3", separable(n))]
    N = cfg["slice_N"]
    for label, values in cases:
        tree = ProbabilityTree.from_grid(values, bounds=[[0, s] for s in values.shape])
        nz = values.shape[2]
        layer_mass = values.astype(np.float64).sum(axis=(0, 1))
        planes = []
        for f in np.linspace(0.35, 0.65, cfg["slice_planes"]):
            j = int(f * nz)
            while layer_mass[j] <= 0:
                j += 1
            planes.append(j)
        for j in planes:
            layer = values[:, :, j].astype(np.float64)
            masses = {b: convergence.bin_masses(layer, b) for b in BINS}
            fixed = [np.nan, np.nan, j + 0.5]
            for exact in (True, False):
                _, setup = timed(tree.sample, 1, seed=0, pattern="sobol", fixed=fixed,
                                 exact=exact)
                (x, pdf), t = timed(tree.sample, N, seed=1, pattern="sobol", fixed=fixed,
                                    exact=exact, return_pdf=True)
                b2 = np.array([[0, values.shape[0]], [0, values.shape[1]]], dtype=float)
                xy = np.clip(x[:, :2], b2[:, 0], np.nextafter(b2[:, 1], 0))
                row = dict(volume=label, plane=j, exact=exact, setup=setup, t=t, n=N)
                for b in BINS:
                    row[f"tv{b}"] = convergence.total_variation(
                        convergence.histogram(xy, b2, b), masses[b])
                jj = voxel_of(xy, values.shape[:2])
                row["zero"] = float(np.mean(layer[jj[:, 0], jj[:, 1]] <= 0))
                row["pdf0"] = float(np.mean(pdf <= 0))
                out.append(row)
        log(f"  slices on {label} done")


def study_tolerance(cfg, vols, raw):
    vol = vols[0]
    out = raw["tolerance"] = dict(label=vol.label, N=cfg["tol_N"], rows=[])
    for tol in cfg["tol"]:
        tree = None

        def build():
            nonlocal tree
            tree = ProbabilityTree.from_grid(vol.values, bounds=vol.bounds, tolerance=tol)
        t = median_time(build, 3)
        row = dict(tol=tol, build=t, leaves=tree.n_leaves, bytes=tree.nbytes, error=tree.error)
        x = tree.sample(cfg["tol_N"], seed=7, pattern="sobol")
        for b in BINS:
            tm = convergence.tree_bin_masses(tree, b)
            row[f"bias{b}"] = convergence.total_variation(tm, vol.masses[b])
            row[f"tv{b}"] = convergence.total_variation(
                convergence.histogram(x, vol.bounds, b), vol.masses[b])
        out["rows"].append(row)
    log("  tolerance sweep done")


# ------------------------------------------------------------------------------- analysis
def summarise(raw):
    """Per volume, method and N: median time, mean TVs, RMS relative error, mean collisions,
    and the seed-by-seed median time ratio to the native node."""
    table = {}
    for key, rec in raw["volumes"].items():
        rows = rec["runs"]
        by = {}
        for r in rows:
            by.setdefault((r["method"], r["n"]), []).append(r)
        nat_t = {(r["n"], r["seed"]): r["t"] for r in rows if r["method"] == "native"}
        out = {}
        for (m, n), rs in by.items():
            s = dict(t=statistics.median(r["t"] for r in rs),
                     tv8=float(np.mean([r["tv8"] for r in rs])),
                     tv32=float(np.mean([r["tv32"] for r in rs])),
                     rms=float(np.sqrt(np.mean([r["rel"] ** 2 for r in rs]))),
                     zero=float(np.mean([r["zero"] for r in rs])), seeds=len(rs))
            c = [r["coll"] for r in rs if "coll" in r]
            s["coll"] = float(np.mean(c)) if c else float("nan")
            if nat_t:
                s["ratio"] = statistics.median(r["t"] / nat_t[(n, r["seed"])] for r in rs)
            if m == "native":
                s["read"] = statistics.median(r["read"] for r in rs)
                s["rms_sn"] = float(np.sqrt(np.mean([r["rel_sn"] ** 2 for r in rs])))
            out[(m, n)] = s
        table[key] = out
    return table


def fit_laws(raw, table):
    """Fit E TV ~= C n^-alpha sum_i (p_i (1 - p_i))^(1 - alpha) per (pattern, k) to the tree's
    mean TV, over every volume and both bin counts, where n >= 4 x the occupied bins."""
    fits = {}
    for p in PATTERNS:
        for k in (1, 2, 3):
            pts = []
            for key, rec in raw["volumes"].items():
                if rec["k"] != k:
                    continue
                for b in BINS:
                    mass = rec["masses"][b]
                    occ = int(np.count_nonzero(mass))
                    for (m, n), s in table[key].items():
                        if m == f"tree {p}" and n >= 4 * occ:
                            pts.append((n, mass, s[f"tv{b}"]))
            if len(pts) < 3:
                continue
            best = None
            for alpha in np.arange(0.40, 1.301, 0.005):
                y = np.array([math.log(tv / (n ** -alpha * convergence.mass_factor(ms, alpha)))
                              for n, ms, tv in pts])
                logc = y.mean()
                res = float(np.sqrt(np.mean((y - logc) ** 2)))
                if best is None or res < best[2]:
                    best = (math.exp(logc), float(alpha), res)
            fits[(p, k)] = dict(C=best[0], alpha=best[1], spread=math.exp(best[2]), points=len(pts))
    return fits


def tv_floor(masses, n: int) -> float:
    """The least TV of n points on these bins: the counts n * mass rounded (largest remainders)."""
    p = np.asarray(masses, dtype=np.float64).ravel()
    e = n * p / p.sum()
    c = np.floor(e)
    c[np.argsort(-(e - c), kind="stable")[:int(round(n - c.sum()))]] += 1
    return 0.5 * float(np.abs(c - e).sum()) / n


def goals(raw, table):
    g = {}
    lim = [n for n in raw["cfg"]["N"] if n <= 10**5]
    for key, rec in raw["volumes"].items():
        if rec["k"] != 3:
            continue
        t = table[key]
        g[key] = dict(N=lim)
        for p in GOAL_PATTERNS:
            g[key][p] = dict(
                tv=[t[(f"tree {p}", n)]["tv8"] / t[("native", n)]["tv8"] for n in lim],
                coll=[t[(f"tree {p}", n)]["coll"] / t[("native", n)]["coll"] for n in lim])
    tim = raw.get("timing")
    if tim:
        n5 = [r for r in tim["runs"] if r["n"] == 10**5]
        if n5:
            g["timing"] = dict(
                sample=statistics.median(r["tree sobol"] / r["native"] for r in n5),
                t_tree=statistics.median(r["tree sobol"] for r in n5),
                t_native=statistics.median(r["native"] for r in n5),
                addon=tim["addon"].get(("GRADIENT", 10**5)),
                addon_none=tim["addon"].get(("NONE", 10**5)))
    return g


# --------------------------------------------------------------------------------- figures
def figures(raw, table, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = [k for k, r in raw["volumes"].items() if r["k"] >= 2]
    files = []
    fig, axes = plt.subplots(len(keys), 2, figsize=(11, 3.6 * len(keys)), squeeze=False)
    for row, key in enumerate(keys):
        rec, t = raw["volumes"][key], table[key]
        for col, (metric, what) in enumerate((("tv8", f"TV distance, 8^{rec['k']} bins"),
                                              ("rms", "RMS relative error of MC integral"))):
            ax = axes[row, col]
            for m in METHODS:
                ns = sorted(n for (mm, n) in t if mm == m)
                if not ns:
                    continue
                ax.loglog([t[(m, n)]["t"] * 1e3 for n in ns], [t[(m, n)][metric] for n in ns],
                          "o-", color=COLORS[m], label=m, ms=4)
                ax.annotate(f"{ns[-1]:.0e}", (t[(m, ns[-1])]["t"] * 1e3, t[(m, ns[-1])][metric]),
                            fontsize=6, color=COLORS[m])
            ax.set_title(f"{rec['label']}: {what}", fontsize=9)
            ax.set_xlabel("sampling wall time per call, ms (median)")
            ax.grid(True, which="both", alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7)
    fig.suptitle("Error against time, N = %s" % ", ".join(f"{n:.0e}" for n in raw["cfg"]["N"]),
                 fontsize=10)
    fig.tight_layout()
    name = "error_vs_time_error.png"
    fig.savefig(os.path.join(out, name), dpi=90)
    plt.close(fig)
    files.append(name)

    fig, axes = plt.subplots(1, len(keys), figsize=(3.6 * len(keys), 3.4), squeeze=False)
    for i, key in enumerate(keys):
        ax = axes[0, i]
        t = table[key]
        for m in METHODS:
            ns = sorted(n for (mm, n) in t if mm == m)
            if ns:
                ax.semilogx(ns, [t[(m, n)]["coll"] for n in ns], "o-", color=COLORS[m],
                            label=m, ms=4)
        ax.set_title(raw["volumes"][key]["label"], fontsize=9)
        ax.set_xlabel("N")
        ax.set_ylim(0, None)
        ax.grid(True, which="both", alpha=0.3)
        if i == 0:
            ax.set_ylabel("fraction of glyphs colliding")
            ax.legend(fontsize=7)
    fig.tight_layout()
    name = "error_vs_time_collisions.png"
    fig.savefig(os.path.join(out, name), dpi=90)
    plt.close(fig)
    files.append(name)

    key = keys[0]
    rec, t = raw["volumes"][key], table[key]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, b in zip(axes, BINS):
        for m in METHODS:
            ns = sorted(n for (mm, n) in t if mm == m)
            if not ns:
                continue
            ax.loglog(ns, [t[(m, n)][f"tv{b}"] for n in ns], "o-", color=COLORS[m], label=m, ms=4)
            if m.startswith("tree"):
                est = [convergence.estimated_tv(n, m.split()[1], 3, b, masses=rec["masses"][b])
                       for n in ns]
                ax.loglog(ns, est, "--", color=COLORS[m], lw=1)
        ax.set_title(f"{rec['label']}: TV at {b}^3 bins (dashed: convergence.estimated_tv)",
                     fontsize=9)
        ax.set_xlabel("N")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    name = "error_vs_time_convergence.png"
    fig.savefig(os.path.join(out, name), dpi=90)
    plt.close(fig)
    files.append(name)
    return files


# ---------------------------------------------------------------------------------- report
def fmt_n(n):
    e = math.log10(n)
    return f"10^{e:.0f}" if abs(e - round(e)) < 1e-9 else f"{n:,}"


def ms(t):
    return f"{t * 1e3:.1f}" if t < 10 else f"{t * 1e3:.0f}"


def report(raw, table, fits, g, files):
    cfg = raw["cfg"]
    L = []
    a = L.append
    a("# Error against time: probability tree vs Distribute Points in Volume vs flat CDF")
    a("")
    a("Generated by `tests/benchmarks/error_vs_time.py` (do not edit by hand):")
    a("")
    a("    .venv-test-bpy50/bin/python tests/benchmarks/error_vs_time.py" +
      (" --quick" if cfg["quick"] else ""))
    a("")
    env = raw["env"]
    a(f"Blender {env['blender']} (bpy wheel), Python {env['python']}, numpy {env['numpy']}, "
      f"{env['cores']} shared cores; measured in {env['seconds'] / 60:.1f} min on {env['date']}. "
      f"Seeds per point: {cfg['seeds']} for N <= 10^5, {cfg['seeds_big']} above; collisions "
      f"from {cfg['coll_seeds']} seed(s) (1 above 10^5). Times are wall-clock medians of single "
      "calls; `x native` is the median over seeds of the time ratio to the native node within "
      "the same loop iteration. Tree and flat times include generating the uniforms; the native "
      "time is the depsgraph evaluation alone (reading its points back into Python is listed "
      "apart and not counted). All errors are against the exact voxel mass of the grid the add-on "
      "reads (the VDB's active box, index space).")
    a("")
    # goals first
    a("## Goals")
    a("")
    a("| goal | result | met |")
    a("|---|---|---|")
    for metric, what, limit in (("tv", "TV at 8^3", 1 / 3), ("coll", "collisions", 0.5)):
        for p in GOAL_PATTERNS:
            for key, gg in g.items():
                if key == "timing":
                    continue
                lab = raw["volumes"][key]["label"]
                r = gg[p][metric]
                worst = max(r)
                a(f"| {lab}: {p} {what} <= {'1/3' if limit < 0.4 else '1/2'} of native, "
                  f"N = 10^3..10^5 | {p}/native = " + ", ".join(f"{x:.2f}" for x in r)
                  + f" (worst {worst:.2f}) | " + ("yes" if worst <= limit else "no") + " |")
    if "timing" in g:
        tg = g["timing"]
        lab = raw["timing"]["label"]
        a(f"| {lab}, N = 10^5: tree `sample` (sobol, built) <= native evaluation | "
          f"{ms(tg['t_tree'])} ms vs {ms(tg['t_native'])} ms, ratio {tg['sample']:.2f} | "
          + ("yes" if tg["sample"] <= 1 else "no") + " |")
        if tg.get("addon"):
            ad, adn = tg["addon"], tg["addon_none"]
            a(f"| {lab}, N = 10^5: full add-on update (Scatter operator, tree cached) <= native "
              f"| operator {ms(ad['op'])} ms (orient GRADIENT), {ms(adn['op'])} ms (orient NONE) "
              f"vs native {ms(tg['t_native'])} ms | "
              + ("yes" if adn["op"] <= tg["t_native"] else "no") + " |")
    a("")
    a("N values per row in the TV and collision goals: " + ", ".join(
        fmt_n(n) for n in next(iter(g.values()))["N"]) + ". The least TV any sampler can have "
      "(the counts N * mass rounded to integers) is in the table after the figures.")
    a("")
    a("## Reading")
    a("")
    a(reading(raw, table, g))
    a("")
    a("## Figures")
    a("")
    for f in files:
        a(f"![{f}]({f})")
        a("")
    # the least TV integer counts allow
    a("## The curve pattern against the least possible TV")
    a("")
    a("`floor`: the TV at 8^3 bins of the best integer counts (N * mass rounded, largest "
      "remainders, summing to N), below which no sampler of N points can go; `native / 3` the "
      "goal. Collisions as a fraction of the glyphs; `x sobol`: the curve's time over sobol's.")
    a("")
    a("| volume | N | floor | native / 3 | TV 8 sobol | TV 8 curve | TV 32 sobol | TV 32 curve "
      "| int. RMS sobol | int. RMS curve | coll. sobol | coll. curve | coll. native | x sobol |")
    a("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for key, rec in raw["volumes"].items():
        if rec["k"] != 3:
            continue
        t = table[key]
        for n in raw["cfg"]["N"]:
            if ("tree curve", n) not in t:
                continue
            sc, cu, na = t[("tree sobol", n)], t[("tree curve", n)], t[("native", n)]
            a(f"| {rec['label']} | {fmt_n(n)} | {tv_floor(rec['masses'][8], n):.3g} | "
              f"{na['tv8'] / 3:.3g} | {sc['tv8']:.3g} | {cu['tv8']:.3g} | {sc['tv32']:.3g} | "
              f"{cu['tv32']:.3g} | {sc['rms']:.2e} | {cu['rms']:.2e} | {sc['coll']:.3f} | "
              f"{cu['coll']:.3f} | {na['coll']:.3f} | {cu['t'] / sc['t']:.1f} |")
    a("")
    # headline
    key0 = next(iter(raw["volumes"]))
    t = table[key0]
    a(f"## Headline: {raw['volumes'][key0]['label']}")
    a("")
    head = [n for n in cfg["N"] if abs(math.log10(n) - round(math.log10(n))) < 1e-9]
    a("| N | " + " | ".join(f"TV 8^3 {m}" for m in METHODS) + " | collisions sobol | "
      "collisions native | ms sobol | ms native | sobol x native |")
    a("|---|" + "---|" * (len(METHODS) + 5))
    for n in head:
        a(f"| {fmt_n(n)} | " + " | ".join(f"{t[(m, n)]['tv8']:.3g}" for m in METHODS)
          + f" | {t[('tree sobol', n)]['coll']:.3f} | {t[('native', n)]['coll']:.3f} | "
          f"{ms(t[('tree sobol', n)]['t'])} | {ms(t[('native', n)]['t'])} | "
          f"{t[('tree sobol', n)]['ratio']:.2f} |")
    a("")
    # per volume
    a("## Per volume")
    a("")
    a("`TV b` is the distribution error at b^k bins (mean over seeds); `int. RMS` the RMS relative "
      "error of the integral estimate; `coll.` the collision fraction (for independent points, "
      "1 - exp(-pi/6) = 0.408 in 3D and 1 - exp(-pi/4) = 0.544 in 2D, which `flat` and `tree "
      "random` reproduce on the smooth volumes; lower on the stiff fog, whose density jumps "
      "1000x between neighbouring voxels); `in 0` the fraction of points that landed in zero-valued voxels "
      "(must be 0).")
    for key, rec in raw["volumes"].items():
        t = table[key]
        a("")
        a(f"### {rec['label']}")
        a("")
        tr = rec["tree"]
        a(f"{rec['note']}. Grid {'x'.join(map(str, rec['shape']))}, {rec['active']:,} non-zero "
          f"voxels. Build: tree {ms(rec['build_tree'])} ms ({tr['leaves']:,} leaves, "
          f"{tr['bytes'] / 2**20:.1f} MiB), flat cumulative sum {ms(rec['build_flat'])} ms"
          + (f", native first evaluation (loads the file) {ms(rec['native_cold'])} ms"
             if "native_cold" in rec else "") + ".")
        a("")
        has_nat = any(m == "native" for (m, _) in t)
        a("| N | method | ms | x native | TV 8 | TV 32 | int. RMS | coll. | in 0 |")
        a("|---|---|---|---|---|---|---|---|---|")
        for n in cfg["N"]:
            for m in METHODS:
                s = t.get((m, n))
                if s is None:
                    continue
                coll = "" if math.isnan(s["coll"]) else f"{s['coll']:.3f}"
                ratio = f"{s['ratio']:.2f}" if has_nat else ""
                a(f"| {fmt_n(n)} | {m} | {ms(s['t'])} | {ratio} | {s['tv8']:.3g} | "
                  f"{s['tv32']:.3g} | {s['rms']:.2e} | {coll} | {s['zero']:.0g} |")
        nat0 = max((s["zero"] for (m, _), s in t.items() if m == "native"), default=0.0)
        if nat0 > 0:
            a("")
            a(f"**Note:** up to {nat0:.2%} of the native node's points land in zero-valued voxels: "
              "this Blender's node places its points off the voxels they were drawn for (the 4.5 "
              "line adds half a voxel on every axis; 5.0.1 does not), so its errors here include "
              "that offset.")
        if has_nat:
            a("")
            a("Native node point counts (expected N; its per-voxel count is floor(d) + "
              "Bernoulli(d - floor(d)), d = Density x value x voxel volume, so the spread is "
              "sqrt(sum frac(d)(1 - frac(d))), not Poisson's sqrt(N)); readback of the points "
              "into numpy, median ms; the integral's RMS error with the estimator "
              "(1/E[N]) sum g(x_i) int f used above, and divided by the count actually drawn "
              "instead (no count noise):")
            a("")
            a("| N | mean count | std over seeds | Poisson std | floor+Bernoulli std | "
              "readback ms | int. RMS / E[N] | int. RMS / count |")
            a("|---|---|---|---|---|---|---|---|")
            for n in cfg["N"]:
                c = np.array(rec["native_counts"].get(n, []), dtype=float)
                if c.size < 2:
                    continue
                a(f"| {fmt_n(n)} | {c.mean():,.1f} | {c.std(ddof=1):.1f} | {math.sqrt(n):.1f} | "
                  f"{rec['fb_std'][n]:.1f} | {ms(t[('native', n)]['read'])} | "
                  f"{t[('native', n)]['rms']:.2e} | {t[('native', n)]['rms_sn']:.2e} |")
    # timing
    tim = raw.get("timing")
    if tim:
        a("")
        a(f"## Sampling time per update on {tim['label']}")
        a("")
        a(f"Box read from the VDB {'x'.join(map(str, tim['shape']))}, {tim['active']:,} non-zero "
          f"voxels; tree build {ms(tim['build_tree'])} ms ({tim['tree']['leaves']:,} leaves, "
          f"{tim['tree']['bytes'] / 2**20:.0f} MiB); native first evaluation "
          f"{ms(tim['native_cold'])} ms. Medians of {cfg['timing_runs']} runs (3 at 10^6); "
          "ratios seed by seed.")
        a("")
        cols = ["native", "native read"] + list(TREE) + ["flat"]
        a("| N | " + " | ".join(f"{c} ms" for c in cols) + " | sobol x native |")
        a("|---|" + "---|" * (len(cols) + 1))
        for n in cfg["timing_N"]:
            rs = [r for r in tim["runs"] if r["n"] == n]
            a(f"| {fmt_n(n)} | " + " | ".join(ms(statistics.median(r[c] for r in rs)) for c in cols)
              + f" | {statistics.median(r['tree sobol'] / r['native'] for r in rs):.2f} |")
        a("")
        a("The add-on's own update (`bpy.ops.ptree.scatter_glyphs`, tree cached, pattern sobol): "
          "`operator` is the call alone (sample, look up values and directions, write the points "
          "mesh and its attributes), `+ depsgraph` adds the evaluation of the glyph instancing, "
          "`scatter` is the pipeline's own sampling step as the panel reports it.")
        a("")
        a("| orient | cold (read + build + 10^3) ms | N | scatter ms | operator ms | "
          "+ depsgraph ms |")
        a("|---|---|---|---|---|---|")
        for orient in ("GRADIENT", "NONE"):
            for n in cfg["timing_N"]:
                s = tim["addon"][(orient, n)]
                a(f"| {orient} | {ms(tim['addon'][(orient, 'cold 1000')])} | {fmt_n(n)} | "
                  f"{ms(s['scatter'])} | {ms(s['op'])} | {ms(s['full'])} |")
    # slices
    if raw.get("slices"):
        a("")
        a("## Slices: exact unify against the paper's one-pass unify")
        a("")
        a(f"z planes through the middle, sobol, {fmt_n(raw['slices'][0]['n'])} samples per plane. "
          "TV against the true conditional (the layer's normalised mass) on 8^2 and 32^2 bins; "
          "`setup` is the first call on a new plane with one sample (exact: it builds the plane "
          "tree), `us/sample` the next call's time per sample; medians over the planes, TV "
          "mean and max. `in 0`: samples in zero-valued voxels of the layer.")
        a("")
        a("| volume | unify | planes | setup ms | us/sample | TV 8 mean (max) | "
          "TV 32 mean (max) | in 0 |")
        a("|---|---|---|---|---|---|---|---|")
        vols = []
        for r in raw["slices"]:
            if r["volume"] not in vols:
                vols.append(r["volume"])
        for v in vols:
            for exact in (True, False):
                rs = [r for r in raw["slices"] if r["volume"] == v and r["exact"] == exact]
                a(f"| {v} | {'exact' if exact else 'one-pass (paper)'} | "
                  f"{', '.join(str(r['plane']) for r in rs)} | "
                  f"{ms(statistics.median(r['setup'] for r in rs))} | "
                  f"{1e6 * statistics.median(r['t'] / r['n'] for r in rs):.2f} | "
                  f"{np.mean([r['tv8'] for r in rs]):.3g} ({max(r['tv8'] for r in rs):.3g}) | "
                  f"{np.mean([r['tv32'] for r in rs]):.3g} ({max(r['tv32'] for r in rs):.3g}) | "
                  f"{np.mean([r['zero'] for r in rs]):.2g} |")
    # tolerance
    tol = raw.get("tolerance")
    if tol:
        a("")
        a(f"## Tree tolerance sweep ({tol['label']})")
        a("")
        a(f"`bias b`: TV between the tree's own bin masses and the grid's (the error left as "
          f"N grows without bound); `TV b`: a sobol scatter of {fmt_n(tol['N'])} points against "
          "the grid. Build: median of 3.")
        a("")
        a("| tolerance | leaves | MiB | build ms | tree.error | bias 8 | bias 32 | TV 8 | TV 32 |")
        a("|---|---|---|---|---|---|---|---|---|")
        for r in tol["rows"]:
            a(f"| {r['tol']:g} | {r['leaves']:,} | {r['bytes'] / 2**20:.2f} | {ms(r['build'])} | "
              f"{r['error']:.2e} | {r['bias8']:.2e} | {r['bias32']:.2e} | {r['tv8']:.3g} | "
              f"{r['tv32']:.3g} |")
    # fits
    a("")
    a("## Convergence laws (ptree_addon/sampling/convergence.py)")
    a("")
    a("Fit of E TV ~= C n^-alpha sum_i (p_i (1 - p_i))^(1 - alpha) to the tree's mean TV over the "
      "volumes of each dimension, 8 and 32 bins per axis, where n >= 4 x the occupied bins. "
      "`spread` is the RMS factor of the points about the law. `module` is what "
      "`convergence.FITTED` holds (random keeps the binomial law, C = 1/sqrt(2 pi) = 0.399, "
      "alpha = 1/2).")
    a("")
    a("| pattern | k | points | fitted C | fitted alpha | spread | module C | module alpha |")
    a("|---|---|---|---|---|---|---|---|")
    for (p, k), f in sorted(fits.items(), key=lambda kv: (kv[0][1], kv[0][0]), reverse=True):
        c, al = convergence.FITTED[(p, k)]
        a(f"| {p} | {k} | {f['points']} | {f['C']:.3f} | {f['alpha']:.3f} | x{f['spread']:.2f} | "
          f"{c:.3f} | {al:.3f} |")
    a("")
    a("Estimated against measured, " + raw["volumes"][key0]["label"] + " (estimate with the "
      "volume's bin masses):")
    a("")
    a("| N | bins | " + " | ".join(f"{p} measured / estimated" for p in PATTERNS) + " |")
    a("|---|---|" + "---|" * len(PATTERNS))
    rec0 = raw["volumes"][key0]
    for n in head:
        for b in BINS:
            cells = []
            for p in PATTERNS:
                est = convergence.estimated_tv(n, p, 3, b, masses=rec0["masses"][b])
                cells.append(f"{table[key0][(f'tree {p}', n)][f'tv{b}']:.3g} / {est:.3g}")
            a(f"| {fmt_n(n)} | {b}^3 | " + " | ".join(cells) + " |")
    a("")
    return "\n".join(L)


def reading(raw, table, g):
    """Four sentences, their numbers taken from this run."""
    cfg = raw["cfg"]
    lim = [n for n in cfg["N"] if n <= 10**5]
    big = max(cfg["N"])
    vol3 = [k for k, r in raw["volumes"].items() if r["k"] == 3]
    key0 = vol3[0]
    lab0 = raw["volumes"][key0]["label"]
    t0 = table[key0]

    def ratios(metric, a, b, keys=vol3, ns=lim):
        return [table[k][(a, n)][metric] / table[k][(b, n)][metric] for k in keys for n in ns]
    tv = ratios("tv8", "tree sobol", "native")
    third = [n for n in lim if t0[("tree sobol", n)]["tv8"] <= t0[("native", n)]["tv8"] / 3]
    since = (f"holds on {lab0} only from N = {fmt_n(third[0])}" if third
             else f"is met at no N up to 10^5 on {lab0}")
    rms = ratios("rms", "native", "tree sobol")
    rms_sn = [table[k][("native", n)]["rms_sn"] / table[k][("tree sobol", n)]["rms"]
              for k in vol3 for n in lim]
    best = all(table[k][("tree sobol", n)][m] <= min(table[k][(o, n)][m] for o in METHODS)
               for k in vol3 for n in lim for m in ("tv8", "rms"))
    lead = ("has the lowest TV at 8^3 bins and the lowest integration error of the five methods "
            "on every 3D volume up to N = 10^5" if best else
            "has the lowest error in most cases")
    # at 32^3 bins, where N is at least the number of bins (below, every method is near 1)
    worse = {}
    for k in vol3:
        for n in cfg["N"]:
            if n >= 32 ** 3 and table[k][("native", n)]["tv32"] < \
                    table[k][("tree sobol", n)]["tv32"]:
                worse.setdefault(raw["volumes"][k]["label"], []).append(fmt_n(n))
    exc = ""
    if worse:
        exc = "; at 32^3 bins the native node is ahead on " + "; ".join(
            f"{lab} at N = {', '.join(ns)}" for lab, ns in worse.items())
    s = [f"At equal N the tree with sobol {lead}: its TV at 8^3 bins is {min(tv):.2f}-"
         f"{max(tv):.2f} of the native node's on the three volumes for N = 10^3..10^5 (the "
         f"one-third goal {since}{exc}), and its integration error is "
         f"{min(rms):.0f}-{max(rms):.0f}x smaller ({min(rms_sn):.0f}-{max(rms_sn):.0f}x against "
         "the native estimate divided by the count it actually drew)."]
    c_s = [t0[("tree sobol", n)]["coll"] for n in lim]
    c_n = [t0[("native", n)]["coll"] for n in lim]
    nat_big, nat_key = min((table[k][("native", big)]["tv8"]
                            / table[k][("tree sobol", big)]["tv8"], k) for k in vol3)
    s.append(
        "It falls short of the first two goals for two reasons: the native node is a better "
        "baseline than independent points (it draws floor(d) + Bernoulli(d - floor(d)) points "
        "per voxel, so its count spread is far below Poisson's and its TV approaches sobol's "
        f"once voxels hold several points: {nat_big:.1f}x sobol's on "
        f"{raw['volumes'][nat_key]['label']} at {fmt_n(big)}), and the tree's warp is "
        "continuous only inside a cell (across a split plane neighbouring cells draw from "
        "unrelated intervals of u), so sobol's stratification is lost at cell faces and its "
        f"collisions on {lab0} ({min(c_s):.0%}-{max(c_s):.0%}, against {min(c_n):.0%}-"
        f"{max(c_n):.0%} for the native node) rise towards jitter's where the glyph spacing "
        "nears the voxel size.")
    tv_c = ratios("tv8", "tree curve", "native")
    tv32_c = ratios("tv32", "tree curve", "tree sobol")
    co_c = ratios("coll", "tree curve", "native")
    rms_c = ratios("rms", "native", "tree curve")
    t_c = ratios("t", "tree curve", "tree sobol")
    s.append(
        "The `curve` pattern (an inverse CDF along the Hilbert curve of the box, driven by one "
        "Sobol' coordinate, so every dyadic bin of the box is one interval of it) takes the TV "
        f"at 8^3 bins to {min(tv_c):.2f}-{max(tv_c):.2f} of the native node's (TV at 32^3: "
        f"{min(tv32_c):.2f}-{max(tv32_c):.2f} of sobol's; integration error still "
        f"{min(rms_c):.0f}-{max(rms_c):.0f}x below the native node's), but its glyphs are "
        "placed like jittered strata (segments of a curve, not the boxes of a net): "
        f"collisions {min(co_c):.2f}-{max(co_c):.2f} of the native node's, more than sobol's, "
        f"at {min(t_c):.1f}-{max(t_c):.1f}x sobol's time.")
    tim = raw.get("timing")
    tg = g.get("timing")
    if tim and tg:
        med = {}
        for n in cfg["timing_N"]:
            rs = [r for r in tim["runs"] if r["n"] == n]
            med[n] = {c: statistics.median(r[c] for r in rs) for c in ("native", "tree sobol")}
        lo, hi = min(cfg["timing_N"]), max(cfg["timing_N"])
        s.append(
            f"Speed goes the other way: the native node is one C++ pass over the active voxels "
            f"({ms(med[lo]['native'])} ms at N = {fmt_n(lo)}, {ms(med[hi]['native'])} ms at "
            f"{fmt_n(hi)} on {tim['label']}) while the tree descends ~20 levels per point in "
            f"numpy ({ms(med[lo]['tree sobol'])} ms, {ms(med[hi]['tree sobol'])} ms), so the tree "
            f"is faster only at small N or on large sparse volumes (x{tg['sample']:.2f} of the "
            f"native node at 10^5 on {tim['label']}), and the add-on's whole update at 10^5 "
            f"takes {ms(tg['addon_none']['op'])}-{ms(tg['addon']['op'])} ms against "
            f"{ms(tg['t_native'])} ms.")
    sl = raw.get("slices", [])
    one = [r["tv8"] for r in sl if not r["exact"] and r["volume"] == sl[0]["volume"]] if sl \
        else []
    ex = [r["tv8"] for r in sl if r["exact"] and r["volume"] == sl[0]["volume"]] if sl else []
    flat_r = statistics.median(t0[("tree random", n)]["t"] / t0[("flat", n)]["t"]
                               for n in cfg["N"] if n >= 10**5)
    tail = ("; tree `random` has the flat CDF's error at "
            f"{flat_r:.1f}x its cost at N >= 10^5, so without stratification the tree buys "
            "nothing but slices and compression")
    if one:
        tail = (f"; on slices the exact unify sits at the sampling noise (TV {np.mean(ex):.1g} "
                f"at 8^2) where the paper's one-pass unify is off by {np.mean(one):.2f} on "
                f"{sl[0]['volume']} (it is exact only on the separable volume)") + tail
    s.append("The tree's other strengths are in the other tables" + tail + ".")
    return " ".join(s)


# ------------------------------------------------------------------------------------ main
def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller volumes, N <= 10^5 (~1 min)")
    ap.add_argument("--out", help="output folder (default docs/, or /tmp/error_vs_time_quick "
                                  "with --quick)")
    ap.add_argument("--save-raw", help="also pickle the raw measurements to this file")
    ap.add_argument("--from-raw", help="skip measuring: rewrite the report from this pickle")
    args = ap.parse_args()
    out = args.out or ("/tmp/error_vs_time_quick" if args.quick else os.path.join(ROOT, "docs"))
    os.makedirs(out, exist_ok=True)
    if args.from_raw:
        with open(args.from_raw, "rb") as f:
            raw = pickle.load(f)
    else:
        raw = measure(config(args.quick))
        if args.save_raw:
            with open(args.save_raw, "wb") as f:
                pickle.dump(raw, f)
    table = summarise(raw)
    fits = fit_laws(raw, table)
    g = goals(raw, table)
    files = figures(raw, table, out)
    text = report(raw, table, fits, g, files)
    with open(os.path.join(out, "error_vs_time.md"), "w") as f:
        f.write(text)
    print(text[:text.find("## Figures")])
    print("fits:", {k: (round(v["C"], 4), round(v["alpha"], 3), round(v["spread"], 3))
                    for k, v in fits.items()})
    log(f"wrote {out}/error_vs_time.md and {', '.join(files)}")
    sys.stdout.flush()
    os._exit(0)


def measure(cfg):
    import ptree_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ptree_addon.register()
    raw = dict(cfg=cfg)
    with tempfile.TemporaryDirectory(prefix="ptree_evt_") as tmp:
        vols = make_volumes(cfg, tmp)
        for vol in vols:
            study_volume(vol, cfg, raw)
            if vol.has_native:
                rec = raw["volumes"][vol.key]
                vv = abs(float(np.linalg.det(vol.index_to_world[:3, :3])))
                rec["fb_std"] = {}
                for n in cfg["N"]:
                    d = vol.flat_values * (n / (vol.total * vv)) * vv
                    fr = d - np.floor(d)
                    rec["fb_std"][n] = float(np.sqrt(np.sum(fr * (1 - fr))))
        study_slices(cfg, vols, raw)
        study_tolerance(cfg, vols, raw)
        study_timing(cfg, tmp, raw)
    raw["env"] = dict(blender=bpy.app.version_string, python=platform.python_version(),
                      numpy=np.__version__, cores=os.cpu_count(),
                      seconds=time.perf_counter() - T_START,
                      date=time.strftime("%Y-%m-%d"))
    return raw


if __name__ == "__main__":
    try:
        main()
    except BaseException:
        import traceback
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)          # leave without bpy's teardown, which can hang after an error
