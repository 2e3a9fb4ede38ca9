"""Glyph outputs as USD: one ``UsdGeom.PointInstancer`` per output, the glyph mesh its one
prototype, written with ``pxr`` (OpenUSD's Python bindings, which Blender's official builds and
the bpy wheels bundle). numpy and pxr only; no bpy (the Blender layer gathers the arrays).

    /PTree                                  Xform, the default prim
    /PTree/<output>                         PointInstancer: protoIndices, ids (= ptree_id),
                                            positions, orientations (quath) and orientationsf
                                            (quatf), scales, velocities, extent, and primvars
                                            value, pdf, ptree_id, velocity, displayColor
                                            (per instance)
    /PTree/<output>/Prototypes/<glyph>      Mesh: the glyph in its own space

An animated output writes every attribute as time samples (time code = frame); a static one
writes default values. The stage has ``metersPerUnit``, ``upAxis`` Z, and for an animation the
frame range and ``timeCodesPerSecond`` = the scene's fps. Orientations are quaternions turning
the glyph's align axis onto its direction by the shortest arc (what Align Rotation to Vector
does in the glyph node group); a zero direction leaves the identity. The half-precision
``orientations`` are for readers that know only those (Blender's own importer among them);
``orientationsf`` takes precedence where it is read (the schema's rule).

The file is written whole or not at all: to a temporary name beside it, renamed when complete.
"""
from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..core.errors import PTreeError
from . import failures, outputs
from .memory import size_text

EXTENSIONS = (".usd", ".usda", ".usdc")
AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
ROOT = "/PTree"
# a glyph's bytes per time sample, with a margin: measured 79 (.usdc) and 311 (.usda) on 10^5
# glyphs of a smoke (tests/benchmarks/bench_usd.py)
BYTES_PER_GLYPH = {".usda": 360, ".usdc": 96, ".usd": 96}


class UsdError(PTreeError):
    """USD cannot be written here, or not to this path, or not of this scene."""


def import_pxr():
    """The ``pxr`` modules (Usd, UsdGeom, Sdf, Vt, Gf); ``UsdError`` saying why where there
    are none. A process that has loaded bpy is asked to expose Blender's bundled modules first
    (the wheels keep ``pxr`` off the path until then); no Blender data is read here."""
    expose = getattr(getattr(sys.modules.get("bpy"), "utils", None), "expose_bundled_modules",
                     None)
    if expose is not None:
        try:
            expose()
        except Exception:   # a bpy that cannot expose: try the plain import anyway
            pass
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError as e:
        raise UsdError("USD export needs pxr, OpenUSD's Python module, which this Blender "
                       f"(or Python) lacks ({e}): Blender's official builds and the bpy wheels "
                       "bundle it; Debian's Blender is built without USD") from None
    return Usd, UsdGeom, Sdf, Vt, Gf


def refusal(path: str, option: str = "filepath", need: int = 0) -> str:
    """Why ``path`` cannot take a USD file (checked before any work), or ""."""
    if not path:
        return f"{option}: give a file name ending in {', '.join(EXTENSIONS)}"
    ext = os.path.splitext(path)[1].lower()
    if ext not in EXTENSIONS:
        return (f"{option} {path!r}: a USD file ends in {', '.join(EXTENSIONS)} (.usda is "
                f"text, .usdc and .usd binary), not {ext or 'no extension'!r}")
    return failures.unwritable(path, option, need)


@dataclass
class Prototype:
    """The glyph: its mesh in its own space (faces as counts and flat vertex indices)."""
    name: str
    points: np.ndarray                       # (V, 3) float32
    counts: np.ndarray                       # (F,) int32
    indices: np.ndarray                      # (sum counts,) int32


@dataclass
class Frame:
    """One time sample's glyphs (or the only one, for a static output)."""
    positions: np.ndarray                    # (N, 3) float32, the instancer's space
    orientations: np.ndarray                 # (N, 4) float32 quaternions, (x, y, z, w)
    halves: np.ndarray                       # (N, 4) float16: the same (half_orientations)
    scales: np.ndarray                       # (N,) float32: uniform glyph scale
    ids: np.ndarray                          # (N,) int64: ptree_id
    value: np.ndarray                        # (N,) float32
    pdf: np.ndarray                          # (N,) float32
    velocity: np.ndarray                     # (N, 3) float32, units per second
    colors: Optional[np.ndarray] = None      # (N, 3) float32 displayColor, linear


