"""The batch's entry point, where the README and farm jobs call it:

    blender -b [scene.blend] -P ptree_addon/batch.py -- --volume smoke.vdb --count 20000 ...
    python -m ptree_addon.batch --volume blend_examples/plume.vdb --slice Z=0.4 --out slice.blend

The batch itself is ``ptree_addon.app.batch`` (the application layer); this file only finds the
package when Blender runs it as a script, so those commands keep working."""
import os
import sys

if __name__ == "__main__":
    try:
        import ptree_addon  # noqa: F401
    except ImportError:      # run as a script: the package's parent goes on the path
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from ptree_addon.app.batch import run_as_script
    run_as_script()
