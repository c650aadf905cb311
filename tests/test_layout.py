"""The package layout stays what docs/architecture.md says: the layer order, no import cycles,
only ``cli/`` importing lazily, nothing reaching through the lazy package root, and a public
API (``__all__`` in every package); every module is reached from the package root or ``cli/`` (what
only tools/ or tests use belongs in tools/), and nothing imports ``tools``.

The imports are read from the AST of every module, including those inside functions, because
a function-local import hides a cycle rather than removing it.  Only ``cli/`` may import
lazily (to keep ``flow2stereo --help`` fast), and nothing inside the package imports ``cli``.
"""
import ast
import os

import pytest

import flow2stereo_tf

PACKAGE_DIR = os.path.dirname(flow2stereo_tf.__file__)
PUBLIC_API = ("PWCFlow", "SelFlowNet", "load_tf1_checkpoint", "load_model", "predict_flow",
              "predict_disparity")


# The layer order of docs/architecture.md, bottom first: a part of the package (a root module
# or a sub-package) imports only parts of lower layers.  Parts on one layer are independent.
LAYERS = (
    {"errors", "lazy"},
    {"atomic"},
    {"config", "views", "hardware", "visualize", "folder_lock"},
    {"storage"},
    {"made_by"},
    {"ops"},
    {"networks", "losses"},
    {"data"},
    {"training", "serving"},
    {"evaluation"},
    {"demo"},
    {"cli"},
)
# Names of the package root that are not lazy (``__init__`` defines them itself).
ROOT_OWN_NAMES = {"__version__"}
# A function-local import of the package is allowed outside cli/ only where an import cycle
# forbids a module-level one, and a comment on its line (or the line above) says so.
CYCLE_NOTE = "import cycle"
# Function-local imports in modules whose owners have yet to move them to the module level:
# {module: number of such imports}.  Each entry is a violation left to fix, listed here so
# that the suite names it; the tests below fail for any other one, and for an entry whose
# imports are gone (then delete it).
PENDING_LOCAL_IMPORTS: dict = {}
# Package modules that still import a lazy name through the package root, e.g.
# ``from flow2stereo_tf import load_model`` (left to fix, as above).
PENDING_ROOT_REACHES: dict = {}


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


# ``python -m flow2stereo_tf`` runs the command line: that module is part of cli/, not of the root.
CLI_ENTRY = "flow2stereo_tf.__main__"


def _is_cli(module: str) -> bool:
    return module.startswith("flow2stereo_tf.cli") or module == CLI_ENTRY


def _part(module: str) -> str:
    """The root module or sub-package a module belongs to ("" for the package root)."""
    if _is_cli(module):
        return "cli"
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _function_local_imports(path: str):
    """[(line, imported module)] of the package imports inside functions, without a
    CYCLE_NOTE comment on their line or the line above."""
    text = open(path, encoding="utf-8").read()
    lines = text.splitlines()
    found = []
    for func in ast.walk(ast.parse(text)):
        if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(func):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else
                     ["flow2stereo_tf." + (node.module or "")] if isinstance(node, ast.ImportFrom) else [])
            noted = any(CYCLE_NOTE in lines[i - 1] for i in (node.lineno - 1, node.lineno)
                        if 0 < i <= len(lines)) if names else False
            found += [(node.lineno, n) for n in names
                      if n.split(".")[0] == "flow2stereo_tf" and not noted]
    return sorted(set(found))


def _root_reaches(path: str):
    """[(line, name)]: lazy names of the package root imported from it
    (``from flow2stereo_tf import load_model``) or read off it (``flow2stereo_tf.load_model``)."""
    modules = _modules()
    tree = ast.parse(open(path, encoding="utf-8").read())
    aliases = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
               for a in node.names if a.name == "flow2stereo_tf"}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "flow2stereo_tf" and not node.level:
            found += [(node.lineno, a.name) for a in node.names
                      if a.name not in ROOT_OWN_NAMES and f"flow2stereo_tf.{a.name}" not in modules]
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
              and node.value.id in aliases and node.attr not in ROOT_OWN_NAMES
              and f"flow2stereo_tf.{node.attr}" not in modules):
            found.append((node.lineno, node.attr))
    return found


