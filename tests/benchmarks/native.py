"""Blender's own Distribute Points in Volume node, set up the same way for every benchmark."""
import bpy


def native_group(name):
    """A geometry-nodes group: volume in, Distribute Points in Volume (Random, Threshold 0, so
    every non-zero voxel takes part, as in the tree) out. Returns (group, distribute node);
    set ``dist.inputs["Density"]`` for the expected count (Density * sum of value * voxel
    volume)."""
    group = bpy.data.node_groups.new(name, "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi = group.nodes.new("NodeGroupInput")
    go = group.nodes.new("NodeGroupOutput")
    dist = group.nodes.new("GeometryNodeDistributePointsInVolume")
    if hasattr(dist, "mode"):                  # 4.5: a node property
        dist.mode = 'DENSITY_RANDOM'
    else:                                      # 5.0+: a menu socket
        dist.inputs["Mode"].default_value = "Random"
    for sock in dist.inputs:                   # 4.5 hides Threshold in Random mode
        if sock.name == "Threshold":
            sock.default_value = 0.0
    group.links.new(gi.outputs[0], dist.inputs["Volume"])
    group.links.new(dist.outputs[0], go.inputs[0])
    return group, dist