@dataclass
class Instancer:
    name: str
    prototype: Prototype
    # time code (int) or None (static) -> Frame, or a function making it when it is written
    frames: dict = field(default_factory=dict)
    matrix: Optional[np.ndarray] = None          # (4, 4) object-to-world, column vectors
    count: int = 0                               # glyphs a sample, for the disk check


def orientations(direction, axis: str) -> np.ndarray:
    """(N, 4) unit quaternions (x, y, z, w) turning the unit ``axis`` ("X", "Y" or "Z") onto
    each ``direction`` by the shortest arc; identity where a direction is zero (or not finite);
    half a turn about a perpendicular axis where it is opposite."""
    if axis not in AXES:
        raise UsdError(f"align axis must be one of {sorted(AXES)}, not {axis!r}")
    d = np.asarray(direction, np.float64).reshape(-1, 3)
    a = np.array(AXES[axis])
    norm = np.linalg.norm(d, axis=1)
    ok = np.isfinite(norm) & (norm > 0)
    u = np.zeros_like(d)
    u[ok] = d[ok] / norm[ok, None]
    q = np.zeros((d.shape[0], 4))
    q[:, :3] = np.cross(a, u)
    q[:, 3] = 1.0 + u @ a
    opposite = ok & (q[:, 3] < 1e-9)
    q[opposite] = np.r_[np.roll(a, 1), 0.0]         # X -> Y, Y -> Z, Z -> X: perpendicular
    q[~ok] = (0.0, 0.0, 0.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.astype(np.float32)


def turned(q, a):
    """The unit axis ``a`` turned by the (not necessarily unit) quaternions ``q`` (..., 4),
    and their squared norms: the turned axis is |q|^2 long."""
    x, y, z, w = (q[..., k] for k in range(4))
    uu, ud = x * x + y * y + z * z, x * a[0] + y * a[1] + z * a[2]
    s = w * w - uu
    p = np.stack([s * a[0] + 2 * ud * x + 2 * w * (y * a[2] - z * a[1]),
                  s * a[1] + 2 * ud * y + 2 * w * (z * a[0] - x * a[2]),
                  s * a[2] + 2 * ud * z + 2 * w * (x * a[1] - y * a[0])], axis=-1)
    return p, uu + w * w


def unit_turned(q, a):
    """The axis ``a`` turned by the rotation matrix of ``q`` written for unit quaternions
    (I + 2w[u]x + 2[u]x^2), which readers that do not normalise (Blender's importer) use:
    for a half-float quaternion, |q| = 1 +- 5e-4, that matrix is a little sheared."""
    u = q[..., :3]
    ua = np.cross(u, np.broadcast_to(a, u.shape))
    return a + 2 * q[..., 3:] * ua + 2 * np.cross(u, ua)


def _sin2(p, n2, d):
    """sin^2 of the angle between ``p`` (|p|^2 = ``n2``) and the unit ``d`` (inf past 90
    deg)."""
    c = np.cross(p, d)
    out = (c * c).sum(-1) / n2
    return np.where((p * d).sum(-1) > 0, out, np.inf)


def _miss(q, a, d):
    """sin^2 of the larger miss of ``q``'s two readings (normalised, or the unit matrix)."""
    p, n2 = turned(q, a)
    m = unit_turned(q, a)
    return np.maximum(_sin2(p, n2 * n2, d), _sin2(m, (m * m).sum(-1), d))


def half_orientations(q, direction, axis: str, refine: float = 4e-4) -> np.ndarray:
    """``q`` (N, 4, x y z w) as half floats (USD's ``orientations``, all that many readers
    read) that still turn ``axis`` onto ``direction`` closely, read either way (normalised, or
    by the unit-quaternion matrix as Blender's importer does): rounding each component to the
    nearest half misses by up to 7.6e-4 rad normalised and 1.04e-3 by the matrix (10^5 random
    directions); where it misses by more than ``refine`` rad, the best of the 16 roundings
    down or up by the larger miss is taken (both then within 6.9e-4 rad). Zero directions keep
    the nearest rounding (the identity is exact)."""
    q = np.asarray(q, np.float64).reshape(-1, 4)
    a = np.array(AXES[axis])
    d = np.asarray(direction, np.float64).reshape(-1, 3)
    n = np.linalg.norm(d, axis=1)
    ok = np.isfinite(n) & (n > 0)
    u = np.zeros_like(d)
    u[ok] = d[ok] / n[ok, None]
    h = q.astype(np.float16)
    far = ok & (_miss(h.astype(np.float64), a, u) > np.sin(refine) ** 2)
    if far.any():
        qf, uf = q[far], u[far]
        lo = qf.astype(np.float16)
        lo = np.where(lo.astype(np.float64) > qf, np.nextafter(lo, np.float16(-np.inf)), lo)
        hi = np.nextafter(lo, np.float16(np.inf))
        ups = ((np.arange(16)[:, None] >> np.arange(4)) & 1).astype(bool)     # (16, 4)
        cand = np.where(ups[None], hi[:, None, :], lo[:, None, :])            # (M, 16, 4)
        best = _miss(cand.astype(np.float64), a, uf[:, None, :]).argmin(axis=1)
        h[far] = cand[np.arange(len(qf)), best]
    return h


def prim_name(name: str, taken: set) -> str:
    """A valid, unused USD prim name for ``name``."""
    base = re.sub(r"[^A-Za-z0-9_]", "_", name) or "glyphs"
    if base[0].isdigit():
        base = "_" + base
    out, i = base, 1
    while out in taken:
        out, i = f"{base}_{i}", i + 1
    taken.add(out)
    return out


def _extent(fr: Frame, radius: float) -> list:
    if not len(fr.positions):
        return [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]
    r = radius * float(np.abs(fr.scales).max())
    lo, hi = fr.positions.min(axis=0) - r, fr.positions.max(axis=0) + r
    return [tuple(map(float, lo)), tuple(map(float, hi))]


def _prototype(stage, UsdGeom, Vt, path, proto: Prototype):
    mesh = UsdGeom.Mesh.Define(stage, path)
    pts = np.ascontiguousarray(proto.points, np.float32).reshape(-1, 3)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(proto.counts,
                                                                               np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(
        np.ascontiguousarray(proto.indices, np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if len(pts):
        mesh.CreateExtentAttr([tuple(map(float, pts.min(axis=0))),
                               tuple(map(float, pts.max(axis=0)))])
    return mesh, float(np.linalg.norm(pts, axis=1).max()) if len(pts) else 0.0


def _attributes(pi, UsdGeom, Sdf):
    """name -> (attribute, Vt array type name, how a Frame gives it)."""
    pv = UsdGeom.PrimvarsAPI(pi.GetPrim())
    vertex = UsdGeom.Tokens.vertex

    def primvar(name, type_name):
        return pv.CreatePrimvar(name, type_name, vertex).GetAttr()
    out = {
        "protoIndices": (pi.CreateProtoIndicesAttr(), "IntArray"),
        "ids": (pi.CreateIdsAttr(), "Int64Array"),
        "positions": (pi.CreatePositionsAttr(), "Vec3fArray"),
        "orientations": (pi.CreateOrientationsAttr(), "QuathArray"),
        "orientationsf": (pi.CreateOrientationsfAttr(), "QuatfArray"),
        "scales": (pi.CreateScalesAttr(), "Vec3fArray"),
        "velocities": (pi.CreateVelocitiesAttr(), "Vec3fArray"),
        "value": (primvar("value", Sdf.ValueTypeNames.FloatArray), "FloatArray"),
        "pdf": (primvar("pdf", Sdf.ValueTypeNames.FloatArray), "FloatArray"),
        "ptree_id": (primvar("ptree_id", Sdf.ValueTypeNames.IntArray), "IntArray"),
        "velocity": (primvar("velocity", Sdf.ValueTypeNames.Vector3fArray), "Vec3fArray"),
    }
    return out


def _arrays(fr: Frame) -> dict:
    n = len(fr.positions)
    f32 = lambda a, k=0: np.ascontiguousarray(a, np.float32).reshape((n, k) if k else n)  # noqa
    s = f32(fr.scales)
    out = {"protoIndices": np.zeros(n, np.int32), "ids": np.ascontiguousarray(fr.ids, np.int64),
           "positions": f32(fr.positions, 3), "orientations": np.ascontiguousarray(fr.halves, np.float16).reshape(n, 4),
           "orientationsf": f32(fr.orientations, 4),
           "scales": np.ascontiguousarray(np.repeat(s[:, None], 3, axis=1)),
           "velocities": f32(fr.velocity, 3), "value": f32(fr.value), "pdf": f32(fr.pdf),
           "ptree_id": np.ascontiguousarray(fr.ids, np.int32), "velocity": f32(fr.velocity, 3)}
    if fr.colors is not None:
        out["displayColor"] = f32(fr.colors, 3)
    return out


def _write_instancer(stage, mods, path: str, inst: Instancer) -> list:
    """The instancer at ``path``; returns the glyphs of each of its samples, in time order. A
    frame given as a function is made only when it is written, and dropped after."""
    Usd, UsdGeom, Sdf, Vt, Gf = mods
    pi = UsdGeom.PointInstancer.Define(stage, path)
    if inst.matrix is not None and not np.allclose(inst.matrix, np.eye(4)):
        m = np.asarray(inst.matrix, np.float64).T          # USD: row vectors
        UsdGeom.Xformable(pi).AddTransformOp().Set(Gf.Matrix4d(*m.reshape(-1).tolist()))
    UsdGeom.Scope.Define(stage, f"{path}/Prototypes")
    proto_path = f"{path}/Prototypes/{prim_name(inst.prototype.name, set())}"
    _, radius = _prototype(stage, UsdGeom, Vt, proto_path, inst.prototype)
    pi.CreatePrototypesRel().SetTargets([Sdf.Path(proto_path)])
    attrs = _attributes(pi, UsdGeom, Sdf)
    extent, counts = pi.CreateExtentAttr(), []
    for t in sorted(inst.frames, key=lambda k: (k is not None, k or 0)):
        fr = inst.frames[t]
        fr = fr() if callable(fr) else fr
        code = Usd.TimeCode.Default() if t is None else Usd.TimeCode(float(t))
        if fr.colors is not None and "displayColor" not in attrs:
            attrs["displayColor"] = (UsdGeom.PrimvarsAPI(pi.GetPrim()).CreatePrimvar(
                "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
                .GetAttr(), "Vec3fArray")
        for name, data in _arrays(fr).items():
            attr, vt = attrs[name]
            attr.Set(getattr(Vt, vt).FromNumpy(data), code)
        extent.Set(_extent(fr, radius), code)
        counts.append(len(fr.positions))
    return counts


def write(path: str, instancers: list, meters_per_unit: float = 1.0, fps: float = 24.0,
          frame_range: Optional[tuple] = None) -> dict:
    """Write ``instancers`` to ``path`` (.usd/.usdc binary, .usda text); returns figures
    (instancers, glyphs per sample, time samples, prims, bytes). ``UsdError`` before anything
    is written when the path, the instancers or pxr are wrong."""
    glyphs = sum(inst.count * len(inst.frames) if inst.count else
                 sum(len(f.positions) for f in inst.frames.values() if not callable(f))
                 for inst in instancers)
    why = refusal(path, "filepath", need_bytes(glyphs, 1, path))     # the disk too
    if why:
        raise UsdError(why)
    if not instancers:
        raise UsdError("the scene has no glyph output to export: scatter glyphs first")
    if not (meters_per_unit > 0 and np.isfinite(meters_per_unit)):
        raise UsdError(f"meters per unit must be positive, got {meters_per_unit!r}")
    mods = import_pxr()
    Usd, UsdGeom, Sdf, Vt, Gf = mods
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    root = UsdGeom.Xform.Define(stage, ROOT)
    stage.SetDefaultPrim(root.GetPrim())
    times = sorted({t for inst in instancers for t in inst.frames if t is not None})
    if times or frame_range:
        lo, hi = frame_range or (times[0], times[-1])
        stage.SetStartTimeCode(float(lo))
        stage.SetEndTimeCode(float(hi))
        stage.SetTimeCodesPerSecond(float(fps))
        stage.SetFramesPerSecond(float(fps))
    taken, counts = set(), {}
    for inst in instancers:
        name = prim_name(inst.name, taken)
        counts[inst.name] = _write_instancer(stage, mods, f"{ROOT}/{name}", inst)
    final = os.path.abspath(path)
    temp = outputs.temp_path(final)
    try:
        if not stage.GetRootLayer().Export(temp):
            raise UsdError(f"USD could not write {temp!r}")
        outputs.publish(temp, final)
    except (OSError, RuntimeError) as e:          # pxr's Tf.ErrorException is a RuntimeError
        raise UsdError(f"could not write {path!r}: {failures.failure_text(e)}") from None
    finally:
        if os.path.exists(temp):
            os.remove(temp)
    size = os.path.getsize(final)
    samples = {i.name: sum(1 for t in i.frames if t is not None) for i in instancers}
    return {"path": final, "instancers": len(instancers), "samples": samples, "glyphs": counts,
            "prims": sum(1 for _ in stage.Traverse()), "bytes": size, "size": size_text(size)}


def need_bytes(glyphs: int, samples: int, path: str = ".usdc") -> int:
    """About what a file ``path`` of ``glyphs`` glyphs over ``samples`` time samples needs on
    disk (the free-space check before any work)."""
    per = BYTES_PER_GLYPH.get(os.path.splitext(path)[1].lower(), max(BYTES_PER_GLYPH.values()))
    return int(glyphs) * max(int(samples), 1) * per + (1 << 20)