def test_the_layers_import_only_downwards():
    """Every import, module-level or not, goes from a part of the package to a lower layer."""
    layer_of = {part: k for k, layer in enumerate(LAYERS) for part in layer}
    modules = _modules()
    unknown = sorted({_part(m) for m in modules} - set(layer_of) - {""})
    assert not unknown, f"parts of the package missing from LAYERS (and docs/architecture.md): {unknown}"
    upward = []
    for module, deps in _graph().items():
        for dep in deps:
            low, high = _part(dep), _part(module)
            if dep == "flow2stereo_tf" or low == high or module == "flow2stereo_tf":
                continue  # the root's own names (see the test below), a part's own modules
            if layer_of[low] >= layer_of[high]:
                upward.append(f"{module} imports {dep}")
    assert not upward, "imports against the layer order:\n" + "\n".join(sorted(upward))


def test_only_cli_imports_lazily():
    found = {m: _function_local_imports(p) for m, p in _modules().items()
             if not m.startswith("flow2stereo_tf.cli") and m != "flow2stereo_tf"}
    counts = {m: len(v) for m, v in found.items() if v}
    new = {m: found[m] for m in counts if counts[m] > PENDING_LOCAL_IMPORTS.get(m, 0)}
    assert not new, ("function-local imports of the package outside cli/ (move them to the top, "
                     f"or comment '{CYCLE_NOTE}: ...' where one forbids it): {new}")
    fixed = {m: n for m, n in PENDING_LOCAL_IMPORTS.items() if counts.get(m, 0) < n}
    assert not fixed, f"fewer function-local imports than PENDING_LOCAL_IMPORTS lists, update it: {fixed}"


def test_nothing_reaches_through_the_lazy_package_root():
    """The package's modules import what they use from the module that defines it."""
    found = {m: _root_reaches(p) for m, p in _modules().items() if m != "flow2stereo_tf"}
    counts = {m: len(v) for m, v in found.items() if v}
    new = {m: found[m] for m in counts if counts[m] > PENDING_ROOT_REACHES.get(m, 0)}
    assert not new, f"lazy names reached through the package root: {new}"
    fixed = {m: n for m, n in PENDING_ROOT_REACHES.items() if counts.get(m, 0) < n}
    assert not fixed, f"fewer root reaches than PENDING_ROOT_REACHES lists, update it: {fixed}"


def test_nothing_reaches_through_a_lazy_package_table():
    """A package's lazy ``__all__`` (``lazy.public_names``) is for users and tools/; the package's
    own modules import a name from the module that defines it, so that the import graph the
    tests above read is the one Python runs."""
    modules = _modules()
    lazy = {m for m, p in modules.items() if p.endswith("__init__.py") and m != "flow2stereo_tf"
            and "public_names(" in open(p, encoding="utf-8").read()}
    found = []
    for module, path in modules.items():
        for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            if isinstance(node, ast.ImportFrom) and node.module in lazy and not node.level:
                found += [f"{module}: {node.module}.{a.name}" for a in node.names
                          if f"{node.module}.{a.name}" not in modules]
    assert not found, "names imported through a lazy package table: " + ", ".join(found)


def test_no_import_cycles_counting_function_local_imports():
    graph = {m: deps for m, deps in _graph().items() if not _is_cli(m)}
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


def _named_modules(path: str, modules) -> set:
    """Package modules named by a string constant (``importlib.import_module`` targets: the
    root's lazy table, the CLI's command table)."""
    tree = ast.parse(open(path, encoding="utf-8").read())
    return {n.value for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value in modules}


def test_every_module_is_reached_from_the_root_or_the_cli():
    """What a user runs starts at ``flow2stereo_tf/__init__.py`` (the public API) or at the
    ``flow2stereo`` command; a module reached from neither is used only by tools/ or tests."""
    modules, graph = _modules(), _graph()
    todo = ["flow2stereo_tf"] + [m for m in modules if _is_cli(m)]
    seen = set()
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        seen.add(module)
        parts = module.split(".")
        todo += [".".join(parts[:k]) for k in range(1, len(parts))]  # importing runs the parents
        todo += sorted(graph[module] | _named_modules(modules[module], modules))
    assert sorted(set(modules) - seen) == []


