"""`blender` for the tests, made of the bpy wheel: takes Blender's command line as a Flamenco
Worker builds it (``-b``, ``-y``, a .blend to open, ``--python-exit-code N``, ``-P script``, and
the script's own arguments after ``--``) and does what Blender does with it."""
import os
import runpy
import sys


def main(argv):
    blend, script, code, rest = None, None, 0, []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--":
            rest = argv[i + 1:]
            break
        if a in ("-b", "--background", "-y", "--enable-autoexec", "--factory-startup"):
            pass
        elif a == "--python-exit-code":
            i += 1
            code = int(argv[i])
        elif a in ("-P", "--python"):
            i += 1
            script = argv[i]
        elif not a.startswith("-"):
            blend = a
        else:
            sys.exit(f"blender_like: unknown option {a}")
        i += 1
    import bpy
    if blend:
        bpy.ops.wm.open_mainfile(filepath=blend)
    sys.argv = [sys.argv[0], "--"] + rest
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else code
    except Exception:                         # what --python-exit-code is for
        import traceback
        traceback.print_exc()
        return code
    return 0


if __name__ == "__main__":
    c = main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(c)
