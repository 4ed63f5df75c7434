"""The layer order the README states, read from the imports (deferred ones included).

A module may import its own layer and the layers before it, never a later one, and no two
modules may import each other, directly or around a loop. A module belongs to the layer of the
longest prefix below that names it; the viewer's modules are layers of their own, in the order
viewer/__init__.py gives.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_MORPHABLE_CORE = ["imavatar.morphable." + m for m in
                   ("spec", "lbs", "params", "named", "head", "flame", "safe_pickle", "subdivide")]
_VIEWER = ["viewer." + m for m in (
    "params", "camera", "geometry", "shading", "sequence", "distribution", "reference_raster", "source", "render_worker",
    "checkpoint", "gpu_renderer", "implicit", "output", "headless", "drive_thread", "drive_process", "drive_headless")]
# the window's modules come after `imavatar drive`, whose flags --drive shares
_VIEWER_WINDOW = ["viewer." + m for m in ("drive_options", "widgets", "drive_panel", "ui", "window", "app", "__main__")]

LAYERS = [
    ["imavatar", "imavatar.errors", "imavatar.gl", "imavatar.mesh_utils", "imavatar.video_writer"],
    _MORPHABLE_CORE,  # skinning math, the MorphableHead module, the FLAME reader
    ["imavatar.morphable.builtin"],  # the built-in procedural head and its identity space
    ["imavatar.morphable"],  # subjects by name, detail beyond the head, the package's exports
    ["imavatar.data"],
    ["imavatar.fields"],
    ["imavatar.deform"],
    ["imavatar.render"],
    ["imavatar.models"],
    ["imavatar.baselines"],
    ["imavatar.methods"],
    ["imavatar.train"],
    ["imavatar.extract"],
    ["imavatar.eval"],
    ["imavatar.export"],
    ["imavatar.preprocess"],
    ["imavatar.drive"],  # the live path: face mesh stream, per-frame fit, retargeting (no viewer)
    ["imavatar.commands"],
    ["imavatar.cli", "imavatar.__main__"],
    ["viewer"],
    *[[m] for m in _VIEWER],
    ["imavatar.commands.drive"],  # renders with the viewer's headless mesh view, so it comes after the viewer
    *[[m] for m in _VIEWER_WINDOW],
]


def _modules() -> dict:
    """module name -> (path, is a package)"""
    out = {}
    for top in ("imavatar", "viewer"):
        for path in (ROOT / top).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            package = parts[-1] == "__init__"
            out[".".join(parts[:-1] if package else parts)] = (path, package)
    return out


def _imports(modules: dict) -> dict:
    """module -> the set of our modules it imports anywhere in its body"""
    graph = {}
    for name, (path, package) in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if package else name.split(".")[:-1]
                    base = ".".join(base[:len(base) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module
                subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
                targets = subs if len(subs) == len(node.names) else [base, *subs]
            for target in targets:
                while target not in modules and "." in target:
                    target = target.rsplit(".", 1)[0]
                if target in modules and target != name:
                    found.add(target)
        graph[name] = found
    return graph


def layer_of(module: str) -> int:
    best, index = -1, None
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, index = len(prefix), i
    assert index is not None, f"{module} is in no layer: add it to LAYERS in tests/test_layers.py"
    return index


def test_every_module_imports_only_its_own_and_earlier_layers():
    graph = _imports(_modules())
    late = [f"{m} (layer {layer_of(m)}) imports {t} (layer {layer_of(t)})"
            for m, targets in sorted(graph.items()) for t in sorted(targets) if layer_of(t) > layer_of(m)]
    assert not late, "\n".join(late)


def test_no_import_cycles():
    graph = _imports(_modules())
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "\n".join(cycles)


def test_the_graph_sees_known_imports():
    graph = _imports(_modules())
    assert "imavatar.morphable.lbs" in graph["imavatar.morphable.head"]  # from . import lbs as L
    assert "imavatar.methods" in graph["imavatar.train.trainer"]
    assert "imavatar.train.model_io" in graph["viewer.checkpoint"]  # a deferred import counts


# reference (test oracle) -> its fast twin (docs/conventions.md): neither imports the other
REFERENCE_PAIRS = [("imavatar.render.dense", "imavatar.render.fast"),
                   ("viewer.reference_raster", "viewer.gpu_renderer")]


def test_references_and_their_fast_twins_do_not_import_each_other():
    graph = _imports(_modules())
    for ref, fast in REFERENCE_PAIRS:
        assert fast not in graph[ref] and ref not in graph[fast], (ref, fast)
