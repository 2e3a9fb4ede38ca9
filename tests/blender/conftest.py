"""Blender tests run in a Python whose ``bpy`` is the PyPI wheel (4.5 LTS or 5.0); they skip where
there is none (the numpy-only test environments)."""
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy wheel (tests/run.sh makes .venv-test-bpy45/50)")


@pytest.fixture
def clean_scene():
    """An empty factory scene for each test, so no test sees another's data."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene
