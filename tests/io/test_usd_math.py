"""The USD writer's numpy side (no pxr, no bpy): the quaternions that turn a glyph's align axis
onto its direction, in float and in the half floats many USD readers (Blender's importer among
them) read, the prim names, and the paths refused before any work."""
import os

import numpy as np
import pytest

from ptree_addon.io import usd
from ptree_addon.settings import rules


def _angles(q, d, axis, unit_matrix=False):
    """Angle between ``axis`` turned by ``q`` (x, y, z, w) and the non-zero ``d``: by the
    normalised quaternion, or by the matrix written for unit quaternions (Blender's importer)."""
    q, a = np.asarray(q, np.float64), np.array(usd.AXES[axis])
    p = usd.unit_turned(q, a) if unit_matrix else usd.turned(q, a)[0]
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.arccos(np.clip((p * u).sum(1), -1.0, 1.0))


@pytest.mark.parametrize("axis", ["X", "Y", "Z"])
def test_orientations_turn_the_axis_onto_the_direction(axis):
    rng = np.random.default_rng(7)
    d = rng.normal(size=(100_000, 3)) * rng.uniform(0.01, 100, size=(100_000, 1))
    a = np.array(usd.AXES[axis])
    d[0], d[1] = -a, 3 * a                     # opposite and along: half a turn, identity
    q = usd.orientations(d, axis)
    assert q.dtype == np.float32 and q.shape == (100_000, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    assert _angles(q, d, axis).max() < 1e-6                    # float32: measured 1e-7
    np.testing.assert_allclose(q[1], (0, 0, 0, 1), atol=1e-7)
    # the shortest arc: the turn is the angle between the axis and the direction
    cosang = (d[2:] @ a) / np.linalg.norm(d[2:], axis=1)
    turn = 2 * np.arccos(np.clip(np.abs(q[2:, 3]), 0, 1))
    np.testing.assert_allclose(turn, np.arccos(np.clip(cosang, -1, 1)), atol=2e-3)
    # half floats: the nearest rounding misses by up to 7.6e-4 rad normalised and 1.04e-3 by
    # the unit matrix on 10^5 random directions; the refined rounding keeps both within 7e-4
    # (measured 6.9e-4), under the 1e-3 asked
    h = usd.half_orientations(q, d, axis)
    assert h.dtype == np.float16
    near = q.astype(np.float16)
    assert _angles(near, d, axis, unit_matrix=True).max() > 9e-4    # what plain rounding gives
    assert _angles(h, d, axis).max() < 7e-4
    assert _angles(h, d, axis, unit_matrix=True).max() < 7e-4


def test_zero_and_broken_directions_keep_the_identity():
    d = np.array([[0.0, 0, 0], [np.nan, 1, 0], [np.inf, 0, 0]])
    q = usd.orientations(d, "Z")
    np.testing.assert_array_equal(q, np.tile([0, 0, 0, 1], (3, 1)))
    np.testing.assert_array_equal(usd.half_orientations(q, d, "Z"), q.astype(np.float16))
    with pytest.raises(usd.UsdError, match="align axis must be one of"):
        usd.orientations(d, "W")


def test_prim_names_are_valid_and_unique():
    taken = set()
    names = [usd.prim_name(n, taken) for n in ("plume Glyphs", "plume Glyphs", "3d", "", "é")]
    assert names == ["plume_Glyphs", "plume_Glyphs_1", "_3d", "glyphs", "_"]


def test_bad_paths_are_refused_before_any_work(tmp_path):
    assert "a USD file ends in .usd, .usda, .usdc" in usd.refusal(str(tmp_path / "x.abc"))
    assert "not 'no extension'" in usd.refusal(str(tmp_path / "x"))
    (tmp_path / "d.usd").mkdir()
    assert "is a folder" in usd.refusal(str(tmp_path / "d.usd"))
    os.mkfifo(tmp_path / "f.usda")
    assert "not a regular file" in usd.refusal(str(tmp_path / "f.usda"))
    assert "does not exist" in usd.refusal(str(tmp_path / "no" / "x.usdc"))
    assert usd.refusal(str(tmp_path / "ok.USDA")) == ""
    with pytest.raises(usd.UsdError, match="no glyph output"):
        usd.write(str(tmp_path / "ok.usda"), [])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.usd", "f.usda"]   # nothing written
    # the settings rule (the batch's --usd, exit 2) knows the same extensions
    assert rules.USD_EXTENSIONS == usd.EXTENSIONS
