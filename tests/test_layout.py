"""The package layout stays readable: no import cycles, short modules, a small root, a public API.

The import graph counts every ``import`` statement, including those inside functions, because a
function-local import hides a cycle rather than removing it.  Only ``cli/`` may import lazily
(to keep ``flow2stereo --help`` fast), and nothing inside the package imports ``cli``.
"""
import ast
import os

import pytest

import flow2stereo_tf

PACKAGE_DIR = os.path.dirname(flow2stereo_tf.__file__)
MAX_MODULE_LINES = 400
MAX_ROOT_MODULES = 8
PUBLIC_API = ("PWCFlow", "SelFlowNet", "load_tf1_checkpoint", "load_model", "predict_flow",
              "predict_disparity")


def _modules():
    """{dotted module name: file path} for every module of the package."""
    out = {}
    for folder, _, files in os.walk(PACKAGE_DIR):
        for name in files:
            if not name.endswith(".py"):
                continue
            path = os.path.join(folder, name)
            rel = os.path.relpath(path, os.path.dirname(PACKAGE_DIR))[:-3].replace(os.sep, ".")
            out[rel[:-len(".__init__")] if rel.endswith(".__init__") else rel] = path
    return out


def _imports(module: str, path: str, modules):
    """The package modules that ``module`` imports, resolved to the deepest existing module."""
    tree = ast.parse(open(path, encoding="utf-8").read())
    package = module if path.endswith("__init__.py") else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base
                     for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


def _graph():
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def test_no_import_cycles_counting_function_local_imports():
    graph = {m: deps for m, deps in _graph().items() if not m.startswith("flow2stereo_tf.cli")}
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for dep in sorted(graph.get(node, ())):
            if dep not in graph:
                continue
            if state.get(dep) == "open":
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_nothing_outside_cli_imports_cli():
    offenders = [m for m, deps in _graph().items() if not m.startswith("flow2stereo_tf.cli")
                 and any(d.startswith("flow2stereo_tf.cli") for d in deps)]
    assert not offenders


def test_modules_are_short_and_the_root_is_small():
    modules = _modules()
    long = {m: n for m, p in modules.items()
            if (n := sum(1 for _ in open(p, encoding="utf-8"))) > MAX_MODULE_LINES}
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"
    root = [n for n in os.listdir(PACKAGE_DIR) if n.endswith(".py")]
    assert len(root) <= MAX_ROOT_MODULES, sorted(root)


@pytest.mark.parametrize("name", PUBLIC_API)
def test_public_api_is_listed_and_importable(name):
    assert name in dir(flow2stereo_tf)
    assert callable(getattr(flow2stereo_tf, name))


def test_ops_public_functions():
    from flow2stereo_tf import ops
    assert callable(ops.warp) and callable(ops.flow_resize)