def test_the_package_never_imports_tools():
    """tools/ sits beside the package and is not installed: the imports point from it only."""
    offenders = []
    for module, path in _modules().items():
        for node in ast.walk(ast.parse(open(path, encoding="utf-8").read())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            offenders += [f"{module}: {n}" for n in names if n.split(".")[0] == "tools"]
    assert not offenders


def test_nothing_outside_cli_imports_cli():
    offenders = [m for m, deps in _graph().items() if not _is_cli(m) and any(map(_is_cli, deps))]
    assert not offenders


def _packages():
    """{dotted name: the package module} of the package root and every sub-package."""
    import importlib
    return {m: importlib.import_module(m) for m, p in _modules().items() if p.endswith("__init__.py")}


def test_every_package_names_its_public_api_and_each_name_resolves():
    """Module length and the number of root modules are guidance (docs/architecture.md), not
    tested: a module is split by concept, not by size.  What is tested is that every package
    says what it offers (``__all__``) and that each of those names exists."""
    missing = [m for m, package in _packages().items() if not isinstance(getattr(package, "__all__", None), list)]
    assert not missing, f"packages without a list __all__: {missing}"
    broken = [f"{m}.{name}" for m, package in _packages().items() for name in package.__all__
              if not hasattr(package, name)]
    assert not broken, f"names in __all__ that do not resolve: {broken}"


def test_architecture_doc_lists_every_public_name():
    doc = _architecture_doc().split("## Public API", 1)[1].split("\n## ", 1)[0]
    unlisted = [f"{m}.{name}" for m, package in _packages().items() if m != "flow2stereo_tf"
                for name in package.__all__ if f"`{name}`" not in doc]
    assert not unlisted, f"public names missing from the Public API section of docs/architecture.md: {unlisted}"


@pytest.mark.parametrize("name", PUBLIC_API)
def test_public_api_is_listed_and_importable(name):
    assert name in dir(flow2stereo_tf)
    assert callable(getattr(flow2stereo_tf, name))


def test_ops_public_functions():
    from flow2stereo_tf import ops
    assert callable(ops.warp) and callable(ops.flow_resize)


def _architecture_doc() -> str:
    path = os.path.join(os.path.dirname(PACKAGE_DIR), "docs", "architecture.md")
    return open(path, encoding="utf-8").read()


def test_architecture_doc_states_the_checked_layers_and_parts():
    """docs/architecture.md writes the same layer order as LAYERS, and its table names every
    sub-package and its text every root module."""
    doc = _architecture_doc()
    block = doc.split("Dependencies point one way", 1)[1].split("```", 2)[1]
    written = [set(line.replace(",", " ").split()) for line in block.strip().splitlines()]
    assert written == list(LAYERS)
    subpackages = sorted(n for n in os.listdir(PACKAGE_DIR)
                         if os.path.isfile(os.path.join(PACKAGE_DIR, n, "__init__.py")))
    in_table = sorted(line.split("`")[1].rstrip("/") for line in doc.splitlines()
                      if line.startswith("| `") and line.split("`")[1].endswith("/"))
    assert in_table == subpackages
    root = sorted(n[:-3] for n in os.listdir(PACKAGE_DIR)
                  if n.endswith(".py") and n not in ("__init__.py", "__main__.py"))
    intro = doc.split("The rest lives in", 1)[0]
    assert all(f"`{name}`" in intro for name in root), root
    counts = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight",
              9: "nine", 10: "ten",
              11: "eleven", 12: "twelve"}
    assert f"holds {counts[len(root)]} modules" in intro
    assert f"in {counts[len(subpackages)]} sub-packages" in doc


def test_building_the_command_line_imports_no_tensorflow():
    """``flow2stereo --help`` stays fast: the parser (every command's options, the --dataset
    choices of the registry included) is built without importing TensorFlow."""
    import subprocess
    import sys
    code = ("import sys; from flow2stereo_tf.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('tensorflow', 'keras', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=os.path.dirname(PACKAGE_DIR))
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
