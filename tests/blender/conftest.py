"""Blender tests run in a Python whose ``bpy`` is the PyPI wheel (4.5 LTS or 5.0); they skip where
there is none (the numpy-only test environments).

The fixtures the Blender test modules share:

- ``clean_scene``: an empty factory scene;
- ``scene``: the same, with the pipeline's cache emptied (what a scatter test starts from);
- ``addon``: the add-on registered for a whole test module. A module whose every test needs it
  says ``pytestmark = pytest.mark.usefixtures("addon")``.
"""
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy wheel (tests/run.sh makes .venv-test-bpy45/50)")


@pytest.fixture
def clean_scene():
    """An empty factory scene for each test, so no test sees another's data."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene


@pytest.fixture
def scene(clean_scene):
    """An empty factory scene and an empty pipeline cache, so no scatter reuses another test's
    tree."""
    from ptree_addon.sampling import pipeline
    pipeline.CACHE.clear()
    yield clean_scene


@pytest.fixture(scope="module")
def addon():
    """The add-on registered (if it was not) for one test module, unregistered after it."""
    import ptree_addon
    if not hasattr(bpy.types.Scene, "ptree"):
        ptree_addon.register()
    yield
    if hasattr(bpy.types.Scene, "ptree"):
        ptree_addon.unregister()
