"""A small mutation check of the core: do the core tests notice a wrong line? Run by hand; it is
not part of the pytest suite (its name does not start with ``test_``).

    .venv-test-np1/bin/python tests/mutation_check.py            # all mutations
    .venv-test-np1/bin/python tests/mutation_check.py -k zero    # those whose name has "zero"
    .venv-test-np1/bin/python tests/mutation_check.py --list     # what each one does, no runs

It copies ``ptree_addon/``, ``tests/`` and ``pyproject.toml`` to a temporary directory, runs
``pytest -x -q tests/core`` there once unmutated (it must pass, or the score means nothing),
then for each mutation: restores the pristine copy, changes ONE source line of
``ptree_addon/core/*.py`` and runs ``pytest -x -q tests/core`` again with the interpreter running
this script (``--python`` to choose another). A failing run kills the mutation; a passing one
means it SURVIVED: the core tests cannot tell that line from a wrong one. The repository itself
is never touched.

Mutations are found by a regular expression on a source line, searched in every core file (in
sorted order, first match wins), not by file and line number, so they survive code moving between
files. Before any test runs, every chosen mutation must match a line and change it: one that no
longer does (the code it was aimed at has moved or been rewritten) stops the script with exit
status 3, naming it, so a mutation cannot rot into a silent "not applicable". Repoint its
pattern at the code that now does that job, or retire it (``RETIRED``, with the reason).

Prints one line per mutation and the score, killed / applied. Exit status 0 when every
mutation was killed, 1 when one survived, 2 when the unmutated run fails, 3 when a mutation no
longer applies.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CORE = Path("ptree_addon") / "core"

# Mutations retired, and why (kept so that nobody adds them back as they were).
RETIRED = {
    "zero_mass_endpoint": "build.py's np.where(m1 == 0, hi, np.where(m0 == 0, lo, ...)) is now "
    "heap.split_thresholds: its upper endpoint is heap_zero_mass_endpoint; dropping the lower "
    "one (np.copyto(t, lo, where=m0 == 0)) is an equivalent mutant, since p0 = 0 exactly gives "
    "lo + (hi - lo) * 0 = lo, and a node without any mass is never internal",
    "threshold_swaps_halves": "the threshold's arithmetic is now heap.split_thresholds: the "
    "same mutation is heap_threshold_swaps_halves",
    "adaptive_budget_doubled": "the half-budget (0.5 * tolerance) of the old criterion is gone; "
    "the budget is build's tolerance * total, doubled by tolerance_budget_doubled",
}

# (name, pattern on one source line, replacement, what it breaks)
MUTATIONS = [
    ("descent_ties_go_down",
     r"np\.greater_equal\(ua, t, out=up\)",
     "np.greater(ua, t, out=up)",
     "u exactly on a threshold goes to neither child's side (an exact endpoint T = lo is then "
     "the empty lower half)"),
    ("descent_corner_moves_on_lower",                 # the corners the descent's tables hold
     r"out\[self\.axes\[level0 \+ i\]\] \+= bit \* self\.half\[level0 \+ i\]",
     "out[self.axes[level0 + i]] += (1 - bit) * self.half[level0 + i]",
     "a node's voxel corner (leaf table, last band's blocks and offsets) moves on the lower "
     "child's bits instead of the upper's"),
    ("position_may_reach_next_voxel",
     r"(\w+) = np\.nextafter\(((?:self\.)?_?boundary\(a, target \+ 1\)), -np\.inf\)",
     r"\1 = \2",
     "a sample's world position may round onto the next voxel's lower boundary"),
    ("no_exact_rescale",
     r"if e > 500 or e < -500:",
     "if False:",
     "huge or denormal grids are summed unscaled (overflow, lost bits)"),
    ("plane_takes_lower_layer",                       # the one-pass unify's forced axes
     r"out\[level\] = _FORCE if int\(j\) & int\(lv\.half\[level\]\) else -_FORCE",
     "out[level] = -_FORCE",
     "the one-pass unify (exact=False) always follows the lower child of a fixed axis"),
    ("reflection_clamps",
     r"np\.copyto\(jj, tm, where=jj < low\)",
     "np.maximum(jj, low, out=jj)",
     "smoothed samples leaving the box at its lower face are clamped onto it, not mirrored"),
    ("fold_off_by_one",
     r"np\.where\(m < n, m, 2 \* n - 1 - m\)",
     "np.where(m < n, m, 2 * n - m)",
     "the mirrored grid repeats the wrong voxel beyond a face"),
    # smoothing by the inverse CDF of the in-voxel position, and the relax (issue 16)
    ("spread_ignores_position",
     r"tt\[:\] = kernel_inverse_cdf\(c, order\)",
     "tt[:] = kernel_inverse_cdf(c * 0.0 + 0.5, order)",
     "every smoothed sample goes to its voxel's centre (the kernel's median), not through the "
     "inverse CDF of its own position"),
    ("spread_from_the_voxel_corner",
     r"^(\s*)jj \+= 0\.5$",
     r"\1jj += 0.0",
     "the kernel is centred on the voxel's lower corner, not its centre"),
    ("spread_tent_sign",
     r"return np\.where\(low, -a, a\)",
     "return np.where(low, a, -a)",
     "the lower half of the kernel's CDF maps to the upper side"),
    ("relax_weights_ignore_distance",
     r"out_w\.append\(\(1\.0 - dist / \(2\.0 \* rr\)\) \*\* ALPHA\)",
     "out_w.append(np.ones_like(dist))",
     "every conflict weighs the same, near or far"),
    # the same faults in the implicit-heap descent and the exact-error tolerance (issue 11)
    ("heap_zero_mass_endpoint",
     r"np\.copyto\(t, hi, where=m1 == 0\)",
     "pass",
     "an empty upper half gets the computed threshold, which can round one ulp below hi"),
    ("heap_threshold_swaps_halves",
     r"np\.divide\(m0, t, out=t\)",
     "np.divide(m1, t, out=t)",
     "the threshold uses the upper half's probability"),
    ("heap_corner_moves_back",
     r"corner \+= np\.take\(work\.low_corner",
     "corner -= np.take(work.low_corner",
     "the leaf's corner is taken off instead of added"),
    ("heap_leaf_filler",
     r"np\.copyto\(t, INF, where=~internal\)",
     "np.copyto(t, 0.5, where=~internal)",
     "below a leaf the descent keeps splitting on a made-up threshold"),
    ("heap_remap_shift",
     r"np\.minimum\(shift, 0, out=shift\)",
     "np.maximum(shift, 0, out=shift)",
     "a leaf above a band start is remapped to the wrong place"),
    ("tolerance_budget_doubled",
     r"tolerance \* total\)",
     "2 * tolerance * total)",
     "the adaptive tree spends twice the error it may (tree.error <= tolerance fails)"),
    ("tolerance_price_unweighted",
     r"price = e / \(m \+ share\)",
     "price = e / m",
     "cells are priced by their mass alone"),
    # found by feeding thresholds to banded trees and slabs (issue 17's follow-up)
    ("descent_skips_band_at_level_1",
     r"if 1 in work\.bands:",
     "if False:",
     "a band starting at level 1 (a dense top of the root alone) is never remapped"),
    ("slab_coordinate_leaves_layer",
     r"np\.minimum\(coord, box\.voxel_below_end\(axis, layers\[pick\]\)\)",
     "np.minimum(coord, box.below_high(axis))",
     "an order-0 slab's coordinate may round onto the next layer's lower boundary"),
    ("restrict_fixed_voxel",
     r"^(\s*)idx\[a\] = j\s*$",
     r"\1idx[a] = 0",
     "the restricted (slice) tree reads the first layer, not the fixed one"),
]


def copy_repo(dst: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", ".pytest_cache")
    for name in ("ptree_addon", "tests"):
        shutil.copytree(REPO / name, dst / name, ignore=ignore)
    shutil.copy2(REPO / "pyproject.toml", dst / "pyproject.toml")


def find_line(root: Path, pattern: str):
    """(file, line index, line) of the first core line matching ``pattern``, or None."""
    rx = re.compile(pattern)
    for path in sorted((root / CORE).glob("*.py")):
        lines = path.read_text().splitlines(keepends=True)
        for i, line in enumerate(lines):
            if rx.search(line.rstrip("\n")):
                return path, i, lines
    return None


def mutate(root: Path, pattern: str, repl: str):
    """(file, line index, lines, the mutated line) for ``pattern``, or None when no core line
    matches or the replacement does not change the line (a mutation that mutates nothing)."""
    hit = find_line(root, pattern)
    if hit is None:
        return None
    path, i, lines = hit
    old = lines[i].rstrip("\n")
    new = re.sub(pattern, repl, old, count=1)
    if new == old:
        return None
    return path, i, lines, new + "\n"


def run_tests(root: Path, python: str, timeout: float):
    """(passed?, seconds, last lines of output); a timeout counts as a failure (killed)."""
    env = dict(os.environ, PYTHONPATH=str(root), PYTHONDONTWRITEBYTECODE="1")
    start = time.monotonic()
    try:
        r = subprocess.run([python, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                            "tests/core"], cwd=root, env=env, capture_output=True, text=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, time.monotonic() - start, "timeout"
    tail = (r.stdout.strip().splitlines() or [""])[-1]
    return r.returncode == 0, time.monotonic() - start, tail


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-k", default="", help="only mutations whose name contains this")
    ap.add_argument("--python", default=sys.executable, help="interpreter for pytest")
    ap.add_argument("--timeout", type=float, default=1200.0, help="seconds per test run")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if args.k in m[0]]
    if not chosen:
        print(f"no mutation's name contains {args.k!r}")
        return 3
    stale = [name for name, pattern, repl, _ in chosen if mutate(REPO, pattern, repl) is None]
    if args.list:
        for name, pattern, repl, why in chosen:
            hit = mutate(REPO, pattern, repl)
            where = ("NO LONGER APPLIES" if hit is None
                     else f"{hit[0].relative_to(REPO)}:{hit[1] + 1}")
            print(f"{name} ({where}): {why}\n    /{pattern}/ -> {repl!r}")
    if stale:
        print(f"mutations that no longer apply (no core line matches, or the replacement leaves "
              f"it as it was): {', '.join(stale)}. Repoint each at the code that now does that "
              f"job, or retire it (RETIRED, with the reason).", file=sys.stderr)
        return 3
    if args.list:
        return 0

    with tempfile.TemporaryDirectory(prefix="ptree-mutation-") as tmp:
        pristine, work = Path(tmp) / "pristine", Path(tmp) / "work"
        copy_repo(pristine)
        shutil.copytree(pristine, work)
        ok, secs, tail = run_tests(work, args.python, args.timeout)
        print(f"unmutated: {'pass' if ok else 'FAIL'} in {secs:.0f} s ({tail})", flush=True)
        if not ok:
            print("the core tests fail without any mutation: no score")
            return 2
        killed = applied = 0
        survived = []
        for name, pattern, repl, why in chosen:
            hit = mutate(pristine, pattern, repl)
            if hit is None:                          # checked above: the copy is the same code
                raise RuntimeError(f"{name} no longer applies to the copy")
            path, i, lines, new = hit
            rel = path.relative_to(pristine)
            target = work / rel
            mutated = list(lines)
            mutated[i] = new
            target.write_text("".join(mutated))
            try:
                ok, secs, tail = run_tests(work, args.python, args.timeout)
            finally:
                shutil.copy2(path, target)            # back to the pristine file
            applied += 1
            where = f"{rel}:{i + 1}"
            if ok:
                survived.append(name)
                print(f"{name:32s} SURVIVED  {where}  ({secs:.0f} s): {why}", flush=True)
            else:
                killed += 1
                print(f"{name:32s} killed    {where}  ({secs:.0f} s; {tail})", flush=True)
        print(f"score: {killed} / {applied} killed"
              + (f"; survived: {', '.join(survived)}" if survived else ""))
        return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
