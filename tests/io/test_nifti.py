"""The NIfTI reader (``ptree_addon.io.nifti``), bpy-free: sform and qform, NIfTI-2, gzip, 4D
frames, nibabel's own files, NaN voxels and bad files. The shared writers and checks:
tests/io/format_files.py."""
import gzip
import os

import numpy as np
import pytest

from ptree_addon.io import formats, nifti
from ptree_addon.io.errors import ReadError
from tests.io.format_files import (assert_scatter_in_data, blob, centre_world, gzip_bomb, lib,
                                   peak_traced, sheared_affine)


def test_nifti_sform_scaling_and_world(tmp_path):
    nib = lib("nibabel")
    raw = (np.random.RandomState(2).rand(5, 6, 7) * 1000).astype(np.int16)
    a = sheared_affine()
    img = nib.Nifti1Image(raw, a)
    img.header.set_slope_inter(0.5, -10.0)
    img.header.set_xyzt_units("mm")
    path = str(tmp_path / "s.nii")
    nib.save(img, path)
    g = nifti.read_nifti(path)
    assert g.meta["affine"] == "sform" and g.meta["units"] == "mm"
    np.testing.assert_allclose(g.values, raw * 0.5 - 10.0, rtol=1e-6)
    # against nibabel's own reading
    ref = nib.load(path)
    np.testing.assert_allclose(g.values, ref.get_fdata(), rtol=1e-6)
    for ijk in [(0, 0, 0), (4, 5, 6), (1, 3, 2)]:
        np.testing.assert_allclose(centre_world(g, ijk), (ref.affine @ (*ijk, 1))[:3], atol=1e-9)
        np.testing.assert_allclose(centre_world(g, ijk), (a @ (*ijk, 1))[:3], atol=1e-4)
    assert formats.detect(path) == "nifti"


def test_nifti_qform_only_nifti2_and_gzip(tmp_path):
    nib = lib("nibabel")
    v = blob((6, 7, 8))
    a = np.diag([1.5, 2.0, 2.5, 1.0])
    a[:3, 3] = [5, 6, 7]
    img = nib.Nifti1Image(v, None)
    img.set_qform(a, code=1)
    img.set_sform(None, code=0)
    p1 = str(tmp_path / "q.nii.gz")
    nib.save(img, p1)
    g = formats.read(p1)
    assert g.meta["affine"] == "qform"
    np.testing.assert_allclose(centre_world(g, (1, 2, 3)), [6.5, 10.0, 14.5], atol=1e-5)
    p2 = str(tmp_path / "two.nii")
    nib.save(nib.Nifti2Image(v, a), p2)
    g2 = formats.read(p2)
    assert formats.detect(p2) == "nifti" and g2.meta["nifti_version"] == 2
    np.testing.assert_array_equal(g2.values, v)
    from ptree_addon.io.grid import downsample
    np.testing.assert_allclose(formats.read(p2, downsample=2).values, downsample(v, 2),
                               rtol=1e-6)
    assert_scatter_in_data(g2)


def test_nifti_4d_is_a_sequence_of_frames(tmp_path):
    nib = lib("nibabel")
    v = np.stack([blob((5, 6, 7), seed=t) * (t + 1) for t in range(4)], axis=-1)
    path = str(tmp_path / "four.nii")
    nib.save(nib.Nifti1Image(v, np.eye(4)), path)
    assert formats.frame_count(path) == 4
    for t in (0, 2, 3):
        g = formats.read(path, frame=t)
        assert g.frame == t and g.meta["frames"] == 4
        np.testing.assert_array_equal(g.values, v[..., t])
    assert formats.read(path).frame == 0
    with pytest.raises(ReadError, match="frame 4 is beyond"):
        formats.read(path, frame=4)


def test_nifti_real_files_from_nibabel_match_nibabel():
    nib = lib("nibabel")
    from nibabel.testing import data_path
    for name in ("anatomical.nii", "example4d.nii.gz", "example_nifti2.nii.gz",
                 "functional.nii"):
        path = os.path.join(data_path, name)
        ref = nib.load(path)
        frame = 1 if len(ref.shape) == 4 and ref.shape[3] > 1 else None
        g = formats.read(path, frame=frame)
        want = np.asarray(ref.dataobj[..., frame] if frame is not None else ref.dataobj,
                          dtype=np.float64)
        want = want.reshape(want.shape[:3] if want.ndim >= 3 else want.shape + (1,))
        np.testing.assert_allclose(g.values, np.nan_to_num(want), rtol=1e-6, err_msg=name)
        ijk = np.array(g.shape) // 3
        np.testing.assert_allclose(centre_world(g, ijk), (ref.affine @ (*ijk, 1))[:3],
                                   atol=1e-4, err_msg=name)


def test_nifti_nan_voxels_read_as_zero_with_a_note(tmp_path):
    nib = lib("nibabel")
    v = blob((5, 5, 5))
    v[0, 0, 0] = np.nan
    path = str(tmp_path / "nan.nii")
    nib.save(nib.Nifti1Image(v, np.eye(4)), path)
    g = formats.read(path)
    assert g.values[0, 0, 0] == 0 and any("NaN" in n for n in g.meta["notes"])
    v[1, 1, 1] = np.inf
    nib.save(nib.Nifti1Image(v, np.eye(4)), path)
    with pytest.raises(ReadError, match="infinite"):
        formats.read(path)


def test_nifti_bad_files(tmp_path):
    nib = lib("nibabel")
    path = str(tmp_path / "ok.nii")
    nib.save(nib.Nifti1Image(blob((8, 8, 8)), np.eye(4)), path)
    data = open(path, "rb").read()
    bad = {"trunc.nii": data[:352 + 100], "header.nii": data[:200]}
    b = bytearray(data)
    b[42:44] = np.int16(30000).tobytes()           # dim[1] huge: more bytes than the file
    bad["dims.nii"] = bytes(b)
    b = bytearray(data)
    b[70:72] = np.int16(1792).tobytes()            # complex128 datatype
    bad["complex.nii"] = bytes(b)
    bad["gz.nii.gz"] = gzip.compress(data)[:300]
    for name, content in bad.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(ReadError) as e:
            formats.read(str(p))
        assert name in str(e.value), (name, str(e.value))


def test_gzip_bomb_nifti_reads_only_its_voxels(tmp_path, zeros_member):
    # nibabel reads a .nii.gz through a gzip stream, slab by slab, up to the voxels it needs:
    # the same bomb costs it nothing extra (checked, so a nibabel change that reads it whole
    # would show here)
    nib = lib("nibabel")
    d = blob((4, 4, 4))
    nib.save(nib.Nifti1Image(d, np.eye(4)), str(tmp_path / "s.nii"))
    path = gzip_bomb((tmp_path / "s.nii").read_bytes(), tmp_path / "bomb.nii.gz", zeros_member)
    g, peak = peak_traced(lambda: formats.read(path))
    np.testing.assert_allclose(g.values, d)
    assert peak < 16 << 20, f"peak {peak / 2**20:.0f} MiB"
