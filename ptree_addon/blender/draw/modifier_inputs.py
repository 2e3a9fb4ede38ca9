"""A geometry-nodes modifier's group inputs, read and set by their interface names, across
Blender versions: up to 5.0 they are ID properties on the modifier (``mod[identifier]``, a
Menu input an int, the item's id); 5.2 dropped those, and an input is
``mod.properties.inputs.<identifier>.value`` (a Menu input the item's name)."""
from ...core.errors import PTreeError


def interface_sockets(tree, in_out=None):
    """The group's interface sockets (``in_out`` "INPUT" or "OUTPUT": only those)."""
    return [item for item in tree.interface.items_tree
            if item.item_type == "SOCKET" and (in_out is None or item.in_out == in_out)]


def _input_structs(mod):
    """5.2+: the modifier's per-input RNA structs; None before (inputs are ID properties)."""
    props = getattr(mod, "properties", None)
    return getattr(props, "inputs", None) if props is not None else None


def _input_socket(mod, name):
    if mod.node_group is None:
        raise PTreeError(f"modifier {mod.name!r} has no node group")
    for sock in interface_sockets(mod.node_group, "INPUT"):
        if sock.name == name:
            return sock
    names = [s.name for s in interface_sockets(mod.node_group, "INPUT")]
    raise KeyError(f"node group {mod.node_group.name!r} has no input {name!r}; it has {names}")


def _menu_items(mod, identifier):
    """(name, stored int) pairs of a menu input, for the ID-property API (up to 5.0)."""
    ui = mod.id_properties_ui(identifier).as_dict()
    return [(item[1], item[4]) for item in ui.get("items", ())]


def _sync_idprops(mod, identifier):
    # A modifier creates its ID properties when the group is assigned or its interface changes;
    # reassigning syncs a modifier whose group was rebuilt since.
    if identifier not in mod.keys():
        mod.node_group = mod.node_group


def set_modifier_input(mod, name, value):
    """Set a group input of a geometry-nodes modifier by its interface name.

    Menu inputs take the item name ("X", "Y", "Z"); objects and materials take the datablock.
    """
    sock = _input_socket(mod, name)
    ident = sock.identifier
    structs = _input_structs(mod)
    if structs is not None:
        try:
            getattr(structs, ident).value = value
        except (TypeError, ValueError) as exc:   # e.g. an unknown menu item: RNA's TypeError
            raise PTreeError(f"cannot set {name} to {value!r}: {exc}") from None
    else:
        _sync_idprops(mod, ident)
        if sock.socket_type == "NodeSocketMenu":
            items = dict(_menu_items(mod, ident))
            if value not in items:
                raise PTreeError(f"{name} must be one of {sorted(items)}, not {value!r}")
            value = items[value]
        elif sock.socket_type in ("NodeSocketFloat", "NodeSocketInt"):
            value = float(value) if sock.socket_type == "NodeSocketFloat" else int(value)
        mod[ident] = value
    # ID-property writes don't tag the depsgraph; harmless where RNA already did.
    mod.id_data.update_tag()


def get_modifier_input(mod, name):
    sock = _input_socket(mod, name)
    ident = sock.identifier
    structs = _input_structs(mod)
    if structs is not None:
        return getattr(structs, ident).value
    _sync_idprops(mod, ident)
    value = mod[ident]
    if sock.socket_type == "NodeSocketMenu":
        return {stored: item for item, stored in _menu_items(mod, ident)}.get(value, value)
    return value


def modifier_inputs(mod):
    """{input name: value} for every non-geometry input of the modifier's group."""
    return {sock.name: get_modifier_input(mod, sock.name)
            for sock in interface_sockets(mod.node_group, "INPUT")
            if sock.socket_type != "NodeSocketGeometry"}
