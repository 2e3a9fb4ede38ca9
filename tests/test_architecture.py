"""The package's shape, read from its source (AST, nothing imported): the layers docs/DESIGN.md
draws, and the size rules of issue 10.

- **Layers, arrows only downward** (``LAYERS``, bottom first): a module imports only modules of
  its own place or of a place below it, lazy imports inside functions included; the package
  root (Blender's ``register``) sits above the Blender layer, the application layer on top.
- **No import circle**: the graph of imports between our modules (function-level imports and
  package ``__init__`` re-exports included: ``from . import name`` of a name the package
  defines is an arrow to the package) has no cycle, within a layer either.
- **bpy only in the Blender layer**: no module imports bpy (or bmesh, mathutils, gpu, blf) but
  those in ``BPY_MODULES``: ``blender/``, ``app/batch.py`` (its ``main``) and
  ``app/farm/frames.py`` (a worker's scene). Every other module is pure: ``core/``, ``io/``,
  ``fields/``, ``settings/``, ``sampling/`` and the rest of ``app/``; a new module is pure
  unless it is added to the list.
- **core imports numpy only** (and the standard library, and core itself); ``io/`` and
  ``fields/`` import of ours only ``core.errors`` and ``io.memory``; the settings layer and
  ``sampling/cache.py`` import no numpy themselves.
- **No private use across modules**: ``module._name`` or ``from module import _name`` of
  another module of ours (a package's submodules may read their own package's ``__init__``
  tunables).
- **Sizes**: no module over ``MAX_MODULE`` lines; no function over ``MAX_FUNCTION`` lines
  without a reason: a comment line starting ``# long:`` in the comment block right above its
  ``def`` (or its decorators), or in the lines of its head and docstring.

``PTREE_ARCH_ROOT=/path/to/an/old/ptree_addon pytest tests/test_architecture.py`` runs the
same checks on another tree (e.g. a checkout from before the layers, where they fail).
"""
import ast
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(os.environ.get("PTREE_ARCH_ROOT") or
            Path(__file__).resolve().parent.parent / "ptree_addon")
PACKAGE = "ptree_addon"
BPY_MODULES = ("blender/", "app/batch.py", "app/farm/frames.py")
# The layers, bottom first: a module belongs to the longest place that names it (a place is a
# package or a module, dotted under the package); it may import its own place and those below.
LAYERS = (
    "core",                     # the probability tree: numpy only
    "io",                       # files: readers, writers, the points format, the memory budget
    "fields",                   # importance, gradient, lookup, orientation
    "settings",                 # the settings table, its rows, the command line's text
    "sampling",                 # grid -> tree -> glyphs: pipeline, cache, slices, regions, frames
    "blender.draw",             # the datablocks the add-on writes: node groups, outputs, materials
    "blender.read",             # Blender data as sources: volumes, fluid domains, images
    "blender.service",          # the scatter service, pictures, legends, volumes it adds
    "blender.time",             # animation, slices that follow their planes
    "blender.ui",               # properties, operators, the panel
    "blender",                  # registers the Blender layer
    "",                         # the package root: Blender's register() (the extension's entry)
    "app.scene_source",         # the batch's source, for the batch and the farm's workers
    "app.farm",                 # many frames, many machines
    "app.batch",                # the command line
    "app",
    "batch",                    # the batch's entry (blender -P ptree_addon/batch.py)
)
BLENDER_ONLY = {"bpy", "bmesh", "mathutils", "gpu", "blf", "bpy_extras"}
MAX_MODULE = 420
MAX_FUNCTION = 60
LONG_MARK = "# long:"


