"""The Flamenco job type (``ptree_glyphs.js``), shipped with the add-on so the job type and the
batch it runs are always the same version.

    python -m ptree_addon.app.farm.flamenco /path/to/flamenco-manager/scripts

copies it into a Flamenco Manager's ``scripts`` folder (restart the Manager to load it).
"""
import os
import shutil

JOB_TYPE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "ptree_glyphs.js")


def install(scripts_dir: str) -> str:
    """Copy the job type into ``scripts_dir`` (created if missing); the file's new path."""
    os.makedirs(scripts_dir, exist_ok=True)
    dest = os.path.join(scripts_dir, os.path.basename(JOB_TYPE))
    shutil.copyfile(JOB_TYPE, dest)
    return dest
