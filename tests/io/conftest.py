"""Reader tests. Those that need Blender's bundled ``openvdb`` or ``bpy`` use the fixtures below,
which skip where the Python has no bpy wheel (the numpy-only environments); the scientific
formats' tests share the CT head and a gzip bomb's zeros (each made once for the session, as
when those tests were one module)."""
import os
import zlib

import numpy as np
import pytest

from tests.io.format_files import CTHEAD, read_cthead_bmp


@pytest.fixture
def bpy():
    return pytest.importorskip("bpy", reason="needs the bpy wheel (.venv-test-bpy45/50)")


@pytest.fixture
def openvdb(bpy):
    bpy.utils.expose_bundled_modules()
    return pytest.importorskip("openvdb", reason="this bpy has no bundled openvdb")


@pytest.fixture
def clean_scene(bpy):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene


BOMB_MIB = 512


@pytest.fixture(scope="session")
def zeros_member():
    """A gzip member of 512 MiB of zeros: 2.3 MB at level 1 (made once; a bomb is a small
    file's own gzip member followed by this one, and gzip readers follow members)."""
    c = zlib.compressobj(1, zlib.DEFLATED, 31)
    z = bytes(1 << 20)
    return b"".join(c.compress(z) for _ in range(BOMB_MIB)) + c.flush()


@pytest.fixture(scope="session")
def cthead():
    if CTHEAD is None:
        pytest.skip("the CT head (../shared/data/cthead-8bit) is not here")
    names = sorted(n for n in os.listdir(CTHEAD) if n.endswith(".bmp"))[::3]   # 33 slices
    return np.stack([read_cthead_bmp(os.path.join(CTHEAD, n)) for n in names])  # (z, rows, cols)
