"""The figures of a scatter, for the panel's Figures box, the status bar and the batch's output
line: ``store_figures`` writes them into the scene's settings, ``summary`` is the one-line text
(``f`` is the dict ``scatter.write`` returns), ``estimated_error`` the distribution error a
scatter is expected to have. No bpy."""
from ...core.errors import PTreeError
from ...io import memory



def store_figures(p, f):
    p.stat_leaves = f["leaves"]
    p.stat_kib = f["bytes"] / 1024.0
    p.stat_error = f["error"]
    p.stat_build_ms = f["build_ms"]
    p.stat_sample_ms = f["sample_ms"]
    p.stat_count = f["count"]
    p.stat_cached = f["cached"]
    p.stat_source = f["source"]
    p.stat_est_tv = -1.0 if f.get("est_tv") is None else f["est_tv"]
    p.stat_relaxed = bool(f.get("relaxed"))
    c = f.get("clipped") or {"voxels": 0, "fraction": 0.0, "mass": 0.0}
    p.stat_clipped_voxels = min(c["voxels"], 2**31 - 1)
    p.stat_clipped_fraction = c["fraction"]
    p.stat_clipped_mass = c["mass"]
    peak = f.get("peak_bytes")
    p.stat_peak_mib = -1.0 if peak is None else peak / 2**20
    p.stat_budget_mib = f.get("budget_bytes", 0) / 2**20


def percent(x: float) -> str:
    """A share as a percentage that is 0% only when it is 0: 26 voxels of 33,825 read
    "0.077%", not "0%"."""
    if x <= 0 or x >= 0.01:
        return f"{x:.0%}"
    return f"{100 * x:.2g}%"


def clipped_text(c) -> str:
    """What negatives CLIP dropped, for the status bar and the batch's output line."""
    return (f"negatives clipped: {c['voxels']:,} voxels ({percent(c['fraction'])}), "
            f"{percent(c['mass'])} of the |value| mass; Negatives: Absolute or Importance: "
            "Contour level keeps them")


def summary(f) -> str:
    how = "cached tree" if f["cached"] else f"built in {f['build_ms']:.0f} ms"
    est = "" if f.get("est_tv") is None else f"; expected distribution error {f['est_tv']:.2g}"
    clip = f"; {clipped_text(f['clipped'])}" if f.get("clipped") else ""
    relaxed = "; relaxed: the density is followed approximately (ptree_pdf is the density " \
              "targeted)" if f.get("relaxed") else ""
    vol = f.get("volume")
    volume = "" if not vol else (
        f"; volume object {vol['object']!r} from {vol['path']}" +
        (" (a temporary folder: save the .blend and scatter again to keep it beside)"
         if vol["temporary"] else ""))
    tree = (f"sparse: {f['leaves']:,} bricks with mass of {f['nodes']:,} read, grid "
            f"{f['grid_bytes'] / 2**20:.1f} MiB in openvdb; tree" if f.get("sparse") else
            f"{f['leaves']} leaves,")
    return (f"{f['count']} glyphs in {f['sample_ms']:.0f} ms ({how}; {tree} "
            f"{f['bytes'] / 2**20:.1f} MiB, tree error {f['error']:.2g}{est}{memory_text(f)})"
            f"{clip}{relaxed}{volume}")


def memory_text(f) -> str:
    """"; peak 1.2 GiB of the 1.34 GiB budget": what the scatter took beside its budget."""
    if f.get("peak_bytes") is None or not f.get("budget_bytes"):
        return ""
    return (f"; peak {memory.size_text(f['peak_bytes'])} of the "
            f"{memory.size_text(f['budget_bytes'])} budget")


def estimated_error(built, samp):
    """Distribution error (TV at 8^k bins) a scatter of this size and pattern is expected to
    have, from the convergence measured in docs/error_vs_time.md and this volume's own bin
    masses (memoised with the tree). None where the fit does not apply (slices, smoothing
    orders above 0, the relax)."""
    if samp.slice_axis is not None or samp.order != 0 or samp.region != "VOLUME" or samp.relax:
        return None
    from ...sampling import convergence
    try:
        return convergence.estimated_tv(samp.count, samp.pattern, k=built.k, bins=8,
                                        masses=built.bin_masses)
    except PTreeError:
        return None
