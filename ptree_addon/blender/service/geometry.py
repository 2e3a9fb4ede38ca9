"""Objects to the plane and region matrices the pipeline takes (``pipeline.scatter(plane=...,
region=...)``): a plane object's world matrix, a region object's bounding box in world space,
the active camera's view between near and far. The sampling itself is pure numpy
(``ptree_addon.sampling.plane_slice``, ``ptree_addon.sampling.regions``)."""
import numpy as np

from ...sampling import regions
from ...settings import table
from ..read.sources import matrix


def plane_matrix(obj) -> np.ndarray:
    """World matrix of a plane object: glyphs go on its local XY plane."""
    return matrix(obj.matrix_world)


def local_box(obj):
    """An object's local bounding box (lo, hi); an Empty's is its display cube."""
    if obj.type == 'EMPTY':
        s = float(obj.empty_display_size)
        return np.full(3, -s), np.full(3, s)
    bb = np.array([list(c) for c in obj.bound_box], dtype=np.float64)
    return bb.min(0), bb.max(0)


def object_region(obj) -> "regions.Region":
    lo, hi = local_box(obj)
    if np.any(hi - lo <= 0):
        raise table.SettingsError(
            f"region object {obj.name!r} has a flat bounding box ({obj.type.lower()} of no "
            "thickness): choose an object with volume (a cube, an Empty) or scale it")
    return regions.box(matrix(obj.matrix_world), lo, hi, obj.name)


def camera_region(scene, near: float = 0.0, far: float = 0.0) -> "regions.Region":
    """The active camera's view between ``near`` and ``far`` (0: its clip start / end)."""
    cam = scene.camera
    if cam is None or cam.type != 'CAMERA':
        raise table.SettingsError("region CAMERA needs an active camera in the scene: add one "
                                  "(or set the scene's camera), or choose another region")
    data = cam.data
    near = float(near) or float(data.clip_start)
    far = float(far) or float(data.clip_end)
    if not far > near:
        raise table.SettingsError(f"region_far ({far:g}) must be beyond region_near ({near:g})")
    frame = np.array([list(v) for v in data.view_frame(scene=scene)], dtype=np.float64)
    # the view's four rays in the order (-x -y), (-x +y), (+x -y), (+x +y)
    frame = frame[np.lexsort((frame[:, 1], frame[:, 0]))]
    if data.type == 'ORTHO':
        near_c = np.c_[frame[:, :2], np.full(4, -near)]
        far_c = np.c_[frame[:, :2], np.full(4, -far)]
    else:                                   # perspective (and panoramic: its frame's rays)
        depth = -frame[:, 2:3]
        near_c, far_c = frame * (near / depth), frame * (far / depth)
    M = matrix(cam.matrix_world)
    to_world = lambda p: p @ M[:3, :3].T + M[:3, 3]      # noqa: E731
    return regions.frustum(to_world(near_c), to_world(far_c), cam.name)


def inputs(context, role: str, v: dict) -> dict:
    """The ``plane`` / ``region`` keywords of ``pipeline.scatter`` for settings ``v``: a slice
    goes on the plane object when one is set, a scatter is kept inside its region."""
    if role == "SLICE":
        obj = v.get("plane_object")
        return {"plane": plane_matrix(obj)} if obj is not None else {}
    kind = v.get("region", "VOLUME")
    if kind == "OBJECT":
        obj = v.get("region_object")
        if obj is None:
            raise table.SettingsError("region OBJECT needs a region object: choose one in the "
                                      "panel, or pass region_object=NAME")
        return {"region": object_region(obj)}
    if kind == "CAMERA":
        return {"region": camera_region(context.scene, v.get("region_near", 0.0),
                                        v.get("region_far", 0.0))}
    return {}


def names(v: dict) -> dict:
    """``v`` with datablocks as their names (for records that are stored as JSON)."""
    return {k: (x.name if table.BY_NAME[k].kind == "datablock" and x is not None else x)
            for k, x in v.items()}