def _modules():
    return sorted(p for p in ROOT.rglob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _dotted(path: Path) -> str:
    parts = [PACKAGE] + list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


MODULES = {_dotted(p): p for p in _modules()}
TREES = {name: ast.parse(p.read_text(encoding="utf-8"), str(p)) for name, p in MODULES.items()}


def _resolve(name: str, node: ast.ImportFrom) -> str:
    """The absolute module an ImportFrom in module ``name`` names."""
    if not node.level:
        return node.module or ""
    pkg = name if _is_package(MODULES[name]) else name.rpartition(".")[0]
    for _ in range(node.level - 1):
        pkg = pkg.rpartition(".")[0]
    return f"{pkg}.{node.module}" if node.module else pkg


def _imports(name: str):
    """(absolute module, imported names or None for ``import x``) of every import statement in
    module ``name``, lazy ones inside functions included."""
    for node in ast.walk(TREES[name]):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, node
        elif isinstance(node, ast.ImportFrom):
            yield _resolve(name, node), [a.name for a in node.names], node


def _ours(module: str) -> bool:
    return module == PACKAGE or module.startswith(PACKAGE + ".")


def _bound_modules(name: str) -> dict:
    """Local name -> module of ours, for the names module ``name`` binds by importing one."""
    out = {}
    for node in ast.walk(TREES[name]):
        if isinstance(node, ast.Import):
            for a in node.names:
                if _ours(a.name):
                    out[a.asname or a.name.partition(".")[0]] = a.name if a.asname else PACKAGE
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(name, node)
            for a in node.names:
                if f"{base}.{a.name}" in MODULES:
                    out[a.asname or a.name] = f"{base}.{a.name}"
    return out


def _private(attr: str) -> bool:
    return attr.startswith("_") and not (attr.startswith("__") and attr.endswith("__"))


def _own_package(name: str, target: str) -> bool:
    """``target`` is the package ``name`` belongs to (its ``__init__``'s tunables)."""
    return name.rpartition(".")[0] == target and _is_package(MODULES[target])


# ------------------------------------------------------------------------------- the layers
def _edges() -> dict:
    """module -> the modules of ours it imports (a package's name it defines: the package)."""
    edges = {}
    for name in MODULES:
        out = set()
        for module, names, _ in _imports(name):
            if not _ours(module):
                continue
            for n in names or [None]:
                if n is not None and f"{module}.{n}" in MODULES:
                    out.add(f"{module}.{n}")
                elif module in MODULES:
                    out.add(module)
        out.discard(name)
        edges[name] = out
    return edges


def _place(module: str, layers=LAYERS) -> int:
    """The rank of the longest place of ``layers`` that holds ``module``."""
    rel = module[len(PACKAGE) + 1:] if module != PACKAGE else ""
    best, rank = -1, None
    for i, place in enumerate(layers):
        if rel == place or (place and rel.startswith(place + ".")) or place == "":
            if len(place) > best:
                best, rank = len(place), i
    return rank


def _upward(edges: dict, layers=LAYERS) -> list:
    return sorted(f"{a} ({layers[_place(a, layers)] or 'root'}) imports {b} "
                  f"({layers[_place(b, layers)] or 'root'})"
                  for a, out in edges.items() for b in out
                  if _place(b, layers) > _place(a, layers))


def _circles(edges: dict) -> list:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, n = {}, {}, set(), [], [], 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = n
        n += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is None:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        x = stack.pop()
                        on.discard(x)
                        comp.append(x)
                        if x == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
            elif w not in index:
                index[w] = low[w] = n
                n += 1
                stack.append(w)
                on.add(w)
                work.append((w, iter(sorted(edges.get(w, ())))))
            elif w in on:
                low[v] = min(low[v], index[w])
    return out


def test_every_module_is_in_a_layer():
    # a new top-level package must be placed in LAYERS (else it would sit under the root)
    tops = {m.split(".")[1] for m in MODULES if m != PACKAGE}
    named = {p.split(".")[0] for p in LAYERS if p}
    assert tops <= named, f"packages or modules in no layer: {sorted(tops - named)}"


def test_imports_run_only_downward():
    bad = _upward(_edges())
    assert not bad, "imports that run up a layer (docs/DESIGN.md):\n" + "\n".join(bad)


def test_there_is_no_import_circle():
    circles = _circles(_edges())
    assert not circles, "import circles:\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_the_layer_checks_catch_what_they_are_for():
    p = PACKAGE
    edges = {f"{p}.a": {f"{p}.b"}, f"{p}.b": {f"{p}.c"}, f"{p}.c": {f"{p}.a"}, f"{p}.d": set(),
             f"{p}.e": {f"{p}.d"}}
    assert _circles(edges) == [[f"{p}.a", f"{p}.b", f"{p}.c"]]
    assert _circles({f"{p}.a": {f"{p}.b"}, f"{p}.b": set()}) == []
    layers = ("low", "low.inner", "high", "")
    assert _place(f"{p}.low.x", layers) == 0 and _place(f"{p}.low.inner.y", layers) == 1
    assert _place(f"{p}.high", layers) == 2 and _place(p, layers) == 3
    up = _upward({f"{p}.low.x": {f"{p}.high.y"}, f"{p}.high.y": {f"{p}.low.x"}}, layers)
    assert len(up) == 1 and up[0].startswith(f"{p}.low.x")


def test_bpy_is_imported_only_in_the_blender_layer():
    bad = []
    for name, path in MODULES.items():
        rel = _rel(path)
        if rel.startswith(BPY_MODULES):
            continue
        for module, _, node in _imports(name):
            if module.partition(".")[0] in BLENDER_ONLY:
                bad.append(f"{rel}:{node.lineno} imports {module}")
    assert not bad, "bpy outside the Blender layer (BPY_MODULES):\n" + "\n".join(bad)


def test_the_pure_modules_the_design_names_exist():
    # the list in the docstring is checked against the tree, so it cannot drift silently
    for rel in ("core/tree.py", "io/grid.py", "io/memory.py", "io/failures.py", "io/points.py",
                "fields/importance.py", "settings/table.py", "settings/row.py", "settings/cli.py",
                "sampling/pipeline.py", "sampling/cache.py", "sampling/frames.py",
                "sampling/convergence.py", "sampling/plane_slice.py", "sampling/regions.py",
                "app/scene_source.py", "app/farm/job.py"):
        assert (ROOT / rel).is_file(), rel
        assert not rel.startswith(BPY_MODULES), rel


def test_core_imports_numpy_and_the_standard_library_only():
    bad = []
    for name, path in MODULES.items():
        if not _rel(path).startswith("core/"):
            continue
        for module, _, node in _imports(name):
            top = module.partition(".")[0]
            if _ours(module):
                if not (module == f"{PACKAGE}.core" or module.startswith(f"{PACKAGE}.core.")):
                    bad.append(f"{_rel(path)}:{node.lineno} imports {module}")
            elif top != "numpy" and top not in sys.stdlib_module_names:
                bad.append(f"{_rel(path)}:{node.lineno} imports {module}")
    assert not bad, "core/ imports only numpy:\n" + "\n".join(bad)


@pytest.mark.parametrize("layer", ["io/", "fields/"])
def test_io_and_fields_import_of_ours_only_core_errors_and_io_memory(layer):
    allowed = {f"{PACKAGE}.core.errors", f"{PACKAGE}.io.memory"}
    bad = []
    for name, path in MODULES.items():
        if not _rel(path).startswith(layer):
            continue
        own = f"{PACKAGE}.{layer.rstrip('/')}"
        for module, names, node in _imports(name):
            if not _ours(module) or module == own or module.startswith(own + "."):
                continue
            if module not in allowed:
                bad.append(f"{_rel(path)}:{node.lineno} imports {module} {names or ''}")
    assert not bad, f"{layer} reaches up:\n" + "\n".join(bad)


def test_the_settings_side_imports_no_numpy_of_its_own():
    # the table, its rows, the CLI and the caches are plain Python (docs/DESIGN.md's table)
    bad = [f"{rel}:{node.lineno}" for rel in ("settings/table.py", "settings/row.py", "settings/cli.py",
                                               "sampling/cache.py", "io/memory.py")
           for module, _, node in _imports(_dotted(ROOT / rel))
           if module.partition(".")[0] == "numpy"]
    assert not bad, "numpy imported by: " + ", ".join(bad)


# -------------------------------------------------------------------------- private names
def test_no_private_name_is_used_across_modules():
    bad = []
    for name, path in MODULES.items():
        rel = _rel(path)
        for module, names, node in _imports(name):
            if not _ours(module) or module == name or _own_package(name, module):
                continue
            for n in names or ():
                if _private(n) and f"{module}.{n}" not in MODULES:
                    bad.append(f"{rel}:{node.lineno} from {module} import {n}")
        bound = _bound_modules(name)
        for node in ast.walk(TREES[name]):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                    and node.value.id in bound and _private(node.attr):
                target = bound[node.value.id]
                if target != name and not _own_package(name, target) \
                        and f"{target}.{node.attr}" not in MODULES:
                    bad.append(f"{rel}:{node.lineno} {node.value.id}.{node.attr}")
    assert not bad, "private names used from another module:\n" + "\n".join(bad)


# ------------------------------------------------------------------------------------ sizes
def test_no_module_is_over_the_size_limit():
    sizes = {_rel(p): len(p.read_text(encoding="utf-8").splitlines()) for p in MODULES.values()}
    over = {m: n for m, n in sizes.items() if n > MAX_MODULE}
    assert not over, f"modules over {MAX_MODULE} lines (split them): {over}"


def _has_reason(lines, node) -> bool:
    first = min([node.lineno] + [d.lineno for d in node.decorator_list])
    i = first - 2                                    # the comment block right above
    while i >= 0 and lines[i].strip().startswith("#"):
        if lines[i].strip().startswith(LONG_MARK):
            return True
        i -= 1
    body = node.body                                 # the head and docstring: up to the
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]                              # first statement after the docstring
    end = body[0].lineno - 1 if body else node.end_lineno
    return any(ln.strip().startswith(LONG_MARK) for ln in lines[node.lineno - 1:end])


def test_no_long_function_without_a_reason():
    bad = []
    for name, path in MODULES.items():
        lines = path.read_text(encoding="utf-8").splitlines()
        for node in ast.walk(TREES[name]):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION and not _has_reason(lines, node):
                    bad.append(f"{_rel(path)}:{node.lineno} {node.name} ({n} lines)")
    assert not bad, (f"functions over {MAX_FUNCTION} lines: split them, or write why not in a "
                     f"'{LONG_MARK}' comment just above the def:\n" + "\n".join(bad))


def test_the_checks_catch_what_they_are_for():
    # the detectors themselves, on small made-up sources
    src = "def f():\n" + "    x = 1\n" * (MAX_FUNCTION + 1)
    tree = ast.parse(src)
    assert not _has_reason(src.splitlines(), tree.body[0])
    marked = f"{LONG_MARK} a reason\n" + src
    assert _has_reason(marked.splitlines(), ast.parse(marked).body[0])
    inside = 'def f():\n    """Doc."""\n    ' + LONG_MARK + " why\n" + "    x = 1\n" * 70
    assert _has_reason(inside.splitlines(), ast.parse(inside).body[0])
    assert _private("_host") and not _private("__all__") and not _private("host")
