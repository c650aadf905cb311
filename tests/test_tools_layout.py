"""tools/ is a package beside the library: scripts run as ``python -m tools.<name>`` from the
repository root, its harness (tools/lab) uses the library's public names only, and nothing in
it edits ``sys.path``."""
import ast
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOOLS = os.path.join(ROOT, "tools")


def _modules():
    """{path relative to the root: AST} of every module under tools/."""
    out = {}
    for folder, _, files in os.walk(TOOLS):
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                with open(path, encoding="utf-8") as f:
                    out[os.path.relpath(path, ROOT)] = ast.parse(f.read())
    return out


def test_tools_is_a_package_with_its_harness():
    for folder, dirs, files in os.walk(TOOLS):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        if any(n.endswith(".py") for n in files):
            assert "__init__.py" in files, f"{os.path.relpath(folder, ROOT)} is not a package"


def test_no_tool_imports_a_private_name():
    """Shared logic lives under public names (the library's, or tools/lab's), not in a script."""
    offenders = []
    for path, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module != "__future__":
                offenders += [f"{path}: {node.module}.{a.name}" for a in node.names
                              if a.name.startswith("_")]
                offenders += [f"{path}: {node.module}" for part in node.module.split(".")
                              if part.startswith("_")]
    assert not offenders


def test_no_tool_edits_sys_path():
    offenders = [path for path, tree in _modules().items() for node in ast.walk(tree)
                 if isinstance(node, ast.Attribute) and node.attr == "path"
                 and isinstance(node.value, ast.Name) and node.value.id == "sys"]
    assert not offenders


def _public_names(module: str):
    """The names ``module``'s public API offers: its own ``__all__`` for the package root and a
    root module (``flow2stereo_tf.storage``), else the ``__all__`` of the package that holds it
    (``flow2stereo_tf.training.stage2`` for ``flow2stereo_tf.training.stage2.targets``)."""
    import importlib
    mod = importlib.import_module(module)
    if module == "flow2stereo_tf" or module.count(".") == 1 and not hasattr(mod, "__path__"):
        names = set(mod.__all__)
        if module == "flow2stereo_tf":  # the root modules are public parts
            names |= {n[:-3] for n in os.listdir(os.path.dirname(mod.__file__))
                      if n.endswith(".py") and n != "__init__.py"}
        return names
    package = module if hasattr(mod, "__path__") else module.rpartition(".")[0]
    return set(importlib.import_module(package).__all__)


def test_tools_import_only_the_public_api():
    """Every name a tool imports from the package is in the ``__all__`` of its package (or of
    the root module it comes from); the list is docs/architecture.md's "Public API"."""
    offenders = []
    for path, tree in _modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "flow2stereo_tf":
                public = _public_names(node.module)
                offenders += [f"{path}: {node.module}.{a.name}" for a in node.names if a.name not in public]
            elif isinstance(node, ast.Import):
                for a in node.names:
                    parent, _, name = a.name.rpartition(".")
                    if a.name.split(".")[0] == "flow2stereo_tf" and parent and name not in _public_names(parent):
                        offenders.append(f"{path}: import {a.name}")
    assert not offenders, "tools import names outside the public API:\n" + "\n".join(offenders)
