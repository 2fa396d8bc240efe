"""The import graph of the package has no circles (docs/extending.md, "Layers").

Every ``import`` of a softpond module counts, also those inside functions (a deferred import
hides a circle from Python but not from a reader). A package's ``__init__`` counts as its own
module; ``from .pkg import name`` is an edge to ``pkg.name`` when that is a module of its own.
"""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"


def _modules():
    mods = {}
    for path in sorted((SRC / "softpond").rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        mods[".".join(parts)] = (path, is_pkg)
    return mods


def import_graph():
    """module -> set of softpond modules it imports."""
    mods = _modules()
    graph = {}
    for name, (path, is_pkg) in mods.items():
        package = name if is_pkg else name.rpartition(".")[0]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                targets = []
                for alias in node.names:
                    sub = f"{stem}.{alias.name}"
                    targets.append(sub if sub in mods else stem)
            else:
                continue
            edges.update(t for t in targets if t in mods and t != name)
        graph[name] = edges
    return graph


def circles(graph):
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_detector_finds_a_circle():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles():
    found = circles(import_graph())
    assert not found, "import circles: " + "; ".join(" <-> ".join(c) for c in found)


def package_graph(graph):
    """``graph`` with each module taken for its package below ``softpond`` (``softpond.tools.compare``
    is ``softpond.tools``; a top-level module is itself; ``softpond`` is the package's ``__init__``)."""
    def top(m):
        return ".".join(m.split(".")[:2])

    out = {}
    for module, targets in graph.items():
        out.setdefault(top(module), set()).update(top(t) for t in targets if top(t) != top(module))
    return out


def test_no_import_circles_between_packages():
    # probe -> tools.export (the kit's case) and tools.compare -> probe, tools.shipped -> softpond's
    # __init__ (its version) and softpond -> tools.compare (compare_frames): no module circle, but
    # the layers of docs/extending.md pointed both ways between probe and tools
    found = circles(package_graph(import_graph()))
    assert not found, "import circles between packages: " + "; ".join(" <-> ".join(c) for c in found)


# The core's layers, lowest first, as docs/extending.md ("Layers") states them: a module may
# import its own layer and those below. The helpers beside the line (stages, image, outputs,
# frametools, threads, skips) and the layers above the pipeline are not in it.
LINE = (
    ("jit",),
    ("detmath",),
    ("raster", "texture", "linalg"),
    ("scene",),
    ("shading.kernel_common",),  # the kernels' fragment and texture records and scalar helpers
    ("shading.formulas",),  # every per-pixel formula, which the reference shaders call and the kernels compile
    ("shading.water", "shading.materials", "shading.ambiguity"),  # the reference shaders, the math their records use, the hook of conforming lookups
    ("shading.uniforms",),
    ("shading.water_kernel", "shading.materials_kernel"),
    ("shading.path",),
    ("passes",),
    ("pipeline",),
)


def layer_of(module: str):
    """The index in ``LINE`` of a softpond module (its package's, for a package's modules), or None."""
    name = module.removeprefix("softpond.")
    for i, layer in enumerate(LINE):
        if any(name == part or name.startswith(part + ".") for part in layer):
            return i
    return None


def test_imports_point_down_the_line():
    """No module imports one of a higher layer (a deferred import included): the reference
    shaders sit below their records, the records below the kernels, the kernels below the one
    place that picks them, and ``scene`` below them all."""
    upward = []
    for module, targets in import_graph().items():
        here = layer_of(module)
        if here is None:
            continue
        for target in sorted(targets):
            there = layer_of(target)
            if there is not None and there > here:
                upward.append(f"{module} -> {target}")
    assert not upward, "imports up the line of docs/extending.md's Layers: " + "; ".join(upward)


def test_the_line_covers_the_shading_package():
    """Every module of ``shading`` has its place in the line (a new one must be given one)."""
    assert all(layer_of(m) is not None for m in import_graph() if m.startswith("softpond.shading."))
    assert layer_of("softpond.shading") is None  # the package's docstring-only __init__ is no layer
