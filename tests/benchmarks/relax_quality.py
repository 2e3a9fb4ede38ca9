"""The relax (sample elimination, ``core/eliminate.py``) against the Sobol' tree and Blender's
Distribute Points in Volume node, on the volumes of ``error_vs_time.py`` and with its metrics:
TV at 8^3 and 32^3 bins against the exact masses, collisions (nearest neighbour closer than half
the local spacing), and the time. The relax is approximate by design, so its TV is the figure
that says how far it strays from the density.

    .venv-test-bpy50/bin/python tests/benchmarks/relax_quality.py [--quick] [--seeds 4]

Prints a markdown table (the one in docs/error_vs_time.md, "The relax"). N up to 10^5: the
elimination costs about 0.03-0.05 ms a kept glyph.
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from ptree_addon.core import ProbabilityTree  # noqa: E402
from ptree_addon.core.eliminate import eliminate  # noqa: E402
from tests.benchmarks import error_vs_time as evt  # noqa: E402

NS = (10**3, 10**4, 10**5)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the quick run's smaller volumes")
    ap.add_argument("--seeds", type=int, default=4)
    args = ap.parse_args()
    cfg = evt.config(args.quick)
    tmp = tempfile.mkdtemp()
    rows = []
    for vol in evt.make_volumes(cfg, tmp):
        if vol.k != 3:
            continue
        tree = ProbabilityTree.from_grid(vol.values, bounds=vol.bounds)
        native = evt.Native(vol, vol.key) if vol.has_native else None
        for n in NS:
            if native is not None:
                native.set_count(n)
                native.evaluate(10**6)
            got = {"sobol": [], "relax": [], "native": []}
            for s in range(args.seeds):
                seed = 7 * s + 1
                x, pdf = tree.sample(n, seed=seed, return_pdf=True)
                got["sobol"].append(dict(evt.metrics(vol, x, pdf, n, True), t=0.0))
                t0 = time.perf_counter()
                xc, pc = tree.sample(3 * n, seed=seed, return_pdf=True)
                keep = eliminate(xc, pc, n)
                t = time.perf_counter() - t0
                got["relax"].append(dict(evt.metrics(vol, xc[keep], pc[keep], n, True), t=t))
                if native is not None:
                    native.evaluate(seed)
                    co = native.to_index(native.read())
                    got["native"].append(dict(evt.metrics(vol, co, None, n, True), t=0.0))
            med = {m: {k: statistics.median(r[k] for r in v) for k in ("tv8", "tv32", "coll", "t")}
                   for m, v in got.items() if v}
            rows.append((vol.label, n, med))
            evt.log(f"{vol.label} N={n}: relax tv8 {med['relax']['tv8']:.4f} coll "
                    f"{med['relax']['coll']:.3f}")
        if native is not None:
            native.remove()
    print("| volume | N | TV 8 sobol | TV 8 relax | TV 8 native | TV 32 sobol | TV 32 relax | "
          "TV 32 native | coll. sobol | coll. relax | coll. native | relax s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for label, n, med in rows:
        nat = med.get("native", {})
        f = lambda d, k, p=".3g": format(d[k], p) if k in d else "-"   # noqa: E731
        print(f"| {label} | {n:,} | {f(med['sobol'], 'tv8')} | {f(med['relax'], 'tv8')} | "
              f"{f(nat, 'tv8')} | {f(med['sobol'], 'tv32')} | {f(med['relax'], 'tv32')} | "
              f"{f(nat, 'tv32')} | {f(med['sobol'], 'coll')} | {f(med['relax'], 'coll')} | "
              f"{f(nat, 'coll')} | {med['relax']['t']:.2f} |")
    os._exit(0)


if __name__ == "__main__":
    main()
