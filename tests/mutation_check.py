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
files. One whose pattern matches no line any more is reported "not applicable" (and does not
count) rather than silently passed: update its pattern to the code it was aimed at.

Prints one line per mutation and the score, killed / applied. Exit status 0 when every applied
mutation was killed, 1 when one survived, 2 when the unmutated run fails.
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

# (name, pattern on one source line, replacement, what it breaks)
MUTATIONS = [
    ("zero_mass_endpoint",
     r"^(\s*)(\w+) = np\.where\(\s*m1 == 0,\s*hi,\s*np\.where\(\s*m0 == 0,\s*lo,\s*(.*)\)\)\s*$",
     r"\1\2 = \3",
     "a node with an empty half gets the computed lo + (hi - lo) * p0 instead of the exact "
     "endpoint, which can round one ulp inside and reach the empty half"),
    ("threshold_swaps_halves",
     r"\(hi - lo\) \* \(m0 / \(m0 \+ m1\)\)",
     "(hi - lo) * (m1 / (m0 + m1))",
     "the threshold uses the upper half's probability"),
    ("descent_ties_go_down",
     r"np\.greater_equal\(ua, t, out=up\)",
     "np.greater(ua, t, out=up)",
     "u exactly on a threshold goes to neither child's side (an exact endpoint T = lo is then "
     "the empty lower half)"),
    ("descent_corner_moves_on_lower",
     r"np\.add\(corner\[a\], h, out=corner\[a\], where=up\)",
     "np.add(corner[a], h, out=corner[a], where=lower)",
     "the cell corner moves when the sample goes down instead of up"),
    ("position_may_reach_next_voxel",
     r"(\w+) = np\.nextafter\(((?:self\.)?_?boundary\(a, target \+ 1\)), -np\.inf\)",
     r"\1 = \2",
     "a sample's world position may round onto the next voxel's lower boundary"),
    ("no_exact_rescale",
     r"if e > 500 or e < -500:",
     "if False:",
     "huge or denormal grids are summed unscaled (overflow, lost bits)"),
    ("adaptive_budget_doubled",
     r"\(0\.5 \* tolerance\)",
     "(2.0 * tolerance)",
     "the adaptive criterion spends four times the error budget (the bound eps no longer holds)"),
    ("plane_takes_lower_layer",
     r"bit = 1 if fixed_idx\[a\] & h else 0",
     "bit = 0",
     "the restricted (slice) tree always follows the lower child of a fixed axis"),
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
    if args.list:
        for name, pattern, repl, why in chosen:
            print(f"{name}: {why}\n    /{pattern}/ -> {repl!r}")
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
            hit = find_line(pristine, pattern)
            if hit is None:
                print(f"{name:32s} not applicable (no line matches /{pattern}/)", flush=True)
                continue
            path, i, lines = hit
            rel = path.relative_to(pristine)
            new = re.sub(pattern, repl, lines[i].rstrip("\n"), count=1) + "\n"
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
