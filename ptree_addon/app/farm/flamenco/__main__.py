import sys

from . import JOB_TYPE, install

if len(sys.argv) != 2 or sys.argv[1].startswith("-"):
    print(f"usage: python -m ptree_addon.app.farm.flamenco SCRIPTS_DIR\n(the job type: {JOB_TYPE})")
    sys.exit(2)
print(f"installed {install(sys.argv[1])}; restart Flamenco Manager to load it")
