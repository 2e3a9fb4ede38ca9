"""Reader tests. Those that need Blender's bundled ``openvdb`` or ``bpy`` use the fixtures below,
which skip where the Python has no bpy wheel (the numpy-only environments)."""
import pytest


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
