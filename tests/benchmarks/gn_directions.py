"""Glyph directions on Blender's own grids (issue 11's optional lever), measured, not adopted.

    .venv-test-bpy50/bin/python tests/benchmarks/gn_directions.py [--n 128] [--count 100000]

Blender 5.x geometry nodes can orient glyphs in C++: Get Named Grid -> Grid Gradient -> Sample
Grid at the points. This prints, side by side in one process (medians of ``--runs``, the variants
interleaved run by run):

* ours: ``pipeline.directions_at`` at the tree's sample points (trilinear in the memoised
  Zucker-Hummel gradient field, the add-on's re-scatter path), unit vectors included;
* the node chain, evaluated through the depsgraph on a points mesh at the same world positions;
* Sample Grid of the density alone: the least the chain could cost if the gradient grid were
  cached (a geometry-nodes group recomputes Grid Gradient at every evaluation);

and how far the two directions are apart (angles, degrees: openvdb's gradient is a central
difference, ours the 3x3x3 Zucker-Hummel operator, so they are not the same field).
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from ptree_addon.sampling import pipeline  # noqa: E402
from ptree_addon.blender.service import scatter as service  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.volumes import blobs  # noqa: E402


def chain(volume_obj, gradient: bool):
    """Points in -> Store Named Attribute 'gn_value' = Sample Grid(grid, Position) -> out; the
    grid the volume's density, or its Grid Gradient."""
    g = bpy.data.node_groups.new("gn directions" if gradient else "gn density", "GeometryNodeTree")
    g.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    g.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = g.nodes.new("NodeGroupInput"), g.nodes.new("NodeGroupOutput")
    info = g.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = volume_obj
    info.transform_space = 'RELATIVE'
    named = g.nodes.new("GeometryNodeGetNamedGrid")
    named.data_type = 'FLOAT'
    named.inputs["Name"].default_value = "density"
    samp = g.nodes.new("GeometryNodeSampleGrid")
    samp.data_type = 'VECTOR' if gradient else 'FLOAT'
    store = g.nodes.new("GeometryNodeStoreNamedAttribute")
    store.data_type = 'FLOAT_VECTOR' if gradient else 'FLOAT'
    store.inputs["Name"].default_value = "gn_value"
    link = g.links.new
    link(info.outputs["Geometry"], named.inputs["Volume"])
    if gradient:
        grad = g.nodes.new("GeometryNodeGridGradient")
        link(named.outputs["Grid"], grad.inputs["Grid"])
        link(grad.outputs["Gradient"], samp.inputs["Grid"])
    else:
        link(named.outputs["Grid"], samp.inputs["Grid"])
    link(g.nodes.new("GeometryNodeInputPosition").outputs[0], samp.inputs["Position"])
    link(gi.outputs[0], store.inputs["Geometry"])
    link(samp.outputs["Value"], store.inputs["Value"])
    link(store.outputs[0], go.inputs[0])
    return g


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--runs", type=int, default=9)
    args = ap.parse_args()
    if bpy.app.version < (5, 0, 0):
        print(f"Blender {bpy.app.version_string}: no grid nodes before 5.0; nothing to measure")
        os._exit(0)
    import ptree_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ptree_addon.register()
    n = args.n
    path = os.path.join(tempfile.mkdtemp(), "blobs.vdb")
    vdb.write_vdb(path, {"density": blobs(n)}, voxel_size=1.0 / n)
    vol = bpy.data.volumes.new("blobs")
    vol.filepath = path
    vobj = bpy.data.objects.new("blobs", vol)
    bpy.context.scene.collection.objects.link(vobj)
    bpy.context.view_layer.objects.active = vobj
    p = bpy.context.scene.ptree
    p.orient = "GRADIENT"
    built = service.sample(bpy.context, service.scene_values(bpy.context.scene), "SCATTER").built
    M = np.asarray(built.grid.index_to_world, np.float64)
    x = built.tree.sample(args.count, seed=1)
    ours_dir, _ = pipeline.directions_at(built, x, M)          # makes the memoised field
    world = (x @ M[:3, :3].T + M[:3, 3]).astype(np.float32)

    mesh = bpy.data.meshes.new("points")
    mesh.vertices.add(len(world))
    mesh.vertices.foreach_set("co", world.ravel())
    pobj = bpy.data.objects.new("points", mesh)
    bpy.context.scene.collection.objects.link(pobj)
    mods = []
    for gradient in (True, False):
        m = pobj.modifiers.new("gradient" if gradient else "density", 'NODES')
        m.node_group = chain(vobj, gradient)
        mods.append(m)
    dg = bpy.context.evaluated_depsgraph_get()

    def evaluate(which):
        for i, m in enumerate(mods):
            m.show_viewport = i == which
        dg.update()                                  # the switch itself, untimed
        t0 = time.perf_counter()
        pobj.update_tag()
        dg.update()
        ev = pobj.evaluated_get(dg)
        attr = ev.data.attributes.get("gn_value")
        t = time.perf_counter() - t0
        return t, ev, attr

    times = {"ours": [], "chain": [], "density only": []}
    for _ in range(args.runs):
        t0 = time.perf_counter()
        pipeline.directions_at(built, x, M)
        times["ours"].append(time.perf_counter() - t0)
        times["chain"].append(evaluate(0)[0])
        times["density only"].append(evaluate(1)[0])
    _, ev, attr = evaluate(0)
    gn = np.empty(len(world) * 3, np.float32)
    attr.data.foreach_get("vector", gn)
    gn = gn.reshape(-1, 3)
    norm = np.linalg.norm(gn, axis=1)
    both = (norm > 0) & (np.linalg.norm(ours_dir, axis=1) > 0)
    cos = np.einsum("ij,ij->i", gn[both] / norm[both, None], ours_dir[both])
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    ms = 1000.0
    print(f"Blender {bpy.app.version_string}, numpy {np.__version__}, {n}^3 two blobs, "
          f"{args.count} points, medians of {args.runs} interleaved runs")
    for name, ts in times.items():
        print(f"  {name:<40} {ms * statistics.median(ts):8.2f} ms")
    print(f"  chain / ours: {statistics.median(times['chain']) / statistics.median(times['ours']):.2f}"
          f";  density only / ours: "
          f"{statistics.median(times['density only']) / statistics.median(times['ours']):.2f}")
    print(f"  angle between the two directions (degrees), {both.sum()} points with both: "
          f"median {np.median(angle):.2f}, 90% {np.percentile(angle, 90):.2f}, "
          f"99% {np.percentile(angle, 99):.2f}; zero gradient in the chain at "
          f"{int((norm == 0).sum())} points")
    os._exit(0)


if __name__ == "__main__":
    main()
