"""Draws docs/core_samples.png: glyph positions importance-sampled from one CT slice.

    .venv/bin/python tests/benchmarks/picture_core.py   (needs matplotlib and pillow: dev only)

Left: independent random uniforms warped by the tree; right: the same number of nested scrambled
Sobol' points warped by the same tree. Stratification survives the warp, so clumps and holes
thin out. The slice is ../shared/data/cthead-8bit/050.bmp when present, else a synthetic image.
"""
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))
from ptree_addon.core import ProbabilityTree  # noqa: E402
from tests.volumes import centres, gaussians  # noqa: E402

here = os.path.dirname(os.path.abspath(__file__))
ct = os.path.join(here, "..", "..", "..", "shared", "data", "cthead-8bit", "050.bmp")
if os.path.exists(ct):
    from PIL import Image
    img = np.asarray(Image.open(ct).convert("L"), dtype=np.float64)[::-1].T   # axis 0 = x
else:
    img = gaussians(centres((256, 256), unit=True), ((0.5, 0.5), 0.05)) * 255
importance = np.clip(img - 40, 0, None)          # air and noise below 40 are empty space
tree = ProbabilityTree.from_grid(importance, bounds=[[0, 1], [0, 1]])
n = 6000
fig, axs = plt.subplots(1, 3, figsize=(12, 4.2))
axs[0].imshow(img.T, origin="lower", cmap="gray", extent=(0, 1, 0, 1))
axs[0].set_title("CT slice 50 (importance = value - 40)")
for ax, pattern in zip(axs[1:], ("random", "sobol")):
    x = tree.sample(n, seed=1, pattern=pattern)
    ax.scatter(x[:, 0], x[:, 1], s=0.6, c="k")
    ax.set_title(f"{n} samples, pattern={pattern!r}")
for ax in axs:
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
fig.tight_layout()
out = os.path.join(here, "..", "..", "docs", "core_samples.png")
fig.savefig(out, dpi=110)
print(out, tree)
